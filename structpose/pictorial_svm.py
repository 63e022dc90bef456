"""The structured stage: tree pictorial structures on proposals, learned by a latent SSVM.

:class:`~structpose.pictorial_svm.PictorialStructureSVM` learns from and
predicts on :class:`~structpose.proposals.Proposals`; its soft output, the
per-part posterior over the candidates, is what an ensemble of it pools
(:class:`~structpose.ensemble.StructuredBagging`).

The structured model works in the metric frame of
:meth:`~structpose.camera.DepthCamera.to_model_frame` (decimetres, lateral
scale set by the person's depth). Candidates carry the depth of the
*surface* seen at their pixel, labels the depth of the joint *centre* behind
it. ``fit`` learns a per-part ``depth_offset_`` (median of joint minus
surface depth at the true joint pixel) that is subtracted from the true
joints before the latent imputation and added back to predicted depths.
"""

import numbers

import numpy as np
from scipy.special import logsumexp
from sklearn.base import BaseEstimator, clone
from sklearn.utils.metaestimators import available_if
from sklearn.utils.validation import check_is_fitted

from .camera import MODEL_UNIT, DepthCamera, camera_for
from .datasets.base import training_subset
from .inference import dense_max_sum, mbr_candidates, subgrid_offsets
from .inference.tree import expanded_weights
from .learners import DualCoordinateSSVM, FrankWolfeSSVM, NSlackSSVM, OneSlackSSVM, SubgradientSSVM
from .learners.base import BaseSSVM
from .learners.latent import LatentSSVM
from .metrics import PAPER_THRESHOLDS, average_pdj_score
from .models import PictorialStructure
from .models.pictorial import cluster_offsets
from .proposals import check_proposals, read_depth
from .skeleton import K2HGD, Skeleton
from .utils.validation import (N_JOBS, RANDOM_STATE, VERBOSE, InstanceOf, Interval, Options,
                               check_consistent_samples, check_joints, check_joints_against_images,
                               check_positive, validate_params)

__all__ = ["PictorialStructureSVM", "LEARNERS"]

LEARNERS = {"dual_cd": DualCoordinateSSVM, "n_slack": NSlackSSVM, "one_slack": OneSlackSSVM,
            "frank_wolfe": FrankWolfeSSVM, "subgradient": SubgradientSSVM}
"""Names accepted by ``PictorialStructureSVM(learner=...)``."""

_NAMED_TOL = 0.01
"""``tol`` of a named learner when ``PictorialStructureSVM(tol=None)``: a 1 % duality gap."""


