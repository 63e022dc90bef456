"""Camera placement, floor, back wall and clutter around one subject.

Frames: the body frame (x the subject's left, y up, z forward, floor at
y = 0), the level camera frame L (x right, y down, z forward, origin at the
camera, floor at y = camera height) and the camera frame C (L pitched and
rolled). Everything handed to the renderer is in C.
"""

import numbers
from dataclasses import dataclass

import numpy as np

from ._render import Primitives

__all__ = ["Placement", "check_distance", "sample_layout", "sample_placement", "sample_scenery"]

# Body frame -> level camera frame for a subject facing the camera: the
# subject's left is the image's right, up is -y, forward is towards the camera.
_FACING_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
_IN_VIEW_MARGIN = 2.0    # pixels
_DEPTH_MARGIN = 0.1      # metres inside the sensor's range: room for the noise
_BODY_DEPTH = 0.5        # metres: room left behind the hip for the body by the default distances
_MAX_TRIES = 60
_LAYOUT_TRIES = 30
_PERSONAL_SPACE = 0.5    # metres between two people's hip centres on the floor plan
_CONTACT = 0.2           # metres between any two joints of two people on the floor plan
_HIP = 4                 # K2HGD's DownSpine, the hip centre


def _rot(axis, deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


@dataclass
class Placement:
    """Where the subject stands relative to the camera.

    Attributes
    ----------
    body_to_level : ndarray of shape (3, 3)
        Rotation from the body frame to the level camera frame L.
    body_origin : ndarray of shape (3,)
        Body-frame origin (floor under the hip centre) in L, metres.
    level_to_camera : ndarray of shape (3, 3)
        Rotation from L to the camera frame (pitch and roll).
    yaw, pitch, roll : float
        Degrees: subject turned from facing the camera (positive: turning to
        its left), camera pitch (positive: looking up) and roll.
    distance, camera_height : float
        Metres: horizontal camera-to-subject distance, camera above floor.
    """

    body_to_level: np.ndarray
    body_origin: np.ndarray
    level_to_camera: np.ndarray
    yaw: float
    pitch: float
    roll: float
    distance: float
    camera_height: float

    @property
    def rotation(self):
        """Body frame -> camera frame rotation."""
        return self.level_to_camera @ self.body_to_level

    @property
    def translation(self):
        """Body-frame origin in the camera frame (metres)."""
        return self.level_to_camera @ self.body_origin

    def to_camera(self, points):
        """Body-frame points (..., 3) to camera-frame points (metres)."""
        return points @ self.rotation.T + self.translation


def _in_view(camera, points, depth_range):
    z = points[:, 2]
    if np.any(z < depth_range[0] + _DEPTH_MARGIN) or np.any(z > depth_range[1] - _DEPTH_MARGIN):
        return False
    u = camera.fx * points[:, 0] / z + camera.cx
    v = camera.fy * points[:, 1] / z + camera.cy
    m = _IN_VIEW_MARGIN
    return bool(np.all((u >= m) & (u <= camera.width - 1 - m)
                       & (v >= m) & (v <= camera.height - 1 - m)))


def check_distance(distance, depth_range):
    """``distance`` validated: None, or a ``(near, far)`` pair of floats (metres)
    with room for :func:`sample_placement`'s depth margin inside ``depth_range``."""
    if distance is None:
        return None
    low, high = depth_range[0] + _DEPTH_MARGIN, depth_range[1] - _DEPTH_MARGIN
    expected = (f"None or a (near, far) pair of camera distances in metres with "
                f"{low:g} <= near < far <= {high:g} (the sensor's working range "
                f"{depth_range[0]:g}-{depth_range[1]:g} m less {_DEPTH_MARGIN:g} m)")
    if (isinstance(distance, (str, bytes)) or not hasattr(distance, "__len__")
            or len(distance) != 2
            or not all(isinstance(d, numbers.Real) and not isinstance(d, (bool, np.bool_))
                       for d in distance)):
        raise ValueError(f"distance must be {expected}, got {distance!r}")
    near, far = float(distance[0]), float(distance[1])
    if not (np.isfinite(near) and np.isfinite(far) and low <= near < far <= high):
        raise ValueError(f"distance must be {expected}, got {distance!r}")
    return near, far


def sample_placement(rng, camera, keep_in_view, difficulty, hard, depth_range, distance=None):
    """Draw camera distance, height, pitch and roll and the subject's yaw.

    Draws are repeated (moving the camera progressively farther) until every
    point of ``keep_in_view`` projects inside the image with a 2 pixel
    margin at a depth within ``depth_range`` less 0.1 m at each end; after
    60 failed draws the last one is kept.

    Parameters
    ----------
    rng : numpy.random.Generator
    camera : DepthCamera
    keep_in_view : ndarray of shape (n_points, 3)
        Body-frame points (metres) that must be seen: joints, head top.
    difficulty : float in [0, 1]
        Widens the distance, pitch and roll ranges.
    hard : bool
        The subject may be turned sideways or away (any yaw) instead of
        roughly facing the camera.
    depth_range : (float, float)
        The sensor's working range, metres.
    distance : (float, float), default=None
        Range of the horizontal camera distance in metres (checked by
        :func:`check_distance`); a draw that puts a point beyond the far
        margin also lowers the range's far end to it, since that end may lie
        at the sensor's limit. None: 1.8-3.2 m ("easy") to 1.5-4.0 m
        ("hard"), at most 0.5 m short of the range's far end.

    Returns
    -------
    placement : Placement
    """
    d = difficulty
    if distance is None:
        near, far = 1.8 - 0.3 * d, min(3.2 + 0.8 * d, depth_range[1] - _BODY_DEPTH)
    else:
        near, far = distance
    half_fov = np.degrees(np.arctan(0.5 * camera.width / camera.fx))
    yaw = _person_yaw(rng, d, hard)
    body_to_level = _FACING_CAMERA @ _rot(1, yaw)
    for attempt in range(_MAX_TRIES):
        low = near + (far - near) * attempt / _MAX_TRIES
        horizontal = rng.uniform(low, far)
        height = rng.uniform(0.8, 1.6)
        pitch = rng.uniform(-10.0 - 10.0 * d, 2.0 + 3.0 * d)
        roll = rng.uniform(-1.0, 1.0) * (1.0 + 3.0 * d)
        bearing = np.radians(rng.uniform(-0.5, 0.5) * half_fov)
        origin = np.array([horizontal * np.tan(bearing), height, horizontal])
        # The optical axis (last row) becomes (0, -sin pitch, cos pitch) in L:
        # looking up tilts it towards -y, which is up.
        level_to_camera = _rot(2, roll) @ _rot(0, -pitch)
        placement = Placement(body_to_level, origin, level_to_camera, float(yaw),
                              float(pitch), float(roll), float(horizontal), float(height))
        points = placement.to_camera(keep_in_view)
        if _in_view(camera, points, depth_range):
            break
        if distance is not None and points[:, 2].max() > depth_range[1] - _DEPTH_MARGIN:
            far = horizontal
    return placement


def _person_yaw(rng, difficulty, hard):
    """A subject's turn from facing the camera (degrees): any yaw for some hard samples."""
    if hard and rng.random() < 0.6:
        return rng.uniform(-180.0, 180.0)
    return rng.uniform(-1.0, 1.0) * (20.0 + 25.0 * difficulty)


def sample_layout(rng, skeletons, difficulty, hard):
    """Where several subjects stand relative to each other on the floor.

    The first stands at the origin; each further one beside a subject
    already placed (0.6-1.3 m to its left or right, up to 0.5 m nearer or
    farther) or, in 30 % of draws, behind one (0.8-1.6 m farther from the
    camera, up to 0.5 m aside), so that people occlude each other. Each
    subject gets its own yaw. A position is redrawn (at most 30 times, then
    the subject is left out) until its hip centre keeps 0.5 m and each of
    its joints 0.2 m from everyone's on the floor plan: bodies never
    interpenetrate.

    Parameters
    ----------
    rng : numpy.random.Generator
    skeletons : list of ndarray of shape (n_joints, 3)
        Body-frame joints of each subject (metres, hip centre at joint 4
        above the origin).
    difficulty : float in [0, 1]
        Widens the yaw range, as in :func:`sample_placement`.
    hard : list of bool
        Per subject: may be turned to any yaw.

    Returns
    -------
    rotations : list of ndarray of shape (3, 3)
    offsets : list of ndarray of shape (3,)
        Per subject placed (in order; a subject left out is None in both),
        the body-frame rotation about the vertical and floor offset that
        place it in the group's frame (the first subject's body frame, its
        origin moved under the group's hip centres).
    yaws : list of float or None
        Degrees, relative to the group's frame.
    """
    placed = []        # floor plans (n_joints, 2) of the placed subjects
    rotations, offsets, yaws = [], [], []
    for k, (joints, is_hard) in enumerate(zip(skeletons, hard)):
        yaw = _person_yaw(rng, difficulty, is_hard) if k else 0.0
        rotation = _rot(1, yaw)
        plan = (joints @ rotation.T)[:, [0, 2]]
        offset = _free_spot(rng, plan, placed) if k else np.zeros(2)
        if offset is not None:
            placed.append(plan + offset)
        rotations.append(None if offset is None else rotation)
        offsets.append(offset)
        yaws.append(None if offset is None else float(yaw))
    centre = np.mean([plan[_HIP] for plan in placed], axis=0)
    offsets = [None if o is None else np.array([o[0] - centre[0], 0.0, o[1] - centre[1]])
               for o in offsets]
    return rotations, offsets, yaws


def _free_spot(rng, plan, placed):
    """A floor offset (2,) putting floor plan ``plan`` beside or behind one of ``placed``,
    clear of all of them; None after :data:`_LAYOUT_TRIES` draws."""
    for _ in range(_LAYOUT_TRIES):
        anchor = placed[rng.integers(len(placed))][_HIP]
        if rng.random() < 0.3:
            step = np.array([rng.uniform(-0.5, 0.5), -rng.uniform(0.8, 1.6)])
        else:
            step = np.array([rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.3),
                             rng.uniform(-0.5, 0.5)])
        offset = anchor + step - plan[_HIP]
        moved = plan + offset
        if all(np.linalg.norm(moved[_HIP] - other[_HIP]) >= _PERSONAL_SPACE
               and np.linalg.norm(moved[:, None] - other[None], axis=-1).min() >= _CONTACT
               for other in placed):
            return offset
    return None


