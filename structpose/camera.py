"""Pinhole depth camera: pixel + depth <-> camera-frame 3D points."""

import numbers
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["DepthCamera", "KINECT_V2", "KINECT_V2_HALF", "ITOP_CAMERA", "MODEL_UNIT", "camera_for"]

MODEL_UNIT = 0.1
"""Metres per unit of the structured model's coordinate frame (decimetres)."""


_MIN_FOCAL = 1e-3
"""Smallest focal length accepted, pixels (depth cameras have hundreds): far smaller ones,
subnormal ones included, made back-projection overflow."""


@dataclass(frozen=True)
class DepthCamera:
    """A pinhole depth camera with the image y axis pointing down.

    ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy``; ``u = fx X / Z + cx``,
    ``v = fy Y / Z + cy``. Pixel coordinates are in pixels (``u`` the column,
    ``v`` the row), depth and world coordinates in metres.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels, at least 1e-3 (depth cameras have hundreds;
        below that, back-projecting metres overflows floating point).
    cx, cy : float
        Principal point in pixels.
    width, height : int
        Image size in pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self):
        for field in ("fx", "fy", "cx", "cy"):
            value = getattr(self, field)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise TypeError(f"{field} must be a number (pixels), got {value!r}")
            if not np.isfinite(value):
                raise ValueError(f"{field} must be finite, got {value}")
            if field in ("fx", "fy") and not value >= _MIN_FOCAL:
                raise ValueError(f"{field} must be a focal length of at least {_MIN_FOCAL} "
                                 f"pixels, got {value}")
        for field in ("width", "height"):
            value = getattr(self, field)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise TypeError(f"{field} must be a positive integer (pixels), got {value!r}")
            # Integral floats (e.g. 212.0 from arithmetic) are accepted as sizes.
            if not np.isfinite(value) or int(value) != value or value <= 0:
                raise ValueError(f"{field} must be a positive integer, got {value}")

    @property
    def image_shape(self):
        """``(height, width)``, the shape of a depth image."""
        return (int(self.height), int(self.width))

    def to_world(self, uvz):
        """Back-project pixels with depth to camera-frame points.

        Parameters
        ----------
        uvz : array-like of shape (..., 3)
            ``(u, v, depth)``: pixels and metres.

        Returns
        -------
        xyz : ndarray of shape (..., 3)
            Metres, camera frame (x right, y down, z forward).
        """
        uvz = _check_points(uvz, "uvz")
        z = uvz[..., 2]
        x = (uvz[..., 0] - self.cx) * z / self.fx
        y = (uvz[..., 1] - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=-1)

    def to_image(self, xyz):
        """Project camera-frame points to pixels with depth.

        Parameters
        ----------
        xyz : array-like of shape (..., 3)
            Metres; points must lie in front of the camera (z > 0).

        Returns
        -------
        uvz : ndarray of shape (..., 3)
            ``(u, v, depth)``: pixels and metres.
        """
        xyz = _check_points(xyz, "xyz")
        z = xyz[..., 2]
        if np.any(z <= 0):
            raise ValueError("xyz must lie in front of the camera (z > 0)")
        u = self.fx * xyz[..., 0] / z + self.cx
        v = self.fy * xyz[..., 1] / z + self.cy
        return np.stack([u, v, z], axis=-1)

    def scaled(self, factor):
        """The same camera with the image resized by ``factor``."""
        if not factor > 0:
            raise ValueError(f"factor must be positive, got {factor}")
        return replace(self, fx=self.fx * factor, fy=self.fy * factor,
                       cx=self.cx * factor, cy=self.cy * factor,
                       width=int(round(self.width * factor)),
                       height=int(round(self.height * factor)))

    def to_model_frame(self, uvz, person_depth):
        """Pixels with depth in the structured model's frame, in :data:`MODEL_UNIT`.

        One set of deformation weights must serve people near and far from
        the camera, so the structured model works in a metric frame: with
        ``z_ref`` the person's depth, ``x = (u - cx) z_ref / fx``,
        ``y = (v - cy) z_ref / fy`` and ``z = depth``, all divided by
        :data:`MODEL_UNIT` so that the QP sees features of order one. The
        lateral scale is one number per image, so a regular pixel grid of
        candidates stays a regular grid (the inference engine's
        distance-transform path applies) and ``z`` stays exact.

        Parameters
        ----------
        uvz : array-like of shape (n_samples, ..., 3)
            ``(u, v, depth)``: pixels and metres.
        person_depth : array-like of shape (n_samples,)
            ``z_ref`` of each image, metres.

        Returns
        -------
        xyz : ndarray of shape (n_samples, ..., 3)
            Model-frame coordinates (decimetres).
        """
        uvz = _check_points(uvz, "uvz")
        z_ref = np.asarray(person_depth, dtype=float).reshape((-1,) + (1,) * (uvz.ndim - 2))
        out = np.empty(uvz.shape)
        out[..., 0] = (uvz[..., 0] - self.cx) * z_ref / self.fx
        out[..., 1] = (uvz[..., 1] - self.cy) * z_ref / self.fy
        out[..., 2] = uvz[..., 2]
        return out / MODEL_UNIT

    def model_pixel_size(self, person_depth):
        """Model-frame size of one pixel, ``(x, y)``, at the person's depth.

        Parameters
        ----------
        person_depth : float
            Metres.

        Returns
        -------
        size : tuple of float
            Model units (:data:`MODEL_UNIT`) per pixel along ``u`` and ``v``.
        """
        scale = float(person_depth) / MODEL_UNIT
        return scale / self.fx, scale / self.fy


def _check_points(points, name):
    points = np.asarray(points, dtype=float)
    if points.ndim < 1 or points.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {points.shape}")
    return points


KINECT_V2 = DepthCamera(fx=365.456, fy=365.456, cx=254.878, cy=205.395, width=512, height=424)
"""Kinect v2 depth camera, 512x424 (typical intrinsics)."""

KINECT_V2_HALF = KINECT_V2.scaled(0.5)
"""Kinect v2 at half resolution, 256x212: the K2HPD image size and the default."""

ITOP_CAMERA = DepthCamera(fx=1 / 3.50666662e-3, fy=1 / 3.50666662e-3, cx=160.0, cy=120.0,
                          width=320, height=240)
"""The ITOP depth camera, 320x240 (f ~ 285.17 px). ITOP's world frame has Y up;
this camera, like all of structpose, has y down, so ``to_world`` returns
``(X, -Y, Z)`` of ITOP's ``real_world_coordinates``."""


def camera_for(camera, image_shape):
    """The camera of ``(height, width)`` images: ``camera``, or the Kinect v2 at half resolution.

    ``camera=None`` stands for :data:`~structpose.camera.KINECT_V2_HALF`.

    Raises
    ------
    ValueError
        If the camera describes images of another size.
    """
    camera = KINECT_V2_HALF if camera is None else camera
    if tuple(image_shape) != camera.image_shape:
        raise ValueError(
            f"the images are {tuple(image_shape)} (height, width) but the camera is "
            f"{camera.image_shape}; pass camera=DepthCamera(...) for this image size")
    return camera
