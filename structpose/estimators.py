"""The end-to-end estimators: :class:`PictorialStructureSVM` and :class:`StructPose`.

``PictorialStructureSVM`` is the structured stage on :class:`~structpose.candidates.Proposals`;
``StructPose`` is a meta-estimator holding the three stages (FCN proposals,
appearance unaries, structured SVM) as sub-estimators, tuned with nested
parameter names (``structure__C``, ``proposer__n_epochs``).

The structured model works in the metric frame of
:meth:`~structpose.camera.DepthCamera.to_model_frame` (decimetres, lateral
scale set by the person's depth). Candidates carry the depth of the
*surface* seen at their pixel, labels the depth of the joint *centre* behind
it. ``fit`` learns a per-part ``depth_offset_`` (median of joint minus
surface depth at the true joint pixel) that is subtracted from the true
joints before the latent imputation and added back to predicted depths.
"""

import copy
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from .camera import KINECT_V2_HALF, MODEL_UNIT, DepthCamera
from .candidates import check_proposals, read_depth, subgrid_offsets
from .datasets.base import (PREDICT_CHUNK, DepthDataset, as_dataset, image_chunks,
                            predict_labelled, training_subset)
from .inference import dense_max_sum, mbr_candidates, pool_max_marginals
from .inference.tree import expanded_weights
from .learners import (DualCoordinateSSVM, FrankWolfeSSVM, NSlackSSVM, OneSlackSSVM,
                       SubgradientSSVM)
from .learners.base import BaseSSVM
from .learners.latent import LatentSSVM
from .metrics import PAPER_THRESHOLDS, average_pdj_score
from .models import PictorialStructure
from .models.pictorial import cluster_offsets
from .skeleton import K2HGD, Skeleton
from .utils.launch import torchrun_rank
from .utils.validation import (check_bool, check_choice, check_consistent_samples,
                               check_depth_images, check_joints, check_joints_against_images,
                               check_positive)

__all__ = ["PictorialStructureSVM", "StructPose", "LEARNERS"]

LEARNERS = {"dual_cd": DualCoordinateSSVM, "n_slack": NSlackSSVM, "one_slack": OneSlackSSVM,
            "frank_wolfe": FrankWolfeSSVM, "subgradient": SubgradientSSVM}
"""Names accepted by ``PictorialStructureSVM(learner=...)``."""

_NAMED_TOL = 0.01
"""``tol`` of a named learner when ``PictorialStructureSVM(tol=None)``: a 1 % duality gap."""

_MEMBER_ATTRIBUTES = ("depth_offset_", "anchors_", "feature_names_", "n_training_samples_",
                      "learner_", "model_", "coef_", "unary_coef_", "deformation_",
                      "cooccurrence_", "type_offsets_")
"""The fitted attributes of one structured SVM; an ensemble's are its first member's."""

_LOSSES = ("distance", "hamming", "binarised_mse")
_INFERENCE = ("auto", "matrix", "grid")