def _floor_box(rng, x, z, height):
    half = rng.uniform([0.10, 0.10, 0.10], [0.50, 0.60, 0.40])
    centre = np.array([x, height - half[1], z])
    return centre, _rot(1, rng.uniform(0.0, 180.0)), half


def _footprint(kind, item):
    """Centre (x, z) and radius of a circle covering an object's floor plan."""
    if kind == "cone":
        a, b, ra, rb = item
        return 0.5 * (a + b)[[0, 2]], 0.5 * np.hypot(*(b - a)[[0, 2]]) + max(ra, rb)
    centre, axes, size = item      # rotated about the vertical only: circumscribe x, z
    return centre[[0, 2]], float(np.linalg.norm(size[[0, 2]]))


def sample_scenery(rng, placement, camera, difficulty, body_points):
    """Floor, back wall, sometimes a side wall, and clutter (boxes, balls,
    poles and limb-like sticks).

    Clutter stands on the floor and its floor plan keeps 0.25 m away from
    every body point. Objects between the camera and the subject are
    dropped, except, on harder settings, an occasional low box in front of
    the legs.

    Parameters
    ----------
    rng : numpy.random.Generator
    placement : Placement
    camera : DepthCamera
    difficulty : float in [0, 1]
        Expected clutter count grows from 0.5 to 4.
    body_points : ndarray of shape (n_points, 3)
        Body-frame points (joints) the clutter must keep clear of.

    Returns
    -------
    scenery : Primitives
        Camera-frame primitives, all labelled -1.
    wall_distance : float
        Distance of the back wall from the camera along its normal (metres).
    """
    h = placement.camera_height
    subject = placement.body_origin
    turn = _rot(1, rng.uniform(-25.0, 25.0))
    wall_normal = turn @ [0.0, 0.0, 1.0]
    wall = max(rng.uniform(3.0, 5.0), wall_normal @ subject + rng.uniform(0.8, 2.0))
    normals = [[0.0, 1.0, 0.0], wall_normal]
    offsets = [h, wall]
    body = (body_points @ placement.body_to_level.T + subject)[:, [0, 2]]
    if rng.random() < 0.3 + 0.3 * difficulty:
        # A side wall, square to the back wall: the room's corner.
        side = turn @ [rng.choice([-1.0, 1.0]), 0.0, 0.0]
        clearance = (body @ side[[0, 2]]).max()
        normals.append(side)
        offsets.append(max(clearance, 0.0) + rng.uniform(0.6, 2.0))
    normals, offsets = np.array(normals), np.array(offsets)

    half_width = np.abs(body[:, 0] - subject[0]).max() + 0.3
    objects = {"cone": [], "ellipsoid": [], "box": []}

    def place(kind, item, in_front_ok=False):
        centre, radius = _footprint(kind, item)
        if np.min(np.linalg.norm(body - centre, axis=1)) < radius + 0.25:
            return
        lateral = abs(centre[0] - subject[0]) - radius
        if not in_front_ok and centre[1] < subject[2] and lateral < half_width:
            return
        objects[kind].append(item)

    half_fov = np.arctan(0.5 * camera.width / camera.fx)
    for _ in range(min(rng.poisson(0.5 + 3.5 * difficulty), 8)):
        z = rng.uniform(1.0, max(wall - 0.3, 1.2))
        x = z * np.tan(rng.uniform(-1.0, 1.0) * half_fov)
        kind = rng.choice(["box", "ball", "pole", "stick"], p=[0.35, 0.1, 0.2, 0.35])
        if kind == "box":
            place("box", _floor_box(rng, x, z, h))
        elif kind == "ball":
            r = rng.uniform(0.08, 0.2)
            place("ellipsoid", (np.array([x, h - r, z]), np.eye(3), np.full(3, r)))
        else:
            r = rng.uniform(0.02, 0.06) if kind == "pole" else rng.uniform(0.03, 0.08)
            length = rng.uniform(0.6, 1.9) if kind == "pole" else rng.uniform(0.3, 0.9)
            tilt = rng.uniform(0.0, 10.0) if kind == "pole" else rng.uniform(0.0, 90.0)
            direction = _rot(1, rng.uniform(0, 360)) @ _rot(2, tilt) @ [0.0, -1.0, 0.0]
            a = np.array([x, h - r, z])      # resting on the floor, rising or lying
            b = a + length * direction
            taper = 1.0 if kind == "pole" else rng.uniform(0.6, 1.0)
            place("cone", (a, b, r, r * taper))
    if rng.random() < 0.25 * difficulty:
        # A low occluder in front of the subject's legs.
        z = subject[2] - rng.uniform(0.6, 1.0)
        centre, axes, half = _floor_box(rng, subject[0] + rng.uniform(-0.3, 0.3), z, h)
        half[1] = rng.uniform(0.15, 0.4)
        centre[1] = h - half[1]
        place("box", (centre, axes, half), in_front_ok=True)

    def stack(items, n):
        return [np.array(v) for v in zip(*items)] if items else [np.zeros((0,) + s)
                                                                 for s in n]
    ca, cb, cra, crb = stack(objects["cone"], [(3,), (3,), (), ()])
    ec, ea, er = stack(objects["ellipsoid"], [(3,), (3, 3), (3,)])
    bc, ba, bh = stack(objects["box"], [(3,), (3, 3), (3,)])
    level = Primitives(
        cone_a=ca, cone_b=cb, cone_ra=cra, cone_rb=crb,
        cone_labels=np.full((len(cra), 2), -1), ell_centre=ec, ell_axes=ea, ell_radii=er,
        ell_labels=np.full(len(er), -1), box_centre=bc, box_axes=ba, box_half=bh,
        box_labels=np.full(len(bh), -1), plane_normal=normals, plane_offset=offsets)
    return level.transformed(placement.level_to_camera, np.zeros(3)), float(wall)
