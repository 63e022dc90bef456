"""Depth video: the motion-sequence renderer and the One Euro filter."""

import json

import numpy as np
import pytest

from structpose.camera import KINECT_V2_HALF
from structpose.datasets import make_depth_poses, make_depth_sequences
from structpose.temporal import OneEuroFilter, smooth_joints


@pytest.fixture(scope="module")
def sequences():
    return make_depth_sequences(2, 40, return_info=True, random_state=0)


# -- the sequence renderer -------------------------------------------------------------------

def test_sequence_shapes_and_smooth_motion(sequences):
    X, y, info = sequences
    assert X.shape == (2, 40, 212, 256) and X.dtype == np.float32
    assert y.shape == (2, 40, 19, 3) and info.visible.shape == (2, 40, 19)
    np.testing.assert_allclose(info.camera.to_world(y), info.world, atol=1e-9)
    speed = np.linalg.norm(np.diff(info.world, axis=1), axis=-1) * info.fps
    assert speed.max() < 4.0 and speed.mean() > 0.05     # people move, at human speeds
    # continuous velocity: the second difference stays far below the first
    assert (np.linalg.norm(np.diff(info.world, n=2, axis=1), axis=-1).mean()
            < 0.2 * np.linalg.norm(np.diff(info.world, axis=1), axis=-1).mean())
    # a still camera and room: the far background is the same from frame to frame
    wall = (X[0, 0] > 0) & (X[0, -1] > 0) & (np.abs(X[0, 0] - X[0, -1]) < 0.05)
    assert wall.mean() > 0.6
    # but the noise is drawn per frame
    assert not np.array_equal(X[0, 0], X[0, 1])


def test_sequence_joints_stay_inside_the_image(sequences):
    X, y, info = sequences
    assert (y[..., 0] >= 0).all() and (y[..., 0] <= 255).all()
    assert (y[..., 1] >= 0).all() and (y[..., 1] <= 211).all()


