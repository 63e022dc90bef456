"""Appearance unaries: K-means part templates and a MatchNet-style two-tower network.

The paper's unary term compares each candidate's depth patch with ``T``
templates of its part (K-means centres of ground-truth patches) through a
two-tower network: a shared feature tower embeds both patches, a metric head
turns the pair of embeddings into a match probability. :class:`PartAppearance`
learns templates and network from proposals and ground truth, and adds per
candidate the unary features the structured model weighs.

Feature layout (stable; the structured model's weights index it), ``d = T + 2``
features per candidate::

    0          heat score (from the Proposals)
    1 .. T     match probability with template t = 0 .. T-1 of the candidate's part
    T + 1      sum of the T match probabilities

named ``["heat", "match_0", ..., "match_{T-1}", "match_sum"]``.
"""

import numbers

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.cluster import KMeans
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from ._torch import (PRECISIONS, Replicas, cpu_state, mixed_precision,
                     resolve_device, resolve_precision, seeded, to_device, train_network)
from .datasets.base import training_subset
from .networks import MatchNet
from .proposals import check_proposals, read_depth
from .utils.chunking import IMAGE_CHUNK, PATCH_CHUNK, chunk_slices
from .utils.progress import progress
from .utils.validation import (RANDOM_STATE, VERBOSE, InstanceOf, Interval, Options,
                               check_consistent_samples, check_joints, check_runtime,
                               validate_params)

__all__ = ["extract_patches", "normalize_patches", "box_iou", "PartAppearance"]


def extract_patches(depth, image_index, top_left, size):
    """Square depth patches, batched by fancy indexing.

    Parameters
    ----------
    depth : ndarray of shape (n_samples, height, width)
        Depth images, metres (0 = no reading).
    image_index : ndarray of shape (m,), int
        Image of each patch.
    top_left : ndarray of shape (m, 2), int
        ``(u, v)`` of each patch's top-left pixel; patches may overhang the
        image.
    size : int
        Patch side in pixels.

    Returns
    -------
    patches : ndarray of shape (m, size, size), float32
        Raw depth; pixels outside the image are 0 (no reading).
    """
    height, width = depth.shape[1:]
    top_left = np.asarray(top_left, dtype=np.intp)
    steps = np.arange(size)
    rows = top_left[:, 1, None] + steps
    cols = top_left[:, 0, None] + steps
    inside = (((rows >= 0) & (rows < height))[:, :, None]
              & ((cols >= 0) & (cols < width))[:, None, :])
    patches = depth[np.asarray(image_index, dtype=np.intp)[:, None, None],
                    np.clip(rows, 0, height - 1)[:, :, None],
                    np.clip(cols, 0, width - 1)[:, None, :]]
    return np.where(inside, patches, 0).astype(np.float32, copy=False)


def normalize_patches(patches, reference, depth_scale=0.5):
    """Depth patches relative to a reference depth, in [-1, 1].

    Parameters
    ----------
    patches : ndarray of shape (m, size, size)
        Raw depth, metres (0 = no reading).
    reference : ndarray of shape (m,)
        Depth each patch is expressed around, metres.
    depth_scale : float, default=0.5
        Metres mapped to 1.

    Returns
    -------
    patches : ndarray of shape (m, size, size), float32
        ``clip((depth - reference) / depth_scale, -1, 1)``; holes are 1 (read
        as far background, which they mostly are: dropped pixels sit on depth
        edges).
    """
    relative = (patches - np.asarray(reference, dtype=np.float32)[:, None, None]) / depth_scale
    return np.where(patches > 0, np.clip(relative, -1, 1), 1).astype(np.float32)


def box_iou(centers_a, centers_b, box_size):
    """Intersection over union of equal axis-aligned squares.

    Parameters
    ----------
    centers_a, centers_b : ndarray of shape (..., 2)
        Box centres ``(u, v)`` in pixels (broadcast against each other).
    box_size : float
        Side of both squares, pixels.

    Returns
    -------
    iou : ndarray of shape (...)
    """
    overlap = np.clip(box_size - np.abs(np.asarray(centers_a) - np.asarray(centers_b)), 0, None)
    inter = overlap[..., 0] * overlap[..., 1]
    return inter / (2 * box_size ** 2 - inter)


