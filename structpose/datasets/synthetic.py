"""Realistic synthetic depth images of people with 19-joint labels.

:func:`~structpose.datasets.make_depth_poses` is the project's embedded data
source. Each sample is a subject (``_body``) in a joint-limited pose
(``_poses``) placed in front of a camera with floor, wall and clutter
(``_scene``), ray-cast exactly (``_render``) and corrupted like a depth sensor
(``_sensor``, ``_noise``). The smooth body (``_smooth_body``) is an implicit
surface, sphere-traced (``_sdf_render``) and composited with the scenery.
"""

import numbers

import numpy as np
from joblib import Parallel, delayed, effective_n_jobs
from sklearn.utils import Bunch, check_random_state

from ..camera import KINECT_V2, KINECT_V2_HALF, DepthCamera
from ..skeleton import K2HGD
from ..utils.validation import check_choice, check_positive
from ._body import body_primitives, extreme_points, lowest_point, sample_subject
from ._noise import sensor_noise
from ._poses import LIMITS, forward_kinematics, sample_pose
from ._render import render
from ._scene import check_distance, sample_placement, sample_scenery
from ._sdf_render import trace
from ._sensor import RANGES, SENSORS, sensor_model
from ._smooth_body import DIRECTIONS, sample_shape, smooth_body
from ._smooth_body import lowest_point as smooth_lowest_point

__all__ = ["make_depth_poses", "DIFFICULTIES", "BODIES", "BODY_MODELS", "SENSORS",
           "RENDERER_VERSION"]

RENDERER_VERSION = 1
"""Raised whenever the same arguments render different images, so that caches
of rendered data (the demo's) are keyed on it and never return stale images."""

DIFFICULTIES = {"easy": 0.0, "normal": 0.5, "hard": 1.0}
"""Named difficulty levels and the numeric level each stands for."""

BODIES = ("training", "held_out")
"""The subject distributions: the training ranges, or outside all of them
(:data:`~structpose.datasets._body.HELD_OUT_RANGES`)."""

BODY_MODELS = ("capsules", "smooth")
"""The bodies: tapered capsules and ellipsoids (:mod:`._body`), or the smooth,
clothed implicit body (``_smooth_body``)."""

_VISIBILITY_TOL = 0.005    # metres: a joint this close outside a primitive counts as inside
_VISIBILITY_TOL_DEPTH = 0.03   # metres: slack on "no deeper than the primitive is thick"
_VISIBILITY_SAMPLES = 16   # field samples on a joint's ray between the surface and the joint


def hard_share(level):
    """Fraction of samples drawn from the hard poses and orientations."""
    return 0.05 + 0.75 * level


def check_difficulty(difficulty):
    """``difficulty`` validated, as its numeric level in [0, 1]."""
    if isinstance(difficulty, str):
        if difficulty not in DIFFICULTIES:
            raise ValueError(f"difficulty must be one of {sorted(DIFFICULTIES)} or a number "
                             f"in [0, 1], got {difficulty!r}")
        return DIFFICULTIES[difficulty]
    if isinstance(difficulty, bool) or not isinstance(difficulty, numbers.Real):
        raise ValueError(f"difficulty must be one of {sorted(DIFFICULTIES)} or a number "
                         f"in [0, 1], got {difficulty!r}")
    if not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty must lie in [0, 1], got {difficulty!r}")
    return float(difficulty)


def check_camera(camera, image_shape):
    """The camera of ``image_shape`` images: ``camera`` checked, or the Kinect v2 scaled."""
    if (not isinstance(image_shape, (tuple, list)) or len(image_shape) != 2
            or not all(isinstance(s, numbers.Integral) and not isinstance(s, bool)
                       for s in image_shape)
            or min(image_shape) < 16):
        raise ValueError("image_shape must be (height, width), two integers >= 16, "
                         f"got {image_shape!r}")
    height, width = int(image_shape[0]), int(image_shape[1])
    if camera is None:
        if (height, width) == KINECT_V2_HALF.image_shape:
            return KINECT_V2_HALF
        sx, sy = width / KINECT_V2.width, height / KINECT_V2.height
        return DepthCamera(fx=KINECT_V2.fx * sx, fy=KINECT_V2.fy * sy, cx=KINECT_V2.cx * sx,
                           cy=KINECT_V2.cy * sy, width=width, height=height)
    if not isinstance(camera, DepthCamera):
        raise TypeError(f"camera must be a DepthCamera or None, got {type(camera).__name__}")
    if camera.image_shape != (height, width):
        raise ValueError(f"camera is {camera.image_shape[0]}x{camera.image_shape[1]} "
                         f"(height x width) but image_shape is {height}x{width}")
    return camera


