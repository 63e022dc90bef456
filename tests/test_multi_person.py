"""Several people per frame: the multi-person renderer, body masks and MultiPersonPose."""

import numpy as np
import pytest
from sklearn.base import BaseEstimator
from sklearn.frozen import FrozenEstimator

from structpose import load_pretrained
from structpose.camera import KINECT_V2_HALF
from structpose.datasets import make_depth_poses, make_multi_person_poses
from structpose.metrics import multi_person_scores
from structpose.multi_person import MultiPersonPose, body_mask, segment_distances
from structpose.skeleton import K2HGD


@pytest.fixture(scope="module")
def scenes():
    return make_multi_person_poses(12, n_people=(0, 3), difficulty="hard", return_info=True,
                                   random_state=10)


@pytest.fixture(scope="module")
def shipped():
    return load_pretrained()


# -- the renderer ----------------------------------------------------------------------------

def test_shapes_padding_and_presence(scenes):
    X, y, info = scenes
    assert X.shape == (12, 212, 256) and X.dtype == np.float32
    assert y.shape == (12, 3, 19, 3) and info.world.shape == (12, 3, 19, 3)
    present = ~np.isnan(y).all(axis=(-2, -1))
    np.testing.assert_array_equal(present, info.present)
    np.testing.assert_array_equal(info.n_people, present.sum(axis=1))
    assert set(info.n_people) == {0, 1, 2, 3}      # this seed draws every count
    # people fill the first slots, the rest are wholly NaN
    assert (np.sort(~present, axis=1, kind="stable") == ~present).all()
    assert np.isfinite(y[present]).all() and np.isnan(y[~present]).all()
    assert not info.visible[~present].any()
    assert (info.pose_category[~present] == "").all() and np.isnan(info.yaw[~present]).all()


def test_people_are_ordered_nearest_first_and_back_project(scenes):
    X, y, info = scenes
    hip = info.world[..., 4, 2]
    for frame in range(len(X)):
        depth = hip[frame, info.present[frame]]
        assert (np.diff(depth) >= 0).all()
    present = info.present
    np.testing.assert_allclose(info.camera.to_world(y[present]), info.world[present], atol=1e-9)


def test_people_keep_their_distance_and_stand_on_the_floor(scenes):
    X, y, info = scenes
    for frame in np.nonzero(info.n_people >= 2)[0]:
        world = info.world[frame, info.present[frame]]
        for a in range(len(world)):
            for b in range(a + 1, len(world)):
                # the floor plan in the camera frame is (x, z) up to the pitch: allow 5 cm
                gap = np.linalg.norm(world[a][:, None, [0, 2]] - world[b][None, :, [0, 2]],
                                     axis=-1).min()
                assert gap > 0.15


def test_person_map_matches_the_visible_joints(scenes):
    X, y, info = scenes
    for frame, person in zip(*np.nonzero(info.present)):
        seen = info.visible[frame, person]
        uv = np.rint(y[frame, person, seen, :2]).astype(int)
        owners = info.person[frame, uv[:, 1], uv[:, 0]]
        # a visible joint's pixel shows that person's own surface, never another's
        assert (owners == person).all()
        assert (info.labels[frame][info.person[frame] == person] >= 0).all()
    assert (info.labels[info.person < 0] == -1).all()
    assert (info.person[info.n_people == 0] == -1).all()


def test_another_person_in_front_occludes():
    X, y, info = make_multi_person_poses(30, n_people=3, difficulty="hard", return_info=True,
                                         random_state=3)
    far = info.visible[:, 2][info.present[:, 2]].mean()
    near = info.visible[:, 0][info.present[:, 0]].mean()
    assert far < near - 0.03       # the farthest person is seen less than the nearest