class PartAppearance(TransformerMixin, BaseEstimator):
    """Appearance unaries: part templates and a two-tower match network.

    ``fit(proposals, y)``: per part, ``n_templates`` templates are the
    :class:`~sklearn.cluster.KMeans` centres of the ground-truth depth patches
    (``patch_size`` square, centred on the rounded joint, normalised around
    the joint's depth by :func:`normalize_patches`). A :class:`~structpose.networks.MatchNet` is
    then trained with cross-entropy on (candidate patch, template) pairs: a
    candidate is positive when its proposal box overlaps the ground-truth box
    (both ``proposals.box_size`` squares) with IoU > ``iou_threshold``. Each
    epoch draws ``n_pairs`` pairs, half positive and half negative; a positive
    is paired with the template of its ground-truth patch's cluster, a
    negative with a random template of its part. A ``hard_negative_fraction``
    of the negatives are drawn from the candidates whose box still overlaps
    the ground-truth box (0 < IoU <= ``iou_threshold``): most candidates of a
    window are far from the joint and easy, while ranking the candidates
    next to it is what localises the part.

    Candidate patches are normalised around the depth of their part's
    heat-map peak (``proposals.peaks[..., 2]``), so all ``window**2``
    candidates of a grid share one normalised region and the tower runs once
    per region (one per grid of each part), densely; this requires an even
    ``proposals.spacing``.

    ``transform(proposals)`` returns the proposals with unary features (the
    layout is in the module docstring).

    Parameters
    ----------
    n_templates : int, default=10
        Templates per part (the paper's T).
    patch_size : int, default=32
        Patch side in pixels (even, >= 32).
    n_epochs : int, default=8
    lr, momentum, weight_decay : float, default=0.1, 0.9, 5e-4
        SGD settings (the paper's MatchNet settings).
    batch_size : int, default=128
        Pairs per SGD step.
    n_pairs : int, default=16000
        Pairs drawn per epoch.
    iou_threshold : float, default=0.7
        With the default 10-pixel boxes, a positive is at most one pixel off
        the rounded joint along one axis (0.5 also took candidates 3 pixels
        off): positives that tight teach the ranking of the candidates next
        to the joint, which is what the structured stage's PDJ@0.05 needs.
    hard_negative_fraction : float, default=0.5
        Share of the negatives drawn from the overlapping candidates (see above).
    width : int, default=16
        Channel width of the :class:`~structpose.networks.MatchNet` tower.
    max_samples : int or None, default=2000
        Images the stage learns from: ``fit`` keeps at most this many of the
        proposals it is given (drawn by ``random_state``, see
        ``structpose.datasets.base.training_subset``), and
        ``StructPose.fit`` transforms only those, so that the memory of the
        stage does not grow with the training set (about 0.7 MB per image).
        None: all. Each epoch draws ``n_pairs`` pairs, so more images add
        variety, not cost.
    device : str or torch.device, default="auto"
    precision : {"auto", "float32", "bfloat16"}, default="auto"
        Arithmetic of training, as in :class:`~structpose.fcn.PartProposer`:
        bfloat16 mixed precision where the device computes it natively,
        float32 elsewhere; inference is float32 either way.
    random_state : int, RandomState instance or None, default=None
        Seeds K-means, pair sampling and the network; fits on CPU are
        reproducible for a fixed value and precision.
    verbose : int, default=0

    Attributes
    ----------
    templates_ : ndarray of shape (n_parts, n_templates, patch_size, patch_size)
        Normalised template patches.
    template_labels_ : ndarray of shape (n_training_samples, n_parts), int
        Cluster of each training ground-truth patch, for the images learned
        from (in their order among the proposals given).
    n_training_samples_ : int
        Images learned from (``min(n_samples, max_samples)``).
    network_ : MatchNet
    history_ : dict of str to list of float
        ``"train_loss"`` and ``"train_accuracy"`` per epoch.
    feature_names_ : list of str
        ``["heat", "match_0", ..., "match_sum"]``.
    n_positive_ : int
        Positive candidates available in the training proposals.
    """

    def __init__(self, n_templates=10, patch_size=32, *, n_epochs=8, lr=0.1, momentum=0.9,
                 weight_decay=5e-4, batch_size=128, n_pairs=16000, iou_threshold=0.7,
                 hard_negative_fraction=0.5, width=16, max_samples=2000,
                 device="auto", precision="auto", random_state=None, verbose=0):
        self.n_templates = n_templates
        self.patch_size = patch_size
        self.n_epochs = n_epochs
        self.lr = lr
        self.momentum = momentum
        self.weight_decay = weight_decay
        self.batch_size = batch_size
        self.n_pairs = n_pairs
        self.iou_threshold = iou_threshold
        self.hard_negative_fraction = hard_negative_fraction
        self.width = width
        self.max_samples = max_samples
        self.device = device
        self.precision = precision
        self.random_state = random_state
        self.verbose = verbose

    _parameter_constraints = {
        "n_templates": [Interval(numbers.Integral, 1, None)],
        "patch_size": [Interval(numbers.Integral, 32, None)],
        "n_epochs": [Interval(numbers.Integral, 1, None)],
        "lr": [Interval(numbers.Real, 0, None, closed="neither")],
        "momentum": [Interval(numbers.Real, 0, None)],
        "weight_decay": [Interval(numbers.Real, 0, None)],
        "batch_size": [Interval(numbers.Integral, 1, None)],
        "n_pairs": [Interval(numbers.Integral, 2, None)],
        "iou_threshold": [Interval(numbers.Real, 0, 1)],
        "hard_negative_fraction": [Interval(numbers.Real, 0, 1, closed="both")],
        "width": [Interval(numbers.Integral, 1, None)],
        "max_samples": [Interval(numbers.Integral, 1, None), None],
        "device": [InstanceOf(str, torch.device, name="a device name or a torch.device")],
        "precision": [Options(*PRECISIONS)],
        "random_state": RANDOM_STATE,
        "verbose": VERBOSE,
    }

    def check_params(self):
        """Validate every parameter (no data, no training); returns self."""
        validate_params(self)
        if self.patch_size % 2:
            raise ValueError(f"patch_size must be even and >= 32, got {self.patch_size}")
        if self.max_samples is not None and self.max_samples < self.n_templates:
            raise ValueError(f"max_samples={self.max_samples} must be at least "
                             f"n_templates={self.n_templates}")
        resolve_device(self.device)
        return self

    def check_data(self, n_samples, image_shape=None):
        """Raise before training when ``n_samples`` images cannot be fitted.

        K-means needs at least ``n_templates`` ground-truth patches per part.
        """
        if n_samples < self.n_templates:
            raise ValueError(f"n_templates={self.n_templates} needs at least as many training "
                             f"samples, got {n_samples}")

    @staticmethod
    def _check_spacing(proposals):
        if proposals.spacing % 2:
            raise ValueError(f"PartAppearance needs proposals with an even spacing (the tower "
                             f"works at half resolution), got spacing={proposals.spacing}")

    def patches(self, depth, image_index, centers, reference):
        """Normalised depth patches, the match network's input.

        Built :data:`~structpose.utils.chunking.PATCH_CHUNK` at a time, so that
        the temporaries of extraction and normalisation do not grow with the
        number of patches.

        Parameters
        ----------
        depth : ndarray of shape (n_samples, height, width)
            Depth images, metres.
        image_index : int ndarray of shape (m,)
            Image of each patch.
        centers : ndarray of shape (m, 2)
            ``(u, v)`` of each patch's centre, pixels (rounded).
        reference : ndarray of shape (m,)
            Depth each patch is normalised around, metres (:func:`normalize_patches`).

        Returns
        -------
        patches : ndarray of shape (m, patch_size, patch_size), float32
        """
        size = self.patch_size
        image_index, reference = np.asarray(image_index), np.asarray(reference)
        top_left = np.rint(centers) - size // 2
        out = np.empty((len(image_index), size, size), np.float32)
        for block in chunk_slices(len(out), PATCH_CHUNK):
            out[block] = normalize_patches(
                extract_patches(depth, image_index[block], top_left[block], size),
                reference[block])
        return out

    def _draw_pairs(self, generator, positive, negative, hard, labels, shape):
        """One epoch of balanced pairs: flat candidate indices -> (sample, part, candidate,
        template, target), half positive (paired with their ground truth's cluster)."""
        half = self.n_pairs // 2
        n_hard = int(round(self.hard_negative_fraction * half)) if hard.size else 0
        draws = [(positive, half), (hard, n_hard), (negative, half - n_hard)]
        flat = np.concatenate([pool[torch.randint(len(pool), (size,), generator=generator).numpy()]
                               for pool, size in draws if size])
        target = np.repeat([1, 0], half)
        sample, part, cand = np.unravel_index(flat, shape)
        random_template = torch.randint(self.n_templates, (len(flat),), generator=generator)
        template = np.where(target == 1, labels[sample, part], random_template.numpy())
        return sample, part, cand, template, target

    def fit(self, proposals, y):
        """Learn the templates and the match network.

        Parameters
        ----------
        proposals : Proposals
            Output of :meth:`~structpose.fcn.PartProposer.transform` on the training images
            (it carries the depth images).
        y : array-like of shape (n_samples, n_parts, 2 or 3)
            Ground-truth joints; ``(u, v)`` in pixels is used, joints outside
            the image give patches padded with holes.

        Returns
        -------
        self : PartAppearance
        """
        self.check_params()
        proposals = check_proposals(proposals)
        self._check_spacing(proposals)
        y = check_joints(y, proposals.n_parts, "y", n_dims=(2, 3))
        check_consistent_samples(proposals=proposals, y=y)
        self.check_data(len(proposals))
        rng = check_random_state(self.random_state)
        subset = training_subset(len(proposals), self.max_samples, rng)
        proposals, y = proposals[subset], y[subset]
        n, k, n_candidates = proposals.shape
        depth = proposals.depth
        gt = np.rint(y[..., :2])

        # Pairs: candidates labelled by IoU with the ground-truth box.
        iou = np.empty(proposals.shape)
        for chunk in chunk_slices(n, IMAGE_CHUNK):      # chunks bound the float64 temporaries
            iou[chunk] = box_iou(proposals.positions[chunk, ..., :2], gt[chunk, :, None, :],
                                 proposals.box_size)
        positive = np.flatnonzero(iou > self.iou_threshold)
        negative = np.flatnonzero(iou <= self.iou_threshold)
        hard = np.flatnonzero((iou > 0) & (iou <= self.iou_threshold))
        if positive.size == 0 or negative.size == 0:
            raise ValueError("the proposals contain no positive (or no negative) candidate for "
                             f"IoU > {self.iou_threshold}; check that y matches the proposals")

        # Templates: K-means on the ground-truth patches of each part.
        images = np.repeat(np.arange(n), k)
        gt_depth = read_depth(depth, gt, proposals.person_depth)
        gt_patches = self.patches(depth, images, gt.reshape(-1, 2), gt_depth.ravel())
        gt_patches = gt_patches.reshape(n, k, self.patch_size, self.patch_size)
        templates = np.empty((k, self.n_templates, self.patch_size, self.patch_size), np.float32)
        labels = np.empty((n, k), dtype=np.intp)
        for part in range(k):
            kmeans = KMeans(self.n_templates, n_init=3, random_state=rng.randint(2 ** 31 - 1))
            labels[:, part] = kmeans.fit_predict(gt_patches[:, part].reshape(n, -1))
            templates[part] = kmeans.cluster_centers_.reshape(templates.shape[1:])

        device = resolve_device(self.device)
        dtype = resolve_precision(self.precision, device)
        replicas = Replicas(device)
        with seeded(rng, device) as generator:
            network = MatchNet(self.patch_size, width=self.width).to(device)
            trained = replicas.wrap(network)
            optimizer = torch.optim.SGD(network.parameters(), lr=self.lr, momentum=self.momentum,
                                        weight_decay=self.weight_decay)
            template_tensor = torch.from_numpy(templates.reshape(-1, 1, *templates.shape[2:]))

            def epoch_steps(epoch):
                sample, part, cand, template, target = self._draw_pairs(
                    generator, positive, negative, hard, labels, (n, k, n_candidates))
                order = torch.randperm(len(target), generator=generator).numpy()
                # each replica trains on its batch of every step and builds only its patches
                batches = [step[replicas.rank] for step in replicas.steps(
                    [order[rows] for rows in chunk_slices(len(order), self.batch_size)])]
                mine = np.concatenate(batches)
                at = (sample[mine], part[mine])
                patches = self.patches(depth, sample[mine],
                                       proposals.positions[at + (cand[mine],)][:, :2],
                                       proposals.peaks[at][:, 2])
                start = 0
                for batch in batches:
                    rows = slice(start, start + len(batch))
                    start += len(batch)
                    candidate = torch.from_numpy(patches[rows, None]).to(device)
                    paired = template_tensor[part[batch] * self.n_templates
                                             + template[batch]].to(device)
                    labels_t = torch.from_numpy(target[batch]).to(device)
                    with mixed_precision(device, dtype):
                        logits = trained(candidate, paired).float()
                    correct = int((logits.argmax(1) == labels_t).sum())
                    yield F.cross_entropy(logits, labels_t), len(batch), \
                        {"train_accuracy": correct}

            n_steps = -(-(2 * (self.n_pairs // 2)) // self.batch_size) // replicas.world_size
            result = train_network(network, optimizer, epoch_steps, n_epochs=self.n_epochs,
                                   steps_per_epoch=n_steps, replicas=replicas, clip_norm=1.0,
                                   verbose=self.verbose, desc="PartAppearance")
        self.network_ = network
        self.templates_ = templates
        self.template_labels_ = labels
        self.history_ = result.history
        self.n_positive_ = int(positive.size)
        self.n_training_samples_ = n
        self.feature_names_ = (["heat"] + [f"match_{t}" for t in range(self.n_templates)]
                               + ["match_sum"])
        return self

    def match_probabilities(self, proposals, runtime=None):
        """Match probability of every candidate with every template of its part.

        Parameters
        ----------
        proposals : Proposals
        runtime : object, default=None
            Runs the two-tower network instead of the fitted torch network:
            ``embed(patches)`` maps float32 patches (m, 1, S, S) to the
            tower's embeddings (m, n_features, h, w), ``match(candidates,
            templates)`` embeddings (n, n_parts, m, n_features) and (n_parts,
            T, n_features) to probabilities (n, n_parts, m, T), on CPU torch
            tensors (e.g. :class:`structpose.export.OnnxRuntime`). None: the
            network.

        Returns
        -------
        probabilities : ndarray of shape (n_samples, n_parts, n_candidates, n_templates), float32
        """
        check_is_fitted(self, "network_")
        proposals = check_proposals(proposals)
        self._check_spacing(proposals)
        k, n_templates = self.templates_.shape[:2]
        if proposals.n_parts != k:
            raise ValueError(f"proposals have {proposals.n_parts} parts, the templates {k}")
        n, _, n_candidates = proposals.shape
        window, step = proposals.window, proposals.spacing // 2
        region = self.patch_size + (window - 1) * proposals.spacing
        if runtime is None:
            device = resolve_device(self.device)
            network = to_device(self.network_, device)
            match = network.match_probability
        else:
            device, match = torch.device("cpu"), check_runtime(runtime).match
        out = np.empty((n, k, n_candidates, n_templates), np.float32)
        with torch.inference_mode():
            tower = network.inference_tower() if runtime is None else runtime.embed

            def embed(patches):
                batch = torch.from_numpy(patches[:, None]).to(device)
                return tower(batch.contiguous(memory_format=torch.channels_last))

            template_emb = embed(self.templates_.reshape(k * n_templates,
                                                         *self.templates_.shape[2:]))
            template_emb = template_emb.reshape(k, n_templates, -1)
            for chunk in progress(chunk_slices(n, IMAGE_CHUNK), verbose=self.verbose,
                                  desc="PartAppearance.transform"):
                start, stop = chunk.start, chunk.stop
                # one region per (image, part, grid), in the candidates' order
                g = proposals.n_grids
                images = np.repeat(np.arange(start, stop), k * g)
                origin = proposals.grid_origin[start:stop].reshape(-1, 2)
                raw = extract_patches(proposals.depth, images, origin - self.patch_size // 2,
                                      region)
                patches = normalize_patches(
                    raw, np.repeat(proposals.peaks[start:stop, :, 2].ravel(), g))
                # Dense embeddings sit every 2 px; the candidates every `spacing` px.
                emb = embed(patches)[:, :, ::step, ::step].flatten(2).transpose(1, 2)
                emb = emb.reshape(stop - start, k, n_candidates, -1)
                out[start:stop] = match(emb, template_emb).cpu().numpy()
        return out

    def transform(self, proposals, runtime=None):
        """Proposals with unary features added.

        Parameters
        ----------
        proposals : Proposals
        runtime : object, default=None
            Runs the network instead of the fitted one (see :meth:`match_probabilities`).

        Returns
        -------
        proposals : Proposals
            The same candidates with float32 ``features`` of shape
            ``(n_samples, n_parts, n_candidates, n_templates + 2)`` laid out as
            ``[heat, match_0 .. match_{T-1}, match_sum]``.
        """
        match = self.match_probabilities(proposals, runtime)
        # float32: the network's precision; float64 would double the largest array
        features = np.concatenate([proposals.heat[..., None].astype(np.float32), match,
                                   match.sum(-1, keepdims=True)], axis=-1)
        return proposals.with_features(features, self.feature_names_)

    def __getstate__(self):
        return cpu_state(self.__dict__, ["network_"])
