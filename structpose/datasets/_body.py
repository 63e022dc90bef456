"""Subject shapes: segment proportions, radii and the body's primitives.

Lengths are fractions of the subject's height (Drillis & Contini, see
REFERENCE.md); radii are adult averages for a 1.70 m subject, scaled by
``build * sqrt(height / 1.70)`` so that tall subjects are thicker but not in
proportion to their height.
"""

from dataclasses import dataclass

import numpy as np

from ._render import Primitives

__all__ = ["PROPORTIONS", "SHOULDER_DROP_DEG", "TRAINING_RANGES", "HELD_OUT_RANGES", "Subject",
           "sample_subject",
           "body_primitives", "lowest_point", "extreme_points"]

PROPORTIONS = {
    "spine_lower": 0.09,    # DownSpine -> MiddleSpine
    "spine_middle": 0.10,   # MiddleSpine -> UpperSpine
    "spine_upper": 0.11,    # UpperSpine -> Neck
    "neck_head": 0.10,      # Neck -> head centre
    "shoulder": 0.10,       # Neck -> each shoulder joint
    "hip": 0.05,            # DownSpine -> each hip joint
    "upper_arm": 0.186,
    "forearm": 0.146,
    "hand": 0.054,          # wrist -> hand joint
    "thigh": 0.245,
    "shank": 0.246,
    "foot": 0.152,
}
"""Segment lengths as fractions of the subject's height."""

SHOULDER_DROP_DEG = 7.0
"""Shoulder joints sit this far below the neck's horizontal (0.818H vs 0.83H)."""

_REFERENCE_HEIGHT = 1.70

# Radii in metres for the reference subject. Ellipsoids: (left, up, forward)
# semi-axes in their segment's frame; cones: radius at each end.
_HEAD = (0.078, 0.115, 0.098)
_CHEST = (0.155, 0.160, 0.110)
_WAIST = (0.145, 0.140, 0.100)
_PELVIS = (0.165, 0.130, 0.110)
_HAND = (0.022, 0.075, 0.042)   # thin across the palm, which faces the body at rest
_FOOT_WIDTH_HEIGHT = (0.050, 0.040)
_NECK = 0.055
_TRAPEZIUS = (0.065, 0.050)
_UPPER_ARM = (0.045, 0.038)
_FOREARM = (0.038, 0.028)
_THIGH = (0.085, 0.055)
_SHANK = (0.055, 0.037)

# K2HGD joint indices used below.
_HEAD_J, _NECK_J, _UPPER_J, _MIDDLE_J, _DOWN_J = range(5)
_ARMS = {"right": (5, 6, 7, 8), "left": (9, 10, 11, 12)}
_LEGS = {"right": (13, 14, 15), "left": (16, 17, 18)}


@dataclass(frozen=True)
class Subject:
    """One person's shape.

    Attributes
    ----------
    height : float
        Standing height in metres.
    build : float
        Thickness factor (1 = average), multiplies every radius.
    trunk, limbs : float
        Further factors on the trunk's width and depth and on the limbs'
        radii (body types: broad trunk and slim limbs or the reverse).
    """

    height: float
    build: float
    trunk: float = 1.0
    limbs: float = 1.0

    @property
    def radius_scale(self):
        return self.build * np.sqrt(self.height / _REFERENCE_HEIGHT)


TRAINING_RANGES = {"height": ((1.4, 2.0),), "build": ((0.85, 1.15),),
                   "trunk": ((0.92, 1.08),), "limbs": ((0.92, 1.08),)}
"""The subjects the renderer draws for training: each parameter uniform in its range."""

HELD_OUT_RANGES = {"height": ((1.10, 1.38), (2.02, 2.15)), "build": ((0.70, 0.83), (1.17, 1.40)),
                   "trunk": ((0.80, 0.90), (1.10, 1.25)), "limbs": ((0.80, 0.90), (1.10, 1.25))}
"""Subjects no training image shows: every parameter outside its training range
(children and very tall people; thin and heavy builds; broad or narrow trunks and
limbs), uniform on the union of the intervals. For checks of generalisation."""


def sample_subject(rng, held_out=False):
    """Draw a subject from :data:`TRAINING_RANGES`, or :data:`HELD_OUT_RANGES`.

    Both draw the same four uniforms from ``rng``, so everything drawn after
    the subject (the pose first) is the same for the same stream.
    """
    ranges = HELD_OUT_RANGES if held_out else TRAINING_RANGES
    u = rng.uniform(size=4)
    values = {name: _uniform_on_union(ui, ranges[name]) for name, ui in zip(ranges, u)}
    return Subject(**values)


def _uniform_on_union(u, intervals):
    """The point at fraction ``u`` of the total length of disjoint ``intervals``."""
    lengths = np.array([hi - lo for lo, hi in intervals])
    at = u * lengths.sum()
    for (lo, hi), length in zip(intervals, lengths):
        if at <= length:
            return float(lo + at)
        at -= length
    return float(intervals[-1][1])