class PictorialStructureSVM(BaseEstimator):
    """Tree pictorial structures over part proposals, learned by a latent structural SVM.

    The score of a configuration (one candidate per part) is the sum of the
    unary terms ``w_k . features[k, i]`` and, per skeleton edge, the 3-D
    quadratic deformation ``-w_e . [dx, dx^2, dy, dy^2, dz, dz^2]`` of the child
    relative to its parent (model frame: see :mod:`structpose.estimators`).
    With ``n_types`` > 1 every part also takes a latent type, which selects
    its unary weights and its edge's deformation and rest offset, plus a
    co-occurrence term of the types of each edge's ends (see ``n_types``).
    Prediction is exact max-sum dynamic programming on the tree. With
    ``n_estimators`` > 1 it is an ensemble of such models, each learned from
    its own draw of ``max_samples`` images and decoded together (see
    ``n_estimators``).

    Training is latent: the configuration standing for the ground truth is
    not observed, since the true joints are rarely exactly on a candidate.
    CCCP (:class:`~structpose.learners.latent.LatentSSVM`) alternates imputing
    it (the best-scoring configuration among the candidates within
    ``latent_radius`` of each true joint; the nearest candidate always
    qualifies) and solving the convex structural SVM around ``learner``. The
    loss is measured against the candidates nearest to the true joints.

    Parameters
    ----------
    skeleton : Skeleton, default=K2HGD
    learner : str or BaseSSVM, default="dual_cd"
        The convex solver inside CCCP, a name of :data:`LEARNERS` or an
        instance. All minimise one objective; the default is the one that
        certifies a 1 % duality gap fastest on the pose problem
        (``benchmarks/RESULTS.md``). An instance is cloned and its ``model``
        and ``C`` are replaced by this estimator's; its other settings are
        kept unless ``max_iter``/``tol``/``n_jobs``/``random_state`` are given here.
    C : float, default=0.01
        Regularisation: the objective is ``0.5 ||w||^2 + C sum_i xi_i``. The
        joint-feature differences of 289-candidate proposals have norms of
        about 20 against losses <= 1, so C near 1 is close to a hard margin;
        0.01 was best on the validation set (``benchmarks/RESULTS.md``).
    loss : {"distance", "hamming", "binarised_mse"}, default="distance"
        Task loss: per-joint truncated squared distance ``min(d^2/s^2, 1)``,
        Hamming fraction of parts off the reference candidate, or the paper's
        binarised mean squared error ``[mean d^2/s^2 > tau]``.
    tau : float, default=0.2
        Threshold of ``"binarised_mse"``.
    loss_scale : float, default=0.1
        ``s`` of the geometric losses, metres.
    loss_dims : {2, 3}, default=2
        The geometric losses measure the image plane (2, what PDJ scores; the
        released datasets label 2-D joints) or add depth (3). Candidates carry
        the depth of the surface they hit, so a 3-D loss also charges a
        correct pixel whose surface depth differs from the joint's.
    latent_radius : float, default=0.02
        Radius around each true joint (metres, model frame, depth-offset
        corrected) within which a candidate may stand for it. Candidates are
        about 3 cm apart at 3 m, so 0.02 admits the nearest and, for a joint
        between two, its neighbour: wider radii let CCCP's imputations drift
        from the truth, and 0.02 was best of 0 to 0.05 on two validation sets
        (``benchmarks/RESULTS.md``).
    pairwise : bool, default=True
        ``False`` drops the deformation terms: each part then takes its best
        unary candidate (the paper's "FCN + MatchNet" ablation).
    n_types : int, default=4
        Mixture types per part (Yang & Ramanan's flexible mixtures): each
        type has its own unary weights, its own deformation around a rest
        offset from the parent (k-means centres of the training offsets, see
        :func:`~structpose.models.pictorial.cluster_offsets`) and a
        co-occurrence weight with its parent's type; types are latent, and
        inference is exact DP over (candidate, type) states at about
        ``n_types`` times the cost. One quadratic per edge cannot hold arms
        both raised and lowered; 4 was best of 1 to 5 on two validation sets
        (``benchmarks/RESULTS.md``). One type per part without ``pairwise``.
    unary_features : list of str, default=None
        Names of the proposal features to use (``None``: all; ``["heat"]`` uses
        the FCN score alone). Proposals without features provide ``"heat"``.
    min_deformation : float or None, default=0.001
        Lower bound on the quadratic deformation weights (convex deformation),
        per squared decimetre; stronger bounds impose more of the mean pose
        than the pose variety supports.
    min_heat_weight : float or None, default=0.2
        Lower bound on each part's weight of the ``"heat"`` feature; the other
        unary features (match probabilities) get weights >= 0. Unary features
        are evidence for the part, so their weights should not be negative;
        without a positive floor on the FCN score, the hinge loss drives the
        heat weight of the parts the FCN often misses (wrists, hands) to about
        0, and the part then takes an arbitrary candidate. None: unbounded
        unary weights.
    max_cccp_iter : int, default=5
        Maximum CCCP rounds (imputation, then a convex solve); CCCP stops
        earlier when the objective decreases by less than 0.1 % (the demo's
        fit does after four); more rounds did not help on validation
        (``benchmarks/RESULTS.md``).
    max_iter : int, default=None
        Iteration limit of the inner learner per CCCP round; None keeps the
        learner's own (for a name: the learner class's default).
    tol : float, default=None
        Relative duality gap at which each CCCP round's solve stops; None
        means 0.01 for a named learner and the instance's own ``tol``.
    warm_start : bool, default=False
        Start CCCP from the previous fit's weights (its first imputation and
        first solve) when refitting on features of the same names, e.g. on
        the new features of a joint-training round.
    max_samples : int or None, default=300
        The structured SVM (a few hundred weights) learns from at most this
        many images, drawn without replacement by ``random_state``; its cost
        grows linearly with them while its accuracy stops improving (100,
        300 and 1,000 were measured on the validation set: 300 was best,
        ``benchmarks/RESULTS.md``). None: all images.
    n_estimators : int, default=3
        Members of the ensemble. Each learns from its own draw of
        ``max_samples`` images (:meth:`training_subsets`); prediction
        averages their per-part softmaxes at ``mbr_temperature`` (a linear
        opinion pool, :func:`~structpose.inference.pool_max_marginals`) and
        decodes and refines the average, at ``n_estimators`` times the cost
        of one model's fit and DP. Needs ``mbr_temperature``. With no more
        than ``max_samples`` images every member would learn from the same
        ones, and one is fitted. One model's decision is noisy where a
        part's max-marginals are flat; 3 members beat 1 on two validation
        sets, and 5 added a third as much again at 1.6 to 1.8 times the cost
        of 3, more than the demo's time budget allows
        (``benchmarks/RESULTS.md``).
    inference : {"auto", "matrix", "grid"}, default="auto"
        DP message method (see :func:`~structpose.inference.tree_max_sum`).
    mbr_temperature : float or None, default=0.01
        Per-part decoding: each part takes the candidate with the most
        probability within ``mbr_radius`` under a softmax of its
        max-marginals at this temperature (score units; the margin is scaled
        to the task loss, at most 1; an ensemble averages its members'
        softmaxes), the minimum-Bayes-risk decision for a per-joint hit
        (:func:`~structpose.inference.mbr_candidates`). PDJ scores joints one
        by one, and the MAP candidate often sits on the rim of a plateau of
        near-optimal max-marginals. None: the MAP configuration (of a single
        model, ``n_estimators=1``).
    mbr_radius : float, default=2.0
        Hit radius of that decision, in grid steps (``spacing`` pixels; within
        each candidate grid).
    refine : bool, default=True
        Refine each predicted joint between the candidate grid points: the
        vertex of the parabola through the chosen candidate's max-marginal
        and its grid neighbours' (as the FCN refines its heat-map peak; the
        candidates are ``spacing`` pixels apart, about the PDJ@0.05 radius).
    camera : DepthCamera, default=None
        Intrinsics of the images; ``None``: :data:`~structpose.camera.KINECT_V2_HALF`.
    n_jobs : int, default=None
        Parallel oracle calls (joblib).
    random_state : int, RandomState instance or None, default=None
        The members' subsets of ``max_samples`` images, the type offsets'
        k-means and the learner's sample orders.
    verbose : int, default=0

    Attributes
    ----------
    estimators_ : list of PictorialStructureSVM
        The members, each fitted with ``n_estimators=1`` on its subset (the
        members themselves have no ``estimators_``). The attributes below
        are the first member's, so that an ensemble of one is the single
        model it holds.
    subsets_ : list of int ndarray
        The rows of the training proposals each member learned from.
    model_ : PictorialStructure
        The bound structured model.
    learner_ : LatentSSVM
        The fitted CCCP learner; ``learner_.rounds_`` holds each round's
        certified relative duality gap.
    coef_ : ndarray of shape (model_.size_joint_feature,)
    unary_coef_ : ndarray of shape (n_parts, n_features)
        ``(n_parts, n_types, n_features)`` with several types.
    deformation_ : ndarray of shape (n_parts - 1, 6)
        In ``skeleton.edges`` order, model-frame (decimetre) units;
        ``(n_parts - 1, n_types, 6)`` with several types, measured from
        ``type_offsets_``.
    cooccurrence_ : ndarray of shape (n_parts - 1, n_types, n_types) or None
        Weight of each (parent type, child type) pair per edge; None with one type.
    type_offsets_ : ndarray of shape (n_parts - 1, n_types, 3) or None
        Rest offset of each edge's child from its parent per type (model
        frame, relative to the anchors); None with one type.
    depth_offset_ : ndarray of shape (n_parts,)
        Joint-centre minus surface depth, metres.
    anchors_ : ndarray of shape (n_parts, 3)
        Mean position of each part relative to the root in the model frame;
        subtracted from every candidate, so deformations are measured from
        the mean pose.
    feature_names_ : list of str
    n_training_samples_ : int
        Images the first member learned from (at most ``max_samples``).
    """

    def __init__(self, skeleton=K2HGD, *, learner="dual_cd", C=0.01, loss="distance", tau=0.2,
                 loss_scale=0.1, loss_dims=2, latent_radius=0.02, pairwise=True, n_types=4,
                 unary_features=None, min_deformation=0.001, min_heat_weight=0.2,
                 max_cccp_iter=5, max_iter=None, tol=None, warm_start=False, max_samples=300,
                 n_estimators=3, inference="auto", mbr_temperature=0.01, mbr_radius=2.0,
                 refine=True, camera=None, n_jobs=None, random_state=None, verbose=0):
        self.skeleton = skeleton
        self.learner = learner
        self.C = C
        self.loss = loss
        self.tau = tau
        self.loss_scale = loss_scale
        self.loss_dims = loss_dims
        self.latent_radius = latent_radius
        self.pairwise = pairwise
        self.n_types = n_types
        self.unary_features = unary_features
        self.min_deformation = min_deformation
        self.min_heat_weight = min_heat_weight
        self.max_cccp_iter = max_cccp_iter
        self.max_iter = max_iter
        self.tol = tol
        self.warm_start = warm_start
        self.max_samples = max_samples
        self.n_estimators = n_estimators
        self.inference = inference
        self.mbr_temperature = mbr_temperature
        self.mbr_radius = mbr_radius
        self.refine = refine
        self.camera = camera
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.verbose = verbose

    # -- validation ---------------------------------------------------------------
    def _check_params(self):
        """Validate every parameter (cheap: no data; ``StructPose`` calls it before training)."""
        if not isinstance(self.skeleton, Skeleton):
            raise TypeError(f"skeleton must be a Skeleton, got {type(self.skeleton).__name__}")
        if not isinstance(self.learner, BaseSSVM):
            if not isinstance(self.learner, str) or self.learner not in LEARNERS:
                raise ValueError(f"learner must be one of {sorted(LEARNERS)} or a BaseSSVM "
                                 f"instance, got {self.learner!r}")
        check_positive(self.C, "C")
        check_choice(self.loss, "loss", _LOSSES)
        check_positive(self.tau, "tau")
        check_positive(self.loss_scale, "loss_scale")
        if self.loss_dims not in (2, 3) or isinstance(self.loss_dims, bool):
            raise ValueError(f"loss_dims must be 2 or 3, got {self.loss_dims!r}")
        check_positive(self.latent_radius, "latent_radius", allow_zero=True)
        check_bool(self.pairwise, "pairwise")
        check_positive(self.n_types, "n_types", integer=True)
        if self.n_types > 1 and self.pairwise and self.loss == "binarised_mse":
            raise ValueError(f"loss='binarised_mse' needs n_types=1 (mixture types need a "
                             f"decomposable loss, 'distance' or 'hamming'); got "
                             f"n_types={self.n_types}")
        check_bool(self.warm_start, "warm_start")
        self._check_decoding_params()
        if self.unary_features is not None:
            if isinstance(self.unary_features, str) or not all(
                    isinstance(f, str) for f in self.unary_features):
                raise TypeError(f"unary_features must be a list of feature names, e.g. "
                                f"['heat'], got {self.unary_features!r}")
            if not len(self.unary_features):
                raise ValueError("unary_features must name at least one feature")
        for name in ("min_deformation", "min_heat_weight"):
            if getattr(self, name) is not None:
                check_positive(getattr(self, name), name, allow_zero=True)
        check_positive(self.max_cccp_iter, "max_cccp_iter", integer=True)
        if self.max_iter is not None:
            check_positive(self.max_iter, "max_iter", integer=True)
        if self.tol is not None:
            check_positive(self.tol, "tol", allow_zero=True)
        if self.max_samples is not None:
            check_positive(self.max_samples, "max_samples", integer=True)
        check_positive(self.n_estimators, "n_estimators", integer=True)
        if self.n_estimators > 1 and self.mbr_temperature is None:
            raise ValueError(f"n_estimators={self.n_estimators} needs per-part decoding (the "
                             "members' softmaxes at mbr_temperature are averaged); got "
                             "mbr_temperature=None, whose MAP decoding needs n_estimators=1")
        check_choice(self.inference, "inference", _INFERENCE)
        if self.camera is not None and not isinstance(self.camera, DepthCamera):
            raise TypeError(f"camera must be a DepthCamera, got {type(self.camera).__name__}")
        self._make_learner(PictorialStructure(self.skeleton))._check_params()

    def _check_decoding_params(self):
        """Validate the parameters that only prediction reads.

        ``_decode`` calls it too: these are set on fitted models, e.g. to
        switch the decoding, and must fail under their own names.
        """
        check_bool(self.refine, "refine")
        if self.mbr_temperature is not None:
            check_positive(self.mbr_temperature, "mbr_temperature")
        check_positive(self.mbr_radius, "mbr_radius")

    def check_image_shape(self, image_shape):
        """The camera in use, after checking that it describes ``(height, width)`` images.

        Returns
        -------
        camera : DepthCamera
            ``camera``, or :data:`~structpose.camera.KINECT_V2_HALF` when None.
        """
        camera = KINECT_V2_HALF if self.camera is None else self.camera
        if tuple(image_shape) != camera.image_shape:
            raise ValueError(
                f"the images are {tuple(image_shape)} (height, width) but the camera is "
                f"{camera.image_shape}; pass camera=DepthCamera(...) for this image size")
        return camera

    # -- helpers ------------------------------------------------------------------
    def _features(self, proposals):
        """Selected unary features (N, K, n, d) and their names."""
        if proposals.features is None:
            features, names = proposals.heat[..., None], ["heat"]
        else:
            features, names = proposals.features, list(proposals.feature_names)
        if self.unary_features is None:
            return features, names
        wanted = list(self.unary_features)
        missing = [f for f in wanted if f not in names]
        if missing:
            raise ValueError(f"unary_features {wanted} must name features of the proposals "
                             f"({names}); missing {missing}")
        return features[..., [names.index(f) for f in wanted]], wanted

    def _observed(self, proposals, joints, depth_offset, camera):
        """True joints in the model frame, surface-depth corrected: the latent model's Z."""
        corrected = joints.copy()
        corrected[..., 2] -= depth_offset
        return camera.to_model_frame(corrected, proposals.person_depth)

    def structured_targets(self, proposals, joints):
        """The structured model's inputs and labels for ``proposals``, under the fitted weights.

        What the structured hinge of joint training needs (see
        :mod:`structpose.joint`): the imputed configuration (the best-scoring
        one among the candidates within ``latent_radius`` of the true joints)
        and the configuration the loss is measured against; an ensemble's
        first member's.

        Parameters
        ----------
        proposals : Proposals
            With the features the model was fitted on.
        joints : array-like of shape (n_samples, n_parts, 3)

        Returns
        -------
        X : tuple (positions, features)
            Model-frame positions (n_samples, n_parts, n_candidates, 3) and the
            selected features (n_samples, n_parts, n_candidates, n_features).
        Y : int ndarray of shape (n_samples, 2, n_parts)
            ``Y[:, 0]`` the imputed target, ``Y[:, 1]`` the loss reference.
        """
        proposals, X = self._inference_inputs(proposals)
        joints = check_joints(joints, self.skeleton.n_joints, "joints")
        check_consistent_samples(proposals=proposals, joints=joints)
        camera = self.check_image_shape(proposals.depth.shape[1:])
        Z = self._observed(proposals, joints, self.depth_offset_, camera) - self.anchors_
        return X, self.model_.batch_latent(X, Z, self.coef_)

    def _model_inputs(self, proposals, anchors):
        features, names = self._features(proposals)
        camera = self.check_image_shape(proposals.depth.shape[1:])
        positions = camera.to_model_frame(proposals.positions, proposals.person_depth)
        return (positions - anchors[:, None, :], features), names

    def _min_unary(self, feature_names):
        """Per-feature lower bounds of the unary weights (see ``min_heat_weight``)."""
        if self.min_heat_weight is None:
            return None
        return np.array([self.min_heat_weight if name == "heat" else 0.0
                         for name in feature_names])

    def _make_learner(self, model):
        overrides = {k: v for k, v in dict(max_iter=self.max_iter, tol=self.tol,
                                           n_jobs=self.n_jobs,
                                           random_state=self.random_state).items()
                     if v is not None}
        if isinstance(self.learner, BaseSSVM):
            return clone(self.learner).set_params(model=model, C=self.C, **overrides)
        overrides.setdefault("tol", _NAMED_TOL)
        return LEARNERS[self.learner](model, C=self.C, verbose=max(self.verbose - 1, 0),
                                      **overrides)

    def training_subsets(self, n_samples):
        """The rows each member learns from when fitted on ``n_samples`` images.

        ``n_estimators`` draws of ``max_samples`` rows without replacement,
        one after the other from ``random_state`` (the first is the single
        model's draw); one array of all rows when there are no more than
        ``max_samples``.

        Returns
        -------
        subsets : list of sorted int ndarray
        """
        check_positive(n_samples, "n_samples", integer=True)
        if self.max_samples is None or n_samples <= self.max_samples:
            return [np.arange(n_samples)]
        rng = check_random_state(self.random_state)
        return [training_subset(n_samples, self.max_samples, rng)
                for _ in range(self.n_estimators)]

    # -- estimator API --------------------------------------------------------------
    def fit(self, proposals, joints, subsets=None):
        """Learn the unary and deformation weights of every member.

        Parameters
        ----------
        proposals : Proposals
            Candidates (with unary features, e.g. from ``PartAppearance``).
        joints : array-like of shape (n_samples, n_parts, 3)
            True ``(u, v, depth)`` joints: pixels and metres.
        subsets : list of int array-like, default=None
            The rows of ``proposals`` each member learns from, one array per
            member and at most ``n_estimators`` (e.g. :meth:`training_subsets`
            of a larger set, when only the images it draws carry features);
            None: ``training_subsets(len(proposals))``.

        Returns
        -------
        self
        """
        self._check_params()
        proposals = check_proposals(proposals)
        joints = check_joints(joints, self.skeleton.n_joints, "joints")
        check_consistent_samples(proposals=proposals, joints=joints)
        check_joints_against_images(joints, proposals.depth, "joints", X_name="proposals.depth")
        if proposals.n_parts != self.skeleton.n_joints:
            raise ValueError(f"proposals have {proposals.n_parts} parts, the skeleton "
                             f"{self.skeleton.n_joints}")
        camera = self.check_image_shape(proposals.depth.shape[1:])
        if subsets is None:
            subsets = self.training_subsets(len(proposals))
        else:
            subsets = _check_subsets(subsets, len(proposals), self.n_estimators)
        previous = []
        if self.warm_start and hasattr(self, "coef_"):
            # a member, or a model pickled before ensembles, is its own only member
            previous = getattr(self, "estimators_", [self])
        members = []
        for k, subset in enumerate(subsets):
            member = clone(self).set_params(n_estimators=1, max_samples=None)
            init = previous[k] if k < len(previous) else None
            members.append(member._fit_subset(proposals[subset], joints[subset], camera, init))
        # assigned only now: a failed fit leaves a fitted estimator as it was
        for name in _MEMBER_ATTRIBUTES:
            setattr(self, name, getattr(members[0], name))
        self.estimators_, self.subsets_ = members, subsets
        return self

    def _fit_subset(self, proposals, joints, camera, previous):
        """Fit this single model on validated inputs, warm-started from ``previous`` (or None)."""
        surface = read_depth(proposals.depth, joints[..., :2], proposals.person_depth)
        depth_offset = np.median(joints[..., 2] - surface, axis=0)
        Z = self._observed(proposals, joints, depth_offset, camera)
        # Per-part anchors make every edge's offset zero-mean, so that the
        # deformation weights stay small (the regulariser would otherwise
        # pay for encoding the mean limb offsets in the linear terms).
        root = self.skeleton.root
        anchors = np.mean(Z - Z[:, root:root + 1], axis=0)
        X, feature_names = self._model_inputs(proposals, anchors)
        type_offsets = None
        if self.pairwise and self.n_types > 1:
            type_offsets = cluster_offsets(Z - anchors, self.skeleton, self.n_types,
                                           random_state=self.random_state)
        model = PictorialStructure(
            self.skeleton, loss=self.loss, tau=self.tau, scale=self.loss_scale / MODEL_UNIT,
            loss_dims=self.loss_dims,
            min_deformation=self.min_deformation if self.pairwise else None,
            min_unary=self._min_unary(feature_names),
            latent_radius=self.latent_radius / MODEL_UNIT, pairwise=self.pairwise,
            method=self.inference, type_offsets=type_offsets)
        init = None
        if (previous is not None and previous.feature_names_ == feature_names
                and previous.model_.n_types == model.n_types and previous.coef_.shape[0] > 0):
            init = previous.coef_
        learner = LatentSSVM(self._make_learner(model), max_cccp_iter=self.max_cccp_iter,
                             verbose=self.verbose).fit(X, Z - anchors, init=init)
        self.depth_offset_, self.anchors_ = depth_offset, anchors
        self.feature_names_ = feature_names
        self.n_training_samples_ = len(proposals)
        self.learner_ = learner
        self.model_ = learner.model_
        self.coef_ = learner.coef_
        weights = [a.copy() for a in self.model_.split_weights(self.coef_)]
        self.unary_coef_, self.deformation_ = weights[:2]
        self.cooccurrence_ = weights[2] if len(weights) > 2 else None
        self.type_offsets_ = type_offsets
        return self

    def _inference_inputs(self, proposals):
        """Validated model inputs of fitted-compatible proposals."""
        check_is_fitted(self, "coef_")
        proposals = check_proposals(proposals)
        X, names = self._model_inputs(proposals, self.anchors_)
        if names != self.feature_names_:
            raise ValueError(f"proposals carry features {names}, the model was fitted on "
                             f"{self.feature_names_}")
        return proposals, self.model_.check_X(X)

    def predict_configurations(self, proposals):
        """Candidate index every part is predicted on, int ndarray of shape (n_samples, n_parts).

        The MAP configuration when ``mbr_temperature`` is None, else each
        part's minimum-Bayes-risk candidate (see ``mbr_temperature``).
        """
        proposals, X = self._inference_inputs(proposals)
        return self._decode(proposals, X)[0]

    def _decode(self, proposals, X):
        """Decoded candidate indices ``(n, K)`` and the max-marginals ``(n, K, n_candidates)``.

        The max-marginals are None when neither the decoding nor ``refine``
        needs them; an ensemble's are its pooled scores.
        """
        self._check_decoding_params()
        members = getattr(self, "estimators_", ())
        if len(members) > 1:
            if self.mbr_temperature is None:
                raise ValueError(f"an ensemble of {len(members)} members is decoded from its "
                                 "averaged softmaxes; mbr_temperature=None (MAP) is not defined "
                                 "for it, set mbr_temperature > 0")
            stacked = np.stack([member.model_.batch_max_marginals(
                member._inference_inputs(proposals)[1], member.coef_)[1] for member in members])
            max_marginals = pool_max_marginals(stacked, temperature=self.mbr_temperature)
            configs = mbr_candidates(max_marginals, grid_shape=proposals.grid_shape,
                                     temperature=self.mbr_temperature, radius=self.mbr_radius)
            return configs, max_marginals
        if self.mbr_temperature is None and not self.refine:
            configs = self.model_.batch_inference(X, self.coef_)
            return self.model_.candidate_indices(X, configs), None
        configs, max_marginals = self.model_.batch_max_marginals(X, self.coef_)
        if self.mbr_temperature is None:
            return self.model_.candidate_indices(X, configs), max_marginals
        configs = mbr_candidates(max_marginals, grid_shape=proposals.grid_shape,
                                 temperature=self.mbr_temperature, radius=self.mbr_radius)
        return configs, max_marginals

    def predict(self, proposals):
        """Joint positions.

        Parameters
        ----------
        proposals : Proposals

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)``: the pixels of the candidates of
            :meth:`predict_configurations` (moved between grid points when
            ``refine``), and their surface depth plus ``depth_offset_``
            (metres).
        """
        proposals, X = self._inference_inputs(proposals)
        configs, max_marginals = self._decode(proposals, X)
        chosen = np.take_along_axis(proposals.positions, configs[..., None, None], axis=2)[:, :, 0]
        if self.refine:
            window, cells = proposals.window, proposals.window ** 2
            grid, cell = np.divmod(configs.reshape(-1), cells)
            i, j = np.divmod(cell, window)
            # each chosen candidate is refined within its own grid
            grids = max_marginals.reshape(-1, proposals.n_grids, window, window)
            offsets = subgrid_offsets(grids[np.arange(len(grid)), grid], i, j)
            chosen[..., :2] += proposals.spacing * offsets.reshape(configs.shape + (2,))
        chosen[..., 2] += self.depth_offset_
        return chosen

    def predict_dense(self, proposals, *, depth_step=0.05):
        """Joint positions by dense pictorial structures over the whole heat maps.

        Every heat-map cell is a candidate of every part (no 17x17 window), so
        a part whose heat-map maximum sits on the wrong limb can still be
        recovered. The unary score of a cell is the model's weight on the
        ``"heat"`` feature times the heat map; this needs a model fitted with
        ``unary_features=["heat"]``. Messages are separable distance
        transforms with depth quantised to ``depth_step`` metres (the answer
        is exact for the model on the quantised depths).

        Parameters
        ----------
        proposals : Proposals
            Must carry the full heat maps (``PartProposer(keep_heatmaps=True)``).
        depth_step : float, default=0.05
            Depth bin, metres.

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)`` at heat-map cell centres (pixels, metres).
        """
        check_is_fitted(self, "coef_")
        proposals = check_proposals(proposals)
        if len(getattr(self, "estimators_", ())) > 1:
            raise ValueError(f"predict_dense needs a single model, this is an ensemble of "
                             f"{len(self.estimators_)} (fit with n_estimators=1)")
        if self.model_.n_types > 1:
            raise ValueError("predict_dense needs a model with one type per part (n_types=1)")
        if self.feature_names_ != ["heat"]:
            raise ValueError("predict_dense needs a model fitted with unary_features=['heat'], "
                             f"this one uses {self.feature_names_}")
        if proposals.heatmaps is None:
            raise ValueError("proposals carry no heat maps; use PartProposer(keep_heatmaps=True)")
        check_positive(depth_step, "depth_step")
        camera = self.check_image_shape(proposals.depth.shape[1:])
        maps = np.asarray(proposals.heatmaps, dtype=np.float64)
        n, k, h, w = maps.shape
        stride, offset = proposals.heatmap_stride, proposals.heatmap_offset
        rows, cols = np.mgrid[0:h, 0:w]
        cell_uv = np.stack([offset + stride * cols, offset + stride * rows], axis=-1)
        person = proposals.person_depth
        cell_depth = read_depth(proposals.depth, np.broadcast_to(cell_uv, (n, h, w, 2)), person)
        unary = maps * self.unary_coef_[None, :, 0, None, None]
        # The model measures every edge's offset from its training mean (the
        # difference of the anchors); expanded weights measure it from zero.
        edges = self.skeleton.edges
        deformation, _ = expanded_weights(self.deformation_,
                                          self.anchors_[edges[:, 0]] - self.anchors_[edges[:, 1]])
        joints = np.empty((n, k, 3))
        for i in range(n):
            # One call per image: the metric pitch of the cells depends on the person's depth.
            size_u, size_v = camera.model_pixel_size(person[i])
            origin = camera.to_model_frame(np.array([[[offset, offset, 1.0]]]), person[i:i + 1])
            cells, _ = dense_max_sum(
                unary[i:i + 1], cell_depth[i:i + 1] / MODEL_UNIT, deformation,
                self.skeleton, cell_size=(stride * size_u, stride * size_v),
                origin=tuple(origin[0, 0, :2]), depth_step=depth_step / MODEL_UNIT)
            r, c = cells[0, :, 0], cells[0, :, 1]
            joints[i, :, 0] = offset + stride * c
            joints[i, :, 1] = offset + stride * r
            joints[i, :, 2] = cell_depth[i, r, c] + self.depth_offset_
        return joints

    def __setstate__(self, state):
        # Pickled before mixture types, per-part decoding or ensembles existed: predict as
        # it did then.
        state.setdefault("n_types", 1)
        state.setdefault("mbr_temperature", None)
        state.setdefault("mbr_radius", 2.0)
        state.setdefault("n_estimators", 1)
        if "coef_" in state:
            state.setdefault("cooccurrence_", None)
            state.setdefault("type_offsets_", None)
        super().__setstate__(state)

    def score(self, proposals, joints):
        """Mean PDJ over the paper's thresholds (0.05, 0.10, 0.15, 0.20)."""
        return average_pdj_score(joints, self.predict(proposals), thresholds=PAPER_THRESHOLDS,
                                 skeleton=self.skeleton)