class PictorialStructureSVM(BaseEstimator):
    """Tree pictorial structures over part proposals, learned by a latent structural SVM.

    The score of a configuration (one candidate per part) is the sum of the
    unary terms ``w_k . features[k, i]`` and, per skeleton edge, the 3-D
    quadratic deformation ``-w_e . [dx, dx^2, dy, dy^2, dz, dz^2]`` of the child
    relative to its parent (model frame: see :mod:`structpose.pictorial_svm`).
    With ``n_types`` > 1 every part also takes a latent type, which selects
    its unary weights and its edge's deformation and rest offset, plus a
    co-occurrence term of the types of each edge's ends (see ``n_types``).
    Prediction is exact max-sum dynamic programming on the tree.

    Training is latent: the configuration standing for the ground truth is
    not observed, since the true joints are rarely exactly on a candidate.
    CCCP (:class:`~structpose.learners.latent.LatentSSVM`) alternates imputing
    it (the best-scoring configuration among the candidates within
    ``latent_radius`` of each true joint; the nearest candidate always
    qualifies) and solving the convex structural SVM around ``learner``. The
    loss is measured against the candidates nearest to the true joints.

    The soft output (:meth:`predict_part_log_proba`) is each part's posterior
    over its candidates, a softmax of the max-marginals at
    ``mbr_temperature``; :meth:`decode` turns a posterior (this model's, or an
    ensemble's pooled one) into joints.

    Parameters
    ----------
    skeleton : Skeleton, default=K2HGD
    learner : str or BaseSSVM, default="dual_cd"
        The convex solver inside CCCP, a name of :data:`LEARNERS` or an
        instance (cloned; its ``model`` and ``C`` replaced by this
        estimator's). The default certifies a 1 % duality gap fastest on the
        pose problem.
    C : float, default=0.01
        Regularisation: the objective is ``0.5 ||w||^2 + C sum_i xi_i``.
    loss : {"distance", "hamming", "binarised_mse"}, default="distance"
        Task loss: per-joint truncated squared distance ``min(d^2/s^2, 1)``,
        Hamming fraction of parts off the reference candidate, or the paper's
        binarised mean squared error ``[mean d^2/s^2 > tau]``.
    tau : float, default=0.2
        Threshold of ``"binarised_mse"``.
    loss_scale : float, default=0.1
        ``s`` of the geometric losses, metres.
    loss_dims : {2, 3}, default=2
        The geometric losses measure the image plane (2, what PDJ scores) or
        add depth (3, which also charges a correct pixel whose surface depth
        differs from the joint's).
    latent_radius : float, default=0.02
        Radius around each true joint (metres, model frame, depth-offset
        corrected) within which a candidate may stand for it: the nearest
        candidate and, for a joint between two, its neighbour (candidates are
        about 3 cm apart at 3 m).
    pairwise : bool, default=True
        ``False`` drops the deformation terms: each part then takes its best
        unary candidate (the paper's "FCN + MatchNet" ablation).
    n_types : int, default=4
        Mixture types per part (Yang & Ramanan's flexible mixtures): each has
        its own unary weights, deformation around a rest offset (k-means
        centres of the training offsets) and co-occurrence weights; one
        quadratic per edge cannot hold an arm both raised and lowered.
        Inference costs about ``n_types`` times more. One type without ``pairwise``.
    unary_features : list of str, default=None
        Names of the proposal features to use (None: all; ``["heat"]``: the FCN
        score alone). Proposals without features provide ``"heat"``.
    min_deformation : float or None, default=0.001
        Lower bound on the quadratic deformation weights (convex
        deformation), per squared decimetre.
    min_heat_weight : float or None, default=0.2
        Lower bound on each part's weight of the ``"heat"`` feature (the match
        probabilities get weights >= 0): without it the hinge drives the heat
        weight of often-missed parts to 0. None: unbounded unary weights.
    max_cccp_iter : int, default=5
        Maximum CCCP rounds; CCCP stops earlier when its objective decreases
        by less than 0.1 %.
    max_iter : int, default=None
        Iteration limit of the inner learner per CCCP round; None keeps the
        learner's own.
    tol : float, default=None
        Relative duality gap at which each CCCP round's solve stops; None:
        0.01 for a named learner, the instance's own ``tol`` otherwise.
    warm_start : bool, default=False
        Start CCCP from the previous fit's weights when refitting on features
        of the same names (e.g. after a joint-training round).
    max_samples : int or None, default=300
        Learn from at most this many images, drawn without replacement by
        ``random_state`` (:meth:`training_subsets`); the cost grows linearly
        with them. None: all images.
    inference : {"auto", "matrix", "grid"}, default="auto"
        DP message method (see :func:`~structpose.inference.tree_max_sum`).
    mbr_temperature : float or None, default=0.01
        Temperature (score units) of the per-part posterior; each part takes
        the candidate with the most posterior mass within ``mbr_radius``, the
        minimum-Bayes-risk decision for a per-joint hit
        (:func:`~structpose.inference.mbr_candidates`). None: the MAP
        configuration, and no soft output.
    mbr_radius : float, default=2.0
        Hit radius of that decision, in grid steps (within each candidate grid).
    refine : bool, default=True
        Move each predicted joint between the grid points, to the vertex of
        the parabola through the chosen candidate's score and its neighbours'
        (:func:`~structpose.inference.subgrid_offsets`).
    camera : DepthCamera, default=None
        Intrinsics of the images; None: :data:`~structpose.camera.KINECT_V2_HALF`.
    n_jobs : int, default=None
        Parallel oracle calls (joblib).
    random_state : int, RandomState instance or None, default=None
        The subset of ``max_samples`` images, the type offsets' k-means and the
        learner's sample orders.
    verbose : int, default=0

    Attributes
    ----------
    model_ : PictorialStructure
        The bound structured model.
    learner_ : LatentSSVM
        The fitted CCCP learner; ``learner_.rounds_`` holds each round's
        certified relative duality gap.
    coef_ : ndarray of shape (size_joint_feature,)
        The weights, of the length of ``model_.size_joint_feature``.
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
        Images learned from (at most ``max_samples``).
    """

    _parameter_constraints = {
        "skeleton": [InstanceOf(Skeleton)],
        "learner": [Options(*LEARNERS), InstanceOf(BaseSSVM, name="a BaseSSVM instance")],
        "C": [Interval(numbers.Real, 0, None, closed="neither")],
        "loss": [Options("distance", "hamming", "binarised_mse")],
        "tau": [Interval(numbers.Real, 0, None, closed="neither")],
        "loss_scale": [Interval(numbers.Real, 0, None, closed="neither")],
        "loss_dims": [Options(2, 3)],
        "latent_radius": [Interval(numbers.Real, 0, None)],
        "pairwise": ["boolean"],
        "n_types": [Interval(numbers.Integral, 1, None)],
        "unary_features": [None, InstanceOf(list, tuple, name="a list of feature names")],
        "min_deformation": [Interval(numbers.Real, 0, None), None],
        "min_heat_weight": [Interval(numbers.Real, 0, None), None],
        "max_cccp_iter": [Interval(numbers.Integral, 1, None)],
        "max_iter": [Interval(numbers.Integral, 1, None), None],
        "tol": [Interval(numbers.Real, 0, None), None],
        "warm_start": ["boolean"],
        "max_samples": [Interval(numbers.Integral, 1, None), None],
        "inference": [Options("auto", "matrix", "grid")],
        "mbr_temperature": [Interval(numbers.Real, 0, None, closed="neither"), None],
        "mbr_radius": [Interval(numbers.Real, 0, None, closed="neither")],
        "refine": ["boolean"],
        "camera": [None, InstanceOf(DepthCamera)],
        "n_jobs": N_JOBS,
        "random_state": RANDOM_STATE,
        "verbose": VERBOSE,
    }

    # read only by prediction: checked again there, since they are set on fitted models
    _decoding_params = ("mbr_temperature", "mbr_radius", "refine")

    def __init__(self, skeleton=K2HGD, *, learner="dual_cd", C=0.01, loss="distance", tau=0.2,
                 loss_scale=0.1, loss_dims=2, latent_radius=0.02, pairwise=True, n_types=4,
                 unary_features=None, min_deformation=0.001, min_heat_weight=0.2,
                 max_cccp_iter=5, max_iter=None, tol=None, warm_start=False, max_samples=300,
                 inference="auto", mbr_temperature=0.01, mbr_radius=2.0, refine=True,
                 camera=None, n_jobs=None, random_state=None, verbose=0):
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
        self.inference = inference
        self.mbr_temperature = mbr_temperature
        self.mbr_radius = mbr_radius
        self.refine = refine
        self.camera = camera
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.verbose = verbose

    # -- validation ---------------------------------------------------------------
    def check_params(self):
        """Validate every parameter (no data, no training); returns self."""
        validate_params(self)
        if self.n_types > 1 and self.pairwise and self.loss == "binarised_mse":
            raise ValueError(f"loss='binarised_mse' needs n_types=1 (mixture types need a "
                             f"decomposable loss, 'distance' or 'hamming'); got "
                             f"n_types={self.n_types}")
        if self.unary_features is not None:
            if not all(isinstance(f, str) for f in self.unary_features):
                raise TypeError(f"unary_features must be a list of feature names, e.g. "
                                f"['heat'], got {self.unary_features!r}")
            if not len(self.unary_features):
                raise ValueError("unary_features must name at least one feature")
        self._make_learner(PictorialStructure(self.skeleton))._check_params()
        if self.max_samples is not None:
            self.check_data(self.max_samples)
        return self

    def check_data(self, n_samples, image_shape=None):
        """Raise before training when ``n_samples`` images of ``image_shape`` cannot be fitted.

        The camera must describe the images (not checked when
        ``image_shape`` is None), and the type offsets' k-means needs at least
        ``n_types`` of the images learned from.
        """
        if image_shape is not None:
            self.resolve_camera(image_shape)
        learned = n_samples if self.max_samples is None else min(n_samples, self.max_samples)
        if self.pairwise and self.n_types > learned:
            raise ValueError(f"n_types={self.n_types} types per part need at least as many "
                             f"training images, but the stage learns from {learned} "
                             f"(max_samples={self.max_samples}, {n_samples} given)")

    def resolve_camera(self, image_shape):
        """The camera in use, after checking that it describes ``(height, width)`` images.

        Returns
        -------
        camera : DepthCamera
            ``camera``, or :data:`~structpose.camera.KINECT_V2_HALF` when None.
        """
        return camera_for(self.camera, image_shape)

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
        :mod:`structpose.joint_training`): the imputed configuration (the best-scoring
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
        camera = self.resolve_camera(proposals.depth.shape[1:])
        Z = self._observed(proposals, joints, self.depth_offset_, camera) - self.anchors_
        return X, self.model_.batch_latent(X, Z, self.coef_)

    def _model_inputs(self, proposals, anchors):
        features, names = self._features(proposals)
        camera = self.resolve_camera(proposals.depth.shape[1:])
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
        """The rows :meth:`fit` learns from when given ``n_samples`` images.

        Returns
        -------
        subsets : list of one sorted int ndarray
            ``max_samples`` rows drawn without replacement by ``random_state``,
            or all of them (``structpose.datasets.base.training_subset``).
            A list, like an ensemble's draws.
        """
        check_positive(n_samples, "n_samples", integer=True)
        return [training_subset(n_samples, self.max_samples, self.random_state)]

    # -- estimator API --------------------------------------------------------------
    def fit(self, proposals, joints):
        """Learn the unary and deformation weights.

        Parameters
        ----------
        proposals : Proposals
            Candidates (with unary features, e.g. from ``PartAppearance``).
        joints : array-like of shape (n_samples, n_parts, 3)
            True ``(u, v, depth)`` joints: pixels and metres.

        Returns
        -------
        self
        """
        self.check_params()
        proposals = check_proposals(proposals)
        joints = check_joints(joints, self.skeleton.n_joints, "joints")
        check_consistent_samples(proposals=proposals, joints=joints)
        check_joints_against_images(joints, proposals.depth, "joints", X_name="proposals.depth")
        if proposals.n_parts != self.skeleton.n_joints:
            raise ValueError(f"proposals have {proposals.n_parts} parts, the skeleton "
                             f"{self.skeleton.n_joints}")
        self.check_data(len(proposals), proposals.depth.shape[1:])
        camera = self.resolve_camera(proposals.depth.shape[1:])
        rows = self.training_subsets(len(proposals))[0]
        proposals, joints = proposals[rows], joints[rows]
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
        if (self.warm_start and hasattr(self, "coef_") and self.feature_names_ == feature_names
                and self.model_.n_types == model.n_types and self.coef_.shape[0] > 0):
            init = self.coef_
        learner = LatentSSVM(self._make_learner(model), max_cccp_iter=self.max_cccp_iter,
                             verbose=self.verbose).fit(X, Z - anchors, init=init)
        # assigned only now: a failed fit leaves a fitted estimator as it was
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
        validate_params(self, self._decoding_params)
        proposals = check_proposals(proposals)
        X, names = self._model_inputs(proposals, self.anchors_)
        if names != self.feature_names_:
            raise ValueError(f"proposals carry features {names}, the model was fitted on "
                             f"{self.feature_names_}")
        return proposals, self.model_.check_X(X)

    def predict_max_marginals(self, proposals):
        """Max-marginals: the best score of any configuration with part ``k`` on candidate ``i``.

        Parameters
        ----------
        proposals : Proposals

        Returns
        -------
        max_marginals : ndarray of shape (n_samples, n_parts, n_candidates)
            Score units; ``-inf`` marks unavailable candidates.
        """
        proposals, X = self._inference_inputs(proposals)
        return self.model_.batch_max_marginals(X, self.coef_)[1]

    @available_if(lambda self: self.mbr_temperature is not None)
    def predict_part_log_proba(self, proposals):
        """The soft output: each part's log-posterior over its candidates.

        ``log p_k(i) = m_k(i) / T - log sum_j exp(m_k(j) / T)`` with ``m`` the
        max-marginals (:meth:`predict_max_marginals`) and ``T`` the
        ``mbr_temperature``: the distribution under which the per-part
        decision maximises the expected hit count, and what an ensemble averages.

        Parameters
        ----------
        proposals : Proposals

        Returns
        -------
        log_proba : ndarray of shape (n_samples, n_parts, n_candidates)
            Per part, ``logsumexp`` over the candidates is 0; ``-inf`` marks
            unavailable candidates.

        Only with ``mbr_temperature`` set: the MAP decoding
        (``mbr_temperature=None``) defines no posterior, and the method is then
        absent (``hasattr`` is False), as ``predict_proba`` is for scikit-learn
        classifiers without probabilities.
        """
        return self._log_proba(self.predict_max_marginals(proposals))

    def _log_proba(self, max_marginals):
        z = max_marginals / self.mbr_temperature
        with np.errstate(invalid="ignore"):
            return z - logsumexp(z, axis=2, keepdims=True)

    def decode(self, proposals, log_proba):
        """Joints from per-part posteriors over the candidates.

        Each part takes the candidate with the most posterior mass within
        ``mbr_radius`` grid steps (:func:`~structpose.inference.mbr_candidates`),
        moved between the grid points by ``refine``; its depth is the
        candidate's surface depth plus ``depth_offset_``.

        Parameters
        ----------
        proposals : Proposals
        log_proba : ndarray of shape (n_samples, n_parts, n_candidates)
            Log-posteriors, e.g. :meth:`predict_part_log_proba`'s or an
            ensemble's pooled ones.

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)``: pixels and metres.
        """
        proposals, X = self._inference_inputs(proposals)
        log_proba = np.asarray(log_proba, dtype=np.float64)
        if log_proba.shape != proposals.shape:
            raise ValueError(f"log_proba must have shape {proposals.shape} (the proposals'), "
                             f"got {log_proba.shape}")
        configs = mbr_candidates(log_proba, grid_shape=proposals.grid_shape, temperature=1.0,
                                 radius=self.mbr_radius)
        return self._joints(proposals, configs, log_proba)

    def predict_configurations(self, proposals):
        """Candidate index every part is predicted on, int ndarray of shape (n_samples, n_parts).

        The MAP configuration when ``mbr_temperature`` is None, else each
        part's minimum-Bayes-risk candidate (see ``mbr_temperature``).
        """
        return self._decide(*self._inference_inputs(proposals))[0]

    def _decide(self, proposals, X):
        """Decoded candidate indices ``(n, K)`` and the scores to refine them on (or None)."""
        if self.mbr_temperature is None:
            if not self.refine:
                configs = self.model_.batch_inference(X, self.coef_)
                return self.model_.candidate_indices(X, configs), None
            configs, max_marginals = self.model_.batch_max_marginals(X, self.coef_)
            return self.model_.candidate_indices(X, configs), max_marginals
        log_proba = self._log_proba(self.model_.batch_max_marginals(X, self.coef_)[1])
        configs = mbr_candidates(log_proba, grid_shape=proposals.grid_shape, temperature=1.0,
                                 radius=self.mbr_radius)
        return configs, log_proba

    def _joints(self, proposals, configs, scores):
        """The joints of candidate indices ``configs``, refined on ``scores`` when ``refine``."""
        chosen = np.take_along_axis(proposals.positions, configs[..., None, None], axis=2)[:, :, 0]
        if self.refine:
            window, cells = proposals.window, proposals.window ** 2
            grid, cell = np.divmod(configs.reshape(-1), cells)
            i, j = np.divmod(cell, window)
            # each chosen candidate is refined within its own grid
            grids = scores.reshape(-1, proposals.n_grids, window, window)
            offsets = subgrid_offsets(grids[np.arange(len(grid)), grid], i, j)
            chosen[..., :2] += proposals.spacing * offsets.reshape(configs.shape + (2,))
        chosen[..., 2] += self.depth_offset_
        return chosen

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
        return self._joints(proposals, *self._decide(proposals, X))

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
        if self.model_.n_types > 1:
            raise ValueError("predict_dense needs a model with one type per part (n_types=1)")
        if self.feature_names_ != ["heat"]:
            raise ValueError("predict_dense needs a model fitted with unary_features=['heat'], "
                             f"this one uses {self.feature_names_}")
        if proposals.heatmaps is None:
            raise ValueError("proposals carry no heat maps; use PartProposer(keep_heatmaps=True)")
        check_positive(depth_step, "depth_step")
        camera = self.resolve_camera(proposals.depth.shape[1:])
        maps = np.asarray(proposals.heatmaps, dtype=np.float64)
        n, k, h, w = maps.shape
        stride, offset = proposals.heatmap_grid.stride, proposals.heatmap_grid.offset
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

    def score(self, proposals, joints):
        """Mean PDJ over the paper's thresholds (0.05, 0.10, 0.15, 0.20)."""
        return average_pdj_score(joints, self.predict(proposals), thresholds=PAPER_THRESHOLDS,
                                 skeleton=self.skeleton)
