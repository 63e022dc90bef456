"""The FCN stage: heat maps per body part, and the part proposals read from them.

The first stage of the paper's pipeline. :class:`~structpose.networks.HeatmapFCN`
regresses one heat map per body part from a depth image; :class:`PartProposer` trains it
(scikit-learn transformer) and turns its heat maps into *proposals*: for every
part a regular ``window x window`` grid of candidate positions around the
heat-map maximum, with the candidates' heat scores and depths, in a
:class:`~structpose.proposals.Proposals` container that carries them (and a
reference to the depth images) to the appearance stage and the structured
model.

Coordinates are ``(u, v, depth)``: column and row in input-image pixels, depth
in metres (camera z). Where heat-map cells sit in the image is
:data:`~structpose.heatmaps.FCN_GRID`.
"""

import math
import numbers
import warnings

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.exceptions import ConvergenceWarning
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from ._torch import (PRECISIONS, Replicas, cpu_state, fold_batch_norm,
                     mixed_precision, read_batches, resolve_device, resolve_precision, seeded,
                     to_device, train_network)
from .datasets.base import DepthDataset, as_dataset, image_chunks
from .heatmaps import FCN_GRID, heatmap_peaks, mirror_heatmaps, peak_positions, sample_heatmaps
from .networks import HeatmapFCN
from .proposals import Proposals, grid_offsets, image_median, person_depth, read_depth
from .skeleton import K2HGD, Skeleton
from .utils.chunking import IMAGE_CHUNK, chunk_slices
from .utils.progress import progress
from .utils.validation import (RANDOM_STATE, VERBOSE, InstanceOf, Interval, Options,
                               check_bool, check_consistent_samples, check_depth_images,
                               check_joints, check_runtime, validate_params)

__all__ = ["gaussian_heatmaps", "augment", "person_centres", "crop_views", "draw_views",
           "corrupt_depth", "recalibrate_batch_norm", "PartProposer", "MAX_CANDIDATES"]

MAX_CANDIDATES = 2048
"""The most candidates per part (``n_peaks * window**2``) a :class:`PartProposer` makes.

Each costs 28 bytes of proposals per part and image (float64 position, float32
heat) before the appearance features, and the structured inference's time per
tree edge grows with the square of their number: at this bound 1.1 MB per image
for 19 parts, 2.2 GB for the 2,000 images the appearance stage learns from.
The defaults make 242."""


def gaussian_heatmaps(joints, heatmap_shape, *, sigma, grid=FCN_GRID):
    """Gaussian target heat maps centred on the joints.

    Parameters
    ----------
    joints : torch.Tensor of shape (batch, n_parts, 2)
        ``(u, v)`` in input pixels.
    heatmap_shape : (int, int)
        ``(h, w)`` of the heat maps.
    sigma : float
        Standard deviation of the Gaussian, in input pixels.
    grid : HeatmapGrid, default=FCN_GRID
        Where the heat-map cells sit in the image.

    Returns
    -------
    heatmaps : torch.Tensor of shape (batch, n_parts, h, w)
        ``exp(-d**2 / (2 sigma**2))``, ``d`` the input-pixel distance from the
        joint to the heat-map pixel; 1 at a pixel exactly on the joint.
    """
    h, w = heatmap_shape
    dtype, device = joints.dtype, joints.device
    x = grid.offset + grid.stride * torch.arange(w, dtype=dtype, device=device)
    y = grid.offset + grid.stride * torch.arange(h, dtype=dtype, device=device)
    gx = torch.exp(-(x - joints[..., 0:1]) ** 2 / (2 * sigma ** 2))
    gy = torch.exp(-(y - joints[..., 1:2]) ** 2 / (2 * sigma ** 2))
    return gy[..., :, None] * gx[..., None, :]


