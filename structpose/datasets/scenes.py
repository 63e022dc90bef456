"""Scenes beyond one still person: several people per image, and motion sequences.

:func:`make_multi_person_poses` renders one to several of the capsule
subjects of :func:`~structpose.datasets.make_depth_poses` in one scene,
occluding each other; :func:`make_depth_sequences` renders one subject
moving smoothly in front of a still camera, frame by frame, for temporal
smoothing. Both use the same subjects, poses, scenery, ray casting and
sensor models as :func:`~structpose.datasets.make_depth_poses`.
"""

import numbers

import numpy as np
from joblib import Parallel, delayed, effective_n_jobs
from sklearn.utils import Bunch

from ..skeleton import K2HGD
from ..utils.validation import check_positive
from ._body import body_primitives, extreme_points, lowest_point, sample_subject
from ._noise import sensor_noise
from ._poses import LIMITS, forward_kinematics, sample_pose
from ._render import render
from ._scene import sample_layout
from ._sensor import sensor_model
from .synthetic import (check_bodies, check_camera, check_difficulty, check_sensor, draw_pose,
                        hard_share, place, render_chunks, sample_seeds, visibility)

__all__ = ["make_multi_person_poses", "make_depth_sequences", "MAX_PEOPLE"]

MAX_PEOPLE = 4
"""The most people :func:`make_multi_person_poses` puts in one scene."""


def _parallel(render_chunk, seeds, n_jobs, *args):
    """``render_chunk(seeds, *args)`` over chunks of ``seeds``, the samples in order."""
    if effective_n_jobs(n_jobs) == 1:
        return render_chunk(seeds, *args)
    chunks = render_chunks(len(seeds), n_jobs)
    results = Parallel(n_jobs=n_jobs)(delayed(render_chunk)([seeds[i] for i in chunk], *args)
                                      for chunk in chunks)
    return [sample for result in results for sample in result]


def _check_n_people(n_people):
    """``n_people`` validated: an int or an increasing ``(low, high)`` pair in 0..MAX_PEOPLE."""
    expected = f"an int or a (low, high) pair of ints with 0 <= low <= high <= {MAX_PEOPLE}"
    pair = (n_people, n_people) if isinstance(n_people, numbers.Integral) else n_people
    if (isinstance(pair, (str, bytes)) or not hasattr(pair, "__len__") or len(pair) != 2
            or not all(isinstance(k, numbers.Integral) and not isinstance(k, (bool, np.bool_))
                       for k in pair)
            or not 0 <= pair[0] <= pair[1] <= MAX_PEOPLE):
        raise ValueError(f"n_people must be {expected}, got {n_people!r}")
    return int(pair[0]), int(pair[1])


def _draw_group_scene(rng, camera, level, n_people, held_out, sensor, distance):
    """Draw ``n_people`` subjects (and one unrendered stand-in when 0), their layout and a scene.

    Returns
    -------
    bodies : list of Primitives
        Each present person's body in the camera frame.
    scenery : Primitives
    world : list of ndarray of shape (19, 3)
        Each present person's camera-frame joints.
    people : list of dict
        Per present person: height, pose category, hard flag, yaw.
    meta : dict
        Camera distance, height, pitch and roll, wall distance.
    """
    drawn = []
    for _ in range(max(n_people, 1)):
        hard, subject, category, angles, joints, frames = draw_pose(rng, level, held_out)
        body = body_primitives(joints, frames, subject)
        lift = np.array([0.0, -lowest_point(body), 0.0])
        drawn.append((hard, subject.height, category, joints + lift,
                      body.transformed(np.eye(3), lift), extreme_points(body) + lift))
    rotations, offsets, yaws = sample_layout(rng, [d[3] for d in drawn], level,
                                             [d[0] for d in drawn])
    group = [(d, rotation, offset, yaw) for d, rotation, offset, yaw
             in zip(drawn, rotations, offsets, yaws) if rotation is not None]
    joints = [d[3] @ rotation.T + offset for d, rotation, offset, _ in group]
    extremes = [d[5] @ rotation.T + offset for d, rotation, offset, _ in group]
    placement, scenery, wall = place(rng, camera, level, group[0][0][0], np.concatenate(joints),
                                     np.concatenate(extremes), np.concatenate(joints), sensor,
                                     distance)
    if n_people == 0:
        group, joints = [], []
    bodies = [d[4].transformed(placement.rotation @ rotation,
                               placement.rotation @ offset + placement.translation)
              for d, rotation, offset, _ in group]
    people = [dict(subject_height=d[1], pose_category=d[2], hard=d[0],
                   yaw=float((placement.yaw + yaw + 180.0) % 360.0 - 180.0))
              for d, _, _, yaw in group]
    meta = dict(camera_distance=placement.distance, camera_height=placement.camera_height,
                camera_pitch=placement.pitch, camera_roll=placement.roll, wall_distance=wall)
    return bodies, scenery, [placement.to_camera(j) for j in joints], people, meta


