"""Temporal smoothing of joints across the frames of a depth stream.

A per-frame estimator's joints jitter from frame to frame. The One Euro
filter (Casiez, Roussel & Vogel, CHI 2012) removes jitter with little lag: an
exponential smoothing whose cut-off frequency grows with the joint's speed,
so that a still joint is smoothed hard and a moving one follows quickly. It
is causal (each output uses past frames only), so it runs live on a stream.

Joints are filtered in 3-D (camera-frame metres, so that ``beta`` is in the
same units whatever the person's distance) and projected back to ``(u, v,
depth)``. Each joint's cut-off uses the norm of its smoothed 3-D velocity.
"""

import numpy as np

from .camera import DepthCamera
from .utils.validation import check_positive

__all__ = ["OneEuroFilter", "smooth_joints"]


def _alpha(cutoff, dt):
    """Smoothing factor of an exponential filter with cut-off ``cutoff`` Hz at step ``dt`` s."""
    tau = 1.0 / (2.0 * np.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """A One Euro filter over skeletons, fed one frame (or a batch of frames) at a time.

    Parameters
    ----------
    camera : DepthCamera
        Back-projects ``(u, v, depth)`` to metres and projects the result back.
    fps : float, default=30.0
        Frames per second of the stream (Kinect v2: 30).
    min_cutoff : float, default=4.0
        Hz: the cut-off of a still joint (lower: smoother, more lag).
    beta : float, default=3.0
        Per metre: how fast the cut-off (Hz) grows with the joint's speed
        (m/s); higher: less lag on fast motion, more jitter kept.
    d_cutoff : float, default=1.0
        Hz: the cut-off of the velocity estimate.

    ``min_cutoff`` and ``beta`` are the smoothest of a grid on rendered
    validation sequences that loses no PDJ there
    (``benchmarks/bench_temporal.py``).
    """

    def __init__(self, camera, *, fps=30.0, min_cutoff=4.0, beta=3.0, d_cutoff=1.0):
        if not isinstance(camera, DepthCamera):
            raise TypeError(f"camera must be a DepthCamera, got {type(camera).__name__}")
        for name, value in (("fps", fps), ("min_cutoff", min_cutoff), ("d_cutoff", d_cutoff)):
            check_positive(value, name)
        check_positive(beta, "beta", allow_zero=True)
        self.camera, self.fps = camera, float(fps)
        self.min_cutoff, self.beta, self.d_cutoff = float(min_cutoff), float(beta), float(d_cutoff)
        self.reset()

    def reset(self):
        """Forget the past: the next frame passes unchanged."""
        self._position = self._velocity = None

    def update(self, joints):
        """Filter the next frames.

        Parameters
        ----------
        joints : array-like of shape (n_joints, 3) or (n_frames, n_joints, 3)
            ``(u, v, depth)`` of the next frame, or of several in order; finite.

        Returns
        -------
        smoothed : ndarray of the same shape
            ``(u, v, depth)``, pixels and metres.
        """
        joints = np.asarray(joints, dtype=np.float64)
        single = joints.ndim == 2
        frames = joints[None] if single else joints
        if frames.ndim != 3 or frames.shape[-1] != 3 or not np.isfinite(frames).all():
            raise ValueError("joints must be finite (u, v, depth) of shape (n_joints, 3) or "
                             f"(n_frames, n_joints, 3), got shape {joints.shape}")
        if self._position is not None and frames.shape[1] != self._position.shape[0]:
            raise ValueError(f"joints have {frames.shape[1]} joints per skeleton but the "
                             f"filter has seen {self._position.shape[0]}")
        dt = 1.0 / self.fps
        a_d = _alpha(self.d_cutoff, dt)
        out = np.empty_like(frames)
        for t, world in enumerate(self.camera.to_world(frames)):
            if self._position is None:
                self._position, self._velocity = world, np.zeros_like(world)
            else:
                self._velocity = (a_d * (world - self._position) / dt
                                  + (1.0 - a_d) * self._velocity)
                cutoff = self.min_cutoff + self.beta * np.linalg.norm(self._velocity, axis=-1)
                a = _alpha(cutoff, dt)[:, None]
                self._position = a * world + (1.0 - a) * self._position
            out[t] = self.camera.to_image(self._position)
        return out[0] if single else out


def smooth_joints(joints, camera, *, fps=30.0, min_cutoff=4.0, beta=3.0, d_cutoff=1.0):
    """One Euro filtering of one sequence of skeletons (see :class:`OneEuroFilter`).

    Parameters
    ----------
    joints : array-like of shape (n_frames, n_joints, 3)
        ``(u, v, depth)`` per frame, in order.
    camera : DepthCamera
    fps, min_cutoff, beta, d_cutoff : float
        As in :class:`OneEuroFilter`.

    Returns
    -------
    smoothed : ndarray of shape (n_frames, n_joints, 3)
    """
    joints = np.asarray(joints)
    if joints.ndim != 3:
        raise ValueError(f"joints must have shape (n_frames, n_joints, 3), got {joints.shape}")
    return OneEuroFilter(camera, fps=fps, min_cutoff=min_cutoff, beta=beta,
                         d_cutoff=d_cutoff).update(joints)
