"""Tests of the synthetic depth renderer (make_depth_poses and its parts)."""

import numpy as np
import pytest

from structpose.camera import KINECT_V2_HALF, DepthCamera
from structpose.datasets._body import (HELD_OUT_RANGES, PROPORTIONS, TRAINING_RANGES, Subject,
                                      body_primitives, sample_subject)
from structpose.datasets._noise import kinect_noise
from structpose.datasets._poses import LIMITS, forward_kinematics, sample_pose
from structpose.datasets._render import (Primitives, intersect_boxes, intersect_ellipsoids,
                                         intersect_round_cones, render)
from structpose.datasets.synthetic import make_depth_poses
from structpose.skeleton import K2HGD

J = {name: k for k, name in enumerate(K2HGD.names)}


@pytest.fixture(scope="module")
def normal():
    return make_depth_poses(24, difficulty="normal", return_info=True, random_state=0)


@pytest.fixture(scope="module")
def hard():
    return make_depth_poses(24, difficulty="hard", return_info=True, random_state=1)


@pytest.fixture(scope="module")
def easy():
    return make_depth_poses(24, difficulty="easy", return_info=True, random_state=1)


def _at_joints(image, y):
    """Values of a (N, H, W) stack at each joint's rounded pixel, (N, 19)."""
    n = np.arange(len(y))[:, None]
    return image[n, np.round(y[..., 1]).astype(int), np.round(y[..., 0]).astype(int)]


# -- contract ------------------------------------------------------------------

def test_shapes_dtypes_and_info(normal):
    X, y, info = normal
    assert X.shape == (24, 212, 256) and X.dtype == np.float32
    assert y.shape == (24, 19, 3) and y.dtype == np.float64
    assert info.world.shape == (24, 19, 3)
    assert info.visible.shape == (24, 19) and info.visible.dtype == bool
    assert info.labels.shape == (24, 212, 256) and info.labels.dtype == np.int16
    assert info.camera == KINECT_V2_HALF
    assert set(np.unique(info.labels)) <= set(range(-1, 19))
    assert set(info.angles) == set(LIMITS)
    assert ((1.4 <= info.subject_height) & (info.subject_height <= 2.0)).all()


def test_default_return_is_pair():
    out = make_depth_poses(2, random_state=0)
    assert len(out) == 2


def test_same_seed_same_data_and_independent_of_n_jobs():
    X1, y1 = make_depth_poses(6, random_state=7)
    X2, y2 = make_depth_poses(6, random_state=7, n_jobs=2)
    X3, y3 = make_depth_poses(3, random_state=7)
    np.testing.assert_array_equal(X1, X2)
    np.testing.assert_array_equal(y1, y2)
    # One stream per sample: a shorter run is a prefix of a longer one.
    np.testing.assert_array_equal(X1[:3], X3)
    X4, _ = make_depth_poses(3, random_state=8)
    assert not np.array_equal(X3, X4)


def test_joints_back_project_to_world(normal):
    X, y, info = normal
    np.testing.assert_allclose(info.camera.to_world(y), info.world, atol=1e-9)


def test_whole_person_in_view(normal, hard):
    for X, y, info in (normal, hard):
        H, W = X.shape[1:]
        assert ((y[..., 0] >= 0) & (y[..., 0] <= W - 1)).all()
        assert ((y[..., 1] >= 0) & (y[..., 1] <= H - 1)).all()
        assert ((y[..., 2] > 1.0) & (y[..., 2] < 4.4)).all()


def test_other_image_shape_scales_the_kinect_camera():
    X, y, info = make_depth_poses(2, image_shape=(106, 128), return_info=True, random_state=0)
    assert X.shape == (2, 106, 128)
    assert info.camera.fx == pytest.approx(KINECT_V2_HALF.fx / 2)
    assert ((y[..., 0] >= 0) & (y[..., 0] <= 127)).all()