def _render_group_sample(seed, camera, level, n_people, held_out, sensor, distance):
    """Draw and render one multi-person scene from its own seed."""
    rng = np.random.default_rng(seed)
    count = int(rng.integers(n_people[0], n_people[1] + 1))
    bodies, scenery, world, people, meta = _draw_group_scene(rng, camera, level, count,
                                                             held_out, sensor, distance)
    scene = scenery
    for body in reversed(bodies):
        scene = body + scene
    depth, labels, owner = render(camera, scene)
    # owner indexes cones, then ellipsoids, then boxes, then planes: each person's run of each
    person_of = np.concatenate(
        [np.concatenate([np.full(len(getattr(b, field)), k) for k, b in enumerate(bodies)]
                        + [np.full(len(getattr(scenery, field)), -1)])
         for field in ("cone_ra", "ell_labels", "box_labels", "plane_offset")]).astype(np.int8)
    person = np.where(owner >= 0, person_of[np.maximum(owner, 0)], -1).astype(np.int8)
    uvz = [camera.to_image(w) for w in world]
    visible = [visibility(camera, scene, w, u, depth, labels, owner) for w, u in zip(world, uvz)]
    noisy = sensor_noise(depth, camera, rng, sensor_model(sensor, level, rng, camera))
    order = np.argsort([w[4, 2] for w in world], kind="stable")    # nearest hip first
    remap = np.full(len(world) + 1, -1, np.int8)
    remap[order] = np.arange(len(world))
    person = remap[person]       # -1 maps through the last entry
    return (noisy, [uvz[i] for i in order], [world[i] for i in order],
            [visible[i] for i in order], labels, person, [people[i] for i in order], meta)


def _render_group_chunk(seeds, *args):
    return [_render_group_sample(seed, *args) for seed in seeds]