def check_bodies(bodies):
    """``bodies`` validated, as the ``held_out`` flag of the renderer."""
    return check_choice(bodies, "bodies", BODIES) == "held_out"


def check_sensor(sensor, distance):
    """``sensor`` and ``distance`` validated (``distance`` as a pair of floats or None)."""
    check_choice(sensor, "sensor", SENSORS)
    return sensor, check_distance(distance, RANGES[sensor])


def check_body_model(body_model):
    """``body_model`` validated, as the ``smooth`` flag of the renderer."""
    return check_choice(body_model, "body_model", BODY_MODELS) == "smooth"


def _draw_scene(rng, camera, level, held_out=False, sensor="kinect_v2", distance=None):
    """Draw one subject, pose and scene.

    Returns
    -------
    scene : Primitives
        Body and scenery in the camera frame.
    world : ndarray of shape (19, 3)
        Camera-frame joints (metres).
    meta : dict
        Per-sample scalars for ``info``.
    angles : dict of str to float
    """
    hard, subject, category, angles, joints, frames = draw_pose(rng, level, held_out)
    body = body_primitives(joints, frames, subject)
    lift = np.array([0.0, -lowest_point(body), 0.0])     # stand on the floor y = 0
    joints = joints + lift
    body = body.transformed(np.eye(3), lift)
    # The whole body must be seen: joints and each ellipsoid's extreme points.
    placement, scenery, wall = place(rng, camera, level, hard, joints, extreme_points(body),
                                     joints, sensor, distance)
    scene = body.transformed(placement.rotation, placement.translation) + scenery
    meta = _meta(subject.height, subject.build, category, hard, placement, wall)
    return scene, placement.to_camera(joints), meta, angles


def _draw_smooth_scene(rng, camera, level, held_out=False, sensor="kinect_v2", distance=None):
    """Draw one subject of the smooth body, its pose, outfit and scene.

    Returns
    -------
    body : ImplicitBody
        The body in the camera frame.
    scenery : Primitives
        Carried objects and scenery in the camera frame.
    world, meta, angles
        As in :func:`_draw_scene`.
    """
    hard, subject, category, angles, joints, frames = draw_pose(rng, level, held_out)
    shape = sample_shape(rng, subject.height, held_out)
    body, carried = smooth_body(joints, frames, shape)
    extremes = body.support(DIRECTIONS, n_sections=17)    # (n_limbs, 6, 3)
    lift = np.array([0.0, -smooth_lowest_point(body, extremes), 0.0])
    joints = joints + lift
    body = body.transformed(np.eye(3), lift)
    carried = carried.transformed(np.eye(3), lift)
    keep_clear = np.concatenate([joints, carried.box_centre, carried.cone_b])
    placement, scenery, wall = place(rng, camera, level, hard, joints,
                                     (extremes + lift).reshape(-1, 3), keep_clear, sensor,
                                     distance)
    rotation, translation = placement.rotation, placement.translation
    meta = _meta(subject.height, shape.build(), category, hard, placement, wall)
    meta.update(shape_coefficients=shape.coefficients,
                outfit="/".join(shape.outfit[key] for key in ("top", "bottom", "hair",
                                                              "right_hand", "left_hand",
                                                              "feet", "carry")))
    return (body.transformed(rotation, translation),
            carried.transformed(rotation, translation) + scenery,
            placement.to_camera(joints), meta, angles)