@pytest.mark.parametrize("kwargs, match", [
    ({"n_samples": 0}, "n_samples"),
    ({"image_shape": (212,)}, "image_shape"),
    ({"image_shape": (212.0, 256)}, "image_shape"),
    ({"image_shape": (8, 256)}, "image_shape"),
    ({"difficulty": "medium"}, "difficulty"),
    ({"difficulty": 1.5}, "difficulty"),
    ({"difficulty": None}, "difficulty"),
    ({"camera": KINECT_V2_HALF.scaled(2.0)}, "camera"),
    ({"bodies": "children"}, "bodies"),
    ({"bodies": None}, "bodies"),
])
def test_bad_input_raises_value_error_naming_the_argument(kwargs, match):
    kwargs = {"n_samples": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        make_depth_poses(**kwargs)


@pytest.mark.parametrize("n_samples", [2.5, True, "3"])
def test_n_samples_must_be_an_integer(n_samples):
    with pytest.raises(TypeError, match="n_samples must be an integer"):
        make_depth_poses(n_samples)


def test_camera_must_be_a_depth_camera():
    with pytest.raises(TypeError, match="camera"):
        make_depth_poses(1, camera=(1, 2, 3))


def test_float_difficulty_matches_named_level():
    X1, _ = make_depth_poses(2, difficulty=1.0, random_state=3)
    X2, _ = make_depth_poses(2, difficulty="hard", random_state=3)
    np.testing.assert_array_equal(X1, X2)


# -- geometry of the rendered scene --------------------------------------------

def test_visible_joints_lie_just_behind_the_surface(normal, hard):
    for X, y, info in (normal, hard):
        depth = _at_joints(X, y).astype(float)
        ok = info.visible & (depth > 0)
        gap = (y[..., 2] - depth)[ok]
        # The surface is the front of a primitive containing the joint: at
        # most its largest semi-axis (about 0.25 m) in front, never behind
        # beyond the noise; flying pixels (a mix of two surfaces) excepted.
        assert ok.sum() > 300
        assert np.mean(gap < 0.28) > 0.99
        assert np.mean(gap > -0.04) > 0.99
        assert 0.02 < np.median(gap) < 0.12


def test_occluded_joints_have_a_nearer_surface(hard):
    X, y, info = hard
    depth = _at_joints(X, y).astype(float)
    occluded = ~info.visible & (depth > 0)
    assert occluded.sum() >= 10
    assert np.mean(depth[occluded] < y[..., 2][occluded] - 0.04) > 0.95


def test_visible_joint_pixels_are_labelled_with_body_parts(normal):
    X, y, info = normal
    assert (_at_joints(info.labels, y)[info.visible] >= 0).all()


def test_label_map_matches_the_body(normal):
    X, y, info = normal
    cam = info.camera
    rows, cols = np.indices(X.shape[1:])
    for i in range(len(X)):
        body = (info.labels[i] >= 0) & (X[i] > 0)
        uvz = np.stack([cols[body], rows[body], X[i][body]], axis=1)
        points = cam.to_world(uvz)
        owner = info.labels[i][body]
        # A labelled surface point is near its joint: within half the longest
        # adjacent segment plus the thickest radius and the noise (flying
        # pixels, which mix two surfaces, excepted).
        dist = np.linalg.norm(points - info.world[i, owner], axis=1)
        assert (dist < 0.6 * 0.246 * info.subject_height[i] + 0.3).mean() > 0.99
        # Pixels away from the person's bounding box are scenery.
        u0, v0 = y[i, :, :2].min(axis=0) - 25
        u1, v1 = y[i, :, :2].max(axis=0) + 25
        outside = (cols < u0) | (cols > u1) | (rows < v0) | (rows > v1)
        assert (info.labels[i][outside] == -1).all()
        assert body.sum() > 100


def test_segment_lengths_follow_the_proportions(normal):
    X, y, info = normal
    H = info.subject_height[:, None]
    segments = {("RightShoulder", "RightElbow"): "upper_arm",
                ("LeftElbow", "LeftWrist"): "forearm",
                ("RightWrist", "RightHand"): "hand",
                ("LeftHip", "LeftKnee"): "thigh",
                ("RightKnee", "RightFoot"): "shank",
                ("DownSpine", "MiddleSpine"): "spine_lower",
                ("MiddleSpine", "UpperSpine"): "spine_middle",
                ("UpperSpine", "Neck"): "spine_upper",
                ("Neck", "Head"): "neck_head",
                ("Neck", "LeftShoulder"): "shoulder",
                ("DownSpine", "RightHip"): "hip"}
    for (a, b), name in segments.items():
        length = np.linalg.norm(info.world[:, J[a]] - info.world[:, J[b]], axis=-1)
        np.testing.assert_allclose(length, PROPORTIONS[name] * H[:, 0], rtol=1e-9)


def test_angles_within_limits_and_match_the_geometry(normal, hard):
    for X, y, info in (normal, hard):
        for name, (lo, hi) in LIMITS.items():
            assert ((info.angles[name] >= lo) & (info.angles[name] <= hi)).all(), name
        w = info.world
        for side in ("Right", "Left"):
            for a, b, c, dof in (("Shoulder", "Elbow", "Wrist", "elbow_flexion"),
                                 ("Hip", "Knee", "Foot", "knee_flexion")):
                u = w[:, J[side + b]] - w[:, J[side + a]]
                v = w[:, J[side + c]] - w[:, J[side + b]]
                cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
                bend = np.degrees(np.arccos(np.clip(cos, -1, 1)))
                np.testing.assert_allclose(bend, info.angles[f"{side.lower()}_{dof}"],
                                           atol=1e-6)


def test_right_side_appears_on_the_image_left_when_facing_the_camera(easy):
    X, y, info = easy
    facing = np.abs(info.yaw) < 45
    assert facing.sum() > 10
    for name in ("Shoulder", "Hip"):
        right, left = y[facing, J["Right" + name], 0], y[facing, J["Left" + name], 0]
        assert (right < left).all()


def test_feet_on_the_floor(normal):
    # The lowest body point touches the floor, so the lower foot is near it.
    X, y, info = normal
    pitch, roll = np.radians(info.camera_pitch), np.radians(info.camera_roll)
    # The floor's upward normal in the (pitched, rolled) camera frame.
    up = np.stack([np.sin(roll) * np.cos(pitch), -np.cos(roll) * np.cos(pitch),
                   np.sin(pitch)], axis=1)
    height = info.camera_height[:, None] + np.einsum("nkj,nj->nk", info.world, up)
    lowest_foot = height[:, [J["RightFoot"], J["LeftFoot"]]].min(axis=1)
    assert (lowest_foot > 0.02).all() and (lowest_foot < 0.2).all()


def test_hard_has_more_self_occlusion_and_hard_poses_than_easy(easy, hard):
    assert (~hard[2].visible).mean() > 2 * (~easy[2].visible).mean()
    assert hard[2].hard.mean() > easy[2].hard.mean() + 0.4
    assert np.abs(hard[2].yaw).max() > 90 > np.abs(easy[2].yaw).max()


# -- noise ---------------------------------------------------------------------

def test_depth_is_quantised_to_millimetres_and_in_range(normal):
    X = normal[0]
    valid = X[X > 0].astype(float)
    np.testing.assert_allclose(valid * 1000, np.round(valid * 1000), atol=1e-3)
    assert valid.min() >= 0.5 and valid.max() <= 4.5


def test_holes_on_the_body_in_a_plausible_range(normal):
    X, y, info = normal
    body = info.labels >= 0
    holes = (X[body] == 0).mean()
    assert 0.002 < holes < 0.15


def test_noise_statistics_on_a_flat_wall():
    cam = KINECT_V2_HALF
    depth = np.full(cam.image_shape, 3.0)
    rng = np.random.default_rng(0)
    noisy = kinect_noise(depth, cam, rng, level=1.0).astype(float)
    valid = noisy > 0
    # Kinect model at 3 m: 1.2 mm + 1.9 mm * 2.6^2 = 14 mm.
    assert np.std(noisy[valid]) == pytest.approx(0.0140, rel=0.1)
    assert 0.001 < 1 - valid.mean() < 0.03
    near = kinect_noise(np.full(cam.image_shape, 0.3), cam, rng, level=0.0)
    assert (near == 0).all()


def test_noise_drops_or_mixes_pixels_behind_depth_jumps():
    cam = KINECT_V2_HALF
    depth = np.full(cam.image_shape, 3.0)
    depth[:, 128:] = 2.0           # a step: columns 127 (far side) and 128 (near side)
    far, near = [], []
    for seed in range(20):
        noisy = kinect_noise(depth, cam, np.random.default_rng(seed), level=0.5)
        far.append(noisy[:, 127])
        near.append(noisy[:, 128])
    far, near = np.concatenate(far), np.concatenate(near)
    assert 0.4 < (far == 0).mean() < 0.6           # dropped with probability 0.5
    flying = (far > 2.1) & (far < 2.9)             # a third of the rest, mixed
    assert 0.08 < flying.mean() < 0.25
    assert (near == 0).mean() < 0.05               # the near side is kept


# -- renderer ------------------------------------------------------------------

def _rays(n, rng):
    dx, dy = rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n)
    return dx, dy, 1 / np.sqrt(dx ** 2 + dy ** 2 + 1)