def make_multi_person_poses(n_samples=100, *, n_people=(1, 3), image_shape=(212, 256),
                            camera=None, difficulty="normal", bodies="training",
                            sensor="kinect_v2", distance=None, return_info=False, n_jobs=None,
                            random_state=None):
    """Render depth images of scenes with several people and their 19 joints each.

    The people are :func:`~structpose.datasets.make_depth_poses`' capsule subjects, each with
    its own subject, pose, hard flag and yaw, standing beside each other
    (0.6-1.3 m apart) or one behind another (0.8-1.6 m farther from the
    camera), hip centres at least 0.5 m and all joints at least 0.2 m apart
    on the floor plan, so that they occlude but never interpenetrate each
    other. The camera is placed, as for one person, so that every person's
    joints and extreme points are in view, and the floor, walls, clutter
    (kept clear of everyone) and sensor noise are drawn as for one person.
    A person whose layout cannot be drawn in 30 tries is left out, so a few
    scenes hold fewer people than drawn. Scenes with nobody are rendered
    around an invisible stand-in.

    Parameters
    ----------
    n_samples : int, default=100
    n_people : int or (int, int), default=(1, 3)
        People per scene, drawn uniformly from ``low..high`` (inclusive),
        ``0 <= low <= high <= MAX_PEOPLE`` (4); ``0`` renders empty scenes.
    image_shape, camera, difficulty, bodies, sensor, distance, n_jobs, random_state
        As in :func:`~structpose.datasets.make_depth_poses`; ``distance`` ranges over the
        distance to the group's centre.
    return_info : bool, default=False
        Also return a :class:`~sklearn.utils.Bunch` of ground truth.

    Returns
    -------
    X : ndarray of shape (n_samples, height, width), float32
        Depth in metres, 0 = no reading.
    y : ndarray of shape (n_samples, max_people, 19, 3), float64
        ``(u, v, depth)`` of each person's joints (as in
        :func:`~structpose.datasets.make_depth_poses`), nearest person (by hip depth) first;
        ``max_people`` is ``n_people``'s high end and absent people are rows
        of NaN, the convention of :func:`structpose.metrics.multi_person_scores`.
    info : Bunch, only when ``return_info=True``
        present : ndarray of shape (n_samples, max_people), bool
            Which slots hold a person.
        n_people : ndarray of shape (n_samples,), int
            People in each scene.
        world : ndarray of shape (n_samples, max_people, 19, 3)
            Camera-frame joints (metres), NaN where absent.
        visible : ndarray of shape (n_samples, max_people, 19), bool
            As in :func:`~structpose.datasets.make_depth_poses`; another person in front of a
            joint occludes it. False where absent.
        person : ndarray of shape (n_samples, height, width), int8
            Index (into ``y``'s second axis) of the person whose surface
            each pixel of the noise-free render shows, -1 for scenery.
        labels : ndarray of shape (n_samples, height, width), int16
            Part labels of the noise-free render, as in
            :func:`~structpose.datasets.make_depth_poses`.
        subject_height, yaw : ndarray of shape (n_samples, max_people)
            Metres; degrees from facing the camera. NaN where absent.
        pose_category : ndarray of shape (n_samples, max_people), str
            "" where absent.
        hard : ndarray of shape (n_samples, max_people), bool
            Drawn from the hard poses and orientations; False where absent.
        camera_distance, camera_height, camera_pitch, camera_roll, wall_distance : ndarray of shape (n_samples,)
            Of the scene (distances to the group's centre).
        camera : DepthCamera
            The camera the images were rendered with.
        difficulty : float
            The numeric difficulty level, in [0, 1].

    Raises
    ------
    ValueError
        If ``n_people`` is not an int or a non-decreasing pair in 0..4, or any other argument is invalid as for
        :func:`~structpose.datasets.make_depth_poses`.

    Examples
    --------
    >>> from structpose.datasets import make_multi_person_poses
    >>> X, y = make_multi_person_poses(2, n_people=(2, 2), random_state=0)
    >>> X.shape, y.shape
    ((2, 212, 256), (2, 2, 19, 3))
    """
    check_positive(n_samples, "n_samples", integer=True)
    n_people = _check_n_people(n_people)
    camera = check_camera(camera, image_shape)
    level = check_difficulty(difficulty)
    held_out = check_bodies(bodies)
    sensor, distance = check_sensor(sensor, distance)
    samples = _parallel(_render_group_chunk, sample_seeds(n_samples, random_state), n_jobs,
                        camera, level, n_people, held_out, sensor, distance)
    P, J = n_people[1], K2HGD.n_joints
    X = np.stack([sample[0] for sample in samples]).astype(np.float32, copy=False)
    y = np.full((n_samples, P, J, 3), np.nan)
    world = np.full((n_samples, P, J, 3), np.nan)
    visible = np.zeros((n_samples, P, J), bool)
    height, yaw = np.full((n_samples, P), np.nan), np.full((n_samples, P), np.nan)
    category, hard = np.full((n_samples, P), "", dtype=object), np.zeros((n_samples, P), bool)
    for i, (_, uvz, joints, seen, _, _, people, _) in enumerate(samples):
        for k, person in enumerate(people):
            y[i, k], world[i, k], visible[i, k] = uvz[k], joints[k], seen[k]
            height[i, k], yaw[i, k] = person["subject_height"], person["yaw"]
            category[i, k], hard[i, k] = person["pose_category"], person["hard"]
    if not return_info:
        return X, y
    present = ~np.isnan(y).all(axis=(-2, -1))
    info = Bunch(present=present, n_people=present.sum(axis=1), world=world, visible=visible,
                 person=np.stack([sample[5] for sample in samples]),
                 labels=np.stack([sample[4] for sample in samples]),
                 subject_height=height, yaw=yaw, pose_category=category.astype(str), hard=hard,
                 camera=camera, difficulty=level)
    for key in samples[0][7]:
        info[key] = np.array([sample[7][key] for sample in samples])
    return X, y, info




