"""Several people per depth image, found one at a time by explaining away.

:class:`MultiPersonPose` turns a single-person pose estimator into one for
scenes with zero to ``max_people`` people. It needs no multi-person training:
the estimator learns from single-person images, and the search over people
is done at prediction time, in rounds:

1. the estimator predicts one skeleton on the image, with its per-joint
   confidences (the FCN's heat at each predicted joint);
2. a skeleton whose mean confidence is below ``min_score`` ends the frame
   (nobody is left: an empty frame gets no skeleton);
3. otherwise it is kept, unless it repeats a kept one (non-maximum
   suppression in 3-D: at least ``nms_overlap`` of its joints within
   ``nms_distance`` of the same joints of a kept skeleton);
4. either way the pixels it explains (:func:`body_mask`: those whose 3-D
   point lies within ``body_radius`` of one of its bones) are erased to "no
   reading", so the next round sees the other people.

A frame ends after ``max_people`` kept skeletons or ``max_people + 1``
rounds (one spare for a suppressed repeat). With ``refine``, each person of a
frame with several is then predicted once more with all the others erased.
The skeletons are returned highest score first.
"""

import numbers

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.utils.validation import check_is_fitted

from .camera import DepthCamera, camera_for
from .metrics import multi_person_scores
from .skeleton import K2HGD, Skeleton
from .utils.validation import (HasMethods, InstanceOf, Interval, check_bool,
                               check_depth_images, check_positive, validate_params)

__all__ = ["MultiPersonPose", "body_mask", "segment_distances"]


