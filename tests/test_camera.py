import numpy as np
import pytest

from structpose.camera import KINECT_V2, KINECT_V2_HALF, DepthCamera


def test_round_trip():
    rng = np.random.default_rng(0)
    uvz = np.stack([rng.uniform(0, 256, 50), rng.uniform(0, 212, 50),
                    rng.uniform(0.5, 4.5, 50)], axis=1).reshape(5, 10, 3)
    np.testing.assert_allclose(KINECT_V2_HALF.to_image(KINECT_V2_HALF.to_world(uvz)), uvz)


def test_hand_computed_projection():
    cam = DepthCamera(fx=100, fy=200, cx=50, cy=40, width=100, height=80)
    np.testing.assert_allclose(cam.to_world([60, 20, 2.0]), [0.2, -0.2, 2.0])
    np.testing.assert_allclose(cam.to_image([0.2, -0.2, 2.0]), [60, 20, 2.0])


def test_presets():
    assert KINECT_V2.image_shape == (424, 512)
    assert KINECT_V2_HALF.image_shape == (212, 256)
    assert KINECT_V2_HALF.fx == pytest.approx(365.456 / 2)


def test_bad_input():
    with pytest.raises(ValueError, match=r"uvz must have shape \(\.\.\., 3\)"):
        KINECT_V2.to_world(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="in front of the camera"):
        KINECT_V2.to_image([0.0, 0.0, -1.0])
    with pytest.raises(ValueError, match="fx must be a focal length of at least 0.001 pixels"):
        DepthCamera(0, 1, 0, 0, 10, 10)
    with pytest.raises(ValueError, match="fy must be a focal length"):
        DepthCamera(1, 2.2e-309, 0, 0, 10, 10)        # subnormal: to_world overflowed
    assert DepthCamera(1e-3, 1e-3, 0, 0, 10, 10).fx == 1e-3
    with pytest.raises(ValueError, match="width"):
        DepthCamera(1, 1, 0, 0, 10.5, 10)


GOOD = dict(fx=100.0, fy=100.0, cx=50.0, cy=40.0, width=100, height=80)


@pytest.mark.parametrize("field, value, error", [
    ("cx", float("nan"), ValueError), ("cy", float("inf"), ValueError),
    ("fx", float("inf"), ValueError), ("fy", float("nan"), ValueError),
    ("fx", -1.0, ValueError), ("fy", 0, ValueError),
    ("fx", "100", TypeError), ("cx", None, TypeError), ("fy", True, TypeError),
    ("width", 0, ValueError), ("height", -3, ValueError), ("width", 10.5, ValueError),
    ("height", float("inf"), ValueError), ("width", float("nan"), ValueError),
    ("width", "100", TypeError), ("height", True, TypeError), ("width", None, TypeError),
])
def test_invalid_intrinsics_name_the_argument(field, value, error):
    with pytest.raises(error, match=rf"^{field} must be"):
        DepthCamera(**{**GOOD, field: value})


def test_integral_float_sizes_and_numpy_numbers_are_accepted():
    cam = DepthCamera(fx=np.float32(100), fy=np.int64(100), cx=0, cy=0, width=100.0,
                      height=np.int32(80))
    assert cam.image_shape == (80, 100)


def test_itop_preset_matches_the_dataset_projection():
    from structpose.camera import ITOP_CAMERA

    C = 3.50666662e-3
    X, Y, Z = 0.3, 0.5, 2.5  # ITOP world frame, Y up
    u, v, z = ITOP_CAMERA.to_image([X, -Y, Z])
    assert (u, v, z) == pytest.approx((160 + X / (C * Z), 120 - Y / (C * Z), Z))