class StructPose(BaseEstimator):
    """The whole method in one estimator: depth images in, joints out.

    A meta-estimator of three stages, each a scikit-learn estimator of its
    own: ``proposer`` (FCN heat maps to candidate windows), ``appearance``
    (two-tower unary features) and ``structure`` (the latent structural SVM
    over the candidates). ``fit(X, y)`` follows the paper's Algorithm 1 on
    CPU or GPU: train the FCN, turn its heat maps into proposals, train the
    appearance network on them, learn the structured SVM on the appearance
    features of ``structure.max_samples`` of the images (each member of an
    ensemble on its own draw), and then, with ``joint_rounds``, fine-tune
    both networks through the structured hinge (the first member's) and
    refit the structured SVM. The stages are cloned in ``fit`` and tuned
    with nested names, e.g.
    ``StructPose().set_params(structure__C=0.1, proposer__n_epochs=10)``.

    With ``n_rounds > 1`` the stages are cascaded through inference: each
    further round re-centres every part's candidate window on the previous
    round's structured estimate and learns a new structured SVM on them;
    prediction runs the same cascade.

    ``fit`` validates every parameter of every stage, the camera against the
    image size and the skeletons against each other before any training, and
    assigns its fitted state only when every stage succeeded: a failed fit
    leaves a fitted estimator as it was.

    Parameters
    ----------
    proposer : PartProposer, default=None
        First stage; ``None``: ``PartProposer()``.
    appearance : PartAppearance, default=None
        Second stage; ``None``: ``PartAppearance()``.
    structure : PictorialStructureSVM, default=None
        Third stage; ``None``: ``PictorialStructureSVM()``. Its skeleton must
        be the proposer's.
    n_rounds : int, default=1
        Rounds of the cascade (see above).
    joint_rounds : int, default=0
        Rounds of inference-embedded joint training after the cascade (the
        paper's Algorithm 1, :func:`structpose.joint.joint_round`): each
        fine-tunes the FCN and the two-tower network on their own losses plus
        ``joint_weight`` times the structured hinge, then refits the
        structured stage warm-started. Stops earlier when the total objective
        decreases by less than ``joint_tol`` of its value. 0, the cascade
        only: with the default FCN's budget a round lowered both validation
        sets (it helped less trained networks; ``benchmarks/RESULTS.md``).
        Needs ``n_rounds=1``.
    joint_weight : float, default=1.0
        ``lambda`` of joint training.
    joint_tol : float, default=1e-3
    memory : str, Path, joblib.Memory or None, default=None
        Cache of the fitted stages (as in ``sklearn.pipeline.Pipeline``): a
        fit with the same data and the same stage parameters loads them
        instead of training again, e.g. the networks after an interrupted
        structured stage, or in a grid search over ``structure__``
        parameters; the cascade's structured stage too, e.g. when only
        ``joint_rounds`` changed. A path names the cache folder. None: no cache.
    n_jobs : int, default=None
        Given to stages whose ``n_jobs`` is None.
    random_state : int, RandomState instance or None, default=None
        Given to stages whose ``random_state`` is None.
    verbose : int, default=0
        Given to stages whose ``verbose`` is 0; progress bars when > 0.

    Attributes
    ----------
    proposer_ : PartProposer
    appearance_ : PartAppearance
    structure_ : PictorialStructureSVM
        The last round's structured stage; ``structure_.learner_.rounds_``
        holds each CCCP round's certified duality gap.
    structures_ : list of PictorialStructureSVM
        One structured stage per round.
    structure_subset_ : int ndarray of shape (n_structured,)
        Indices of the training images the structured stages learned from
        (the union of the members' draws; ``structure_.subsets_`` holds each
        member's rows among them).
    history_ : list of dict
        Joint training, per round (round 0: the cascade): the objective terms
        (``"fcn_mse"``, ``"appearance_ce"``, ``"hinge"``, ``"structured_objective"``,
        ``"total"``) and ``"held_out_pdj"``, the PDJ at the paper's thresholds on
        up to 100 training images outside ``structure_subset_``. Empty
        without joint training.
    image_shape_ : tuple of int
        ``(height, width)`` of the training images; ``predict`` requires it.
    """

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

    @staticmethod
    def _stage_classes():
        """``(name, class)`` of the three stages (imported here: they import torch)."""
        from .appearance import PartAppearance
        from .proposals import PartProposer

        return (("proposer", PartProposer), ("appearance", PartAppearance),
                ("structure", PictorialStructureSVM))

    def set_params(self, **params):
        """Set parameters, nested ones (``structure__C``) included.

        A nested name of a stage left at None sets it on that stage's
        default instance, which then becomes the stage, so
        ``StructPose().set_params(structure__C=0.1)`` and a grid search over
        ``structure__C`` work without naming the stages first.
        """
        for name, default in self._stage_classes():
            if (name not in params and getattr(self, name) is None
                    and any(key.startswith(name + "__") for key in params)):
                setattr(self, name, default())
        return super().set_params(**params)

    def _stages(self):
        """Unfitted clones of the three stages, with this estimator's shared settings."""
        stages = []
        for name, default in self._stage_classes():
            given = getattr(self, name)
            if given is not None and not isinstance(given, default):
                raise TypeError(f"{name} must be a {default.__name__}, got "
                                f"{type(given).__name__}")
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
        check_positive(self.n_rounds, "n_rounds", integer=True)
        check_positive(self.joint_rounds, "joint_rounds", integer=True, allow_zero=True)
        check_positive(self.joint_weight, "joint_weight", allow_zero=True)
        check_positive(self.joint_tol, "joint_tol", allow_zero=True)
        if self.joint_rounds and self.n_rounds != 1:
            raise ValueError(f"joint_rounds={self.joint_rounds} needs n_rounds=1, got "
                             f"n_rounds={self.n_rounds}; set joint_rounds=0 to cascade "
                             "without joint training")
        if self.memory is not None and not isinstance(self.memory, (str, Path)) \
                and not hasattr(self.memory, "cache"):
            raise TypeError(f"memory must be a folder path or a joblib.Memory, got "
                            f"{type(self.memory).__name__}")
        if self.memory is not None and torchrun_rank()[1] > 1:
            # a replica that loads a cached network would leave the others waiting
            raise ValueError("memory= cannot be used under torchrun (WORLD_SIZE > 1): the "
                             "replicas must all train the same stages; set memory=None")
        proposer, appearance, structure = self._stages()
        proposer._check_params()
        appearance._check_params()
        structure._check_params()
        if proposer.skeleton != structure.skeleton:
            raise ValueError(f"structure.skeleton ({structure.skeleton!r}) differs from "
                             f"proposer.skeleton ({proposer.skeleton!r}); set both")
        return proposer, appearance, structure

    def _check_fit_inputs(self, X, y):
        """Validated ``(dataset, stages)``; raises before any training on a bad parameter."""
        proposer, appearance, structure = self.check_params()
        data = as_dataset(X, y, n_joints=proposer.skeleton.n_joints)
        structure.check_image_shape(data.image_shape)
        proposer._check_window(data.image_shape)
        if len(data) < appearance.n_templates:
            raise ValueError(f"appearance__n_templates={appearance.n_templates} needs at least "
                             f"as many training images, got {len(data)}")
        return data, (proposer, appearance, structure)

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
        ``appearance.max_samples`` images and each member of the structured
        stage from ``structure.max_samples`` of those, the only images whose
        candidates are computed.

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
        data, (proposer, appearance, structure) = self._check_fit_inputs(X, y)
        fit_stage = _stage_fitter(self.memory)
        proposer = fit_stage(proposer, data)
        # the appearance stage's images, and the structured stage's among them
        learned = training_subset(len(data), appearance.max_samples, appearance.random_state)
        X_a, y_a = data.read(learned)
        # no stage learns from the full heat maps: not keeping them saves 0.26 MB per image
        proposals = copy.copy(proposer).set_params(keep_heatmaps=False).transform(X_a)
        appearance = fit_stage(appearance, proposals, y_a)
        # the members' draws, and the rows of their union, which alone get features
        draws = structure.training_subsets(len(learned))
        subset = np.unique(np.concatenate(draws))
        members = [np.searchsorted(subset, draw) for draw in draws]
        X_s, y_s = X_a[subset], y_a[subset]
        proposals = proposals[subset]
        del X_a, y_a
        structures, features = [], None
        for _ in range(self.n_rounds):
            if structures:
                proposals = proposer.transform(X_s, centres=structures[-1].predict(features))
            features = appearance.transform(proposals)
            structures.append(fit_stage(clone(structure), features, y_s, members))
        history = []
        if self.joint_rounds:
            proposer, appearance, structures, history = self._joint_training(
                proposer, appearance, structures[0], data, X_s, y_s, subset, learned[subset])
        # assigned only now: a failed fit leaves a fitted estimator as it was
        self.proposer_, self.appearance_ = proposer, appearance
        self.structures_, self.structure_ = structures, structures[-1]
        self.structure_subset_ = learned[subset]
        self.history_ = history
        self.image_shape_ = tuple(data.image_shape)
        return self

    def _joint_training(self, proposer, appearance, structure, data, X_s, y_s, subset, used):
        """Algorithm 1's rounds after the cascade; returns the stages and ``history_``.

        ``X_s, y_s``: the structured stage's images; ``subset``: their rows
        among the appearance stage's; ``used``: their indices in ``data``.
        """
        from .joint import joint_round, structured_objective
        from .metrics import pdj_curve
        from .utils.progress import progress

        # PDJ on training images the structured stage did not see (at most 100)
        X_held, y_held = data.read(np.setdiff1d(np.arange(len(data)), used)[:100])

        def record(proposer, appearance, structure, terms):
            row = dict(terms)
            if len(X_held):
                pred = structure.predict(appearance.transform(proposer.transform(X_held)))
                row["held_out_pdj"] = pdj_curve(y_held, pred, PAPER_THRESHOLDS,
                                                skeleton=structure.skeleton)[1].tolist()
            return row

        features = appearance.transform(proposer.transform(X_s))
        objective, hinge = structured_objective(structure, features, y_s)
        history = [record(proposer, appearance, structure,
                          {"round": 0, "structured_objective": objective, "hinge": hinge})]
        rng = check_random_state(self.random_state)
        last = None
        for r in progress(range(1, self.joint_rounds + 1), verbose=self.verbose,
                          desc="joint training"):
            proposer, appearance, structure, features, terms = joint_round(
                proposer, appearance, structure, X_s, y_s,
                appearance.template_labels_[subset], features=features,
                weight=self.joint_weight, random_state=rng, device=proposer.device)
            total = terms["fcn_mse"] + terms["appearance_ce"] + self.joint_weight * terms["hinge"]
            history.append(record(proposer, appearance, structure,
                                  dict(terms, round=r, total=total)))
            if last is not None and last - total <= self.joint_tol * abs(total):
                break
            last = total
        return proposer, appearance, [structure], history

    def predict(self, X):
        """Joints of each image.

        Works in chunks of :data:`~structpose.datasets.base.PREDICT_CHUNK`
        images, so memory does not grow with ``len(X)`` beyond the result
        (and the array ``X`` itself).

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images, metres.

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)``: pixels and metres.
        """
        from .utils.progress import progress

        check_is_fitted(self, "structures_")
        chunks = progress(image_chunks(X, self._check_X), verbose=self.verbose,
                          desc="StructPose.predict", total=-(-len(X) // PREDICT_CHUNK))
        return np.concatenate([self._predict_chunk(images) for images in chunks])

    def _predict_chunk(self, X):
        proposals, joints = self.proposer_.transform(X), None
        for r, structure in enumerate(self.structures_):
            if r:
                proposals = self.proposer_.transform(X, centres=joints)
            joints = structure.predict(self.appearance_.transform(proposals))
        return joints

    def score(self, X, y=None):
        """Mean PDJ over the paper's thresholds (0.05, 0.10, 0.15, 0.20).

        ``y`` is None when ``X`` is a dataset (its joints are read in chunks).
        """
        check_is_fitted(self, "structures_")
        if isinstance(X, DepthDataset):
            if y is not None:
                raise ValueError("y must be None when X is a dataset (it carries its joints)")
            pred, y = predict_labelled(lambda images: self._predict_chunk(self._check_X(images)),
                                       X, verbose=self.verbose, desc="StructPose.score")
        else:
            pred = self.predict(X)
        return average_pdj_score(y, pred, thresholds=PAPER_THRESHOLDS,
                                 skeleton=self.structure_.skeleton)


def _check_subsets(subsets, n_samples, n_estimators):
    """``fit``'s ``subsets``: 1 to ``n_estimators`` non-empty 1-D row indices into ``n_samples``."""
    if isinstance(subsets, np.ndarray) or not isinstance(subsets, (list, tuple)) or not subsets:
        raise TypeError(f"subsets must be a non-empty list of index arrays (one per member), "
                        f"got {type(subsets).__name__}")
    if len(subsets) > n_estimators:
        raise ValueError(f"subsets has {len(subsets)} arrays, one per member, but "
                         f"n_estimators={n_estimators}")
    checked = []
    for k, subset in enumerate(subsets):
        subset = np.asarray(subset)
        if subset.ndim != 1 or not len(subset) or subset.dtype.kind not in "iu":
            raise ValueError(f"subsets[{k}] must be a non-empty 1-D array of integer row "
                             f"indices, got shape {subset.shape} and dtype {subset.dtype}")
        if subset.min() < 0 or subset.max() >= n_samples:
            raise ValueError(f"subsets[{k}] must index the {n_samples} proposals (0 to "
                             f"{n_samples - 1}), got {subset.min()} to {subset.max()}")
        checked.append(subset)
    return checked


def _unset(value, unset):
    """Whether a shared setting holds its "not set" value (None, or 0 for verbose)."""
    return value is None if unset is None else (value is not None and value == unset)


def _fit(estimator, *args):
    return estimator.fit(*args)


def _stage_fitter(memory):
    """``fit(estimator, *data)``, cached by a joblib ``memory`` (a folder, Memory or None)."""
    import joblib

    if memory is None:
        return _fit
    if isinstance(memory, (str, Path)):
        memory = joblib.Memory(memory, verbose=0)
    return memory.cache(_fit)