def _catmull_rom(keys, t):
    """Values of the Catmull-Rom spline through ``keys`` (n_keys, d) at times ``t`` (in keys)."""
    i = np.clip(np.floor(t).astype(int), 0, len(keys) - 2)
    f = (t - i)[:, None]
    p0, p1 = keys[np.maximum(i - 1, 0)], keys[i]
    p2, p3 = keys[i + 1], keys[np.minimum(i + 2, len(keys) - 1)]
    return 0.5 * (2 * p1 + (p2 - p0) * f + (2 * p0 - 5 * p1 + 4 * p2 - p3) * f ** 2
                  + (3 * p1 - p0 - 3 * p2 + p3) * f ** 3)


def _render_sequence(seed, camera, level, n_frames, step, held_out, sensor, distance):
    """Draw and render one motion sequence from its own seed."""
    rng = np.random.default_rng(seed)
    hard = bool(rng.random() < hard_share(level))
    subject = sample_subject(rng, held_out)
    names = list(LIMITS)
    n_keys = (n_frames - 1) // step + 2
    keys = np.array([[angles[name] for name in names]
                     for _, angles in (sample_pose(rng, hard) for _ in range(n_keys))])
    low, high = np.array([LIMITS[name] for name in names]).T
    # the spline may overshoot the keys: clipped back into the joint limits
    angles = np.clip(_catmull_rom(keys, np.arange(n_frames) / step), low, high)
    bodies, skeletons, extremes = [], [], []
    for frame_angles in angles:
        joints, frames = forward_kinematics(dict(zip(names, frame_angles)), subject.height)
        body = body_primitives(joints, frames, subject)
        lift = np.array([0.0, -lowest_point(body), 0.0])
        bodies.append(body.transformed(np.eye(3), lift))
        skeletons.append(joints + lift)
        extremes.append(extreme_points(body) + lift)
    skeletons = np.array(skeletons)
    # one camera and room for the whole sequence, every frame's body in view
    placement, scenery, wall = place(rng, camera, level, hard, skeletons.reshape(-1, 3),
                                     np.concatenate(extremes), skeletons.reshape(-1, 3), sensor,
                                     distance)
    noise = sensor_model(sensor, level, rng, camera)
    X = np.empty((n_frames, camera.height, camera.width), np.float32)
    world = placement.to_camera(skeletons)
    uvz = camera.to_image(world)
    seen = np.empty((n_frames, K2HGD.n_joints), bool)
    for t, body in enumerate(bodies):
        scene = body.transformed(placement.rotation, placement.translation) + scenery
        depth, labels, owner = render(camera, scene)
        seen[t] = visibility(camera, scene, world[t], uvz[t], depth, labels, owner)
        X[t] = sensor_noise(depth, camera, rng, noise)
    meta = dict(hard=hard, subject_height=subject.height, yaw=placement.yaw,
                camera_distance=placement.distance, camera_height=placement.camera_height,
                camera_pitch=placement.pitch, wall_distance=wall)
    return X, uvz, world, seen, meta


def _render_sequence_chunk(seeds, *args):
    return [_render_sequence(seed, *args) for seed in seeds]


