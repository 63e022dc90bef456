"""Part proposals: the FCN heat-map stage.

The first stage of the paper's pipeline. :class:`HeatmapFCN` regresses one
heat map per body part from a depth image; :class:`PartProposer` trains it
(scikit-learn transformer) and turns its heat maps into *proposals*: for every
part a regular ``window x window`` grid of candidate positions around the
heat-map maximum, with the candidates' heat scores and depths, in a
:class:`~structpose.candidates.Proposals` container that carries them (and a
reference to the depth images) to the appearance stage and the structured
model.

Coordinates are ``(u, v, depth)``: column and row in input-image pixels, depth
in metres (camera z).
"""

import warnings

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.exceptions import ConvergenceWarning
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted
from torch import nn

from ._torch import (PRECISIONS, Replicas, cpu_state, fold_batch_norm, mixed_precision,
                     read_batches, resolve_device, resolve_precision, seeded, to_device)
from .candidates import (CHUNK, Proposals, grid_offsets, image_median, person_depth, read_depth,
                         subgrid_offsets)
from .datasets.base import DepthDataset, as_dataset, image_chunks
from .skeleton import K2HGD, Skeleton
from .utils.progress import progress
from .utils.validation import (check_bool, check_choice, check_consistent_samples,
                               check_depth_images, check_joints, check_positive)

__all__ = ["gaussian_heatmaps", "augment", "mirror_heatmaps", "heatmap_peaks", "HeatmapFCN",
           "PartProposer"]


def gaussian_heatmaps(joints, heatmap_shape, *, stride, offset, sigma):
    """Gaussian target heat maps centred on the joints.

    Parameters
    ----------
    joints : torch.Tensor of shape (batch, n_parts, 2)
        ``(u, v)`` in input pixels.
    heatmap_shape : (int, int)
        ``(h, w)`` of the heat maps.
    stride, offset : float
        Heat-map pixel ``(i, j)`` sits at input pixel
        ``(offset + stride * j, offset + stride * i)``.
    sigma : float
        Standard deviation of the Gaussian, in input pixels.

    Returns
    -------
    heatmaps : torch.Tensor of shape (batch, n_parts, h, w)
        ``exp(-d**2 / (2 sigma**2))``, ``d`` the input-pixel distance from the
        joint to the heat-map pixel; 1 at a pixel exactly on the joint.
    """
    h, w = heatmap_shape
    dtype, device = joints.dtype, joints.device
    x = offset + stride * torch.arange(w, dtype=dtype, device=device)
    y = offset + stride * torch.arange(h, dtype=dtype, device=device)
    gx = torch.exp(-(x - joints[..., 0:1]) ** 2 / (2 * sigma ** 2))
    gy = torch.exp(-(y - joints[..., 1:2]) ** 2 / (2 * sigma ** 2))
    return gy[..., :, None] * gx[..., None, :]


