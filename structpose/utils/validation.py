"""Boundary checks: one function per input kind, each naming the argument."""

import numbers

import numpy as np

__all__ = ["check_depth_images", "check_joints", "check_consistent_samples",
           "check_positive", "check_choice", "check_bool", "check_joints_against_images",
           "METRIC_DEPTH_RANGE"]


METRIC_DEPTH_RANGE = (0.3, 10.0)
"""Plausible median depth in metres of the valid (> 0) pixels of depth images
and of joint depths: what the unit guard accepts (people 0.3-10 m away)."""

# The median is estimated on a strided sample of at most this many values, so
# the guard costs one cheap pass even on a whole dataset.
_UNIT_SAMPLE = 2 ** 20


def _median_positive(values):
    """Median of the positive values of ``values`` (a strided sample), or None."""
    flat = np.ravel(values)
    sample = flat[::max(1, flat.size // _UNIT_SAMPLE)]
    positive = sample[sample > 0]
    if positive.size == 0:
        positive = flat[flat > 0]
    return float(np.median(positive)) if positive.size else None


def _unit_problem(median, name, what, *, levels=False, looks=None):
    """Why a median depth (``what`` of ``name``) is not plausible metres; None if it is.

    ``looks`` starts the message ("X looks like" by default).
    """
    low, high = METRIC_DEPTH_RANGE
    if median is None or low <= median <= high:
        return None
    fix = "where the loader/CLI offers it"
    looks = looks or f"{name} looks like"
    if median > high and levels:
        return (f"{looks} 8-bit depth levels 0-255 ({what} {median:.4g}), not "
                f"metres; depth must be in metres — pass depth_scale=<metres per level> "
                f"{fix} (for K2HPD no scale is published)")
    if 1000 * low <= median <= 1000 * high:
        return (f"{looks} millimetres ({what} {median:.4g}); depth must be in "
                f"metres — divide by 1000 or pass depth_scale=0.001 {fix}")
    if 100 * low <= median < 1000 * low:
        return (f"{looks} centimetres ({what} {median:.4g}); depth must be in "
                f"metres — divide by 100 or pass depth_scale=0.01 {fix}")
    return (f"{name} is not plausible metric depth ({what} {median:.4g}, expected "
            f"{low}-{high} m); depth must be in metres — rescale it or pass depth_scale= {fix}")


def _as_array(value, name):
    """``np.asarray`` that names the argument when NumPy refuses (ragged nesting)."""
    try:
        return np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{name} must be a regular (non-ragged) array, got {exc}") from None


def check_depth_images(X, name="X", *, allow_empty=False, check_units=True):
    """Validate a stack of depth images.

    Parameters
    ----------
    X : array-like of shape (n_samples, height, width)
        Depth in metres, 0 where the sensor has no reading.
    name : str
        Argument name used in error messages.
    allow_empty : bool, default=False
        Accept images without a single valid pixel.
    check_units : bool, default=True
        Refuse images whose median valid depth lies outside
        :data:`METRIC_DEPTH_RANGE` (0.3-10 m): millimetres, centimetres and
        8-bit levels get a message saying how to convert them.

    Returns
    -------
    X : ndarray of shape (n_samples, height, width), float32

    Raises
    ------
    TypeError
        If ``X`` does not hold real numbers (bool, complex and object arrays
        are refused).
    ValueError
        If the shape is wrong, a depth is negative, NaN or infinite, an image
        has no valid pixel (unless ``allow_empty``) or the units are not
        metres (unless ``check_units`` is False).
    """
    if isinstance(X, (str, bytes)) or X is None:
        raise TypeError(f"{name} must be an array of depth images, got {type(X).__name__}")
    X = _as_array(X, name)
    if X.dtype == object or not (np.issubdtype(X.dtype, np.floating)
                                 or np.issubdtype(X.dtype, np.integer)):
        raise TypeError(f"{name} must hold numbers (depth in metres), got dtype {X.dtype}")
    if X.ndim == 2:
        raise ValueError(
            f"{name} must have shape (n_samples, height, width), got a single image of shape "
            f"{X.shape}; use {name}[None] for one image")
    if X.ndim != 3:
        raise ValueError(f"{name} must have shape (n_samples, height, width), got {X.shape}")
    if X.shape[0] == 0:
        raise ValueError(f"{name} holds no images (shape {X.shape})")
    if 0 in X.shape:
        raise ValueError(f"{name} has images without pixels (shape {X.shape})")
    dtype = X.dtype
    X = X.astype(np.float32, copy=False)
    if not np.isfinite(X).all():
        raise ValueError(f"{name} contains NaN or infinite depth; use 0 for missing readings")
    if (X < 0).any():
        raise ValueError(f"{name} contains negative depth; depth is in metres, 0 = no reading")
    if not allow_empty:
        empty = np.flatnonzero(~(X > 0).any(axis=(1, 2)))
        if empty.size:
            raise ValueError(
                f"{name} has images without any depth reading (all zero): indices "
                f"{empty[:10].tolist()}{' ...' if empty.size > 10 else ''}")
    if check_units:
        median = _median_positive(X)
        too_far = median is not None and median > METRIC_DEPTH_RANGE[1]
        problem = _unit_problem(median, name, "median valid depth",
                                levels=too_far and (dtype == np.uint8 or X.max() <= 255))
        if problem:
            raise ValueError(problem)
    return X


def check_joints_against_images(y, X=None, name="y", *, X_name="X"):
    """Check that the joint depths are metres, like the images.

    Parameters
    ----------
    y : array-like of shape (n_samples, n_joints, 3)
        Joints whose third coordinate is a depth (``(u, v, depth)``) or a
        camera ``Z`` (``(X, Y, Z)``), in metres. 2-D joints are not checked.
    X : array-like of shape (n_samples, height, width), default=None
        The images of the joints, in metres (already validated); when given,
        the median joint depth must also be within a factor of 10 of the
        images' median valid depth.
    name, X_name : str
        Argument names used in error messages.

    Returns
    -------
    y : ndarray, float64

    Raises
    ------
    ValueError
        If the median positive joint depth lies outside
        :data:`METRIC_DEPTH_RANGE` (the message says e.g. "labels look like
        millimetres") or disagrees with the images' units.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 3 or y.shape[-1] != 3:
        return y
    depth = y[..., 2]
    median = _median_positive(depth[np.isfinite(depth)])
    problem = _unit_problem(median, name, "median joint depth",
                            looks=f"{name}: labels look like")
    if problem:
        raise ValueError(problem)
    image_median = None if X is None else _median_positive(X)
    if median is not None and image_median is not None and not (
            0.1 <= median / image_median <= 10):
        raise ValueError(
            f"{name} and {X_name} disagree on the depth unit: median joint depth "
            f"{median:.4g} against median valid image depth {image_median:.4g}; both must "
            "be metres")
    return y


def check_joints(y, n_joints=None, name="y", *, n_dims=3):
    """Validate joint coordinates.

    Parameters
    ----------
    y : array-like of shape (n_samples, n_joints, n_dims)
        ``(u, v, depth)`` per joint: pixels, pixels, metres.
    n_joints : int, default=None
        Expected number of joints, if known.
    name : str
        Argument name used in error messages.
    n_dims : int or tuple of int, default=3
        Accepted trailing sizes.

    Returns
    -------
    y : ndarray of shape (n_samples, n_joints, n_dims), float64
    """
    if y is None:
        raise TypeError(f"{name} is required (joint coordinates), got None")
    y = _as_array(y, name)
    if y.dtype == object or not (np.issubdtype(y.dtype, np.floating)
                                 or np.issubdtype(y.dtype, np.integer)):
        raise TypeError(f"{name} must hold numbers, got dtype {y.dtype}")
    dims = (n_dims,) if isinstance(n_dims, numbers.Integral) else tuple(n_dims)
    expected = f"(n_samples, {n_joints if n_joints is not None else 'n_joints'}, " \
               f"{' or '.join(map(str, dims))})"
    if y.ndim != 3 or y.shape[2] not in dims:
        raise ValueError(f"{name} must have shape {expected}, got {y.shape}")
    if n_joints is not None and y.shape[1] != n_joints:
        raise ValueError(f"{name} must have shape {expected}, got {y.shape}")
    y = y.astype(np.float64, copy=False)
    if not np.isfinite(y).all():
        raise ValueError(f"{name} contains NaN or infinite coordinates")
    return y


def check_consistent_samples(**arrays):
    """Raise if the named arrays disagree on their first dimension."""
    lengths = {k: len(v) for k, v in arrays.items() if v is not None}
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{k} has {n}" for k, n in lengths.items())
        raise ValueError(f"inconsistent numbers of samples: {detail}")


def check_positive(value, name, *, integer=False, allow_zero=False):
    """Validate a finite positive (or non-negative) scalar parameter; return it.

    Raises
    ------
    TypeError
        Unless ``value`` is a real number (an integer with ``integer``); a
        bool is neither.
    ValueError
        If it is negative, zero (unless ``allow_zero``) or not finite.
    """
    kind = numbers.Integral if integer else numbers.Real
    if isinstance(value, bool) or not isinstance(value, kind):
        raise TypeError(f"{name} must be {'an integer' if integer else 'a real number'}, "
                        f"got {value!r}")
    bound = ">= 0" if allow_zero else "> 0"
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    return value


def check_choice(value, name, choices):
    """Raise a ValueError unless ``value`` is one of ``choices``; return it."""
    if isinstance(value, str) and value in choices:
        return value
    if not isinstance(value, str) and any(value is c for c in choices):
        return value
    raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def check_bool(value, name):
    """Raise a TypeError unless ``value`` is a bool; return it as one."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)