def draw_pose(rng, level, held_out):
    """Hard flag, subject, pose and body-frame skeleton of one sample."""
    hard = bool(rng.random() < hard_share(level))
    subject = sample_subject(rng, held_out)
    category, angles = sample_pose(rng, hard)
    joints, frames = forward_kinematics(angles, subject.height)
    return hard, subject, category, angles, joints, frames


def place(rng, camera, level, hard, joints, extremes, keep_clear, sensor, distance):
    """Camera placement (keeping joints and extreme points in view) and scenery
    (clutter keeping clear of ``keep_clear``), all body-frame points."""
    placement = sample_placement(rng, camera, np.concatenate([joints, extremes]), level, hard,
                                 RANGES[sensor], distance)
    scenery, wall = sample_scenery(rng, placement, camera, level, keep_clear)
    return placement, scenery, wall


def _meta(height, build, category, hard, placement, wall):
    return dict(subject_height=height, build=build, pose_category=category,
                hard=hard, yaw=placement.yaw, camera_distance=placement.distance,
                camera_height=placement.camera_height, camera_pitch=placement.pitch,
                camera_roll=placement.roll, wall_distance=wall)


def visibility(camera, scene, world, uvz, depth, labels, owner):
    """Which joints the camera sees (see ``info["visible"]``), (19,) bool."""
    row, col, hit = _joint_pixels(camera, uvz, labels)
    hit = np.where(hit, owner[row, col], -1)
    prim = np.maximum(hit, 0)
    return ((hit >= 0) & scene.contains(world, prim, tol=_VISIBILITY_TOL)
            & (uvz[:, 2] - depth[row, col] <= scene.thickness()[prim] + _VISIBILITY_TOL_DEPTH))


def _smooth_visibility(camera, body, uvz, depth, labels, group):
    """Which joints the camera sees on the smooth body (see ``info["visible"]``), (19,) bool."""
    row, col, hit = _joint_pixels(camera, uvz, labels)
    surface = np.where(hit, depth[row, col], uvz[:, 2])
    gap = uvz[:, 2] - surface
    thick = body.group_thickness()[np.maximum(group[row, col], 0)]
    # The pixel's ray stays inside the body from the surface to the joint's depth.
    z = surface[:, None] + np.linspace(0.0, 1.0, _VISIBILITY_SAMPLES) * np.maximum(gap, 0)[:, None]
    rays = np.stack([(col - camera.cx) / camera.fx, (row - camera.cy) / camera.fy,
                     np.ones(len(col))], axis=1)
    inside = (body.field(z[..., None] * rays[:, None, :]).reshape(z.shape)
              <= _VISIBILITY_TOL).all(axis=1)
    return hit & inside & (gap <= thick + _VISIBILITY_TOL_DEPTH)


def _joint_pixels(camera, uvz, labels):
    """Row and column of each joint's pixel, and whether a body part is seen there."""
    col = np.clip(np.round(uvz[:, 0]).astype(int), 0, camera.width - 1)
    row = np.clip(np.round(uvz[:, 1]).astype(int), 0, camera.height - 1)
    inside = ((uvz[:, 0] > -0.5) & (uvz[:, 0] < camera.width - 0.5)
              & (uvz[:, 1] > -0.5) & (uvz[:, 1] < camera.height - 0.5))
    return row, col, inside & (labels[row, col] >= 0)


def _render_sample(seed, camera, level, held_out=False, sensor="kinect_v2", distance=None,
                   smooth=False):
    """Draw and render one sample from its own seed."""
    rng = np.random.default_rng(seed)
    if smooth:
        body, scenery, world, meta, angles = _draw_smooth_scene(rng, camera, level, held_out,
                                                                sensor, distance)
        depth, labels, _ = render(camera, scenery)
        body_depth, body_labels, _, group = trace(camera, body)
        near = body_depth < depth
        depth = np.where(near, body_depth, depth)
        labels = np.where(near, body_labels, labels)
        uvz = camera.to_image(world)
        visible = _smooth_visibility(camera, body, uvz, depth, labels, group)
    else:
        scene, world, meta, angles = _draw_scene(rng, camera, level, held_out, sensor, distance)
        depth, labels, owner = render(camera, scene)
        uvz = camera.to_image(world)
        visible = visibility(camera, scene, world, uvz, depth, labels, owner)
    noisy = sensor_noise(depth, camera, rng, sensor_model(sensor, level, rng, camera))
    return noisy, uvz, world, visible, labels, meta, angles