def test_round_cone_matches_a_union_of_spheres():
    rng = np.random.default_rng(0)
    dx, dy, inv = _rays(3000, rng)
    a, b, ra, rb = np.array([0.05, 0.02, 2.0]), np.array([-0.15, 0.3, 2.3]), 0.08, 0.03
    n = len(dx)
    owner = np.zeros(n, int)
    depth, s = intersect_round_cones(dx, dy, inv, owner, a[None], b[None], np.array([ra]),
                                     np.array([rb]))
    d = np.stack([dx, dy, np.ones(n)], axis=1) * inv[:, None]
    brute = np.full(n, np.inf)
    for t in np.linspace(0, 1, 2001):
        c, r = a + t * (b - a), ra + t * (rb - ra)
        proj = d @ c
        disc = proj ** 2 - c @ c + r * r
        hit = np.where(disc >= 0, proj - np.sqrt(np.maximum(disc, 0)), np.inf)
        brute = np.minimum(brute, hit * inv)
    assert np.isfinite(brute).sum() > 50
    np.testing.assert_array_equal(np.isfinite(depth), np.isfinite(brute))
    hit = np.isfinite(depth)
    np.testing.assert_allclose(depth[hit], brute[hit], atol=1e-4)
    assert ((s[hit] >= 0) & (s[hit] <= 1)).all()


