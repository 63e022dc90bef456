"""The two torch networks: the FCN that regresses heat maps and the two-tower patch matcher.

:class:`HeatmapFCN` is the first stage's network (trained by
:class:`~structpose.fcn.PartProposer`), :class:`MatchNet` the appearance
stage's (trained by :class:`~structpose.appearance.PartAppearance`). Both are
plain :class:`torch.nn.Module` objects whose constructor arguments are their
``init_kwargs``, so that a saved network is rebuilt from them and its weights.
"""

import numba
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ._torch import fold_batch_norm
from .heatmaps import FCN_GRID

__all__ = ["HeatmapFCN", "MatchNet"]


def _same_conv(c_in, c_out, *, stride=1, dilation=1, kernel=3):
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=dilation * (kernel // 2),
                  dilation=dilation, bias=False),
        nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class HeatmapFCN(nn.Module):
    """Fully convolutional network regressing one heat map per part from depth.

    Input normalisation (inside :meth:`forward`, so a fitted network is
    self-contained): the depth image is averaged over 2x2 blocks counting
    only valid pixels (the network works at half resolution), expressed
    relative to the median of the image's valid readings, divided by
    ``depth_scale`` metres and clipped to ``[-3, 3]``; holes are set to 0 and
    flagged in a second channel (1 = valid reading).

    Architecture (9 conv layers of 3x3 or 1x1 filters, batch norm and ReLU
    after each but the last; sizes for a 212x256 input with ``width=16``)::

        input          2 x 106 x 128   (normalised depth, validity; stride 2)
        conv1  3x3 /2  w  x  53 x  64   (stride 4)
        conv2  3x3     2w x  53 x  64
        conv3  3x3     2w x  53 x  64   -> high
        conv4  3x3 /2  4w x  27 x  32   (stride 8)
        conv5  3x3     4w x  27 x  32
        conv6  3x3 d2  4w x  27 x  32
        conv7  3x3 d4  4w x  27 x  32
        conv8  3x3 d8  4w x  27 x  32   -> low
        conv9  1x1     n_parts x 53 x 64 on [high, upsample(low)] (linear: heat maps)

    conv9 is computed as ``W_high * high + upsample(W_low * low)``, the same
    linear map as a 1x1 convolution of the concatenation (a 1x1 convolution
    commutes with bilinear upsampling), but it upsamples ``n_parts`` maps
    instead of ``4w`` feature channels. conv9 starts at zero, so training
    starts from empty heat maps.

    The receptive field of an output is 135 half-resolution (270 input)
    pixels, enough to see the whole person. With ``width=16`` and 19 parts the
    network has 182,643 parameters and costs about 0.2 GMAC per 212x256 image.

    Heat-map pixel ``(i, j)`` sits at input pixel
    ``(u, v) = (1.5 + 4 j, 1.5 + 4 i)``, the centre of its 4x4 block
    (:attr:`grid`, :data:`~structpose.heatmaps.FCN_GRID`).

    Parameters
    ----------
    n_parts : int, default=19
        Number of heat maps.
    width : int, default=16
        Channels of the first layer; deeper layers have 2x and 4x as many.
    depth_scale : float, default=1.0
        Metres per unit of normalised depth.
    """

    grid = FCN_GRID
    """Where the heat-map cells sit in the input image."""

    def __init__(self, n_parts=19, width=16, depth_scale=1.0):
        super().__init__()
        self.n_parts, self.width, self.depth_scale = n_parts, width, depth_scale
        w = width
        self.encoder_high = nn.Sequential(_same_conv(2, w, stride=2), _same_conv(w, 2 * w),
                                          _same_conv(2 * w, 2 * w))
        self.encoder_low = nn.Sequential(
            _same_conv(2 * w, 4 * w, stride=2), _same_conv(4 * w, 4 * w),
            _same_conv(4 * w, 4 * w, dilation=2), _same_conv(4 * w, 4 * w, dilation=4),
            _same_conv(4 * w, 4 * w, dilation=8))
        self.head_high = nn.Conv2d(2 * w, n_parts, 1)
        self.head_low = nn.Conv2d(4 * w, n_parts, 1, bias=False)
        for layer in (self.head_high, self.head_low):
            for parameter in layer.parameters():
                nn.init.zeros_(parameter)

    @property
    def init_kwargs(self):
        """The constructor's arguments (what a saved network is rebuilt from)."""
        return {"n_parts": self.n_parts, "width": self.width, "depth_scale": self.depth_scale}

    @staticmethod
    def heatmap_shape(image_shape):
        """``(h, w)`` of the heat maps for images of shape ``(height, width)``."""
        return tuple(-(-(int(s) // 2) // 2) for s in image_shape)

    @staticmethod
    def _pooled(depth):
        """2x2 block means of the valid readings (batch, 1, H//2, W//2) and where any exist."""
        valid = (depth > 0).to(depth.dtype)
        coverage = F.avg_pool2d(valid, 2)
        mean = F.avg_pool2d(depth * valid, 2) / coverage.clamp_min(1e-6)
        return mean, coverage > 0

    def reference_depth(self, depth):
        """The depth each image is expressed around: the median of its valid 2x2 block means.

        Parameters
        ----------
        depth : torch.Tensor of shape (batch, 1, H, W)
            Metres, 0 = no reading.

        Returns
        -------
        reference : torch.Tensor of shape (batch,)
            Metres.
        """
        return self._lower_median(*self._pooled(depth))

    @staticmethod
    def _lower_median(mean, has_depth):
        """``nanmedian`` of the valid block means (the lower middle value), NaN if none.

        While exporting (ONNX has no ``nanmedian``) by a sort of the same values,
        otherwise by ``torch.nanmedian``, four times faster.
        """
        if getattr(torch.compiler, "is_exporting", lambda: False)():
            return HeatmapFCN._sorted_lower_median(mean, has_depth)
        return torch.where(has_depth, mean, torch.nan).flatten(1).nanmedian(dim=1).values

    @staticmethod
    def _sorted_lower_median(mean, has_depth):
        """:meth:`_lower_median` by a sort, which ONNX can express."""
        values = torch.where(has_depth, mean, torch.inf).flatten(1).sort(dim=1).values
        count = has_depth.flatten(1).sum(dim=1)
        middle = ((count - 1).clamp_min(0) // 2)[:, None]
        return torch.where(count > 0, values.gather(1, middle)[:, 0], torch.nan)

    def normalize(self, depth, reference=None):
        """Network input from depth: (batch, 1, H, W) metres -> (batch, 2, H//2, W//2).

        ``reference`` (batch,), metres: the depth to express the images around;
        None: :meth:`reference_depth` of ``depth`` itself (a crop is given the
        reference of the whole image it was cut from, so that it is
        normalised as the whole image is at inference).
        """
        mean, has_depth = self._pooled(depth)
        if reference is None:
            reference = self._lower_median(mean, has_depth)
        relative = ((mean - reference[:, None, None, None]) / self.depth_scale).clamp(-3, 3)
        return torch.cat([torch.where(has_depth, relative, 0.0), has_depth.to(depth.dtype)], 1)

    def forward(self, depth, reference=None):
        """Heat maps (batch, n_parts, h, w) from depth images (batch, 1, H, W) in metres.

        ``reference``: see :meth:`normalize`.
        """
        # Channels-last activations take oneDNN's fast convolution kernels on CPU.
        inputs = self.normalize(depth, reference).contiguous(memory_format=torch.channels_last)
        high = self.encoder_high(inputs)
        low = self.head_low(self.encoder_low(high))
        heat = self.head_high(high) + F.interpolate(low, size=high.shape[-2:], mode="bilinear",
                                                    align_corners=False)
        return heat.contiguous()


def _valid_conv(c_in, c_out, kernel, dilation=1):
    return nn.Sequential(nn.Conv2d(c_in, c_out, kernel, dilation=dilation, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


@numba.njit(cache=True, nogil=True, fastmath=True)
def _match_head(candidates, templates, weight, bias, out):
    """``out[g, i, t] = sigmoid(bias + weight . relu(candidates[g, i] + templates[g, t]))``.

    The metric head of every (candidate, template) pair without storing the
    pairs' hidden activations: candidates (G, m, H) and templates (G, T, H)
    are the two halves of the hidden layer's pre-activation, weight (H,) and
    bias the match-minus-no-match row of the output layer, out (G, m, T).
    """
    n_groups, m, n_hidden = candidates.shape
    n_templates = templates.shape[1]
    for g in range(n_groups):
        for i in range(m):
            for t in range(n_templates):
                logit = bias
                for h in range(n_hidden):
                    logit += weight[h] * max(candidates[g, i, h] + templates[g, t, h], 0.0)
                out[g, i, t] = 1.0 / (1.0 + np.exp(-logit))


class MatchNet(nn.Module):
    """Two-tower patch matcher: shared feature tower and metric head.

    Tower (valid convolutions only, so a patch of ``patch_size`` pixels maps
    to one embedding and a larger region to a dense grid of them; sizes for
    ``patch_size=32``, ``width=16``)::

        input   1 x 32 x 32     normalised depth patch
        avgpool 2x2             1 x 16 x 16
        conv    4x4             w  x 13 x 13
        conv    3x3 dilation 2  2w x  9 x  9
        conv    3x3 dilation 4  4w x  1 x  1
        conv    kxk             n_features x 1 x 1   (k = patch_size / 2 - 15)

    batch norm and ReLU after each conv. Metric head: the two embeddings
    concatenated, a hidden layer of ``n_hidden`` ReLU units and a 2-way
    softmax (no match / match). The hidden layer's weight is split into a
    candidate half and a template half (:meth:`match_logits`), which is the
    same linear map on the concatenation but lets all candidates be scored
    against all templates without forming the pairs' concatenations.

    With the defaults (``width=16``, ``n_features=64``, ``n_hidden=64``) the
    network has 36,130 parameters; the tower costs 0.44 MMAC per patch.

    Parameters
    ----------
    patch_size : int, default=32
        Even, >= 32: patch side in input pixels.
    width : int, default=16
    n_features : int, default=64
    n_hidden : int, default=64
    """

    def __init__(self, patch_size=32, width=16, n_features=64, n_hidden=64):
        super().__init__()
        if patch_size < 32 or patch_size % 2:
            raise ValueError(f"patch_size must be even and >= 32, got {patch_size}")
        self.patch_size, self.width = patch_size, width
        self.n_features, self.n_hidden = n_features, n_hidden
        w = width
        self.tower = nn.Sequential(
            nn.AvgPool2d(2), _valid_conv(1, w, 4), _valid_conv(w, 2 * w, 3, dilation=2),
            _valid_conv(2 * w, 4 * w, 3, dilation=4),
            _valid_conv(4 * w, n_features, patch_size // 2 - 15))
        self.candidate_hidden = nn.Linear(n_features, n_hidden)
        self.template_hidden = nn.Linear(n_features, n_hidden, bias=False)
        self.output = nn.Linear(n_hidden, 2)

    @property
    def init_kwargs(self):
        """The constructor's arguments (what a saved network is rebuilt from)."""
        return {"patch_size": self.patch_size, "width": self.width,
                "n_features": self.n_features, "n_hidden": self.n_hidden}

    def embed(self, patches):
        """Tower embeddings: (m, 1, S, S) -> (m, n_features, (S - patch_size) / 2 + 1, ...)."""
        return self.tower(patches)

    def match_logits(self, candidates, templates):
        """Logits (..., 2) of (no match, match) for broadcast embedding pairs (..., n_features)."""
        hidden = self.candidate_hidden(candidates) + self.template_hidden(templates)
        return self.output(F.relu(hidden))

    def forward(self, candidate_patches, template_patches):
        """Pair logits (m, 2) for patch pairs, each (m, 1, patch_size, patch_size)."""
        embedded = self.embed(torch.cat([candidate_patches, template_patches])).flatten(1)
        candidates, templates = embedded.chunk(2)
        return self.match_logits(candidates, templates)

    def inference_tower(self):
        """The tower for inference: batch norm folded in, channels-last weights.

        Equal to ``tower`` in eval mode up to rounding; fed channels-last
        patches it is the faster CPU path (``benchmarks/RESULTS.md``).
        """
        if self.training:
            raise RuntimeError("inference_tower needs the network in eval mode")
        return fold_batch_norm(self.tower).to(memory_format=torch.channels_last)

    def match_probability(self, candidates, templates):
        """Match probability of every candidate with every template of its group.

        Equal to ``match_logits(...).softmax(-1)[..., 1]`` for all pairs: the
        sigmoid of the match-minus-no-match logit. On CPU a compiled kernel
        fuses hidden layer, ReLU and output, so the (..., m, T, n_hidden)
        pair activations are never stored.

        Parameters
        ----------
        candidates : torch.Tensor of shape (..., m, n_features)
        templates : torch.Tensor of shape (..., T, n_features)
            Embeddings; the leading dimensions broadcast.

        Returns
        -------
        probabilities : torch.Tensor of shape (..., m, T)
        """
        weight = self.output.weight[1] - self.output.weight[0]
        bias = self.output.bias[1] - self.output.bias[0]
        hidden_c = self.candidate_hidden(candidates)
        hidden_t = self.template_hidden(templates)
        if hidden_c.device.type != "cpu" or torch.is_grad_enabled():
            hidden = F.relu(hidden_c[..., :, None, :] + hidden_t[..., None, :, :])
            return torch.sigmoid(hidden @ weight + bias)
        lead = torch.broadcast_shapes(hidden_c.shape[:-2], hidden_t.shape[:-2])
        m, n_templates = hidden_c.shape[-2], hidden_t.shape[-2]
        as_groups = [np.ascontiguousarray(h.expand(*lead, *h.shape[-2:]).reshape(-1, *h.shape[-2:])
                                          .numpy(), dtype=np.float32)
                     for h in (hidden_c, hidden_t)]
        out = np.empty((as_groups[0].shape[0], m, n_templates), np.float32)
        _match_head(*as_groups, weight.numpy().astype(np.float32), np.float32(bias), out)
        return torch.from_numpy(out).reshape(*lead, m, n_templates)