def test_sequence_is_independent_of_n_jobs_and_reproducible():
    a = make_depth_sequences(2, 5, random_state=3)
    b = make_depth_sequences(2, 5, random_state=3, n_jobs=2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("kwargs, match", [
    ({"n_frames": 1}, "n_frames"), ({"n_sequences": 0}, "n_sequences"),
    ({"fps": 0.0}, "fps"), ({"keyframe_interval": -1.0}, "keyframe_interval"),
    ({"keyframe_interval": 0.001}, "keyframe_interval"), ({"sensor": "lidar"}, "sensor"),
    ({"difficulty": 2.0}, "difficulty")])
def test_sequence_bad_arguments_name_the_parameter(kwargs, match):
    kwargs = {"n_sequences": 1, "n_frames": 10, **kwargs}
    with pytest.raises(ValueError, match=match):
        make_depth_sequences(**kwargs)


# -- the One Euro filter ---------------------------------------------------------------------

def _reference(x, fps, min_cutoff, beta, d_cutoff):
    """The One Euro filter of Casiez et al. on one 3-D point track, written out."""
    def alpha(cutoff):
        tau = 1 / (2 * np.pi * cutoff)
        return 1 / (1 + tau * fps)

    out, prev, dprev = [x[0]], x[0], np.zeros(3)
    for value in x[1:]:
        dx = (value - prev) * fps
        dprev = alpha(d_cutoff) * dx + (1 - alpha(d_cutoff)) * dprev
        a = alpha(min_cutoff + beta * np.linalg.norm(dprev))
        prev = a * value + (1 - a) * prev
        out.append(prev)
    return np.array(out)


def test_filter_matches_the_written_out_reference():
    rng = np.random.default_rng(0)
    _, y = make_depth_poses(1, random_state=0)
    joints = y[0] + np.cumsum(rng.normal(scale=[2.0, 2.0, 0.02], size=(50, 19, 3)), axis=0)
    camera = KINECT_V2_HALF
    smoothed = smooth_joints(joints, camera, fps=30.0, min_cutoff=0.7, beta=3.0, d_cutoff=1.5)
    world = camera.to_world(joints)
    for j in (0, 8, 18):
        expected = _reference(world[:, j], 30.0, 0.7, 3.0, 1.5)
        np.testing.assert_allclose(camera.to_world(smoothed)[:, j], expected, atol=1e-9)


def test_filter_streams_in_batches_as_it_does_whole():
    rng = np.random.default_rng(1)
    _, y = make_depth_poses(1, random_state=1)
    joints = y[0] + rng.normal(scale=[3.0, 3.0, 0.03], size=(20, 19, 3))
    whole = smooth_joints(joints, KINECT_V2_HALF)
    live = OneEuroFilter(KINECT_V2_HALF)
    parts = [live.update(joints[:7]), live.update(joints[7]), live.update(joints[8:])]
    np.testing.assert_allclose(np.concatenate([parts[0], parts[1][None], parts[2]]), whole,
                               atol=1e-12)
    live.reset()
    np.testing.assert_allclose(live.update(joints[3]), joints[3], atol=1e-9)   # passes unchanged


def test_filter_keeps_a_still_skeleton_and_reduces_jitter():
    rng = np.random.default_rng(2)
    _, y = make_depth_poses(1, random_state=2)
    still = np.repeat(y[:1], 60, axis=0)
    np.testing.assert_allclose(smooth_joints(still, KINECT_V2_HALF), still, atol=1e-9)
    noisy = still + rng.normal(scale=[2.0, 2.0, 0.02], size=still.shape)
    smoothed = smooth_joints(noisy, KINECT_V2_HALF)
    assert (np.abs(smoothed - still)[30:].mean() < 0.6 * np.abs(noisy - still)[30:].mean())


def test_filter_bad_input():
    with pytest.raises(TypeError, match="camera"):
        OneEuroFilter("kinect")
    with pytest.raises(ValueError, match="fps"):
        OneEuroFilter(KINECT_V2_HALF, fps=0)
    with pytest.raises(ValueError, match="beta"):
        OneEuroFilter(KINECT_V2_HALF, beta=-1.0)
    live = OneEuroFilter(KINECT_V2_HALF)
    with pytest.raises(ValueError, match="joints must be finite"):
        live.update(np.full((19, 3), np.nan))
    live.update(np.full((19, 3), 2.0))
    with pytest.raises(ValueError, match="15 joints per skeleton but the filter has seen 19"):
        live.update(np.full((15, 3), 2.0))
    with pytest.raises(ValueError, match="n_frames, n_joints, 3"):
        smooth_joints(np.full((19, 3), 2.0), KINECT_V2_HALF)


# -- the command line ------------------------------------------------------------------------

def test_cli_stream_smooth_equals_the_filter_over_the_predictions(tmp_path):
    from structpose import load_pretrained
    from structpose.cli import main

    X, _ = make_depth_sequences(1, 6, random_state=4)
    np.save(tmp_path / "video.npy", X[0])
    out = tmp_path / "poses.jsonl"
    assert main(["predict", "--stream", str(tmp_path / "video.npy"), "--smooth",
                 "--batch-size", "3", "--out", str(out)]) == 0
    joints = np.array([[[j["u"], j["v"], j["depth"]] for j in json.loads(line)["joints"].values()]
                       for line in out.read_text().splitlines()])
    model = load_pretrained()
    raw = np.concatenate([model.predict(X[0, i:i + 3]) for i in (0, 3)])
    np.testing.assert_allclose(joints, smooth_joints(raw, KINECT_V2_HALF), atol=1e-6)
    assert np.abs(joints - raw).max() > 1e-3          # the filter did something


@pytest.mark.parametrize("extra, message", [
    (["--smooth"], "--smooth smooths a stream"),
    (["--stream", "STREAM", "--smooth", "--max-people", "2"], "does not apply with --max-people"),
    (["--stream", "STREAM", "--smooth", "--fps", "0"], "--fps must be positive")])
def test_cli_smooth_bad_combinations_fail_before_the_model_loads(tmp_path, capsys, extra,
                                                                 message):
    from structpose.cli import main

    np.save(tmp_path / "one.npy", np.full((212, 256), 2.0, np.float32))
    np.save(tmp_path / "video.npy", np.full((3, 212, 256), 2.0, np.float32))
    extra = [str(tmp_path / "video.npy") if e == "STREAM" else e for e in extra]
    args = ["predict"] + ([] if "--stream" in extra else [str(tmp_path / "one.npy")]) + extra
    assert main(args) != 0
    assert message in capsys.readouterr().err
