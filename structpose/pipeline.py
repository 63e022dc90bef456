"""The whole method as one estimator, depth images in, joints out.

:class:`~structpose.pipeline.StructPose` is a meta-estimator of three stages,
each an estimator of its own: the FCN (:class:`~structpose.fcn.PartProposer`),
the appearance unaries (:class:`~structpose.appearance.PartAppearance`) and the
structured stage (an ensemble of
:class:`~structpose.pictorial_svm.PictorialStructureSVM`,
:class:`~structpose.ensemble.StructuredBagging`, or one such model). It wires
them through their public methods only.
"""

import copy
import numbers
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.utils.validation import check_is_fitted

from .datasets.base import (
    DepthDataset,
    as_dataset,
    image_chunks,
    predict_labelled,
    training_subset,
)
from .ensemble import StructuredBagging, subset_union
from .heatmaps import sample_heatmaps
from .metrics import PAPER_THRESHOLDS, average_pdj_score
from .pictorial_svm import PictorialStructureSVM
from .utils.chunking import PREDICT_CHUNK
from .utils.launch import torchrun_rank
from .utils.validation import (
    N_JOBS,
    RANDOM_STATE,
    VERBOSE,
    HasMethods,
    InstanceOf,
    Interval,
    check_bool,
    check_depth_images,
    check_runtime,
    validate_params,
)

__all__ = ["StructPose"]


def _stage_defaults():
    """``(name, default factory, accepted types)`` of the three stages.

    Imported here: the network stages import torch, which ``import structpose``
    does not.
    """
    from .appearance import PartAppearance
    from .fcn import PartProposer

    return (("proposer", PartProposer, (PartProposer,)),
            ("appearance", PartAppearance, (PartAppearance,)),
            ("structure", lambda: StructuredBagging(PictorialStructureSVM()),
             (StructuredBagging, PictorialStructureSVM)))