def test_ellipsoid_and_box_hits_lie_on_their_surfaces():
    rng = np.random.default_rng(1)
    dx, dy, inv = _rays(3000, rng)
    n = len(dx)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    centre, size = np.array([0.05, -0.1, 2.5]), np.array([0.3, 0.15, 0.2])
    args = (np.zeros(n, int), centre[None], q[None], size[None])
    d = np.stack([dx, dy, np.ones(n)], axis=1)
    for intersect, norm in ((intersect_ellipsoids, 2), (intersect_boxes, np.inf)):
        depth = intersect(dx, dy, *args)
        hit = np.isfinite(depth)
        assert 100 < hit.sum() < n
        for scale, expected in ((1.0, 1.0), (0.999, None)):
            local = ((d[hit] * depth[hit, None] * scale) - centre) @ q / size
            r = np.linalg.norm(local, ord=norm, axis=1)
            if expected is None:
                assert (r > 1).all()               # just before the hit: outside
            else:
                np.testing.assert_allclose(r, expected, atol=1e-9)
        # Rays that miss pass outside: sample along them.
        t = np.linspace(2.0, 3.0, 201)
        local = (d[~hit][:, None, :] * t[None, :, None] - centre) @ q / size
        assert (np.linalg.norm(local, ord=norm, axis=-1) > 1 - 1e-9).all()


def _random_scene(rng):
    subject = Subject(height=1.75, build=1.0)
    category, angles = sample_pose(rng, hard=True)
    joints, frames = forward_kinematics(angles, subject.height)
    body = body_primitives(joints, frames, subject)
    R = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    scene = body.transformed(R, [0.0, 0.1, 2.5])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    clutter = Primitives(
        cone_a=np.array([[-0.7, 0.5, 2.2]]), cone_b=np.array([[-0.4, -0.3, 3.0]]),
        cone_ra=np.array([0.06]), cone_rb=np.array([0.03]), cone_labels=np.array([[-1, -1]]),
        ell_centre=np.array([[0.5, -0.5, 3.0]]), ell_axes=q[None],
        ell_radii=np.array([[0.2, 0.1, 0.05]]), ell_labels=np.array([-1]),
        box_centre=np.array([[0.6, 0.6, 2.8]]), box_axes=q[None],
        box_half=np.array([[0.2, 0.3, 0.2]]), box_labels=np.array([-1]),
        plane_normal=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        plane_offset=np.array([1.0, 4.0]))
    return scene + clutter, joints


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_bounding_box_restriction_does_not_change_the_image(seed):
    cam = DepthCamera(fx=90.0, fy=90.0, cx=63.5, cy=52.5, width=128, height=106)
    scene, _ = _random_scene(np.random.default_rng(seed))
    fast = render(cam, scene)
    slow = render(cam, scene, restrict=False)
    assert (fast[2] >= 0).sum() > 1000
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a, b)