def test_same_seed_same_scenes_whatever_n_jobs():
    a = make_multi_person_poses(5, n_people=(1, 2), random_state=1)
    b = make_multi_person_poses(5, n_people=(1, 2), random_state=1, n_jobs=2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_one_person_scenes_look_like_single_person_images():
    X, y, info = make_multi_person_poses(20, n_people=1, difficulty="hard", return_info=True,
                                         random_state=2)
    assert y.shape == (20, 1, 19, 3) and info.present.all()
    X1, y1, info1 = make_depth_poses(20, difficulty="hard", return_info=True, random_state=2)
    for key in ("camera_distance", "camera_height"):
        # the same distribution: means within a quarter of a metre
        assert abs(info[key].mean() - info1[key].mean()) < 0.25


def test_empty_scenes_have_no_people():
    X, y, info = make_multi_person_poses(3, n_people=0, return_info=True, random_state=0)
    assert y.shape == (3, 0, 19, 3) and (info.n_people == 0).all()
    assert (info.person == -1).all() and (X > 0).mean() > 0.5     # floor and walls are there


@pytest.mark.parametrize("n_people", [-1, 5, (2, 1), (0, 5), (1.0, 2), "2", (1,), True])
def test_bad_n_people_names_the_parameter(n_people):
    with pytest.raises(ValueError, match="n_people must be"):
        make_multi_person_poses(2, n_people=n_people)


@pytest.mark.parametrize("kwargs, match", [
    ({"sensor": "kinect_v3"}, "sensor"), ({"difficulty": "impossible"}, "difficulty"),
    ({"distance": (3.0, 2.0)}, "distance"), ({"n_samples": 0}, "n_samples"),
    ({"bodies": "aliens"}, "bodies")])
def test_other_bad_arguments_name_the_parameter(kwargs, match):
    kwargs = {"n_samples": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        make_multi_person_poses(**kwargs)


# -- body masks ------------------------------------------------------------------------------

def test_segment_distances_match_a_brute_force():
    rng = np.random.default_rng(0)
    points, a, b = rng.normal(size=(30, 3)), rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    b[2] = a[2]                                  # a point-like segment
    s = np.linspace(0.0, 1.0, 20001)
    brute = np.array([[np.linalg.norm(p - (a[k] + s[:, None] * (b[k] - a[k])), axis=1).min()
                       for k in range(5)] for p in points])
    np.testing.assert_allclose(segment_distances(points, a, b), brute, atol=1e-6)


def test_body_mask_matches_a_per_pixel_reference():
    rng = np.random.default_rng(1)
    X, y = make_depth_poses(2, difficulty="hard", random_state=5)
    camera = KINECT_V2_HALF
    for depth, joints in zip(X, y):
        joints = joints + rng.normal(scale=1.0, size=joints.shape) * [1, 1, 0.01]
        mask = body_mask(depth, joints, camera, radius=0.15)
        world = camera.to_world(joints)
        v, u = np.nonzero(depth > 0)
        points = camera.to_world(np.stack([u, v, depth[v, u]], axis=-1).astype(np.float64))
        near = np.zeros(len(points), bool)
        for child, parent in K2HGD.edges:           # every pixel, every bone
            near |= segment_distances(points, world[[child]], world[[parent]])[:, 0] <= 0.15
        reference = np.zeros_like(mask)
        reference[v[near], u[near]] = True
        np.testing.assert_array_equal(mask, reference)
        assert 100 < mask.sum() < (depth > 0).sum() / 2


def test_body_mask_bad_input():
    depth = np.ones((212, 256), np.float32)
    joints = np.full((19, 3), 2.0)
    with pytest.raises(ValueError, match="camera"):
        body_mask(depth[:100], joints, KINECT_V2_HALF)
    with pytest.raises(ValueError, match="joints must be"):
        body_mask(depth, joints[:5], KINECT_V2_HALF)
    with pytest.raises(ValueError, match="radius"):
        body_mask(depth, joints, KINECT_V2_HALF, radius=-0.1)


# -- MultiPersonPose -------------------------------------------------------------------------

def test_confidence_is_the_heat_at_the_predicted_joints(shipped):
    X, _ = make_depth_poses(3, difficulty="hard", random_state=8)
    joints, confidence = shipped.predict(X, return_confidence=True)
    np.testing.assert_array_equal(joints, shipped.predict(X))
    heat = shipped.proposer_.predict_heatmaps(X)
    grid = shipped.proposer_.network_.grid
    for i in range(3):
        for part in (0, 7, 18):
            # nearest cell: the bilinear value lies within the cells around the joint
            col = (joints[i, part, 0] - grid.offset) / grid.stride
            row = (joints[i, part, 1] - grid.offset) / grid.stride
            cells = heat[i, part, int(np.floor(row)):int(np.floor(row)) + 2,
                         int(np.floor(col)):int(np.floor(col)) + 2]
            assert cells.min() - 1e-6 <= confidence[i, part] <= cells.max() + 1e-6
    peaks, peak_confidence = shipped.proposer_.predict(X, return_confidence=True)
    assert peak_confidence.shape == (3, 19) and (peak_confidence > 0.2).mean() > 0.8
    with pytest.raises(TypeError, match="return_confidence"):
        shipped.predict(X, return_confidence="yes")


def test_finds_the_people_of_rendered_scenes(shipped):
    X, y, info = make_multi_person_poses(16, n_people=(2, 3), difficulty="normal",
                                         return_info=True, random_state=21)
    people = MultiPersonPose(FrozenEstimator(shipped)).fit(None)
    before = X.copy()
    joints, scores = people.predict(X, return_scores=True)
    np.testing.assert_array_equal(X, before)          # the input is not written over
    assert joints.shape == (16, 3, 19, 3) and scores.shape == (16, 3)
    found = ~np.isnan(scores)
    np.testing.assert_array_equal(found, ~np.isnan(joints).all(axis=(-2, -1)))
    assert (np.diff(np.where(found, scores, -1.0), axis=1) <= 0).all()    # best first
    multi = multi_person_scores(y, joints, info.camera)
    single = multi_person_scores(y, shipped.predict(X)[:, None], info.camera)
    assert multi["map"] > single["map"] + 0.15
    assert multi["map"] > 0.5 and multi["n_matched"] >= 0.75 * multi["n_true"]
    assert people.score(X, y) == pytest.approx(multi["map"])


def test_an_empty_scene_gets_no_skeleton(shipped):
    X, _ = make_multi_person_poses(6, n_people=0, difficulty="normal", random_state=30)
    people = MultiPersonPose(FrozenEstimator(shipped)).fit(None)
    joints, scores = people.predict(X, return_scores=True)
    assert joints.shape == (6, 3, 19, 3) and np.isnan(joints).all() and np.isnan(scores).all()


def test_max_people_caps_the_skeletons(shipped):
    X, _ = make_multi_person_poses(3, n_people=3, difficulty="easy", random_state=4)
    joints = MultiPersonPose(FrozenEstimator(shipped), max_people=1).fit(None).predict(X)
    assert joints.shape == (3, 1, 19, 3) and np.isfinite(joints).all()


def test_a_repeat_of_a_kept_skeleton_is_suppressed():
    X, y_one = make_depth_poses(2, random_state=0)
    joints, scores = MultiPersonPose(Walking(y_one[0])).fit(X).predict(X, return_scores=True)
    assert np.isfinite(scores[:, 0]).all() and np.isnan(scores[:, 1:]).all()
    assert Walking(y_one[0]).fit(X).calls_ == 0
    # 30 pixels is about 0.3 m at this depth: no joint within 0.15 m, three people
    joints = MultiPersonPose(Walking(y_one[0], step=30.0), refine=False).fit(X).predict(X)
    assert np.isfinite(joints).all()
    np.testing.assert_allclose(joints[0, :, 0, 0] - y_one[0, 0, 0], [0.0, 30.0, 60.0])


class Walking(BaseEstimator):
    """Predicts one skeleton, ``step`` pixels farther right and ``gain`` more confident at
    every call."""

    def __init__(self, skeleton, step=0.0, gain=0.0):
        self.skeleton, self.step, self.gain = skeleton, step, gain

    def fit(self, X, y=None):
        self.calls_ = 0
        return self

    def predict(self, X, return_confidence=False):
        joints = np.tile(self.skeleton, (len(X), 1, 1))
        joints[..., 0] += self.step * self.calls_
        confidence = np.full((len(X), 19), 0.5 + self.gain * self.calls_)
        self.calls_ += 1
        return joints, confidence


def test_refine_keeps_a_second_look_only_where_it_scores_higher_and_repeats_nobody():
    X, y_one = make_depth_poses(1, random_state=0)
    people = MultiPersonPose(Walking(y_one[0], step=30.0, gain=0.1)).fit(X)
    joints, scores = people.predict(X, return_scores=True)
    # rounds find 0, 30 and 60 px (scores 0.5, 0.6, 0.7); the second look (call 3) sees
    # every person at 90 px with score 0.8: the first person takes it, and the others
    # would then repeat the first, so they keep their own
    shift = joints[0, :, 0, 0] - y_one[0, 0, 0]
    np.testing.assert_allclose(sorted(zip(scores[0], shift)), [(0.6, 30.0), (0.7, 60.0),
                                                               (0.8, 90.0)])
    plain = MultiPersonPose(Walking(y_one[0], step=30.0, gain=0.1), refine=False).fit(X)
    np.testing.assert_allclose(np.sort(plain.predict(X, return_scores=True)[1][0]),
                               [0.5, 0.6, 0.7])


@pytest.mark.parametrize("params, match", [
    ({"max_people": 0}, "max_people"), ({"min_score": -0.1}, "min_score"),
    ({"body_radius": 0.0}, "body_radius"), ({"nms_overlap": 1.5}, "nms_overlap"),
    ({"camera": "kinect"}, "camera")])
def test_bad_parameters_fail_before_fitting(params, match):
    with pytest.raises((ValueError, TypeError), match=match):
        MultiPersonPose(**params).fit(np.ones((2, 212, 256), np.float32))


def test_frames_of_another_size_are_refused(shipped):
    people = MultiPersonPose(FrozenEstimator(shipped)).fit(None)
    with pytest.raises(ValueError, match="camera"):
        people.predict(np.full((1, 100, 120), 2.0, np.float32))
    with pytest.raises(TypeError, match="return_scores"):
        people.predict(np.full((1, 212, 256), 2.0, np.float32), return_scores=1)


# -- the command line ------------------------------------------------------------------------

def test_cli_predict_max_people_lists_the_people(shipped, tmp_path):
    import json

    from structpose.cli import main

    X, _ = make_multi_person_poses(3, n_people=(0, 3), difficulty="normal", random_state=10)
    np.save(tmp_path / "frames.npy", X)
    out = tmp_path / "people.jsonl"
    assert main(["predict", "--stream", str(tmp_path / "frames.npy"), "--max-people", "3",
                 "--out", str(out)]) == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    people = MultiPersonPose(FrozenEstimator(shipped), max_people=3).fit(None)
    joints, scores = people.predict(X, return_scores=True)
    for record, frame_joints, frame_scores in zip(records, joints, scores):
        found = ~np.isnan(frame_scores)
        assert [p["score"] for p in record["people"]] == pytest.approx(frame_scores[found])
        listed = np.array([[[j["u"], j["v"], j["depth"]] for j in p["joints"].values()]
                           for p in record["people"]]).reshape(-1, 19, 3)
        np.testing.assert_allclose(listed, frame_joints[found], atol=1e-6)
    assert [len(r["people"]) for r in records] == [int(n) for n in (~np.isnan(scores)).sum(1)]
    np.save(tmp_path / "one.npy", X[0])
    assert main(["predict", str(tmp_path / "one.npy"), "--max-people", "2",
                 "--overlay", str(tmp_path / "people.png"), "--out",
                 str(tmp_path / "one.json")]) == 0
    assert len(json.loads((tmp_path / "one.json").read_text())["people"]) <= 2
    assert (tmp_path / "people.png").stat().st_size > 1000


def test_cli_max_people_below_one_fails_before_the_model_loads(tmp_path, capsys):
    from structpose.cli import main

    np.save(tmp_path / "one.npy", np.full((212, 256), 2.0, np.float32))
    assert main(["predict", str(tmp_path / "one.npy"), "--max-people", "0"]) != 0
    assert "--max-people must be at least 1" in capsys.readouterr().err