class PartProposer(TransformerMixin, BaseEstimator):
    """FCN part detector producing a grid of candidate positions per part.

    Trains a :class:`~structpose.networks.HeatmapFCN` on the squared error between its heat maps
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
        ``"auto"``: a budget of 90,000 images seen, ``ceil(90000 / n_samples)``
        epochs, so the training time does not grow with the data size.
    solver : {"adam", "sgd"}, default="adam"
        ``"sgd"`` is the paper's recipe (momentum SGD, gradients clipped to
        norm 1); it needs far more steps than Adam on this loss.
    lr : float, default=None
        Initial learning rate; None: 0.01 for ``"sgd"`` (the paper's), 0.001
        for ``"adam"``.
    momentum : float, default=0.9
        SGD momentum (unused by Adam).
    weight_decay : float, default=5e-4
        L2 penalty (the paper's).
    batch_size : int, default=20
        Images per step (the paper's).
    sigma : float, default=4.0
        Standard deviation of the target Gaussians, input pixels.
    window : int, default=11
        Candidates per grid side (``n_peaks * window**2`` candidates per part,
        at most ``MAX_CANDIDATES``, 2048).
    spacing : int, default=2
        Candidate spacing, input pixels.
    n_peaks : int, default=2
        Grids per part: the first on the heat-map maximum, the others on the
        next strongest local maxima at least one grid extent away
        (:func:`~structpose.heatmaps.heatmap_peaks`), so that a wrong arg-max
        still leaves the joint among the candidates. Read at inference only.
    box_size : float, default=10
        Proposal box side, pixels, stored on the
        :class:`~structpose.proposals.Proposals` (the paper's).
    max_shift : int, default=16
        Largest translation of a training image (or of a view's centre from
        the person's), pixels.
    crop_shape : (int, int) or None, default=None
        ``(height, width)`` of the views the network trains on: each training
        image is resampled around its person (the joints' bounding-box
        centre, moved by up to ``max_shift``) at a random scale and rotation
        (:func:`crop_views`), fewer pixels per step than the whole frame.
        Inference always sees whole frames (the network is fully
        convolutional; its batch-norm statistics are measured on whole
        frames). None: train on whole frames, translated by up to ``max_shift``.
    scale_jitter : float, default=0.25
        With ``crop_shape``: views are enlarged or shrunk by a factor drawn
        log-uniformly in ``[1 / (1 + scale_jitter), 1 + scale_jitter]``, as the
        person would look nearer or farther away.
    rotation_jitter : float, default=10.0
        With ``crop_shape``: in-plane rotations drawn uniformly within this
        many degrees either way (a rolled camera).
    occlusion : float, default=0.0
        Probability that a training image (or view) gets an occluder in front
        of the person or a patch of missing readings (:func:`corrupt_depth`).
    edge_dropout : float, default=0.0
        Probability that a training image (or view) loses its readings along
        every depth edge (as sensors lose them along silhouettes).
    width : int, default=16
        Channel width of the :class:`~structpose.networks.HeatmapFCN`.
    validation_fraction : float, default=0.1
        Fraction of the training images held out for early stopping.
    n_iter_no_change : int, default=3
        Stop after this many epochs without the validation loss improving by
        a relative ``tol``.
    tol : float, default=1e-3
    keep_heatmaps : bool, default=True
        :meth:`transform` stores the full heat maps on the Proposals (float32,
        ``n_parts * h * w`` values per image; dense inference reads them).
    flip_test : bool, default=True
        Test-time flip averaging: the maps are the mean of the image's and of
        its mirror's, mirrored back with left and right swapped
        (:func:`~structpose.heatmaps.mirror_heatmaps`); twice the FCN's
        inference time. Read at inference only.
    num_workers : int, default=0
        Processes reading training batches ahead from a
        :class:`~structpose.datasets.DepthDataset` (a torch ``DataLoader``);
        the batches and results do not depend on it.
    device : str or torch.device, default="auto"
        ``"auto"`` uses CUDA when available.
    precision : {"auto", "float32", "bfloat16"}, default="auto"
        Arithmetic of training (``structpose._torch.resolve_precision``):
        bfloat16 mixed precision where the device computes it natively, float32
        elsewhere. Inference is float32 either way.
    random_state : int, RandomState instance or None, default=None
        Seeds the split, initialisation, shuffling and augmentation; fits on
        CPU are reproducible for a fixed value and precision.
    verbose : int, default=0
        A progress bar (with ETA) over the training batches of all epochs.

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
    training targets.

    Under ``torchrun --nproc-per-node N`` the network trains as ``N``
    replicas (``structpose._torch.Replicas``: DistributedDataParallel,
    gloo on CPU, nccl on CUDA, where ``device="auto"`` takes the process's
    ``LOCAL_RANK`` GPU): each step takes ``N`` consecutive batches, one per
    process, and averages their gradients, so an epoch takes ``1/N`` of the
    steps; every replica ends with the same weights and history.
    """

    _parameter_constraints = {
        "skeleton": [InstanceOf(Skeleton)],
        "n_epochs": [Options("auto"), Interval(numbers.Integral, 1, None)],
        "solver": [Options("adam", "sgd")],
        "lr": [Interval(numbers.Real, 0, None, closed="neither"), None],
        "momentum": [Interval(numbers.Real, 0, None)],
        "weight_decay": [Interval(numbers.Real, 0, None)],
        "batch_size": [Interval(numbers.Integral, 1, None)],
        "sigma": [Interval(numbers.Real, 0, None, closed="neither")],
        "window": [Interval(numbers.Integral, 1, math.isqrt(MAX_CANDIDATES), closed="both")],
        "spacing": [Interval(numbers.Integral, 1, None)],
        "n_peaks": [Interval(numbers.Integral, 1, MAX_CANDIDATES, closed="both")],
        "box_size": [Interval(numbers.Real, 0, None, closed="neither")],
        "max_shift": [Interval(numbers.Integral, 0, None)],
        "crop_shape": [None, InstanceOf(tuple, list, name="a (height, width) pair")],
        "scale_jitter": [Interval(numbers.Real, 0, 3, closed="both")],
        "rotation_jitter": [Interval(numbers.Real, 0, 180, closed="both")],
        "occlusion": [Interval(numbers.Real, 0, 1, closed="both")],
        "edge_dropout": [Interval(numbers.Real, 0, 1, closed="both")],
        "width": [Interval(numbers.Integral, 1, None)],
        "validation_fraction": [Interval(numbers.Real, 0, 1, closed="neither")],
        "n_iter_no_change": [Interval(numbers.Integral, 1, None)],
        "tol": [Interval(numbers.Real, 0, None)],
        "keep_heatmaps": ["boolean"],
        "flip_test": ["boolean"],
        "num_workers": [Interval(numbers.Integral, 0, None)],
        "device": [InstanceOf(str, torch.device, name="a device name or a torch.device")],
        "precision": [Options(*PRECISIONS)],
        "random_state": RANDOM_STATE,
        "verbose": VERBOSE,
    }

    def __init__(self, skeleton=K2HGD, *, n_epochs="auto", solver="adam", lr=None, momentum=0.9,
                 weight_decay=5e-4, batch_size=20, sigma=4.0, window=11, spacing=2, n_peaks=2,
                 box_size=10, max_shift=16, crop_shape=None, scale_jitter=0.25,
                 rotation_jitter=10.0, occlusion=0.0, edge_dropout=0.0, width=16,
                 validation_fraction=0.1,
                 n_iter_no_change=3, tol=1e-3, keep_heatmaps=True, flip_test=True,
                 num_workers=0, device="auto", precision="auto", random_state=None, verbose=0):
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
        self.crop_shape = crop_shape
        self.scale_jitter = scale_jitter
        self.rotation_jitter = rotation_jitter
        self.occlusion = occlusion
        self.edge_dropout = edge_dropout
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
    def check_params(self):
        """Validate every parameter (no data, no training); returns self.

        The device is resolved too, so a CUDA device on a machine without
        CUDA fails here.
        """
        validate_params(self)
        if self.crop_shape is not None and not (
                len(self.crop_shape) == 2 and all(
                    isinstance(s, numbers.Integral) and not isinstance(s, bool) and s >= 8
                    for s in self.crop_shape)):
            raise ValueError(f"crop_shape must be None or a (height, width) pair of integers "
                             f">= 8, got {self.crop_shape!r}")
        self._check_candidates()
        resolve_device(self.device)
        return self

    def _check_candidates(self):
        n = self.n_peaks * self.window ** 2
        if n > MAX_CANDIDATES:
            megabytes = 28 * n * self.skeleton.n_joints / 1e6
            raise ValueError(
                f"n_peaks={self.n_peaks} grids of window={self.window}**2 make {n} candidates "
                f"per part, more than MAX_CANDIDATES={MAX_CANDIDATES}: {megabytes:.3g} MB of "
                f"proposals per image for {self.skeleton.n_joints} parts, and structured "
                "inference time growing with the square; use fewer peaks or a smaller window")

    def check_data(self, n_samples, image_shape):
        """Raise before training when ``n_samples`` images of ``image_shape`` cannot be fitted.

        The candidate grid must fit in the image, and the validation split
        must leave images on both sides.
        """
        self._check_window(image_shape)
        n_val = int(round(self.validation_fraction * n_samples))
        if n_val < 1 or n_val >= n_samples:
            raise ValueError(f"validation_fraction={self.validation_fraction} of {n_samples} "
                             "images leaves an empty training or validation split")
        if n_samples - n_val == 1 and _lowest_resolution(image_shape) == (1, 1):
            # batch norm needs more than one value per channel in training
            raise ValueError(f"X: one training image of {image_shape[0]}x{image_shape[1]} "
                             "pixels is too little to train on (the deepest layer sees 1x1); "
                             "use more or larger images")
        return n_val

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
        self.check_params()
        data = as_dataset(X, y, n_joints=self.skeleton.n_joints, n_dims=(2, 3),
                          check_labels=False)
        n_samples, height, width = data.shape
        n_val = self.check_data(n_samples, (height, width))
        n_epochs = _n_epochs(self.n_epochs, n_samples)
        rng = check_random_state(self.random_state)
        order = rng.permutation(n_samples)
        val_idx, train_idx = order[:n_val], order[n_val:]

        def tensors(images, joints):
            # Joints outside the image are clipped to its border for the targets.
            uv = np.stack([np.clip(joints[..., 0], 0, width - 1),
                           np.clip(joints[..., 1], 0, height - 1)], axis=-1)
            return torch.from_numpy(images), torch.from_numpy(uv).float()

        def views(images, joints, depth, draws):
            """Training views around the people of a batch, their joints, their references."""
            reference = network.reference_depth(images[:, None])
            shift = (2 * draws["shift"] - 1) * self.max_shift
            jitter = np.log1p(self.scale_jitter)
            crops, moved = crop_views(
                images, joints, person_centres(joints, (height, width)) + shift,
                crop_shape=tuple(self.crop_shape),
                scale=torch.exp((2 * draws["scale"] - 1) * jitter),
                angle=(2 * draws["angle"] - 1) * np.radians(self.rotation_jitter),
                flip=draws["flip"] < 0.5, flip_permutation=perm)
            person = (torch.from_numpy(np.median(depth, axis=1)).float() if depth is not None
                      else reference)
            crops = corrupt_depth(crops, draws["corruption"], occlusion=self.occlusion,
                                  edge_dropout=self.edge_dropout, person_depth=person)
            return crops, moved, reference

        device = resolve_device(self.device)
        dtype = resolve_precision(self.precision, device)
        perm = torch.as_tensor(np.array(self.skeleton.flip_permutation))
        # batch norm cannot train on one value per channel
        one_value = _lowest_resolution((height, width)) == (1, 1)

        replicas = Replicas(device)
        n_batches = -(-len(train_idx) // self.batch_size)
        if n_batches < replicas.world_size:
            raise ValueError(f"{len(train_idx)} training images make fewer batches of "
                             f"batch_size={self.batch_size} than the {replicas.world_size} "
                             "processes of this torchrun job")
        with seeded(rng, device) as generator:
            network = HeatmapFCN(self.skeleton.n_joints, width=self.width).to(device)
            trained = replicas.wrap(network)
            optimizer = self._optimizer(network)

            def epoch_steps(epoch):
                shuffled = train_idx[torch.randperm(len(train_idx), generator=generator).numpy()]
                steps = replicas.steps([shuffled[rows] for rows in
                                        chunk_slices(len(shuffled), self.batch_size)
                                        if rows.stop - rows.start > 1 or not one_value])
                mine = [step[replicas.rank] for step in steps]
                for step, batch in zip(steps, read_batches(data, mine,
                                                           num_workers=self.num_workers)):
                    images, joints = tensors(*batch)
                    reference = None
                    # every replica draws every batch's augmentation: the generators stay equal
                    if self.crop_shape is None:
                        draws = [(torch.rand(len(b), generator=generator) < 0.5,
                                  torch.randint(-self.max_shift, self.max_shift + 1, (len(b), 2),
                                                generator=generator)) for b in step]
                        images, moved = augment(images, joints, *draws[replicas.rank], perm)
                        if self.occlusion or self.edge_dropout:
                            # drawn only when used, so that without them the stream is as it was
                            uniforms = [torch.rand(len(b), 8, generator=generator) for b in step]
                            depth = batch[1][..., 2] if batch[1].shape[-1] == 3 else None
                            person = (torch.from_numpy(np.median(depth, axis=1)).float()
                                      if depth is not None
                                      else network.reference_depth(images[:, None]))
                            images = corrupt_depth(images, uniforms[replicas.rank],
                                                   occlusion=self.occlusion,
                                                   edge_dropout=self.edge_dropout,
                                                   person_depth=person)
                    else:
                        draws = [draw_views(generator, len(b)) for b in step]
                        depth = batch[1][..., 2] if batch[1].shape[-1] == 3 else None
                        images, moved, reference = views(images, joints, depth,
                                                         draws[replicas.rank])
                        reference = reference.to(device)
                    yield self._loss(trained, images.to(device), moved.to(device), dtype,
                                     reference), len(images), {}

            calibration = train_idx[:_CALIBRATION_IMAGES]

            def validate():
                if self.crop_shape is not None:
                    # the statistics of whole frames, which inference sees, not of the views
                    recalibrate_batch_norm(network, (
                        tensors(*batch)[0].to(device)[:, None] for batch in read_batches(
                            data, [calibration[rows] for rows in
                                   chunk_slices(len(calibration), IMAGE_CHUNK)],
                            num_workers=self.num_workers)))
                val = 0.0
                batches = [val_idx[rows] for rows in chunk_slices(n_val, IMAGE_CHUNK)]
                for batch in read_batches(data, replicas.share(batches),
                                          num_workers=self.num_workers):
                    images, joints = tensors(*batch)
                    val += self._loss(network, images.to(device), joints.to(device),
                                      dtype).item() * len(images)
                return replicas.sum(val) / n_val

            result = train_network(
                network, optimizer, epoch_steps, n_epochs=n_epochs,
                steps_per_epoch=n_batches // replicas.world_size, replicas=replicas,
                scheduler=torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, n_epochs),
                # Early heat-map gradients are large and erratic; clipping keeps
                # SGD at the paper's lr=0.01 stable (Adam is scale-free).
                clip_norm=1.0 if self.solver == "sgd" else None,
                validate=validate, tol=self.tol, n_iter_no_change=self.n_iter_no_change,
                verbose=self.verbose, desc="PartProposer")
        if result.improving:
            warnings.warn(f"PartProposer stopped after {n_epochs} epochs "
                          f"(n_epochs={self.n_epochs!r}) with the validation loss still "
                          f"improving by more than tol={self.tol} in the last epoch; "
                          "more epochs or more images would train it further",
                          ConvergenceWarning)
        self.network_ = network
        self.history_ = result.history
        self.n_epochs_ = result.n_epochs
        self.best_epoch_ = result.best_epoch
        self.image_shape_ = (height, width)
        self.heatmap_shape_ = network.heatmap_shape((height, width))
        return self

    def _optimizer(self, network):
        if self.solver == "sgd":
            return torch.optim.SGD(network.parameters(), lr=0.01 if self.lr is None else self.lr,
                                   momentum=self.momentum, weight_decay=self.weight_decay)
        return torch.optim.Adam(network.parameters(), lr=0.001 if self.lr is None else self.lr,
                                weight_decay=self.weight_decay)

    def _loss(self, network, images, joints, dtype, reference=None):
        """The training loss of images (B, H, W), the network run under autocast to ``dtype``.

        ``reference`` (B,): the depth each image is normalised around (a view's
        whole frame's), None: its own.
        """
        with mixed_precision(images.device, dtype):
            heatmaps = network(images[:, None], reference)
        return self.heatmap_loss(heatmaps.float(), joints)

    def heatmap_loss(self, heatmaps, joints):
        """The FCN's training loss.

        The squared distance between heat maps and Gaussians of ``sigma``
        centred on the joints, summed over heat-map pixels and averaged over
        images and parts (a distance between maps whatever their resolution).

        Parameters
        ----------
        heatmaps : torch.Tensor of shape (batch, n_parts, h, w)
        joints : torch.Tensor of shape (batch, n_parts, 2)
            ``(u, v)``, input pixels.

        Returns
        -------
        loss : torch.Tensor
            A scalar, differentiable in ``heatmaps``.
        """
        targets = gaussian_heatmaps(joints, heatmaps.shape[-2:], sigma=self.sigma,
                                    grid=HeatmapFCN.grid)
        return ((heatmaps - targets) ** 2).sum((-2, -1)).mean()

    # -- inference ------------------------------------------------------------
    def _check_X(self, X):
        check_is_fitted(self, "network_")
        # the parameters read at inference, which may change on a fitted proposer
        validate_params(self, ("flip_test", "n_peaks", "window", "spacing"))
        self._check_candidates()
        if isinstance(X, DepthDataset):
            X = X.read()[0]
        X = check_depth_images(X, "X")
        self._check_window(X.shape[1:])
        return X

    def predict_heatmaps(self, X, runtime=None):
        """Heat maps of the trained FCN.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images in metres (a dataset is read whole).
        runtime : object, default=None
            Runs the FCN instead of the fitted torch network: its
            ``heatmaps(depth)`` maps a float32 tensor (batch, 1, height,
            width) in metres to the heat maps (batch, n_parts, h, w), e.g.
            :class:`structpose.export.OnnxRuntime`. None: the network.

        Returns
        -------
        heatmaps : ndarray of shape (n_samples, n_parts, h, w), float32
            On :data:`~structpose.heatmaps.FCN_GRID`; flip-averaged when
            ``flip_test``.
        """
        X = self._check_X(X)
        return np.concatenate(list(self._heatmap_chunks(X, runtime)))

    def _heatmap_chunks(self, X, runtime=None):
        if runtime is None:
            device = resolve_device(self.device)
            network = fold_batch_norm(to_device(self.network_, device))
        else:
            device, network = torch.device("cpu"), check_runtime(runtime).heatmaps
        width = X.shape[-1]
        with torch.inference_mode():
            for rows in chunk_slices(len(X), IMAGE_CHUNK):
                batch = torch.from_numpy(np.require(X[rows, None], requirements="W")).to(device)
                heat = network(batch).float().cpu().numpy()
                if self.flip_test:
                    # Two passes rather than one of a doubled batch: same peak memory.
                    mirrored = network(batch.flip(-1)).float().cpu().numpy()
                    heat = 0.5 * (heat + mirror_heatmaps(
                        mirrored, width, self.skeleton.flip_permutation, grid=self.network_.grid))
                yield heat

    def transform(self, X, centres=None, runtime=None):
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
        runtime : object, default=None
            Runs the FCN instead of the fitted network (see :meth:`predict_heatmaps`).

        Returns
        -------
        proposals : Proposals
            ``n_peaks`` grids of ``window**2`` candidates per part; see
            :class:`~structpose.proposals.Proposals`.
        """
        X = self._check_X(X)
        n, height, width = X.shape
        k = self.skeleton.n_joints
        if centres is not None:
            centres = check_joints(centres, k, "centres", n_dims=(2, 3))[..., :2]
            check_consistent_samples(X=X, centres=centres)
        grid = self.network_.grid
        offsets = grid_offsets(self.window, self.spacing)
        half = (self.window - 1) * self.spacing / 2
        g = self.n_peaks
        positions = np.empty((n, k, g * self.window ** 2, 3))
        heat = np.empty((n, k, g * self.window ** 2), np.float32)
        peaks = np.empty((n, k, 3))
        kept = [] if self.keep_heatmaps else None
        start = 0
        for maps in progress(self._heatmap_chunks(X, runtime), verbose=self.verbose,
                             desc="PartProposer.transform", total=-(-n // IMAGE_CHUNK)):
            stop = start + len(maps)
            depth = X[start:stop]
            peak_uv = peak_positions(maps, grid)
            peak_z = read_depth(depth, peak_uv, image_median(depth))
            # The person's depth replaces holes.
            person = person_depth(peak_z)
            centre = (peak_uv if centres is None else centres[start:stop])[:, :, None]
            if g > 1:
                others, _ = heatmap_peaks(maps, g, radius=2 * half / grid.stride, grid=grid)
                centre = np.concatenate([centre, others[:, :, 1:]], axis=2)
            origin = np.rint(centre - half)
            origin[..., 0] = np.clip(origin[..., 0], 0, width - 1 - 2 * half)
            origin[..., 1] = np.clip(origin[..., 1], 0, height - 1 - 2 * half)
            uv = (origin[:, :, :, None, :] + offsets).reshape(len(maps), k, -1, 2)
            positions[start:stop, ..., :2] = uv
            positions[start:stop, ..., 2] = read_depth(depth, uv, person)
            heat[start:stop] = sample_heatmaps(maps, uv, grid)
            peaks[start:stop, :, :2] = peak_uv
            peaks[start:stop, :, 2] = peak_z
            if kept is not None:
                kept.append(maps)
            start = stop
        return Proposals(positions, heat, peaks=peaks, depth=X, window=self.window,
                         spacing=self.spacing, n_grids=g, box_size=self.box_size,
                         heatmaps=None if kept is None else np.concatenate(kept),
                         heatmap_grid=grid)

    def predict(self, X, return_confidence=False, runtime=None):
        """The FCN's pose estimate: sub-pixel heat-map maxima.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images in metres; a dataset is read in chunks.
        return_confidence : bool, default=False
            Also return each joint's confidence.
        runtime : object, default=None
            Runs the FCN instead of the fitted network (see :meth:`predict_heatmaps`).

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)``: pixels, metres (depth read robustly around the
            rounded maximum).
        confidence : ndarray of shape (n_samples, n_parts), only when ``return_confidence``
            The heat-map value at each joint (bilinear).
        """
        check_bool(return_confidence, "return_confidence")
        peaks, confidence = [], []
        for images in image_chunks(X, self._check_X):
            start = 0
            for maps in self._heatmap_chunks(images, runtime):
                depth = images[start:start + len(maps)]
                uv = peak_positions(maps, self.network_.grid)
                z = read_depth(depth, uv, image_median(depth))
                peaks.append(np.concatenate([uv, z[..., None]], axis=-1))
                if return_confidence:
                    confidence.append(sample_heatmaps(maps, uv[:, :, None],
                                                      self.network_.grid)[..., 0])
                start += len(maps)
        if return_confidence:
            return np.concatenate(peaks), np.concatenate(confidence)
        return np.concatenate(peaks)

    def __getstate__(self):
        return cpu_state(self.__dict__, ["network_"])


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


def person_centres(joints, image_shape):
    """The centre of each image's joints' bounding box, clipped to the image.

    Parameters
    ----------
    joints : torch.Tensor of shape (batch, n_parts, 2)
        ``(u, v)``, pixels.
    image_shape : (int, int)

    Returns
    -------
    centres : torch.Tensor of shape (batch, 2)
    """
    height, width = image_shape
    centre = 0.5 * (joints.amin(1) + joints.amax(1))
    return torch.stack([centre[:, 0].clamp(0, width - 1), centre[:, 1].clamp(0, height - 1)], -1)


def crop_views(images, joints, centres, *, crop_shape, scale, angle, flip, flip_permutation):
    """Resampled views of depth images around given centres, and the joints in them.

    Output pixel ``o`` of a view (``(column, row)``, measured from the view's
    centre ``((w - 1) / 2, (h - 1) / 2)``) shows input pixel
    ``centre + R(angle) F o / scale``, ``F`` the left-right mirror when
    ``flip``; depth is read at the nearest input pixel, so readings keep
    their exact values and holes stay holes (0), and pixels outside the
    image are holes. A mirrored view relabels the joints with
    ``flip_permutation`` (a mirrored left hand is a right hand).

    Parameters
    ----------
    images : torch.Tensor of shape (batch, height, width)
        Depth, metres.
    joints : torch.Tensor of shape (batch, n_parts, 2)
        ``(u, v)``, input pixels.
    centres : torch.Tensor of shape (batch, 2)
        ``(u, v)`` each view is centred on, input pixels.
    crop_shape : (int, int)
        ``(h, w)`` of the views, pixels.
    scale : torch.Tensor of shape (batch,)
        View pixels per input pixel (> 1 enlarges).
    angle : torch.Tensor of shape (batch,)
        In-plane rotation, radians.
    flip : torch.Tensor of shape (batch,), bool
    flip_permutation : torch.Tensor of shape (n_parts,), int

    Returns
    -------
    views : torch.Tensor of shape (batch, h, w)
    joints : torch.Tensor of shape (batch, n_parts, 2)
        ``(u, v)`` in view pixels (outside the view where the view cuts them off).
    """
    batch, height, width = images.shape
    h, w = crop_shape
    dtype = images.dtype
    cos, sin = torch.cos(angle).to(dtype), torch.sin(angle).to(dtype)
    mirror = torch.where(flip, -1.0, 1.0).to(dtype)
    scale = scale.to(dtype)
    # view offsets -> input offsets: A = R(angle) diag(mirror, 1) / scale
    A = torch.stack([torch.stack([cos * mirror, -sin], -1),
                     torch.stack([sin * mirror, cos], -1)], -2) / scale[:, None, None]
    half = torch.tensor([(w - 1) / 2, (h - 1) / 2], dtype=dtype)
    to_unit = torch.tensor([2 / max(width - 1, 1), 2 / max(height - 1, 1)], dtype=dtype)
    theta = torch.cat([to_unit[:, None] * A * half[None, :],
                       (to_unit * centres.to(dtype) - 1)[..., None]], -1)
    grid = F.affine_grid(theta, (batch, 1, h, w), align_corners=True)
    views = F.grid_sample(images[:, None], grid, mode="nearest", padding_mode="zeros",
                          align_corners=True)[:, 0]
    offsets = joints.to(dtype) - centres.to(dtype)[:, None, :]
    inside = torch.linalg.solve(A[:, None], offsets[..., None])[..., 0] + half
    inside = torch.where(flip[:, None, None], inside[:, flip_permutation], inside)
    return views, inside.to(joints.dtype)


def draw_views(generator, n_images):
    """The random draws of :func:`crop_views` and :func:`corrupt_depth` for a batch.

    All drawn at once from ``generator``, so that replicas drawing every
    batch of a step stay in step.

    Returns
    -------
    draws : dict of str to torch.Tensor
        Uniforms in [0, 1): ``"flip"`` (n,), ``"shift"`` (n, 2), ``"scale"`` (n,),
        ``"angle"`` (n,), ``"corruption"`` (n, 8).
    """
    return {name: torch.rand((n_images,) + shape, generator=generator)
            for name, shape in (("flip", ()), ("shift", (2,)), ("scale", ()), ("angle", ()),
                                ("corruption", (8,)))}


def corrupt_depth(images, uniforms, *, occlusion, edge_dropout, person_depth):
    """Sensor-like corruption of a batch of depth views.

    With probability ``edge_dropout`` an image loses its readings within one
    pixel of every depth edge (a step of more than 5 cm between
    4-neighbours), as depth sensors lose them along silhouettes; with
    probability ``occlusion`` a rectangle of 15 to 35 % of the view's sides
    becomes an occluder 0.2 to 1 m in front of the person, or (one
    time in three) missing readings.

    Parameters
    ----------
    images : torch.Tensor of shape (batch, h, w)
        Depth, metres (not modified).
    uniforms : torch.Tensor of shape (batch, 8)
        Uniforms in [0, 1) deciding everything (:func:`draw_views`).
    occlusion, edge_dropout : float
        Probabilities per image.
    person_depth : torch.Tensor of shape (batch,)
        Metres: what the occluders stand in front of.

    Returns
    -------
    images : torch.Tensor of shape (batch, h, w)
    """
    batch, h, w = images.shape
    images = images.clone()
    drop = uniforms[:, 0] < edge_dropout
    if drop.any():
        depth = images[drop]
        valid = depth > 0
        jump = torch.zeros_like(valid)
        for dim in (1, 2):
            n = depth.shape[dim] - 1
            step = ((depth.diff(dim=dim).abs() > 0.05) & valid.narrow(dim, 1, n)
                    & valid.narrow(dim, 0, n))
            jump.narrow(dim, 1, n).logical_or_(step)
            jump.narrow(dim, 0, n).logical_or_(step)
        band = F.max_pool2d(jump[:, None].to(depth.dtype), 3, stride=1, padding=1)[:, 0] > 0
        images[drop] = torch.where(band, 0.0, depth)
    rows, cols = torch.arange(h)[:, None], torch.arange(w)[None, :]
    for b in torch.nonzero(uniforms[:, 1] < occlusion).flatten().tolist():
        u = uniforms[b].tolist()
        size_v, size_u = int((0.15 + 0.2 * u[2]) * h), int((0.15 + 0.2 * u[3]) * w)
        top, left = int(u[4] * (h - size_v)), int(u[5] * (w - size_u))
        inside = (rows >= top) & (rows < top + size_v) & (cols >= left) & (cols < left + size_u)
        value = 0.0 if u[7] < 1 / 3 else max(float(person_depth[b]) - 0.2 - 0.8 * u[6], 0.0)
        images[b] = torch.where(inside, value, images[b])
    return images


def recalibrate_batch_norm(network, batches):
    """Set a network's batch-norm running statistics to those of some inputs.

    The running means and variances are reset and accumulated as plain
    averages over ``batches`` (forward passes without gradients); the weights
    do not change. The network keeps its training/eval mode.

    Parameters
    ----------
    network : torch.nn.Module
    batches : iterable of torch.Tensor
        Network inputs.
    """
    norms = [m for m in network.modules()
             if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d, torch.nn.BatchNorm3d))]
    mode = network.training
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None        # a cumulative average over the batches
    network.train()
    with torch.no_grad():
        for batch in batches:
            network(batch)
    for m, momentum in zip(norms, momenta):
        m.momentum = momentum
    network.train(mode)


# whole frames whose batch-norm statistics a network trained on views ends with
_CALIBRATION_IMAGES = 256

# images seen in training when n_epochs="auto" (the epochs follow the data size)
_AUTO_BUDGET = 90_000


def _n_epochs(n_epochs, n_samples):
    """The epochs to run: ``n_epochs``, or for ``"auto"`` enough to see ``_AUTO_BUDGET`` images."""
    return -(-_AUTO_BUDGET // n_samples) if n_epochs == "auto" else n_epochs


def _lowest_resolution(image_shape):
    """(h, w) of the FCN's deepest feature maps (three stride-2 layers) for an image size."""
    h, w = image_shape
    for _ in range(3):
        h, w = (h + 1) // 2, (w + 1) // 2
    return h, w