def body_primitives(joints, frames, subject):
    """Tapered capsules and ellipsoids dressing a skeleton.

    Parameters
    ----------
    joints : ndarray of shape (19, 3)
        Body-frame joint positions (metres), K2HGD order.
    frames : dict of str to ndarray of shape (3, 3)
        Segment frames from :func:`~structpose.datasets._poses.forward_kinematics`.
    subject : Subject

    Returns
    -------
    prims : Primitives
        Body-frame primitives; labels are K2HGD joint indices (a limb's
        capsule is split between the joints at its two ends).
    """
    s, H = subject.radius_scale, subject.height
    J = joints
    cones, ellipsoids = [], []

    limb = s * subject.limbs
    trunk = s * np.array([subject.trunk, 1.0, subject.trunk])     # width and depth

    def cone(a, b, radii, labels):
        cones.append((a, b, radii[0] * limb, radii[1] * limb, labels))

    def ellipsoid(centre, frame, radii, label, scale=s):
        ellipsoids.append((centre, frame, np.asarray(radii) * scale, label))

    head, chest = frames["head"], frames["chest"]
    ellipsoid(J[_HEAD_J] + head @ [0.0, 0.0, 0.01], head, _HEAD, _HEAD_J)
    cone(J[_NECK_J] - chest @ [0.0, 0.02, 0.0],
         J[_NECK_J] + head @ [0.0, 0.45 * PROPORTIONS["neck_head"] * H, 0.0],
         (_NECK, _NECK), (_NECK_J, _NECK_J))
    # Torso ellipsoids overlap by about half their height so the trunk's
    # outline has no waist notches.
    ellipsoid(J[_UPPER_J] + chest @ [0.0, 0.35 * PROPORTIONS["spine_upper"] * H, 0.0],
              chest, _CHEST, _UPPER_J, trunk)
    ellipsoid(J[_MIDDLE_J] + frames["waist"] @ [0.0, 0.03 * H, 0.0], frames["waist"], _WAIST,
              _MIDDLE_J, trunk)
    ellipsoid(J[_DOWN_J] + frames["pelvis"] @ [0.0, 0.01 * H, -0.01], frames["pelvis"],
              _PELVIS, _DOWN_J, trunk)
    for side, (sh, el, wr, ha) in _ARMS.items():
        trapezius_root = J[_NECK_J] + 0.3 * (J[sh] - J[_NECK_J]) - chest @ [0.0, 0.02, 0.0]
        cone(trapezius_root, J[sh], _TRAPEZIUS, (_NECK_J, sh))
        cone(J[sh], J[el], _UPPER_ARM, (sh, el))
        cone(J[el], J[wr], _FOREARM, (el, wr))
        ellipsoid(J[wr] + 0.7 * (J[ha] - J[wr]), frames[f"{side}_hand"], _HAND, ha)
    for side, (hp, kn, ft) in _LEGS.items():
        cone(J[hp], J[kn], _THIGH, (hp, kn))
        cone(J[kn], J[ft], _SHANK, (kn, ft))
        foot = frames[f"{side}_foot"]
        half_length = 0.5 * PROPORTIONS["foot"] * H
        ellipsoids.append((J[ft] + foot @ [0.0, -0.6 * _FOOT_WIDTH_HEIGHT[1] * s,
                                           half_length - 0.25 * PROPORTIONS["foot"] * H],
                           foot, np.array([_FOOT_WIDTH_HEIGHT[0] * s,
                                           _FOOT_WIDTH_HEIGHT[1] * s, half_length]), ft))

    a, b, ra, rb, cone_labels = zip(*cones)
    centre, axes, radii, ell_labels = zip(*ellipsoids)
    return Primitives(
        cone_a=np.array(a), cone_b=np.array(b), cone_ra=np.array(ra), cone_rb=np.array(rb),
        cone_labels=np.array(cone_labels), ell_centre=np.array(centre),
        ell_axes=np.array(axes), ell_radii=np.array(radii), ell_labels=np.array(ell_labels))


def lowest_point(prims):
    """Smallest body-frame height (y, metres) reached by any cone or ellipsoid."""
    cones = np.minimum(prims.cone_a[:, 1] - prims.cone_ra, prims.cone_b[:, 1] - prims.cone_rb)
    ell = prims.ell_centre[:, 1] - np.sqrt(
        ((prims.ell_axes[:, 1, :] * prims.ell_radii) ** 2).sum(axis=1))
    return float(min(cones.min(initial=np.inf), ell.min(initial=np.inf)))


def extreme_points(prims):
    """The ends of every ellipsoid's three semi-axes, ``(n_ellipsoids * 6, 3)`` (metres).

    With the joints, the points that must be in view for the whole body to be
    (head top, torso sides, hands and feet).
    """
    ends = np.einsum("ekj,ej,sj->esk", prims.ell_axes, prims.ell_radii,
                     np.concatenate([np.eye(3), -np.eye(3)]))
    return (prims.ell_centre[:, None, :] + ends).reshape(-1, 3)
