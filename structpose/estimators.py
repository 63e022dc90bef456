"""The end-to-end estimators: :class:`PictorialStructureSVM` and :class:`StructPose`.

``PictorialStructureSVM`` is the structured stage on :class:`~structpose.proposals.Proposals`;
``StructPose`` composes the three stages (FCN proposals, appearance unaries,
structured SVM) into one estimator on depth images.

The structured model's coordinate frame
---------------------------------------
Candidates arrive as ``(u, v, depth)``: pixels and metres. One set of
deformation weights must serve people near and far from the camera, so the
structured model works in a metric frame: with ``z_ref`` the person's depth
(median of the parts' heat-map peak depths) and the camera's intrinsics,
``x = (u - cx) z_ref / fx``, ``y = (v - cy) z_ref / fy`` and ``z = depth``,
all in decimetres (:data:`MODEL_UNIT`) so that the QP sees features of order
one. The per-image lateral scale is one number, so each part's 17x17 candidate
window stays a regular grid (the inference engine's distance-transform path
applies) and ``z`` stays exact.

Candidates carry the depth of the *surface* seen at their pixel, labels the
depth of the joint *centre* behind it. ``fit`` learns a per-part
``depth_offset_`` (median of joint minus surface depth at the true joint pixel)
that is subtracted from the true joints before the latent imputation and added
back to predicted depths.
"""

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.utils.validation import check_is_fitted

from .appearance import PartAppearance
from .camera import KINECT_V2_HALF, DepthCamera
from .inference import dense_max_sum
from .learners import FrankWolfeSSVM, NSlackSSVM, OneSlackSSVM, SubgradientSSVM
from .learners.base import BaseSSVM
from .learners.latent import LatentSSVM
from .metrics import PAPER_THRESHOLDS, average_pdj_score
from .models import PictorialStructure
from .proposals import PartProposer, check_proposals, read_depth, subgrid_offsets
from .skeleton import K2HGD, Skeleton
from .utils.validation import (check_consistent_samples, check_depth_images, check_joints,
                               check_positive)

__all__ = ["PictorialStructureSVM", "StructPose", "MODEL_UNIT", "LEARNERS"]

MODEL_UNIT = 0.1
"""Metres per unit of the structured model's coordinate frame (decimetres)."""

LEARNERS = {"one_slack": OneSlackSSVM, "n_slack": NSlackSSVM,
            "frank_wolfe": FrankWolfeSSVM, "subgradient": SubgradientSSVM}
"""Names accepted by ``PictorialStructureSVM(learner=...)``."""


def _person_depth(proposals):
    """(n_samples,) reference depth of each image: median of the parts' peak depths, metres."""
    return np.median(proposals.peaks[..., 2], axis=1)


def _to_model_frame(uvz, person_depth, camera):
    """Map ``(u, v, depth)`` of shape (N, ...) to the model frame (see module docstring)."""
    shape = (-1,) + (1,) * (uvz.ndim - 2)
    z_ref = person_depth.reshape(shape)
    out = np.empty(uvz.shape)
    out[..., 0] = (uvz[..., 0] - camera.cx) * z_ref / camera.fx
    out[..., 1] = (uvz[..., 1] - camera.cy) * z_ref / camera.fy
    out[..., 2] = uvz[..., 2]
    return out / MODEL_UNIT