def segment_distances(points, a, b):
    """Euclidean distance from each point to each segment.

    Parameters
    ----------
    points : ndarray of shape (n_points, 3)
    a, b : ndarray of shape (n_segments, 3)
        The segments' end points (``a == b`` is a point).

    Returns
    -------
    distances : ndarray of shape (n_points, n_segments)
    """
    ab = b - a
    length2 = np.einsum("sk,sk->s", ab, ab)
    ap = points[:, None, :] - a[None]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(np.einsum("psk,sk->ps", ap, ab) / length2, 0.0, 1.0)
    t = np.where(length2 > 0, t, 0.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def body_mask(depth, joints, camera, *, skeleton=K2HGD, radius=0.2):
    """The pixels a skeleton explains: 3-D points within ``radius`` of one of its bones.

    Parameters
    ----------
    depth : ndarray of shape (height, width)
        Depth in metres, 0 = no reading (never in the mask).
    joints : ndarray of shape (n_joints, 3)
        ``(u, v, depth)`` of the skeleton (pixels, metres).
    camera : DepthCamera
        Of ``depth``'s size: back-projects pixels and joints.
    skeleton : Skeleton, default=K2HGD
        Its edges are the bones.
    radius : float, default=0.2
        Metres (0.2: about the torso's half-width).

    Returns
    -------
    mask : ndarray of shape (height, width), bool
    """
    depth = np.asarray(depth)
    if depth.shape != camera.image_shape:
        raise ValueError(f"depth is {depth.shape} (height, width) but the camera is "
                         f"{camera.image_shape}")
    check_positive(radius, "radius")
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (skeleton.n_joints, 3) or not np.isfinite(joints).all():
        raise ValueError(f"joints must be finite (u, v, depth) of shape ({skeleton.n_joints}, 3), "
                         f"got shape {joints.shape}")
    world = camera.to_world(joints)
    mask = np.zeros(depth.shape, bool)
    # Only pixels inside the skeleton's image box grown by the radius at its nearest depth
    # can be that close to a bone.
    near = max(world[:, 2].min() - radius, 1e-3)
    grow = radius / near
    u_low, u_high = joints[:, 0].min() - grow * camera.fx, joints[:, 0].max() + grow * camera.fx
    v_low, v_high = joints[:, 1].min() - grow * camera.fy, joints[:, 1].max() + grow * camera.fy
    cols = np.arange(max(int(np.floor(u_low)), 0), min(int(np.ceil(u_high)) + 1, camera.width))
    rows = np.arange(max(int(np.floor(v_low)), 0), min(int(np.ceil(v_high)) + 1, camera.height))
    if not len(cols) or not len(rows):
        return mask
    v, u = np.meshgrid(rows, cols, indexing="ij")
    z = depth[v, u].astype(np.float64)
    valid = z > 0
    if not valid.any():
        return mask
    points = camera.to_world(np.stack([u[valid], v[valid], z[valid]], axis=-1))
    edges = skeleton.edges
    close = (segment_distances(points, world[edges[:, 0]], world[edges[:, 1]])
             <= radius).any(axis=1)
    mask[v[valid][close], u[valid][close]] = True
    return mask


class MultiPersonPose(BaseEstimator):
    """Up to ``max_people`` skeletons per depth image, found one at a time by explaining away.

    See the module's description for the rounds. The wrapped estimator
    learns from single-person images; its protocol is ``fit(X, y)`` and
    ``predict(X, return_confidence=True)`` returning joints
    ``(n_samples, n_joints, 3)`` and confidences ``(n_samples, n_joints)``
    (:class:`~structpose.pipeline.StructPose` and
    :class:`~structpose.fcn.PartProposer` do). To use a model already fitted,
    such as the shipped one, wrap it in ``sklearn.frozen.FrozenEstimator``
    (scikit-learn >= 1.6), whose ``fit`` does nothing::

        MultiPersonPose(FrozenEstimator(structpose.load_pretrained())).fit(None)

    Parameters
    ----------
    estimator : estimator, default=None
        The single-person estimator; None: ``StructPose()``.
    max_people : int, default=3
        The most skeletons returned per image, in 1..64.
    min_score : float, default=0.15
        A skeleton whose mean joint confidence is below this ends its frame
        (in [0, 1]). With ``body_radius``, the best of a grid on rendered
        validation scenes among the settings that find nobody in empty ones
        (``benchmarks/bench_multi_person.py``).
    body_radius : float, default=0.15
        Metres: the pixels within this distance of a found skeleton's bones
        are erased (:func:`body_mask`); in (0, 1].
    nms_distance : float, default=0.15
        Metres: a joint within this distance of the same joint of a kept
        skeleton counts towards a repeat.
    nms_overlap : float, default=0.5
        The share of joints (in (0, 1]) that must count so for a skeleton to
        be a repeat and be dropped.
    refine : bool, default=True
        In a frame with several people, predict each once more on the image
        with every other person found erased, and keep the new skeleton where
        it scores higher (and repeats nobody): a person found early, while the
        others were still in the image, gets a second look without them. One
        more prediction per person; on validation it adds about a point of mAP.
    camera : DepthCamera, default=None
        The images' intrinsics, for the 3-D distances; None:
        :data:`~structpose.camera.KINECT_V2_HALF`.
    skeleton : Skeleton, default=K2HGD
        The estimator's joints; its edges are the bones of :func:`body_mask`.

    Attributes
    ----------
    estimator_ : estimator
        The fitted single-person estimator.

    Examples
    --------
    >>> from sklearn.frozen import FrozenEstimator
    >>> import structpose
    >>> from structpose.datasets import make_multi_person_poses
    >>> from structpose.multi_person import MultiPersonPose
    >>> X, y = make_multi_person_poses(2, n_people=(2, 2), random_state=0)
    >>> people = MultiPersonPose(FrozenEstimator(structpose.load_pretrained())).fit(None)
    >>> joints, scores = people.predict(X, return_scores=True)
    >>> joints.shape, scores.shape
    ((2, 3, 19, 3), (2, 3))
    """

    _parameter_constraints = {
        "estimator": [None, HasMethods("fit", "predict")],
        "max_people": [Interval(numbers.Integral, 1, 64, closed="both")],
        "min_score": [Interval(numbers.Real, 0, 1, closed="both")],
        "body_radius": [Interval(numbers.Real, 0, 1, closed="right")],
        "nms_distance": [Interval(numbers.Real, 0, None, closed="neither")],
        "nms_overlap": [Interval(numbers.Real, 0, 1, closed="right")],
        "refine": ["boolean"],
        "camera": [None, InstanceOf(DepthCamera)],
        "skeleton": [InstanceOf(Skeleton)],
    }

    def __init__(self, estimator=None, *, max_people=3, min_score=0.15, body_radius=0.15,
                 nms_distance=0.15, nms_overlap=0.5, refine=True, camera=None, skeleton=K2HGD):
        self.estimator = estimator
        self.max_people = max_people
        self.min_score = min_score
        self.body_radius = body_radius
        self.nms_distance = nms_distance
        self.nms_overlap = nms_overlap
        self.refine = refine
        self.camera = camera
        self.skeleton = skeleton

    def _template(self):
        if self.estimator is not None:
            return self.estimator
        from .pipeline import StructPose

        return StructPose()

    def check_params(self):
        """Validate every parameter and the estimator's (no data); returns self."""
        validate_params(self)
        template = self._template()
        if hasattr(template, "check_params"):
            template.check_params()
        return self

    def fit(self, X, y=None):
        """Fit the single-person estimator on single-person images.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width) or DepthDataset
            Depth images of one person each, metres.
        y : array-like of shape (n_samples, n_joints, 3), default=None
            Their joints (None when ``X`` is a dataset).

        Returns
        -------
        self
        """
        self.check_params()
        self.estimator_ = clone(self._template()).fit(X, y)
        return self

    def resolve_camera(self, image_shape):
        """``camera`` (or the default), after checking it describes ``(height, width)`` images."""
        return camera_for(self.camera, image_shape)

    def predict(self, X, return_scores=False):
        """The people of each image.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width)
            Depth images in metres (0 = no reading); not modified.
        return_scores : bool, default=False
            Also return each skeleton's score.

        Returns
        -------
        joints : ndarray of shape (n_samples, max_people, n_joints, 3)
            ``(u, v, depth)`` of each skeleton found, highest score first;
            the slots beyond the people found are NaN (the convention of
            :func:`~structpose.metrics.multi_person_scores`).
        scores : ndarray of shape (n_samples, max_people), only when ``return_scores``
            Each skeleton's mean joint confidence, NaN where absent.
        """
        check_is_fitted(self, "estimator_")
        validate_params(self)
        check_bool(return_scores, "return_scores")
        X = check_depth_images(X, "X")
        camera = self.resolve_camera(X.shape[1:])
        n, P, J = len(X), self.max_people, self.skeleton.n_joints
        joints = np.full((n, P, J, 3), np.nan)
        scores = np.full((n, P), np.nan)
        count = np.zeros(n, dtype=np.intp)
        images = np.array(X, dtype=np.float32)
        active = np.arange(n)
        for _ in range(P + 1):
            if not len(active):
                break
            pred, score = self._scored(images[active])
            going = []
            for i, skeleton, score in zip(active, pred, score):
                if not np.isfinite(skeleton).all() or score < self.min_score:
                    continue
                if not self._repeats(camera.to_world(skeleton),
                                     camera.to_world(joints[i, :count[i]])):
                    joints[i, count[i]], scores[i, count[i]] = skeleton, score
                    count[i] += 1
                images[i][body_mask(images[i], skeleton, camera, skeleton=self.skeleton,
                                    radius=self.body_radius)] = 0.0
                if count[i] < P:
                    going.append(i)
            active = np.array(going, dtype=np.intp)
        if self.refine:
            self._refine(X, joints, scores, count, camera)
        order = np.argsort(np.where(np.isnan(scores), np.inf, -scores), axis=1, kind="stable")
        joints = np.take_along_axis(joints, order[:, :, None, None], axis=1)
        scores = np.take_along_axis(scores, order, axis=1)
        return (joints, scores) if return_scores else joints

    def _scored(self, images):
        """The estimator's skeletons of ``images`` and their scores (mean joint confidence)."""
        J = self.skeleton.n_joints
        pred, confidence = self.estimator_.predict(images, return_confidence=True)
        pred, confidence = np.asarray(pred, np.float64), np.asarray(confidence, np.float64)
        if pred.shape != (len(images), J, 3) or confidence.shape != (len(images), J):
            raise ValueError(f"the estimator predicts joints of shape {pred.shape} and "
                             f"confidences of shape {confidence.shape}; expected "
                             f"({len(images)}, {J}, 3) and ({len(images)}, {J}) for "
                             f"skeleton={self.skeleton.name!r}")
        return pred, confidence.mean(axis=1)

    def _refine(self, X, joints, scores, count, camera):
        """Predict each person of a frame with several again, the others' pixels erased.

        Updates ``joints`` and ``scores`` in place where the new skeleton
        scores higher and repeats none of the frame's other people.
        """
        jobs, images = [], []
        for i in np.nonzero(count >= 2)[0]:
            masks = [body_mask(X[i], joints[i, k], camera, skeleton=self.skeleton,
                               radius=self.body_radius) for k in range(count[i])]
            for k in range(count[i]):
                image = np.array(X[i], dtype=np.float32)
                for other, mask in enumerate(masks):
                    if other != k:
                        image[mask] = 0.0
                jobs.append((i, k))
                images.append(image)
        if not jobs:
            return
        pred, score = self._scored(np.stack(images))
        for (i, k), skeleton, new_score in zip(jobs, pred, score):
            others = [j for j in range(count[i]) if j != k]
            if (new_score > scores[i, k] and np.isfinite(skeleton).all()
                    and not self._repeats(camera.to_world(skeleton),
                                          camera.to_world(joints[i, others]))):
                joints[i, k], scores[i, k] = skeleton, new_score

    def _repeats(self, world, kept):
        """Whether a skeleton (n_joints, 3) repeats one of ``kept`` (n_kept, n_joints, 3)."""
        if not len(kept):
            return False
        close = np.linalg.norm(kept - world, axis=-1) <= self.nms_distance
        return bool((close.mean(axis=1) >= self.nms_overlap).any())

    def score(self, X, y):
        """ITOP-style mAP at 10 cm over every true person.

        See :func:`~structpose.metrics.multi_person_scores`.

        Parameters
        ----------
        X : array-like of shape (n_samples, height, width)
        y : array-like of shape (n_samples, max_true, n_joints, 3)
            The true people, absent ones NaN.
        """
        pred = self.predict(X)
        camera = self.resolve_camera(np.shape(X)[1:])
        return multi_person_scores(y, pred, camera, skeleton=self.skeleton)["map"]