def test_z_buffer_keeps_the_nearest_surface():
    cam = DepthCamera(fx=90.0, fy=90.0, cx=63.5, cy=52.5, width=128, height=106)
    scene, _ = _random_scene(np.random.default_rng(3))
    depth, labels, owner = render(cam, scene)
    cone = scene.cone_labels[:, 0] < 0
    ell = scene.ell_labels < 0
    scenery_only = Primitives(
        cone_a=scene.cone_a[cone], cone_b=scene.cone_b[cone], cone_ra=scene.cone_ra[cone],
        cone_rb=scene.cone_rb[cone], cone_labels=scene.cone_labels[cone],
        ell_centre=scene.ell_centre[ell], ell_axes=scene.ell_axes[ell],
        ell_radii=scene.ell_radii[ell], ell_labels=scene.ell_labels[ell],
        box_centre=scene.box_centre, box_axes=scene.box_axes, box_half=scene.box_half,
        box_labels=scene.box_labels, plane_normal=scene.plane_normal,
        plane_offset=scene.plane_offset)
    background, bg_labels, _ = render(cam, scenery_only)
    body = labels >= 0
    assert body.sum() > 200
    assert (depth[body] < background[body]).all()
    np.testing.assert_array_equal(depth[~body], background[~body])
    assert (bg_labels == -1).all()
    # Each part rendered alone is never nearer than the full image.
    for k in range(len(scene.cone_ra)):
        single = Primitives(cone_a=scene.cone_a[k:k + 1], cone_b=scene.cone_b[k:k + 1],
                            cone_ra=scene.cone_ra[k:k + 1], cone_rb=scene.cone_rb[k:k + 1],
                            cone_labels=scene.cone_labels[k:k + 1])
        alone, _, alone_owner = render(cam, single)
        assert (alone >= depth).all()
        assert ((owner == k) <= (alone == depth)).all()


def test_sample_subject_ranges():
    rng = np.random.default_rng(0)
    subjects = [sample_subject(rng) for _ in range(200)]
    heights = np.array([s.height for s in subjects])
    builds = np.array([s.build for s in subjects])
    assert 1.4 <= heights.min() and heights.max() <= 2.0 and heights.std() > 0.1
    assert 0.85 <= builds.min() and builds.max() <= 1.15
    for factor in ("trunk", "limbs"):
        values = np.array([getattr(s, factor) for s in subjects])
        assert 0.92 <= values.min() and values.max() <= 1.08


def test_held_out_subjects_lie_outside_every_training_range():
    rng = np.random.default_rng(0)
    subjects = [sample_subject(rng, held_out=True) for _ in range(400)]
    for name, ((lo, hi),) in TRAINING_RANGES.items():
        values = np.array([getattr(s, name) for s in subjects])
        assert ((values < lo) | (values > hi)).all(), name
        for low, high in HELD_OUT_RANGES[name]:
            inside = (values >= low) & (values <= high)
            # uniform on the union: each interval gets its share of the length
            share = (high - low) / sum(b - a for a, b in HELD_OUT_RANGES[name])
            assert abs(inside.mean() - share) < 0.08, name


def test_held_out_bodies_keep_each_samples_pose():
    _, y, info = make_depth_poses(6, return_info=True, random_state=4)
    X_out, y_out, out = make_depth_poses(6, bodies="held_out", return_info=True,
                                         random_state=4)
    for name in info.angles:
        np.testing.assert_array_equal(out.angles[name], info.angles[name])
    assert ((out.subject_height < 1.4) | (out.subject_height > 2.0)).all()
    assert ((out.build < 0.85) | (out.build > 1.15)).all()
    # other bodies, so other images and joints
    assert not np.allclose(y_out, y)
    assert (X_out > 0).mean() > 0.5


def test_build_thickens_the_body():
    rng = np.random.default_rng(5)
    category, angles = sample_pose(rng, hard=False)
    joints, frames = forward_kinematics(angles, 1.7)
    slim = body_primitives(joints, frames, Subject(1.7, 0.9, trunk=0.95, limbs=0.95))
    broad = body_primitives(joints, frames, Subject(1.7, 1.1, trunk=1.05, limbs=1.05))
    np.testing.assert_allclose(broad.cone_ra / slim.cone_ra, 1.1 / 0.9 * 1.05 / 0.95)
    np.testing.assert_array_equal(broad.cone_a, slim.cone_a)    # same skeleton
    assert (broad.ell_radii >= slim.ell_radii).all()