class StructPose(BaseEstimator):
    """The whole method in one estimator: depth images in, joints out.

    ``fit(X, y)`` follows the paper's Algorithm 1 on CPU or GPU: train the
    FCN, turn its heat maps into proposals, train the appearance network on
    them, learn the structured stage on the appearance features of the
    images it draws (:meth:`~structpose.ensemble.StructuredBagging.training_subsets`;
    only those get features), and then, with ``joint_rounds``, fine-tune both
    networks through the structured hinge and refit the structured stage.
    The stages are cloned in ``fit`` and tuned with nested names, e.g.
    ``StructPose().set_params(structure__estimator__C=0.1, proposer__n_epochs=10)``.

    With ``n_rounds > 1`` the stages are cascaded through inference: each
    further round re-centres every part's candidate window on the previous
    round's structured estimate and learns a new structured stage on them;
    prediction runs the same cascade.

    ``fit`` validates every parameter of every stage, the camera against the
    image size and the skeletons against each other before any training, and
    assigns its fitted state only when every stage succeeded: a failed fit
    leaves a fitted estimator as it was.

    Parameters
    ----------
    proposer : PartProposer, default=None
        First stage; None: ``PartProposer()``.
    appearance : PartAppearance, default=None
        Second stage; None: ``PartAppearance()``.
    structure : StructuredBagging or PictorialStructureSVM, default=None
        Third stage; None: ``StructuredBagging(PictorialStructureSVM())``, three
        members of 300 images each. Its skeleton must be the proposer's.
    n_rounds : int, default=1
        Rounds of the cascade (see above).
    joint_rounds : int, default=0
        Rounds of inference-embedded joint training after the cascade (the
        paper's Algorithm 1, :mod:`structpose.joint_training`), each stopping
        early when the total objective decreases by less than ``joint_tol`` of
        its value. 0: the cascade only. Needs ``n_rounds=1``.
    joint_weight : float, default=1.0
        ``lambda`` of joint training: the weight of the structured hinge
        against each network's own loss.
    joint_tol : float, default=1e-3
    memory : str, Path, joblib.Memory or None, default=None
        Cache of the fitted stages (as in ``sklearn.pipeline.Pipeline``): a fit
        with the same data and stage parameters loads them instead of
        training again. A path names the cache folder. None: no cache.
    n_jobs : int, default=None
        Given to stages whose ``n_jobs`` is None (the structured members'
        parallel fits).
    random_state : int, RandomState instance or None, default=None
        Given to stages whose ``random_state`` is None.
    verbose : int, default=0
        Given to stages whose ``verbose`` is 0; progress bars when > 0.

    Attributes
    ----------
    proposer_ : PartProposer
    appearance_ : PartAppearance
    structure_ : StructuredBagging or PictorialStructureSVM
        The last cascade round's structured stage.
    round_structures_ : list
        The structured stage of each cascade round.
    structure_subset_ : int ndarray of shape (n_structured,)
        Indices of the training images the structured stage learned from
        (the union of its members' draws; the ensemble's
        ``estimators_samples_`` are positions among them).
    history_ : list of dict
        Joint training, per round (round 0: the cascade): the objective terms
        (``"fcn_mse"``, ``"appearance_ce"``, ``"hinge"``, ``"structured_objective"``,
        ``"total"``) and ``"held_out_pdj"``, the PDJ at the paper's thresholds
        on up to 100 training images outside ``structure_subset_``. Empty
        without joint training.
    image_shape_ : tuple of int
        ``(height, width)`` of the training images; ``predict`` requires it.
    """

    _parameter_constraints = {
        "proposer": [None, HasMethods("fit", "transform", "predict")],
        "appearance": [None, HasMethods("fit", "transform")],
        "structure": [None, HasMethods("fit", "predict", "training_subsets")],
        "n_rounds": [Interval(numbers.Integral, 1, None)],
        "joint_rounds": [Interval(numbers.Integral, 0, None)],
        "joint_weight": [Interval(numbers.Real, 0, None)],
        "joint_tol": [Interval(numbers.Real, 0, None)],
        "memory": [None, InstanceOf(str, Path, name="a folder path"),
                   HasMethods("cache")],
        "n_jobs": N_JOBS,
        "random_state": RANDOM_STATE,
        "verbose": VERBOSE,
    }

    def __init__(self, proposer=None, appearance=None, structure=None, *, n_rounds=1,
                 joint_rounds=0, joint_weight=1.0, joint_tol=1e-3, memory=None, n_jobs=None,
                 random_state=None, verbose=0):
        self.proposer = proposer
        self.appearance = appearance
        self.structure = structure
        self.n_rounds = n_rounds
        self.joint_rounds = joint_rounds
        self.joint_weight = joint_weight
        self.joint_tol = joint_tol
        self.memory = memory
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.verbose = verbose

    def set_params(self, **params):
        """Set parameters, nested ones (``structure__estimator__C``) included.

        A nested name of a stage left at None sets it on that stage's
        default instance, which then becomes the stage, so
        ``StructPose().set_params(proposer__n_epochs=2)`` and a grid search
        over nested names work without naming the stages first.
        """
        for name, default, _ in _stage_defaults():
            if (name not in params and getattr(self, name) is None
                    and any(key.startswith(name + "__") for key in params)):
                setattr(self, name, default())
        return super().set_params(**params)

    def _stages(self):
        """Unfitted clones of the three stages, with this estimator's shared settings."""
        stages = []
        for name, default, types in _stage_defaults():
            given = getattr(self, name)
            if given is not None and not isinstance(given, types):
                raise TypeError(f"{name} must be a {' or '.join(t.__name__ for t in types)}, "
                                f"got {type(given).__name__}")
            stage = default() if given is None else clone(given)
            params = stage.get_params(deep=False)
            # a shared setting fills a stage's setting left at its "not set" value
            shared = {k: v for k, v, unset in (("n_jobs", self.n_jobs, None),
                                               ("random_state", self.random_state, None),
                                               ("verbose", self.verbose, 0))
                      if k in params and _unset(params[k], unset) and not _unset(v, unset)}
            stages.append(stage.set_params(**shared))
        return stages

    def check_params(self):
        """Validate the parameters of this estimator and of every stage (no data, no training).

        ``fit`` calls it first; a caller that must load data before fitting
        (the command line) calls it earlier, so that a bad value fails in
        seconds.

        Returns
        -------
        stages : tuple
            Unfitted clones ``(proposer, appearance, structure)`` with the
            shared settings applied.
        """
        validate_params(self)
        if self.joint_rounds and self.n_rounds != 1:
            raise ValueError(f"joint_rounds={self.joint_rounds} needs n_rounds=1, got "
                             f"n_rounds={self.n_rounds}; set joint_rounds=0 to cascade "
                             "without joint training")
        if self.memory is not None and torchrun_rank()[1] > 1:
            # a replica that loads a cached network would leave the others waiting
            raise ValueError("memory= cannot be used under torchrun (WORLD_SIZE > 1): the "
                             "replicas must all train the same stages; set memory=None")
        proposer, appearance, structure = self._stages()
        for stage in (proposer, appearance, structure):
            stage.check_params()
        skeleton = _skeleton_of(structure)
        if proposer.skeleton != skeleton:
            raise ValueError(f"structure's skeleton ({skeleton!r}) differs from "
                             f"proposer.skeleton ({proposer.skeleton!r}); set both")
        return proposer, appearance, structure

    def check_data(self, n_samples, image_shape):
        """Raise before training when ``n_samples`` images of ``image_shape`` cannot be fitted.

        Each stage checks what it learns from: the proposer all images, the
        appearance stage ``appearance.max_samples`` of them, the structured
        stage its draws among those.
        """
        stages = self.check_params()
        _check_stage_data(stages, n_samples, image_shape)
        return stages

    def _check_X(self, X):
        X = check_depth_images(X, "X")
        if X.shape[1:] != self.image_shape_:
            raise ValueError(f"X has images of shape {X.shape[1:]}, the model was trained on "
                             f"{self.image_shape_}; resize them (and their camera) first")
        return X

    def fit(self, X, y=None):
        """Train all stages.

        Memory does not grow with the training set beyond its labels: the
        FCN streams batches (a dataset is read batch by batch; arrays are
        referenced), the appearance stage learns from
        ``appearance.max_samples`` images and the structured stage from its
        draws among those, the only images whose candidates are computed.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images, metres (0 = no reading), or a dataset that streams
            them with their joints (:mod:`structpose.datasets.base`).
        y : array-like of shape (n_samples, n_parts, 3), default=None
            ``(u, v, depth)`` joints: pixels and metres. None with a dataset.

        Returns
        -------
        self
        """
        proposer, appearance, structure = stages = self.check_params()
        data = as_dataset(X, y, n_joints=proposer.skeleton.n_joints)
        _check_stage_data(stages, len(data), data.image_shape)
        fit_stage = _stage_fitter(self.memory)
        proposer = fit_stage(proposer, data)
        # the appearance stage's images, and the structured stage's among them
        learned = training_subset(len(data), appearance.max_samples, appearance.random_state)
        X_a, y_a = data.read(learned)
        # no stage learns from the full heat maps: not keeping them saves 0.26 MB per image
        proposals = copy.copy(proposer).set_params(keep_heatmaps=False).transform(X_a)
        appearance = fit_stage(appearance, proposals, y_a)
        draws = structure.training_subsets(len(learned))
        subset, positions = subset_union(draws)
        fit_params = {"subsets": positions} if len(draws) > 1 else {}
        X_s, y_s = X_a[subset], y_a[subset]
        proposals = proposals[subset]
        del X_a, y_a
        structures, features = [], None
        for _ in range(self.n_rounds):
            if structures:
                proposals = proposer.transform(X_s, centres=structures[-1].predict(features))
            features = appearance.transform(proposals)
            structures.append(fit_stage(clone(structure), features, y_s, **fit_params))
        history = []
        if self.joint_rounds:
            from .joint_training import joint_training

            proposer, appearance, structures, history = joint_training(
                proposer, appearance, structures[0], data, X_s, y_s,
                template_labels=appearance.template_labels_[subset], used=learned[subset],
                rounds=self.joint_rounds, weight=self.joint_weight, tol=self.joint_tol,
                random_state=self.random_state, verbose=self.verbose)
        # assigned only now: a failed fit leaves a fitted estimator as it was
        self.proposer_, self.appearance_ = proposer, appearance
        self.round_structures_, self.structure_ = structures, structures[-1]
        self.structure_subset_ = learned[subset]
        self.history_ = history
        self.image_shape_ = tuple(data.image_shape)
        return self

    def predict(self, X, return_confidence=False, runtime=None):
        """Joints of each image.

        Works in chunks of :data:`~structpose.utils.chunking.PREDICT_CHUNK`
        images, so memory does not grow with ``len(X)`` beyond the result
        (and the array ``X`` itself).

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images, metres.
        return_confidence : bool, default=False
            Also return each joint's confidence.
        runtime : object, default=None
            Runs both networks instead of the fitted torch ones, e.g. an
            :class:`~structpose.export.OnnxRuntime` of exported ONNX files
            (see :meth:`PartProposer.predict_heatmaps
            <structpose.fcn.PartProposer.predict_heatmaps>` and
            :meth:`PartAppearance.match_probabilities
            <structpose.appearance.PartAppearance.match_probabilities>`); the
            structured stage is NumPy either way. None: the networks.

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)``: pixels and metres.
        confidence : ndarray of shape (n_samples, n_parts), only when ``return_confidence``
            The FCN's heat-map value at each predicted joint (bilinear; about 1
            at a confident part, about 0 where the FCN sees none).
        """
        from .utils.progress import progress

        check_is_fitted(self, "round_structures_")
        if X is None or isinstance(X, (str, bytes)):
            raise TypeError(f"X must be depth images (n_samples, height, width) in metres or a "
                            f"DepthDataset, got {type(X).__name__}")
        check_bool(return_confidence, "return_confidence")
        if runtime is not None:
            check_runtime(runtime)
        chunks = progress(image_chunks(X, self._check_X), verbose=self.verbose,
                          desc="StructPose.predict", total=-(-len(X) // PREDICT_CHUNK))
        results = [self._predict_chunk(images, return_confidence, runtime) for images in chunks]
        if not return_confidence:
            return np.concatenate(results)
        return tuple(np.concatenate(parts) for parts in zip(*results))

    def _predict_chunk(self, X, return_confidence=False, runtime=None):
        proposals, joints = self.proposer_.transform(X, runtime=runtime), None
        for r, structure in enumerate(self.round_structures_):
            if r:
                proposals = self.proposer_.transform(X, centres=joints, runtime=runtime)
            joints = structure.predict(self.appearance_.transform(proposals, runtime=runtime))
        if not return_confidence:
            return joints
        heatmaps = (self.proposer_.predict_heatmaps(X, runtime=runtime)
                    if proposals.heatmaps is None else proposals.heatmaps)
        return joints, sample_heatmaps(heatmaps, joints[:, :, None, :2],
                                       proposals.heatmap_grid)[..., 0]

    def score(self, X, y=None):
        """Mean PDJ over the paper's thresholds (0.05, 0.10, 0.15, 0.20).

        ``y`` is None when ``X`` is a dataset (its joints are read in chunks).
        """
        check_is_fitted(self, "round_structures_")
        if isinstance(X, DepthDataset):
            if y is not None:
                raise ValueError("y must be None when X is a dataset (it carries its joints)")
            pred, y = predict_labelled(lambda images: self._predict_chunk(self._check_X(images)),
                                       X, verbose=self.verbose, desc="StructPose.score")
        else:
            pred = self.predict(X)
        return average_pdj_score(y, pred, thresholds=PAPER_THRESHOLDS,
                                 skeleton=self.proposer_.skeleton)


def _check_stage_data(stages, n_samples, image_shape):
    proposer, appearance, structure = stages
    learned = (n_samples if appearance.max_samples is None
               else min(n_samples, appearance.max_samples))
    # the camera first: images of the wrong size fail every later check for that reason
    structure.check_data(learned, image_shape)
    proposer.check_data(n_samples, image_shape)
    appearance.check_data(learned, image_shape)


def _skeleton_of(stage):
    """The skeleton a stage (or the members of a meta-estimator stage) is built on."""
    params = stage.get_params(deep=True)
    for key in sorted(params, key=len):
        if key == "skeleton" or key.endswith("__skeleton"):
            return params[key]
    return PictorialStructureSVM().skeleton


def _unset(value, unset):
    """Whether a shared setting holds its "not set" value (None, or 0 for verbose)."""
    return value is None if unset is None else (value is not None and value == unset)


def _fit(estimator, *args, **kwargs):
    return estimator.fit(*args, **kwargs)


def _stage_fitter(memory):
    """``fit(estimator, *data)``, cached by a joblib ``memory`` (a folder, Memory or None)."""
    import joblib

    if memory is None:
        return _fit
    if isinstance(memory, (str, Path)):
        memory = joblib.Memory(memory, verbose=0)
    return memory.cache(_fit)