def _render_chunk(seeds, camera, level, held_out=False, sensor="kinect_v2", distance=None,
                  smooth=False):
    return [_render_sample(seed, camera, level, held_out, sensor, distance, smooth)
            for seed in seeds]


def make_depth_poses(n_samples=100, *, image_shape=(212, 256), camera=None,
                     difficulty="normal", bodies="training", body_model="capsules",
                     sensor="kinect_v2", distance=None, return_info=False, n_jobs=None,
                     random_state=None):
    """Render synthetic depth images of people with their 19 joints.

    Each sample is a new subject (height 1.4-2.0 m, build +-15 %; see ``bodies``) of tapered
    capsules and ellipsoids on the K2HGD skeleton, in a pose drawn inside
    anatomical joint limits (standing, walking, gesturing; and the hard
    cases: bending, crouching, kicking, arms crossing the torso or overhead,
    reaching across, turning sideways or away), standing on a floor before a
    back wall (sometimes a side wall too) with clutter (boxes, balls, poles,
    limb-like sticks). The scene is ray-cast exactly, so the nearest surface
    wins (self-occlusion included), and then corrupted like a depth sensor
    (by default a Kinect v2: axial noise growing with depth, 1 mm
    quantisation, pixels dropped or turned into flying pixels behind depth
    jumps, dropped at grazing angles, at random and outside 0.5-4.5 m).

    The camera (distance 1.8-3.2 m on "easy" to 1.5-4.0 m on "hard", or
    ``distance``; height 0.8-1.6 m, pitch -10..2 to -20..5 degrees, roll) is
    redrawn, progressively farther away, until every joint and the extreme
    points of the head, torso, hands and feet project inside the image with a
    2 pixel margin and lie inside the sensor's range with 0.1 m to spare
    (0.6-4.4 m for the Kinect v2; after 60 draws the last is kept, so a joint
    lands outside the image only in very rare cases).

    ``body_model="smooth"`` dresses the same skeleton in a smooth implicit
    surface instead (``structpose.datasets._smooth_body``), sphere-traced
    exactly: tapered limbs with rounded sections and radius profiles
    (thigh wide at the hip, calf bulge, forearm taper), a torso blended from
    pelvis, waist and chest with belly, buttocks and bust, an egg-shaped head,
    mitten, fist, flat or fingered hands and shoes, boots or bare feet, all
    blended where they meet; clothing and hair as offset surfaces (tops with
    short or long sleeves, coats, dresses, trousers, shorts, flared skirts,
    hair caps with a fall, ponytail or bun) and, in 30 % of samples, a carried
    bag, box, phone or cup. Body shapes come from six principal directions
    (mass, shoulder-to-hip ratio, limb thickness, belly, muscularity, bust),
    coefficients standard normal clipped to +-2; every joint lies inside the
    body. Sample ``i`` has the same pose and height with both body models.

    Parameters
    ----------
    n_samples : int, default=100
        Number of images.
    image_shape : (int, int), default=(212, 256)
        ``(height, width)`` in pixels.
    camera : DepthCamera, default=None
        Intrinsics; ``None`` scales the Kinect v2 intrinsics to
        ``image_shape`` (:data:`~structpose.camera.KINECT_V2_HALF` at the
        default size). Its size must equal ``image_shape``.
    difficulty : {"easy", "normal", "hard"} or float in [0, 1], default="normal"
        Level 0 ("easy"), 0.5 ("normal") or 1 ("hard"). It sets the share of
        hard poses and orientations (5 % + 75 % x level), the clutter count,
        the noise level and the range of camera distances and angles. "hard"
        is the held-out test distribution.
    bodies : {"training", "held_out"}, default="training"
        The subjects. "training" draws height, build and the trunk and limb
        factors from the ranges above; "held_out" draws every one of them
        outside its training range (heights 1.10-1.38 and 2.02-2.15 m, builds
        0.70-0.83 and 1.17-1.40, trunk and limb factors 0.80-0.90 and
        1.10-1.25), bodies no model trained on "training" images has seen:
        a check of generalisation. Sample ``i`` has the same pose with both.
        With the smooth body, "held_out" also draws every shape coefficient
        outside the training range (2.25-3.25 in magnitude).
    body_model : {"capsules", "smooth"}, default="capsules"
        The body: tapered capsules and ellipsoids, or the smooth, clothed
        implicit body described above (a richer training distribution).
    sensor : {"kinect_v2", "kinect_v1", "itop", "varied"}, default="kinect_v2"
        The sensor model (``SENSORS``): Kinect v2
        (time of flight), Kinect v1 or ITOP's Asus Xtion (structured light: depth steps,
        shadows, ragged edges), or parameters drawn per image across and beyond them.
    distance : (float, float), default=None
        Range of the horizontal camera-to-subject distance in metres, inside the
        sensor's working range less 0.1 m at each end; None: the difficulty's range
        (kept 0.5 m short of the sensor's far limit). A range too near for the body to
        fit the image, or too far for it to fit the sensor's range, keeps the 60th draw.
    return_info : bool, default=False
        Also return a :class:`~sklearn.utils.Bunch` of ground truth.
    n_jobs : int, default=None
        Parallel workers (joblib); the result does not depend on it.
    random_state : int, RandomState instance or None, default=None
        Seeds one independent stream per sample, so sample ``i`` is the same
        whatever ``n_samples`` and ``n_jobs``.

    Returns
    -------
    X : ndarray of shape (n_samples, height, width), float32
        Depth in metres, 0 = no reading.
    y : ndarray of shape (n_samples, 19, 3), float64
        ``(u, v, depth)`` per joint in :data:`~structpose.skeleton.K2HGD`
        order: column and row in (sub-)pixels and the camera-frame z of the
        joint centre in metres, so ``camera.to_world(y)`` gives the 3-D joints.
    info : Bunch, only when ``return_info=True``
        world : ndarray of shape (n_samples, 19, 3)
            Camera-frame joint centres (metres; x right, y down, z forward).
        visible : ndarray of shape (n_samples, 19), bool
            Joint inside the image and not occluded: the nearest surface on
            its pixel's ray (noise-free render) belongs to a body primitive
            that contains the joint centre and lies no farther in front of
            the joint than that primitive's largest radius plus 3 cm (so a
            knee seen end-on through its own thigh counts as occluded). On
            the smooth body: the surface is the body's (clothing and hair
            included, carried objects not), the ray stays inside the body
            from it to the joint's depth, and it lies no farther in front of
            the joint than the largest semi-axis of the body part it belongs
            to (a smooth-min group of limbs) plus its clothing's thickness
            plus 3 cm.
        labels : ndarray of shape (n_samples, height, width), int16
            Body-part label map of the noise-free render: the K2HGD index of
            the joint owning the surface (a limb's capsule is split at its
            middle between its two joints; torso ellipsoids belong to the spine
            joints; on the smooth body, clothing and hair take the label of the
            part they cover), -1 for floor, wall, clutter, carried objects and
            no surface. Pixels dropped by the noise keep their label.
        camera : DepthCamera
            The camera the images were rendered with.
        subject_height, build : ndarray of shape (n_samples,)
            Metres; thickness factor (smooth body: the geometric mean of its
            radius multipliers).
        pose_category : ndarray of shape (n_samples,), str
            The pose family each sample was drawn from.
        hard : ndarray of shape (n_samples,), bool
            Drawn from the hard poses and orientations.
        yaw, camera_pitch, camera_roll : ndarray of shape (n_samples,)
            Degrees (yaw 0: facing the camera).
        camera_distance, camera_height, wall_distance : ndarray of shape (n_samples,)
            Metres.
        angles : dict of str to ndarray of shape (n_samples,)
            Joint angles in degrees, one entry per degree of freedom.
        limits : dict of str to (float, float)
            The range of each angle.
        difficulty : float
            The numeric difficulty level, in [0, 1].
        shape_coefficients : ndarray of shape (n_samples, 6), smooth body only
            Coefficients on the principal directions of body shape
            (``_smooth_body.SHAPE_DIRECTIONS``).
        outfit : ndarray of shape (n_samples,), str, smooth body only
            "top/bottom/hair/right hand/left hand/feet/carried object".

    Raises
    ------
    ValueError
        If ``n_samples`` < 1, ``image_shape`` is not two integers >= 16,
        ``difficulty`` or ``sensor`` is unknown or out of range, ``bodies`` or
        ``body_model`` is unknown, ``distance`` is not an increasing pair inside
        the sensor's range, or ``camera`` does not match ``image_shape``.

    Examples
    --------
    >>> from structpose.datasets.synthetic import make_depth_poses
    >>> X, y = make_depth_poses(4, random_state=0)
    >>> X.shape, y.shape
    ((4, 212, 256), (4, 19, 3))
    """
    check_positive(n_samples, "n_samples", integer=True)
    camera = check_camera(camera, image_shape)
    level = check_difficulty(difficulty)
    held_out = check_bodies(bodies)
    smooth = check_body_model(body_model)
    sensor, distance = check_sensor(sensor, distance)
    return render_samples(sample_seeds(n_samples, random_state), camera, level,
                          held_out=held_out, smooth=smooth, sensor=sensor, distance=distance,
                          return_info=return_info, n_jobs=n_jobs)