def make_depth_sequences(n_sequences=4, n_frames=60, *, fps=30.0, keyframe_interval=1.0,
                         image_shape=(212, 256), camera=None, difficulty="normal",
                         bodies="training", sensor="kinect_v2", distance=None,
                         return_info=False, n_jobs=None, random_state=None):
    """Render depth video of one person moving smoothly before a still camera.

    Each sequence is one capsule subject of
    :func:`~structpose.datasets.make_depth_poses` whose joint angles follow a
    Catmull-Rom spline (continuous velocity, clipped into the joint limits)
    through poses drawn every ``keyframe_interval`` seconds by the same pose
    sampler, feet kept on the floor. The camera, room, clutter and sensor
    parameters are drawn once per sequence (every frame's body in view) and
    the sensor noise afresh for every frame, as a real stream's.

    Parameters
    ----------
    n_sequences : int, default=4
    n_frames : int, default=60
        Frames per sequence (at least 2).
    fps : float, default=30.0
        Frames per second (Kinect v2: 30).
    keyframe_interval : float, default=1.0
        Seconds between the drawn poses, at least one frame; the spline
        reaches each at its time.
    image_shape, camera, difficulty, bodies, sensor, distance, n_jobs, random_state
        As in :func:`~structpose.datasets.make_depth_poses`; ``random_state``
        seeds one stream per sequence.
    return_info : bool, default=False
        Also return a :class:`~sklearn.utils.Bunch` of ground truth.

    Returns
    -------
    X : ndarray of shape (n_sequences, n_frames, height, width), float32
        Depth in metres, 0 = no reading.
    y : ndarray of shape (n_sequences, n_frames, 19, 3), float64
        ``(u, v, depth)`` of the joints, as in
        :func:`~structpose.datasets.make_depth_poses`.
    info : Bunch, only when ``return_info=True``
        world : ndarray of shape (n_sequences, n_frames, 19, 3)
            Camera-frame joints, metres.
        visible : ndarray of shape (n_sequences, n_frames, 19), bool
            As in :func:`~structpose.datasets.make_depth_poses`.
        hard, subject_height, yaw, camera_distance, camera_height, camera_pitch, wall_distance : ndarray of shape (n_sequences,)
            Per sequence, as in :func:`~structpose.datasets.make_depth_poses`.
        camera : DepthCamera
            The camera the images were rendered with.
        fps : float
            Frames per second.

    Raises
    ------
    ValueError
        If ``n_sequences`` < 1, ``n_frames`` < 2, ``fps`` <= 0,
        ``keyframe_interval`` is shorter than a frame, or
        another argument is invalid as for
        :func:`~structpose.datasets.make_depth_poses`.

    Examples
    --------
    >>> from structpose.datasets import make_depth_sequences
    >>> X, y = make_depth_sequences(2, 10, random_state=0)
    >>> X.shape, y.shape
    ((2, 10, 212, 256), (2, 10, 19, 3))
    """
    check_positive(n_sequences, "n_sequences", integer=True)
    check_positive(n_frames, "n_frames", integer=True)
    if n_frames < 2:
        raise ValueError(f"n_frames must be at least 2, got {n_frames}")
    check_positive(fps, "fps")
    check_positive(keyframe_interval, "keyframe_interval")
    if not keyframe_interval >= 1.0 / fps:
        raise ValueError(f"keyframe_interval must be at least one frame (1 / fps = {1 / fps:g} "
                         f"s), got {keyframe_interval!r}")
    camera = check_camera(camera, image_shape)
    level = check_difficulty(difficulty)
    held_out = check_bodies(bodies)
    sensor, distance = check_sensor(sensor, distance)
    step = max(int(round(keyframe_interval * fps)), 1)
    sequences = _parallel(_render_sequence_chunk, sample_seeds(n_sequences, random_state),
                          n_jobs, camera, level, int(n_frames), step, held_out, sensor, distance)
    X = np.stack([s[0] for s in sequences])
    y = np.stack([s[1] for s in sequences])
    if not return_info:
        return X, y
    info = Bunch(world=np.stack([s[2] for s in sequences]),
                 visible=np.stack([s[3] for s in sequences]), camera=camera, fps=float(fps))
    for key in sequences[0][4]:
        info[key] = np.array([s[4][key] for s in sequences])
    return X, y, info