class PictorialStructureSVM(BaseEstimator):
    """Tree pictorial structures over part proposals, learned by a latent structural SVM.

    The score of a configuration (one candidate per part) is the sum of the
    unary terms ``w_k . features[k, i]`` and, per skeleton edge, the 3-D
    quadratic deformation ``-w_e . [dx, dx^2, dy, dy^2, dz, dz^2]`` of the child
    relative to its parent (model frame: see :mod:`structpose.estimators`).
    Prediction is exact max-sum dynamic programming on the tree.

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
    learner : {"one_slack", "n_slack", "frank_wolfe", "subgradient"} or BaseSSVM, default="one_slack"
        The convex solver inside CCCP (all share one objective; how fast
        they converge depends on ``C``, see below). On 300 synthetic images
        at C = 0.01, 20 Frank-Wolfe passes (about 40 s) reached a relative
        duality gap of 3 %, while 100 1-slack rounds (40 s) found no point
        below the starting objective (gap 30 %); the demo uses Frank-Wolfe.
        An instance is cloned, its ``model`` replaced, and ``C``/``max_iter``/
        ``tol``/``n_jobs``/``random_state``/``verbose`` of this estimator are
        *not* applied to it.
    C : float, default=0.01
        Regularisation: the objective is ``0.5 ||w||^2 + C sum_i xi_i``. The
        joint-feature differences of 289-candidate proposals have norms of
        about 20 against losses <= 1, so C = 1 is close to a hard margin: at
        C = 1, 20 Frank-Wolfe passes on 300 images found no point below the
        starting point's objective (relative duality gap 97 %), while at
        C = 0.01 10 passes left a gap of about 10 %. Validation average PDJ
        (hard synthetic images): 50.3 at C = 0.01 against 48.8 at C = 0.1 and
        1 (``min_heat_weight=0.1``); 50.7 at C = 0.01 against 50.2 at 0.02
        (``min_heat_weight=0.2``).
    qp_solver : str, default="osqp"
        QP backend of the cutting-plane learners (ignored by the others).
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
    latent_radius : float, default=0.05
        Radius around each true joint (metres, model frame, depth-offset
        corrected) within which a candidate may stand for it.
    pairwise : bool, default=True
        ``False`` drops the deformation terms: each part then takes its best
        unary candidate (the paper's "FCN + MatchNet" ablation).
    unary_features : sequence of str, default=None
        Names of the proposal features to use (``None``: all; ``["heat"]`` uses
        the FCN score alone). Proposals without features provide ``"heat"``.
    min_deformation : float or None, default=0.001
        Lower bound on the quadratic deformation weights (convex deformation),
        per squared decimetre. Measured on a validation set of hard synthetic
        images, 0.01 was stronger than the pose variety supports (most edges
        sat at the bound; PDJ 21.1 / 42.3 / 51.2 / 58.2 against 24.6 / 44.6 /
        54.6 / 60.6 with 0.001).
    min_heat_weight : float or None, default=0.2
        Lower bound on each part's weight of the ``"heat"`` feature; the other
        unary features (match probabilities) get weights >= 0. Unary features
        are evidence for the part, so their weights should not be negative;
        without a positive floor on the FCN score, the hinge loss drives the
        heat weight of the parts the FCN often misses (wrists, hands) to about
        0 and even below, and the part then takes an arbitrary candidate
        (measured: one of 19 parts at -0.018 after 10 Frank-Wolfe passes).
        The floor also keeps some of the FCN's robustness to gross errors,
        which the learned match weights trade for precision (at C = 0.01,
        validation PDJ@0.20 of 64.8, 66.1 and 66.3 with floors 0, 0.2 and 0.4;
        average 50.1, 50.7, 49.8). None: unbounded unary weights.
    max_cccp_iter : int, default=5
    max_iter : int, default=None
        Iterations of the inner learner per CCCP round; ``None`` keeps the
        learner's own default (1000 for the cutting-plane learners, 200 passes
        for Frank-Wolfe and subgradient).
    tol : float, default=1e-3
        Tolerance of the inner learner.
    inference : {"auto", "matrix", "grid"}, default="auto"
        DP message method (see :func:`~structpose.inference.tree_max_sum`).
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
    verbose : int, default=0

    Attributes
    ----------
    model_ : PictorialStructure
        The bound structured model.
    learner_ : LatentSSVM
        The fitted CCCP learner (``cccp_objective_``, ``latent_``, history).
    coef_ : ndarray of shape (n_parts * n_features + (n_parts - 1) * 6,)
    unary_coef_ : ndarray of shape (n_parts, n_features)
    deformation_ : ndarray of shape (n_parts - 1, 6)
        In ``skeleton.edges`` order, model-frame (decimetre) units.
    depth_offset_ : ndarray of shape (n_parts,)
        Joint-centre minus surface depth, metres.
    anchors_ : ndarray of shape (n_parts, 3)
        Mean position of each part relative to the root in the model frame;
        subtracted from every candidate, so deformations are measured from
        the mean pose.
    feature_names_ : list of str
    """

    def __init__(self, skeleton=K2HGD, *, learner="one_slack", C=0.01, qp_solver="osqp",
                 loss="distance", tau=0.2, loss_scale=0.1, loss_dims=2, latent_radius=0.05,
                 pairwise=True,
                 unary_features=None, min_deformation=0.001, min_heat_weight=0.2,
                 max_cccp_iter=5, max_iter=None,
                 tol=1e-3, inference="auto", refine=True, camera=None, n_jobs=None,
                 random_state=None, verbose=0):
        self.skeleton = skeleton
        self.learner = learner
        self.C = C
        self.qp_solver = qp_solver
        self.loss = loss
        self.tau = tau
        self.loss_scale = loss_scale
        self.loss_dims = loss_dims
        self.latent_radius = latent_radius
        self.pairwise = pairwise
        self.unary_features = unary_features
        self.min_deformation = min_deformation
        self.min_heat_weight = min_heat_weight
        self.max_cccp_iter = max_cccp_iter
        self.max_iter = max_iter
        self.tol = tol
        self.inference = inference
        self.refine = refine
        self.camera = camera
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.verbose = verbose

    # -- helpers ------------------------------------------------------------------
    def _camera(self, proposals):
        """The camera of ``proposals``' images (checked against their size)."""
        camera = KINECT_V2_HALF if self.camera is None else self.camera
        if not isinstance(camera, DepthCamera):
            raise TypeError(f"camera must be a DepthCamera, got {type(camera).__name__}")
        if proposals.depth.shape[1:] != camera.image_shape:
            raise ValueError(
                f"the images are {proposals.depth.shape[1:]} (height, width) but the camera is "
                f"{camera.image_shape}; pass camera=DepthCamera(...) for this image size")
        return camera

    def _features(self, proposals):
        """Selected unary features (N, K, n, d) and their names."""
        if proposals.features is None:
            features, names = proposals.heat[..., None], ["heat"]
        else:
            features, names = proposals.features, list(proposals.feature_names)
        if self.unary_features is None:
            return features, names
        wanted = [str(f) for f in self.unary_features]
        missing = [f for f in wanted if f not in names]
        if missing or not wanted:
            raise ValueError(f"unary_features {wanted} must name features of the proposals "
                             f"({names}); missing {missing}")
        return features[..., [names.index(f) for f in wanted]], wanted

    def _model_inputs(self, proposals):
        features, names = self._features(proposals)
        positions = _to_model_frame(proposals.positions, _person_depth(proposals),
                                    self._camera(proposals))
        return (positions - self.anchors_[:, None, :], features), names

    def _min_unary(self):
        """Per-feature lower bounds of the unary weights (see ``min_heat_weight``)."""
        if self.min_heat_weight is None:
            return None
        check_positive(self.min_heat_weight, "min_heat_weight", allow_zero=True)
        return np.array([self.min_heat_weight if name == "heat" else 0.0
                         for name in self.feature_names_])

    def _make_learner(self, model):
        if isinstance(self.learner, BaseSSVM):
            return clone(self.learner).set_params(model=model)
        if self.learner not in LEARNERS:
            raise ValueError(f"learner must be one of {sorted(LEARNERS)} or a BaseSSVM "
                             f"instance, got {self.learner!r}")
        params = dict(C=self.C, tol=self.tol, n_jobs=self.n_jobs,
                      random_state=self.random_state, verbose=max(self.verbose - 1, 0))
        if self.max_iter is not None:
            params["max_iter"] = self.max_iter
        if self.learner in ("one_slack", "n_slack"):
            params["qp_solver"] = self.qp_solver
        return LEARNERS[self.learner](model, **params)

    def _check_params(self):
        if not isinstance(self.skeleton, Skeleton):
            raise TypeError(f"skeleton must be a Skeleton, got {type(self.skeleton).__name__}")
        check_positive(self.C, "C")
        check_positive(self.loss_scale, "loss_scale")
        check_positive(self.latent_radius, "latent_radius", allow_zero=True)
        check_positive(self.max_cccp_iter, "max_cccp_iter", integer=True)
        for name in ("pairwise", "refine"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")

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
        self._check_params()
        proposals = check_proposals(proposals)
        joints = check_joints(joints, self.skeleton.n_joints, "joints")
        check_consistent_samples(proposals=proposals, joints=joints)
        if proposals.n_parts != self.skeleton.n_joints:
            raise ValueError(f"proposals have {proposals.n_parts} parts, the skeleton "
                             f"{self.skeleton.n_joints}")
        person = _person_depth(proposals)
        surface = read_depth(proposals.depth, joints[..., :2], person)
        self.depth_offset_ = np.median(joints[..., 2] - surface, axis=0)
        corrected = joints.copy()
        corrected[..., 2] -= self.depth_offset_
        Z = _to_model_frame(corrected, person, self._camera(proposals))
        # Per-part anchors make every edge's offset zero-mean, so that the
        # deformation weights stay small (the regulariser would otherwise
        # pay for encoding the mean limb offsets in the linear terms).
        root = self.skeleton.root
        self.anchors_ = np.mean(Z - Z[:, root:root + 1], axis=0)
        Z = Z - self.anchors_
        X, self.feature_names_ = self._model_inputs(proposals)

        model = PictorialStructure(
            self.skeleton, loss=self.loss, tau=self.tau, scale=self.loss_scale / MODEL_UNIT,
            loss_dims=self.loss_dims,
            min_deformation=self.min_deformation if self.pairwise else None,
            min_unary=self._min_unary(),
            latent_radius=self.latent_radius / MODEL_UNIT, pairwise=self.pairwise,
            method=self.inference)
        self.learner_ = LatentSSVM(self._make_learner(model), max_cccp_iter=self.max_cccp_iter,
                                   verbose=self.verbose).fit(X, Z)
        self.model_ = self.learner_.model_
        self.coef_ = self.learner_.coef_
        self.unary_coef_, self.deformation_ = (a.copy() for a in
                                               self.model_.split_weights(self.coef_))
        return self

    def _inference_inputs(self, proposals):
        """Validated model inputs of fitted-compatible proposals."""
        check_is_fitted(self, "coef_")
        proposals = check_proposals(proposals)
        X, names = self._model_inputs(proposals)
        if names != self.feature_names_:
            raise ValueError(f"proposals carry features {names}, the model was fitted on "
                             f"{self.feature_names_}")
        return proposals, self.model_.check_X(X)

    def predict_configurations(self, proposals):
        """Best candidate index of every part, int ndarray of shape (n_samples, n_parts)."""
        _, X = self._inference_inputs(proposals)
        return self.model_.batch_inference(X, self.coef_)

    def predict(self, proposals):
        """Joint positions.

        Parameters
        ----------
        proposals : Proposals

        Returns
        -------
        joints : ndarray of shape (n_samples, n_parts, 3)
            ``(u, v, depth)``: the chosen candidates' pixels (moved between
            grid points when ``refine``), and their surface depth plus
            ``depth_offset_`` (metres).
        """
        proposals, X = self._inference_inputs(proposals)
        if self.refine:
            configs, max_marginals = self.model_.batch_max_marginals(X, self.coef_)
        else:
            configs = self.model_.batch_inference(X, self.coef_)
        chosen = np.take_along_axis(proposals.positions, configs[..., None, None], axis=2)[:, :, 0]
        if self.refine:
            window = proposals.window
            i, j = np.divmod(configs.reshape(-1), window)
            offsets = subgrid_offsets(max_marginals.reshape(-1, window, window), i, j)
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
        if self.feature_names_ != ["heat"]:
            raise ValueError("predict_dense needs a model fitted with unary_features=['heat'], "
                             f"this one uses {self.feature_names_}")
        if proposals.heatmaps is None:
            raise ValueError("proposals carry no heat maps; use PartProposer(keep_heatmaps=True)")
        check_positive(depth_step, "depth_step")
        camera = self._camera(proposals)
        maps = np.asarray(proposals.heatmaps, dtype=np.float64)
        n, k, h, w = maps.shape
        stride, offset = proposals.heatmap_stride, proposals.heatmap_offset
        rows, cols = np.mgrid[0:h, 0:w]
        cell_uv = np.stack([offset + stride * cols, offset + stride * rows], axis=-1)
        person = _person_depth(proposals)
        cell_depth = read_depth(proposals.depth, np.broadcast_to(cell_uv, (n, h, w, 2)), person)
        unary = maps * self.unary_coef_[None, :, 0, None, None]
        joints = np.empty((n, k, 3))
        for i in range(n):
            # One call per image: the metric pitch of the cells depends on the person's depth.
            scale = person[i] / MODEL_UNIT
            cells, _ = dense_max_sum(
                unary[i:i + 1], cell_depth[i:i + 1] / MODEL_UNIT, self.deformation_,
                self.skeleton, cell_size=(stride * scale / camera.fx, stride * scale / camera.fy),
                origin=((offset - camera.cx) * scale / camera.fx,
                        (offset - camera.cy) * scale / camera.fy),
                depth_step=depth_step / MODEL_UNIT)
            r, c = cells[0, :, 0], cells[0, :, 1]
            joints[i, :, 0] = offset + stride * c
            joints[i, :, 1] = offset + stride * r
            joints[i, :, 2] = cell_depth[i, r, c] + self.depth_offset_
        return joints

    def score(self, proposals, joints):
        """Mean PDJ over the paper's thresholds (0.05, 0.10, 0.15, 0.20)."""
        return average_pdj_score(joints, self.predict(proposals), thresholds=PAPER_THRESHOLDS,
                                 skeleton=self.skeleton)


class StructPose(BaseEstimator):
    """The whole method in one estimator: depth images in, joints out.

    ``fit(X, y)`` follows the paper's Algorithm 1 on CPU or GPU: train the
    FCN part proposer, turn its heat maps into proposals, train the two-tower
    appearance network on them, then learn the structured SVM on the
    appearance features. With ``n_rounds > 1`` the stages are cascaded
    through inference: each further round re-centres every part's candidate
    window on the previous round's structured estimate (so the DP result
    feeds the next round's proposals) and learns a new structured SVM on
    them; prediction runs the same cascade.

    Parameters
    ----------
    proposer : PartProposer, default=None
        First stage (cloned); ``None``: ``PartProposer(random_state=random_state)``.
    appearance : PartAppearance, default=None
        Second stage (cloned); ``None``: ``PartAppearance(random_state=random_state)``.
    skeleton : Skeleton, default=K2HGD
        The parts; a given ``proposer`` must use the same skeleton.
    C, learner, qp_solver, loss, tau, loss_dims, min_deformation, min_heat_weight, \
    max_cccp_iter, max_iter, pairwise, inference, refine, camera
        Parameters of the structured stage, see :class:`PictorialStructureSVM`.
    n_rounds : int, default=1
        Rounds of the cascade (see above).
    n_jobs : int, default=None
    random_state : int, RandomState instance or None, default=None
        Seeds the stages created by default.
    verbose : int, default=0

    Attributes
    ----------
    proposer_ : PartProposer
    appearance_ : PartAppearance
    structures_ : list of PictorialStructureSVM
        One structured model per round.
    image_shape_ : tuple of int
        ``(height, width)`` of the training images; ``predict`` requires it.
    """

    def __init__(self, proposer=None, appearance=None, *, skeleton=K2HGD, C=0.01,
                 learner="one_slack", qp_solver="osqp", loss="distance", tau=0.2, loss_dims=2,
                 min_deformation=0.001, min_heat_weight=0.2, max_cccp_iter=5, max_iter=None,
                 pairwise=True, inference="auto", refine=True, camera=None, n_rounds=1,
                 n_jobs=None, random_state=None, verbose=0):
        self.proposer = proposer
        self.appearance = appearance
        self.skeleton = skeleton
        self.C = C
        self.learner = learner
        self.qp_solver = qp_solver
        self.loss = loss
        self.tau = tau
        self.loss_dims = loss_dims
        self.min_deformation = min_deformation
        self.min_heat_weight = min_heat_weight
        self.max_cccp_iter = max_cccp_iter
        self.max_iter = max_iter
        self.pairwise = pairwise
        self.inference = inference
        self.refine = refine
        self.camera = camera
        self.n_rounds = n_rounds
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.verbose = verbose

    def _proposer(self):
        if self.proposer is None:
            return PartProposer(self.skeleton, random_state=self.random_state,
                                verbose=self.verbose)
        if self.proposer.skeleton != self.skeleton:
            raise ValueError(f"proposer.skeleton ({self.proposer.skeleton!r}) differs from "
                             f"skeleton ({self.skeleton!r})")
        return clone(self.proposer)

    def _appearance(self):
        if self.appearance is None:
            return PartAppearance(random_state=self.random_state, verbose=self.verbose)
        return clone(self.appearance)

    def _structure(self):
        return PictorialStructureSVM(
            self.skeleton, C=self.C, learner=self.learner, qp_solver=self.qp_solver, loss=self.loss,
            tau=self.tau, loss_dims=self.loss_dims, min_deformation=self.min_deformation,
            min_heat_weight=self.min_heat_weight, max_cccp_iter=self.max_cccp_iter,
            max_iter=self.max_iter, pairwise=self.pairwise, inference=self.inference,
            refine=self.refine, camera=self.camera,
            n_jobs=self.n_jobs, random_state=self.random_state, verbose=self.verbose)

    def _check_X(self, X):
        X = check_depth_images(X, "X")
        if hasattr(self, "image_shape_") and X.shape[1:] != self.image_shape_:
            raise ValueError(f"X has images of shape {X.shape[1:]}, the model was trained on "
                             f"{self.image_shape_}; resize them (and their camera) first")
        return X

    def fit(self, X, y):
        """Train all stages.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width)
            Depth images, metres (0 = no reading).
        y : array-like of shape (n_samples, n_parts, 3)
            ``(u, v, depth)`` joints: pixels and metres.

        Returns
        -------
        self
        """
        check_positive(self.n_rounds, "n_rounds", integer=True)
        self.__dict__.pop("image_shape_", None)  # a refit accepts any image size
        X = self._check_X(X)
        check_consistent_samples(X=X, y=y)
        y = check_joints(y, self.skeleton.n_joints, "y")
        self.proposer_ = self._proposer().fit(X, y)
        proposals = self.proposer_.transform(X)
        self.appearance_ = self._appearance().fit(proposals, y)
        self.structures_ = []
        for _ in range(self.n_rounds):
            if self.structures_:
                proposals = self.proposer_.transform(X, centres=self.structures_[-1].predict(
                    features))
            features = self.appearance_.transform(proposals)
            self.structures_.append(self._structure().fit(features, y))
        self.image_shape_ = X.shape[1:]
        return self

    def predict(self, X):
        """Joints of each image, ndarray of shape (n_samples, n_parts, 3): pixels and metres."""
        check_is_fitted(self, "structures_")
        X = self._check_X(X)
        proposals = self.proposer_.transform(X)
        for r, structure in enumerate(self.structures_):
            if r:
                proposals = self.proposer_.transform(X, centres=joints)
            joints = structure.predict(self.appearance_.transform(proposals))
        return joints

    def score(self, X, y):
        """Mean PDJ over the paper's thresholds (0.05, 0.10, 0.15, 0.20)."""
        return average_pdj_score(y, self.predict(X), thresholds=PAPER_THRESHOLDS,
                                 skeleton=self.skeleton)