def render_chunks(n_samples, n_jobs):
    """The samples' indices in chunks for ``n_jobs`` workers: about four chunks per worker."""
    return [c for c in np.array_split(np.arange(n_samples),
                                      min(n_samples, 4 * effective_n_jobs(n_jobs))) if len(c)]


def sample_seeds(n_samples, random_state):
    """One independent seed per sample: sample ``i``'s is the same whatever ``n_samples``."""
    entropy = check_random_state(random_state).randint(0, 2 ** 32, size=4, dtype=np.uint64)
    return np.random.SeedSequence([int(e) for e in entropy]).spawn(int(n_samples))


def render_samples(seeds, camera, level, *, held_out=False, smooth=False, sensor="kinect_v2",
                   distance=None, return_info=False, n_jobs=None):
    """``make_depth_poses`` for given per-sample ``seeds``, a validated camera, level,
    body distribution, body model (``smooth``), sensor and distance range."""
    n_samples = len(seeds)
    X = np.empty((n_samples, camera.height, camera.width), np.float32)
    n_joints = K2HGD.n_joints
    y = np.empty((n_samples, n_joints, 3))
    world = np.empty((n_samples, n_joints, 3))
    visible = np.empty((n_samples, n_joints), bool)
    labels = (np.empty((n_samples, camera.height, camera.width), np.int16) if return_info
              else None)
    meta, angles = [], []

    def store(i, sample):
        X[i], y[i], world[i], visible[i], label_map, sample_meta, sample_angles = sample
        if labels is not None:
            labels[i] = label_map
        meta.append(sample_meta)
        angles.append(sample_angles)

    if effective_n_jobs(n_jobs) == 1:
        for i, seed in enumerate(seeds):
            store(i, _render_sample(seed, camera, level, held_out, sensor, distance, smooth))
    else:
        chunks = render_chunks(n_samples, n_jobs)
        results = Parallel(n_jobs=n_jobs)(
            delayed(_render_chunk)([seeds[i] for i in chunk], camera, level, held_out, sensor,
                                   distance, smooth)
            for chunk in chunks)
        for chunk in chunks:
            for i, sample in zip(chunk, results.pop(0)):   # free each chunk once copied
                store(i, sample)

    if not return_info:
        return X, y
    info = Bunch(world=world, visible=visible, labels=labels, camera=camera, difficulty=level,
                 limits=dict(LIMITS),
                 angles={name: np.array([a[name] for a in angles]) for name in LIMITS})
    for key in meta[0]:
        info[key] = np.array([m[key] for m in meta])
    return X, y, info