def _conv(c_in, c_out, *, stride=1, dilation=1, kernel=3):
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
    ``(u, v) = (offset + stride * j, offset + stride * i)`` with
    ``stride = 4`` and ``offset = 1.5`` (the centre of its 4x4 block).

    Parameters
    ----------
    n_parts : int, default=19
        Number of heat maps.
    width : int, default=16
        Channels of the first layer; deeper layers have 2x and 4x as many.
    depth_scale : float, default=1.0
        Metres per unit of normalised depth.
    """

    stride = 4
    offset = 1.5

    def __init__(self, n_parts=19, width=16, depth_scale=1.0):
        super().__init__()
        self.n_parts, self.width, self.depth_scale = n_parts, width, depth_scale
        w = width
        self.encoder_high = nn.Sequential(_conv(2, w, stride=2), _conv(w, 2 * w),
                                          _conv(2 * w, 2 * w))
        self.encoder_low = nn.Sequential(
            _conv(2 * w, 4 * w, stride=2), _conv(4 * w, 4 * w),
            _conv(4 * w, 4 * w, dilation=2), _conv(4 * w, 4 * w, dilation=4),
            _conv(4 * w, 4 * w, dilation=8))
        self.head_high = nn.Conv2d(2 * w, n_parts, 1)
        self.head_low = nn.Conv2d(4 * w, n_parts, 1, bias=False)
        for layer in (self.head_high, self.head_low):
            for parameter in layer.parameters():
                nn.init.zeros_(parameter)

    @staticmethod
    def heatmap_shape(image_shape):
        """``(h, w)`` of the heat maps for images of shape ``(height, width)``."""
        return tuple(-(-(int(s) // 2) // 2) for s in image_shape)

    def normalize(self, depth):
        """Network input from depth: (batch, 1, H, W) metres -> (batch, 2, H//2, W//2)."""
        valid = (depth > 0).to(depth.dtype)
        coverage = F.avg_pool2d(valid, 2)
        mean = F.avg_pool2d(depth * valid, 2) / coverage.clamp_min(1e-6)
        has_depth = coverage > 0
        reference = torch.where(has_depth, mean, torch.nan).flatten(1).nanmedian(dim=1).values
        relative = ((mean - reference[:, None, None, None]) / self.depth_scale).clamp(-3, 3)
        return torch.cat([torch.where(has_depth, relative, 0.0), has_depth.to(depth.dtype)], 1)

    def forward(self, depth):
        """Heat maps (batch, n_parts, h, w) from depth images (batch, 1, H, W) in metres."""
        # Channels-last activations take oneDNN's fast convolution kernels on CPU.
        inputs = self.normalize(depth).contiguous(memory_format=torch.channels_last)
        high = self.encoder_high(inputs)
        low = self.head_low(self.encoder_low(high))
        heat = self.head_high(high) + F.interpolate(low, size=high.shape[-2:], mode="bilinear",
                                                    align_corners=False)
        return heat.contiguous()


class PartProposer(TransformerMixin, BaseEstimator):
    """FCN part detector producing a grid of candidate positions per part.

    Trains a :class:`HeatmapFCN` on the squared error between its heat maps
    and Gaussians centred on the joints (summed over heat-map pixels,
    averaged over images and parts), with random crops
    (translations by up to ``max_shift`` pixels, zero-filled) and horizontal
    flips (left/right joints swapped with ``skeleton.flip_permutation``);
    the learning rate follows a cosine decay from ``lr`` to 0 over
    ``n_epochs`` (so ``n_epochs`` is the training budget and the loss settles
    at its end); a validation split stops training earlier when its loss
    stops improving, and the best epoch's weights are kept.

    :meth:`transform` returns, for each part, a ``window x window`` grid of
    candidates ``spacing`` pixels apart, centred on the rounded sub-pixel
    heat-map maximum (moved inwards where the grid would leave the image).
    With ``n_peaks > 1`` each part gets one such grid per heat-map peak. With
    the defaults, two grids of 11 x 11 candidates 2 px apart (21 x 21 input
    pixels, about 5 x 5 heat-map pixels, each): 242 candidates per part,
    against the paper's single 17 x 17 = 289.

    Parameters
    ----------
    skeleton : Skeleton, default=K2HGD
        Defines the parts (one heat map each) and the flip pairs.
    n_epochs : int or "auto", default="auto"
        Passes over the training split (the length of the cosine decay).
        ``"auto"`` trains on a budget of 90,000 images seen:
        ``ceil(90000 / n_samples)`` epochs (90 for 1,000 images, 9 for
        10,000), so the training time does not grow with the data size: at
        a fixed budget distinct images beat repeated epochs on validation,
        and the FCN still gained at 90,000, the largest budget measured
        (``benchmarks/RESULTS.md``); larger ones would take the demo past
        its 10 minutes even where bfloat16 is native.
    solver : {"adam", "sgd"}, default="adam"
        ``"sgd"`` is the paper's recipe (SGD with momentum; gradients clipped
        to norm 1, without which lr=0.01 diverges on this loss). It needs far
        more steps than a few CPU minutes allow: on 250 synthetic images,
        after 300 steps of batch 20 the validation loss was 2.97 with SGD
        (lr=0.01) and 1.91 with Adam (lr=0.001), the median arg-max error
        13.8 px and 5.1 px. Hence Adam is the default.
    lr : float, default=None
        Initial learning rate; ``None`` means 0.01 for ``"sgd"`` (the
        paper's) and 0.001 for ``"adam"``.
    momentum : float, default=0.9
        SGD momentum (unused by Adam).
    weight_decay : float, default=5e-4
        L2 penalty (the paper's).
    batch_size : int, default=20
    sigma : float, default=4.0
        Standard deviation of the target Gaussians, in input pixels.
    window : int, default=11
        Candidates per grid side (``n_peaks * window**2`` candidates per
        part). 11, because with two peaks it did as well on validation as
        13 to 17, at the cost of the paper's single 17 x 17 grid.
    spacing : int, default=2
        Candidate spacing, in input pixels.
    n_peaks : int, default=2
        Grids per part: the first on the heat-map maximum, the others on the
        next strongest local maxima at least one grid extent
        (``(window - 1) * spacing`` pixels) from every stronger one
        (:func:`heatmap_peaks`), so that a wrong arg-max still leaves the
        true joint among the candidates and the structured stage chooses.
        Where a map has fewer peaks, the first grid is repeated. Read at
        inference only. Two, because on validation a second grid raised the
        proposal recall and the full model's PDJ and a third added nothing
        (``benchmarks/RESULTS.md``).
    box_size : float, default=10
        Proposal box side in pixels, stored on the :class:`Proposals`.
    max_shift : int, default=16
        Largest crop translation, in pixels.
    width : int, default=16
        Channel width of the :class:`HeatmapFCN`.
    validation_fraction : float, default=0.1
        Fraction of the training images held out for early stopping.
    n_iter_no_change : int, default=3
        Stop after this many epochs without the validation loss improving by
        a relative ``tol``.
    tol : float, default=1e-3
    keep_heatmaps : bool, default=True
        Whether :meth:`transform` stores the full heat maps on the Proposals
        (float32, ``n_parts * h * w`` values per image).
    flip_test : bool, default=True
        Test-time flip averaging: the heat maps used by :meth:`predict`,
        :meth:`predict_heatmaps` and :meth:`transform` are the mean of the
        image's maps and of its left-right mirror's maps, mirrored back and
        with left/right parts swapped (:func:`mirror_heatmaps`). Costs a second
        network pass (about twice the FCN time). Read at inference only, so it
        can be switched on a fitted proposer; proposers pickled before this
        parameter existed load with ``False`` (their old behaviour). On 200
        hard validation images it raised the arg-max PDJ at 0.05/0.10/0.15/0.20
        from 22.2/47.4/60.1/66.8 % to 23.4/49.3/61.5/68.2 %
        (``benchmarks/bench_proposals.py``).
    num_workers : int, default=0
        Processes that read training batches ahead when ``X`` is a
        :class:`~structpose.datasets.DepthDataset` (a torch ``DataLoader``);
        0 reads in the training process: an ``NpyDataset`` batch of 20 reads
        in about 5 ms, a few per cent of a CPU training step
        (``benchmarks/RESULTS.md``), so workers pay off
        for slow formats (PNG decoding) or fast GPUs. The batches and results
        do not depend on it.
    device : str or torch.device, default="auto"
        ``"auto"`` uses CUDA when available.
    precision : {"auto", "float32", "bfloat16"}, default="auto"
        Arithmetic of training (:func:`~structpose._torch.resolve_precision`):
        ``"auto"`` trains in bfloat16 mixed precision where the device
        computes it natively (AMX or AVX-512 BF16 CPUs, CUDA GPUs with
        bfloat16) and in float32 elsewhere: where it is native, mixed
        precision trains about twice as fast at the same accuracy, and
        emulated it is far slower. Inference is float32 either way.
    random_state : int, RandomState instance or None, default=None
        Seeds the split, initialisation, shuffling and augmentation; fits on
        CPU are reproducible for a fixed value and precision.
    verbose : int, default=0
        Show a progress bar (with ETA) over the training batches of all epochs.

    Attributes
    ----------
    network_ : HeatmapFCN
        The trained network (best validation epoch).
    history_ : dict of str to list of float
        ``"train_loss"`` and ``"val_loss"`` per epoch.
    n_epochs_ : int
        Epochs run.
    best_epoch_ : int
        Index of the epoch whose weights were kept.
    image_shape_ : tuple of int
        ``(height, width)`` of the training images.
    heatmap_shape_ : tuple of int
        ``(h, w)`` of the heat maps for such images.

    Notes
    -----
    Joints outside the image are clipped to its border when building the
    training targets. Training cost and accuracy per setting are in
    ``benchmarks/RESULTS.md``.

    Under ``torchrun --nproc-per-node N`` the network trains as ``N``
    replicas (:class:`~structpose._torch.Replicas`: DistributedDataParallel,
    gloo on CPU, nccl on CUDA, where ``device="auto"`` takes the process's
    ``LOCAL_RANK`` GPU): each step takes ``N`` consecutive batches, one per
    process, and averages their gradients, so an epoch takes ``1/N`` of the
    steps; every replica ends with the same weights and history.
    """

    def __init__(self, skeleton=K2HGD, *, n_epochs="auto", solver="adam", lr=None, momentum=0.9,
                 weight_decay=5e-4,
                 batch_size=20, sigma=4.0, window=11, spacing=2, n_peaks=2, box_size=10,
                 max_shift=16,
                 width=16, validation_fraction=0.1, n_iter_no_change=3, tol=1e-3,
                 keep_heatmaps=True, flip_test=True, num_workers=0, device="auto",
                 precision="auto", random_state=None, verbose=0):
        self.skeleton = skeleton
        self.n_epochs = n_epochs
        self.solver = solver
        self.lr = lr
        self.momentum = momentum
        self.weight_decay = weight_decay
        self.batch_size = batch_size
        self.sigma = sigma
        self.window = window
        self.spacing = spacing
        self.n_peaks = n_peaks
        self.box_size = box_size
        self.max_shift = max_shift
        self.width = width
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.tol = tol
        self.keep_heatmaps = keep_heatmaps
        self.flip_test = flip_test
        self.num_workers = num_workers
        self.device = device
        self.precision = precision
        self.random_state = random_state
        self.verbose = verbose

    # -- validation -----------------------------------------------------------
    def _check_params(self):
        if not isinstance(self.skeleton, Skeleton):
            raise TypeError(f"skeleton must be a Skeleton, got {type(self.skeleton).__name__}")
        if isinstance(self.n_epochs, str):
            check_choice(self.n_epochs, "n_epochs", ["auto"])
        else:
            check_positive(self.n_epochs, "n_epochs", integer=True)
        for name in ("batch_size", "window", "spacing", "n_peaks", "width", "n_iter_no_change"):
            check_positive(getattr(self, name), name, integer=True)
        for name in ("sigma", "box_size"):
            check_positive(getattr(self, name), name)
        if self.lr is not None:
            check_positive(self.lr, "lr")
        if self.solver not in ("adam", "sgd"):
            raise ValueError(f"solver must be 'adam' or 'sgd', got {self.solver!r}")
        for name in ("momentum", "weight_decay", "tol"):
            check_positive(getattr(self, name), name, allow_zero=True)
        check_positive(self.max_shift, "max_shift", integer=True, allow_zero=True)
        check_positive(self.num_workers, "num_workers", integer=True, allow_zero=True)
        check_bool(self.flip_test, "flip_test")
        check_choice(self.precision, "precision", PRECISIONS)
        if not 0 < self.validation_fraction < 1:
            raise ValueError(f"validation_fraction must be in (0, 1), got "
                             f"{self.validation_fraction!r}")

    def _check_window(self, image_shape):
        extent = (self.window - 1) * self.spacing + 1
        heat_shape = HeatmapFCN.heatmap_shape(image_shape)
        if extent > min(image_shape):
            raise ValueError(
                f"window={self.window} with spacing={self.spacing} spans {extent} px, larger than "
                f"the {image_shape[0]}x{image_shape[1]} image ({heat_shape[0]}x{heat_shape[1]} "
                "heat map); use a smaller window or spacing")

    # -- training -------------------------------------------------------------
    def fit(self, X, y=None):
        """Train the FCN.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images in metres (0 = no reading). A dataset is streamed:
            one batch in memory at a time (read by ``num_workers`` processes).
        y : array-like of shape (n_samples, n_parts, 2 or 3), default=None
            Joint positions; only ``(u, v)`` (pixels) is used. None when ``X``
            is a dataset.

        Returns
        -------
        self : PartProposer
        """
        self._check_params()
        data = as_dataset(X, y, n_joints=self.skeleton.n_joints, n_dims=(2, 3),
                          check_labels=False)
        n_samples, height, width = data.shape
        self._check_window((height, width))
        n_val = int(round(self.validation_fraction * n_samples))
        if n_val < 1 or n_val >= n_samples:
            raise ValueError(f"validation_fraction={self.validation_fraction} of {n_samples} "
                             "images leaves an empty training or validation split")
        if n_samples - n_val == 1 and _lowest_resolution((height, width)) == (1, 1):
            # batch norm needs more than one value per channel in training
            raise ValueError(f"X: one training image of {height}x{width} pixels is too little "
                             "to train on (the deepest layer sees 1x1); use more or larger images")
        n_epochs = _n_epochs(self.n_epochs, n_samples)
        rng = check_random_state(self.random_state)
        order = rng.permutation(n_samples)
        val_idx, train_idx = order[:n_val], order[n_val:]

        def tensors(images, joints):
            # Joints outside the image are clipped to its border for the targets.
            uv = np.stack([np.clip(joints[..., 0], 0, width - 1),
                           np.clip(joints[..., 1], 0, height - 1)], axis=-1)
            return torch.from_numpy(images), torch.from_numpy(uv).float()

        device = resolve_device(self.device)
        dtype = resolve_precision(self.precision, device)
        perm = torch.as_tensor(np.array(self.skeleton.flip_permutation))

        replicas = Replicas(device)
        n_batches = -(-len(train_idx) // self.batch_size)
        if n_batches < replicas.world_size:
            raise ValueError(f"{len(train_idx)} training images make fewer batches of "
                             f"batch_size={self.batch_size} than the {replicas.world_size} "
                             "processes of this torchrun job")
        with seeded(rng, device) as generator:
            network = HeatmapFCN(self.skeleton.n_joints, width=self.width).to(device)
            trained = replicas.wrap(network)
            heat_shape = network.heatmap_shape((height, width))
            optimizer = self._optimizer(network)
            schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, n_epochs)
            history = {"train_loss": [], "val_loss": []}
            best, best_state, best_epoch, stale = np.inf, None, 0, 0
            # one bar over all steps, so that even a single long epoch shows an ETA
            bar = progress(total=n_epochs * (n_batches // replicas.world_size),
                           verbose=self.verbose if replicas.rank == 0 else 0, desc="PartProposer")
            for epoch in range(n_epochs):
                network.train()
                shuffled = train_idx[torch.randperm(len(train_idx), generator=generator).numpy()]
                steps = replicas.steps(
                    [batch for batch in _chunks(shuffled, self.batch_size)
                     # batch norm cannot train on one value per channel
                     if len(batch) > 1 or _lowest_resolution((height, width)) != (1, 1)])
                mine = [step[replicas.rank] for step in steps]
                total = 0.0
                for step, batch in zip(steps, read_batches(data, mine,
                                                           num_workers=self.num_workers)):
                    images, joints = tensors(*batch)
                    # every replica draws every batch's augmentation: the generators stay equal
                    draws = [(torch.rand(len(b), generator=generator) < 0.5,
                              torch.randint(-self.max_shift, self.max_shift + 1, (len(b), 2),
                                            generator=generator)) for b in step]
                    images, moved = augment(images, joints, *draws[replicas.rank], perm)
                    loss = self._loss(trained, images.to(device), moved.to(device), dtype)
                    optimizer.zero_grad()
                    loss.backward()
                    if self.solver == "sgd":
                        # Early heat-map gradients are large and erratic; clipping
                        # keeps SGD at the paper's lr=0.01 stable (Adam is scale-free).
                        nn.utils.clip_grad_norm_(network.parameters(), 1.0)
                    optimizer.step()
                    total += loss.item() * len(images)
                    bar.update()
                schedule.step()
                replicas.sync_buffers(network)
                history["train_loss"].append(
                    replicas.sum(total) / sum(len(b) for step in steps for b in step))
                network.eval()
                with torch.no_grad():
                    val = 0.0
                    for batch in read_batches(data, replicas.share(list(_chunks(val_idx, CHUNK))),
                                              num_workers=self.num_workers):
                        images, joints = tensors(*batch)
                        val += self._loss(network, images.to(device), joints.to(device),
                                          dtype).item() * len(images)
                history["val_loss"].append(replicas.sum(val) / n_val)
                bar.set_postfix(epoch=epoch + 1, train=f"{history['train_loss'][-1]:.4g}",
                                val=f"{history['val_loss'][-1]:.4g}")
                if history["val_loss"][-1] < best * (1 - self.tol):
                    best, best_epoch, stale = history["val_loss"][-1], epoch, 0
                    best_state = {k: v.detach().clone() for k, v in network.state_dict().items()}
                else:
                    stale += 1
                    if stale >= self.n_iter_no_change:
                        break
            else:
                if stale == 0:
                    warnings.warn(f"PartProposer stopped after {n_epochs} epochs "
                                  f"(n_epochs={self.n_epochs!r}) with the validation loss still "
                                  f"improving by more than tol={self.tol} in the last epoch; "
                                  "more epochs or more images would train it further",
                                  ConvergenceWarning)
            bar.close()
            network.load_state_dict(best_state)
        self.network_ = network.eval()
        self.history_ = history
        self.n_epochs_ = epoch + 1
        self.best_epoch_ = best_epoch
        self.image_shape_ = (height, width)
        self.heatmap_shape_ = heat_shape
        return self

    def _optimizer(self, network):
        if self.solver == "sgd":
            return torch.optim.SGD(network.parameters(), lr=0.01 if self.lr is None else self.lr,
                                   momentum=self.momentum, weight_decay=self.weight_decay)
        return torch.optim.Adam(network.parameters(), lr=0.001 if self.lr is None else self.lr,
                                weight_decay=self.weight_decay)

    def _loss(self, network, images, joints, dtype):
        """The training loss of images (B, H, W), the network run under autocast to ``dtype``."""
        with mixed_precision(images.device, dtype):
            heatmaps = network(images[:, None])
        return self._heatmap_loss(heatmaps.float(), joints)

    def _heatmap_loss(self, heatmaps, joints):
        """The FCN's training loss of heat maps (B, K, h, w) against joints (B, K, 2) pixels."""
        targets = gaussian_heatmaps(joints, heatmaps.shape[-2:], stride=HeatmapFCN.stride,
                                    offset=HeatmapFCN.offset, sigma=self.sigma)
        # Sum over heat-map pixels, mean over images and parts: the squared
        # distance between heat maps, whatever their resolution.
        return ((heatmaps - targets) ** 2).sum((-2, -1)).mean()

    # -- inference ------------------------------------------------------------
    def _check_X(self, X):
        check_is_fitted(self, "network_")
        # the parameters read at inference, which may change on a fitted proposer
        check_bool(self.flip_test, "flip_test")
        check_positive(self.n_peaks, "n_peaks", integer=True)
        if isinstance(X, DepthDataset):
            X = X.read()[0]
        X = check_depth_images(X, "X")
        self._check_window(X.shape[1:])
        return X

    def predict_heatmaps(self, X):
        """Heat maps of the trained FCN.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images in metres (a dataset is read whole).

        Returns
        -------
        heatmaps : ndarray of shape (n_samples, n_parts, h, w), float32
            Heat-map pixel ``(i, j)`` sits at input pixel
            ``(1.5 + 4 j, 1.5 + 4 i)``; flip-averaged when ``flip_test``.
        """
        X = self._check_X(X)
        return np.concatenate(list(self._heatmap_chunks(X)))

    def _heatmap_chunks(self, X):
        device = resolve_device(self.device)
        network = fold_batch_norm(to_device(self.network_, device))
        width = X.shape[-1]
        with torch.inference_mode():
            for start in range(0, len(X), CHUNK):
                batch = torch.from_numpy(np.require(X[start:start + CHUNK, None],
                                                    requirements="W")).to(device)
                heat = network(batch).float().cpu().numpy()
                if self.flip_test:
                    # Two passes rather than one of a doubled batch: same peak memory.
                    mirrored = network(batch.flip(-1)).float().cpu().numpy()
                    heat = 0.5 * (heat + mirror_heatmaps(
                        mirrored, width, self.skeleton.flip_permutation,
                        stride=network.stride, offset=network.offset))
                yield heat

    def _peaks(self, heatmaps):
        """(n, K, 2) sub-pixel arg-max of each heat map, in input pixels."""
        n, k, h, w = heatmaps.shape
        maps = heatmaps.reshape(n * k, h, w)
        i, j = np.divmod(maps.reshape(n * k, -1).argmax(-1), w)
        net = self.network_
        uv = net.offset + net.stride * (np.stack([j, i], axis=-1) + subgrid_offsets(maps, i, j))
        return uv.reshape(n, k, 2)

    def _sample_heat(self, heatmaps, uv):
        """Bilinear heat-map values at input-pixel positions uv (n, K, m, 2) -> (n, K, m)."""
        n, k, h, w = heatmaps.shape
        net = self.network_
        x = np.clip((uv[..., 0] - net.offset) / net.stride, 0, w - 1)
        y = np.clip((uv[..., 1] - net.offset) / net.stride, 0, h - 1)
        x0 = np.clip(np.floor(x).astype(np.intp), 0, max(w - 2, 0))
        y0 = np.clip(np.floor(y).astype(np.intp), 0, max(h - 2, 0))
        x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
        fx, fy = x - x0, y - y0
        sample, part = (index[..., None] for index in np.indices((n, k)))
        top = heatmaps[sample, part, y0, x0] * (1 - fx) + heatmaps[sample, part, y0, x1] * fx
        bottom = heatmaps[sample, part, y1, x0] * (1 - fx) + heatmaps[sample, part, y1, x1] * fx
        return top * (1 - fy) + bottom * fy

    def transform(self, X, centres=None):
        """Candidate grids, heat scores and depths for each part.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images in metres (0 = no reading). The proposals hold every
            image and its candidates (about 0.7 MB per image with
            ``keep_heatmaps``), so a dataset is read whole: transform subsets
            of a large one (``dataset[indices]``), or use
            ``StructPose.predict``, which works in chunks.
        centres : array-like of shape (n_samples, n_parts, 2 or 3), default=None
            ``(u, v[, depth])`` around which to centre each part's first
            window instead of its heat-map maximum (e.g. a structured
            estimate, for a cascade of rounds); pixels.

        Returns
        -------
        proposals : Proposals
            ``n_peaks`` grids of ``window**2`` candidates per part; see
            :class:`Proposals`.
        """
        X = self._check_X(X)
        n, height, width = X.shape
        k = self.skeleton.n_joints
        if centres is not None:
            centres = check_joints(centres, k, "centres", n_dims=(2, 3))[..., :2]
            check_consistent_samples(X=X, centres=centres)
        offsets = grid_offsets(self.window, self.spacing)
        half = (self.window - 1) * self.spacing / 2
        g = self.n_peaks
        positions = np.empty((n, k, g * self.window ** 2, 3))
        heat = np.empty((n, k, g * self.window ** 2), np.float32)
        peaks = np.empty((n, k, 3))
        kept = [] if self.keep_heatmaps else None
        start = 0
        for maps in progress(self._heatmap_chunks(X), verbose=self.verbose,
                             desc="PartProposer.transform", total=-(-n // CHUNK)):
            stop = start + len(maps)
            depth = X[start:stop]
            peak_uv = self._peaks(maps)
            peak_z = read_depth(depth, peak_uv, image_median(depth))
            # The person's depth replaces holes.
            person = person_depth(peak_z)
            centre = (peak_uv if centres is None else centres[start:stop])[:, :, None]
            if g > 1:
                net = self.network_
                others, _ = heatmap_peaks(maps, g, radius=2 * half / net.stride,
                                          stride=net.stride, offset=net.offset)
                centre = np.concatenate([centre, others[:, :, 1:]], axis=2)
            origin = np.rint(centre - half)
            origin[..., 0] = np.clip(origin[..., 0], 0, width - 1 - 2 * half)
            origin[..., 1] = np.clip(origin[..., 1], 0, height - 1 - 2 * half)
            uv = (origin[:, :, :, None, :] + offsets).reshape(len(maps), k, -1, 2)
            positions[start:stop, ..., :2] = uv
            positions[start:stop, ..., 2] = read_depth(depth, uv, person)
            heat[start:stop] = self._sample_heat(maps, uv)
            peaks[start:stop, :, :2] = peak_uv
            peaks[start:stop, :, 2] = peak_z
            if kept is not None:
                kept.append(maps)
            start = stop
        net = self.network_
        return Proposals(positions, heat, peaks=peaks, depth=X, window=self.window,
                         spacing=self.spacing, n_grids=g, box_size=self.box_size,
                         heatmaps=None if kept is None else np.concatenate(kept),
                         heatmap_stride=net.stride, heatmap_offset=net.offset)

    def predict(self, X):
        """The FCN's pose estimate: sub-pixel heat-map maxima.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images in metres; a dataset is read in chunks.

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)``: pixels, metres (depth read robustly around the
            rounded maximum).
        """
        peaks = []
        for images in image_chunks(X, self._check_X):
            start = 0
            for maps in self._heatmap_chunks(images):
                depth = images[start:start + len(maps)]
                uv = self._peaks(maps)
                z = read_depth(depth, uv, image_median(depth))
                peaks.append(np.concatenate([uv, z[..., None]], axis=-1))
                start += len(maps)
        return np.concatenate(peaks)

    def __getstate__(self):
        return cpu_state(self.__dict__, ["network_"])

    def __setstate__(self, state):
        # Pickled before flip_test or n_peaks existed: keep predicting as it did then.
        state.setdefault("flip_test", False)
        state.setdefault("n_peaks", 1)
        super().__setstate__(state)


def augment(images, joints, flip, shift, flip_permutation):
    """Horizontal flips and translations of a batch of depth images and joints.

    Parameters
    ----------
    images : torch.Tensor of shape (batch, height, width)
        Depth in metres.
    joints : torch.Tensor of shape (batch, n_parts, 2)
        ``(u, v)`` in pixels.
    flip : torch.Tensor of shape (batch,), bool
        Mirror these images left-right (``u -> width - 1 - u``) and relabel
        their joints with ``flip_permutation`` (left <-> right).
    shift : torch.Tensor of shape (batch, 2), int
        ``(du, dv)`` translation in pixels, applied after the flip; pixels
        shifted in are holes (0).
    flip_permutation : torch.Tensor of shape (n_parts,), int

    Returns
    -------
    images, joints : torch.Tensor
        Transformed copies, same shapes.
    """
    _, height, width = images.shape
    images = torch.where(flip[:, None, None], images.flip(-1), images)
    mirrored = torch.stack([width - 1 - joints[..., 0], joints[..., 1]], -1)[:, flip_permutation]
    joints = torch.where(flip[:, None, None], mirrored, joints)
    margin = int(shift.abs().max()) if shift.numel() else 0
    if margin:
        padded = F.pad(images, (margin, margin, margin, margin))
        images = torch.stack([
            padded[b, margin - dv:margin - dv + height, margin - du:margin - du + width]
            for b, (du, dv) in enumerate(shift.tolist())])
    return images, joints + shift.to(joints.dtype)[:, None, :]


def mirror_heatmaps(heatmaps, image_width, flip_permutation, *, stride=4, offset=1.5):
    """Heat maps of a left-right mirrored image, expressed on the original image.

    Mirroring maps input column ``u`` to ``image_width - 1 - u``, so heat-map
    column ``j`` (at ``u = offset + stride * j``) of the mirrored image's maps
    lies at column ``c - j`` of the original's, ``c = (image_width - 1 -
    2 offset) / stride``. With the FCN's stride 4 and offset 1.5, ``c = w - 1``
    (an exact reversal of the columns) when the width is a multiple of 4 (e.g.
    256 -> 64 columns); otherwise ``c`` is fractional and the columns are
    interpolated linearly (nearest border column beyond the edges). Parts are
    relabelled with ``flip_permutation`` (a mirrored left hand is a right hand).

    Parameters
    ----------
    heatmaps : ndarray of shape (n_samples, n_parts, h, w)
        Heat maps of the mirrored images.
    image_width : int
        Width of the input images, in pixels.
    flip_permutation : array-like of shape (n_parts,), int
        ``Skeleton.flip_permutation``.
    stride, offset : float
        Heat-map pixel ``(i, j)`` sits at input pixel
        ``(offset + stride * j, offset + stride * i)``.

    Returns
    -------
    heatmaps : ndarray of shape (n_samples, n_parts, h, w)
        Same dtype; part ``k``, column ``j`` is the mirrored map of part
        ``flip_permutation[k]`` at the column that mirrors onto ``j``. The map
        is an involution when ``c`` is an integer.
    """
    heatmaps = np.asarray(heatmaps)
    w = heatmaps.shape[-1]
    swapped = heatmaps[:, np.asarray(flip_permutation)]
    centre = (image_width - 1 - 2 * offset) / stride
    if centre == w - 1:
        return swapped[..., ::-1].copy()
    x = np.clip(centre - np.arange(w), 0, w - 1)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 1)
    x1 = np.minimum(x0 + 1, w - 1)
    fraction = (x - x0).astype(heatmaps.dtype)
    return swapped[..., x0] * (1 - fraction) + swapped[..., x1] * fraction


def heatmap_peaks(heatmaps, n_peaks, *, radius, stride=4, offset=1.5):
    """The strongest well-separated local maxima of each heat map (non-maximum suppression).

    Local maxima (at least their 8 neighbours) are taken greedily by value,
    each dropping the maxima within ``radius`` of it. The first peak is the
    arg-max, at the same sub-pixel position as the one
    :meth:`PartProposer.transform` centres its grid on; the others are where a
    wrong arg-max most often leaves the true joint (measured in
    ``benchmarks/bench_proposals.py``).

    Parameters
    ----------
    heatmaps : ndarray of shape (n_samples, n_parts, h, w)
    n_peaks : int
        Peaks per map.
    radius : float
        Suppression radius, in heat-map pixels (``stride`` input pixels each).
    stride, offset : float
        Heat-map pixel ``(i, j)`` sits at input pixel
        ``(offset + stride * j, offset + stride * i)``.

    Returns
    -------
    uv : ndarray of shape (n_samples, n_parts, n_peaks, 2)
        Sub-pixel ``(u, v)`` of the peaks in input pixels, strongest first;
        where a map has fewer than ``n_peaks`` such maxima, the missing ones
        repeat the first.
    valid : ndarray of shape (n_samples, n_parts, n_peaks), bool
        False where a peak is such a repeat.
    """
    check_positive(n_peaks, "n_peaks", integer=True)
    check_positive(radius, "radius", allow_zero=True)
    heatmaps = np.asarray(heatmaps)
    if heatmaps.dtype != np.float32:
        heatmaps = heatmaps.astype(np.float64)
    n, k, h, w = heatmaps.shape
    maps = heatmaps.reshape(n * k, h, w)
    padded = np.pad(maps, ((0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    # the 8 neighbours' maximum, accumulated in place (no stack of 8 shifted copies)
    neighbours = np.full_like(maps, -np.inf)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                np.maximum(neighbours, padded[:, 1 + di:1 + di + h, 1 + dj:1 + dj + w],
                           out=neighbours)
    score = np.where(maps >= neighbours, maps, -np.inf).reshape(n * k, -1)
    rows, cols = np.divmod(np.arange(h * w), w)
    uv = np.empty((n * k, n_peaks, 2))
    valid = np.empty((n * k, n_peaks), bool)
    for p in range(n_peaks):
        best = score.argmax(-1)
        valid[:, p] = np.isfinite(score[np.arange(n * k), best])
        i, j = np.divmod(best, w)
        uv[:, p] = offset + stride * (np.stack([j, i], -1) + subgrid_offsets(maps, i, j))
        score[(rows - i[:, None]) ** 2 + (cols - j[:, None]) ** 2 <= radius ** 2] = -np.inf
    uv[~valid] = np.broadcast_to(uv[:, :1], uv.shape)[~valid]
    return uv.reshape(n, k, n_peaks, 2), valid.reshape(n, k, n_peaks)


# images seen in training when n_epochs="auto" (the epochs follow the data size)
_AUTO_BUDGET = 90_000


def _n_epochs(n_epochs, n_samples):
    """The epochs to run: ``n_epochs``, or for ``"auto"`` enough to see ``_AUTO_BUDGET`` images."""
    return -(-_AUTO_BUDGET // n_samples) if n_epochs == "auto" else n_epochs


def _chunks(indices, size):
    for start in range(0, len(indices), size):
        yield indices[start:start + size]


def _lowest_resolution(image_shape):
    """(h, w) of the FCN's deepest feature maps (three stride-2 layers) for an image size."""
    h, w = image_shape
    for _ in range(3):
        h, w = (h + 1) // 2, (w + 1) // 2
    return h, w
