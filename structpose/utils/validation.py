"""Boundary checks: one function per input kind, each naming the argument.

Estimator parameters are declared, not checked by hand: an estimator lists the
rules each parameter must satisfy in its ``_parameter_constraints`` (a dict of
parameter name to a list of rules, any one of which admits a value) and
:func:`validate_params` checks them all, with one message format::

    C must be > 0, got -1
    n_epochs must be 'auto' or an integer > 0, got 0
    loss must be one of ['distance', 'hamming'], got 'l1'

A rule is an :class:`Interval`, an :class:`Options`, an :class:`InstanceOf`, a
:class:`HasMethods`, ``"boolean"`` or ``None`` (the value None). A TypeError means the value's type
fits no rule, a ValueError that its type fits and its value does not.
"""

import numbers

import numpy as np

__all__ = ["check_depth_images", "check_joints", "check_consistent_samples",
           "check_positive", "check_choice", "check_bool", "check_joints_against_images",
           "Interval", "Options", "InstanceOf", "HasMethods", "validate_params", "RANDOM_STATE",
           "N_JOBS", "VERBOSE", "METRIC_DEPTH_RANGE", "RUNTIME_METHODS", "check_runtime"]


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
        # 8-bit levels come as uint8 or as the floats a loader made of them; wider
        # integers (uint16 millimetres, or whole metres) are never levels
        levels = dtype == np.uint8 or (np.issubdtype(dtype, np.floating) and X.max() <= 255)
        problem = _unit_problem(median, name, "median valid depth", levels=too_far and levels)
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


class Interval:
    """A rule admitting finite numbers of one kind in a range.

    Parameters
    ----------
    kind : {numbers.Real, numbers.Integral}
        Integral admits integers only (bool never).
    low, high : float or None
        Bounds; None is unbounded on that side.
    closed : {"left", "right", "both", "neither"}, default="left"
        Which bounds belong to the range.
    """

    def __init__(self, kind, low, high, *, closed="left"):
        if kind not in (numbers.Real, numbers.Integral):
            raise TypeError(f"kind must be numbers.Real or numbers.Integral, got {kind!r}")
        check_choice(closed, "closed", ("left", "right", "both", "neither"))
        self.kind, self.low, self.high, self.closed = kind, low, high, closed

    def admits_type(self, value):
        return isinstance(value, self.kind) and not isinstance(value, (bool, np.bool_))

    def admits(self, value):
        if not self.admits_type(value) or not np.isfinite(value):
            return False
        low_ok = self.low is None or (value >= self.low if self.closed in ("left", "both")
                                      else value > self.low)
        high_ok = self.high is None or (value <= self.high if self.closed in ("right", "both")
                                        else value < self.high)
        return bool(low_ok and high_ok)

    def type_name(self):
        return "an integer" if self.kind is numbers.Integral else "a real number"

    def describe(self):
        """The range, e.g. ``"> 0"``, ``">= 0"``, ``"in [0, 1)"``."""
        left = self.closed in ("left", "both")
        right = self.closed in ("right", "both")
        if self.high is None and self.kind is numbers.Integral and left and self.low == 1:
            return "> 0"
        if self.high is None:
            return f"{'>=' if left else '>'} {self.low}" if self.low is not None else "finite"
        if self.low is None:
            return f"{'<=' if right else '<'} {self.high}"
        return f"in {'[' if left else '('}{self.low}, {self.high}{']' if right else ')'}"


class Options:
    """A rule admitting a few values, compared by equality within their own type."""

    def __init__(self, *values):
        self.values = values

    def admits_type(self, value):
        # a value of an option's type but another value is a wrong value, else a wrong type
        return self.admits(value) or any(type(value) is type(v) for v in self.values)

    def admits(self, value):
        return any(value is v or (type(value) is type(v) and value == v) for v in self.values)

    def describe(self):
        if len(self.values) <= 2:
            return " or ".join(map(repr, self.values))
        return f"one of {list(self.values)}"


class InstanceOf:
    """A rule admitting instances of some types, e.g. ``InstanceOf(Skeleton)``.

    ``name`` (default: the types' names) is what the message calls them.
    """

    def __init__(self, *types, name=None):
        self.types = types
        self.name = name or " or ".join(f"a {t.__name__}" for t in types)

    def admits_type(self, value):
        return isinstance(value, self.types)

    def admits(self, value):
        return self.admits_type(value)

    def describe(self):
        return self.name


class HasMethods:
    """A rule admitting objects that have all the named methods (e.g. a member's protocol)."""

    def __init__(self, *methods):
        self.methods = methods

    def admits_type(self, value):
        return all(callable(getattr(value, name, None)) for name in self.methods)

    admits = admits_type

    def describe(self):
        return "an object with " + ", ".join(f"{name}()" for name in self.methods)


RUNTIME_METHODS = ("heatmaps", "embed", "match")
"""What a network runtime offers in place of the fitted torch networks (e.g.
:class:`structpose.export.OnnxRuntime`): ``heatmaps(depth)`` for the FCN,
``embed(patches)`` and ``match(candidates, templates)`` for the two-tower
network, each on and to CPU torch tensors."""


def check_runtime(runtime):
    """``runtime`` checked to offer :data:`RUNTIME_METHODS`; returned."""
    if not HasMethods(*RUNTIME_METHODS).admits(runtime):
        missing = [name for name in RUNTIME_METHODS
                   if not callable(getattr(runtime, name, None))]
        raise TypeError(f"runtime must offer {', '.join(f'{n}()' for n in RUNTIME_METHODS)} "
                        f"(e.g. structpose.export.OnnxRuntime), got {type(runtime).__name__} "
                        f"without {', '.join(missing)}")
    return runtime


def _rule(rule):
    if rule is None:
        return Options(None)
    if rule == "boolean":
        return _Boolean()
    return rule


class _Boolean:
    def admits_type(self, value):
        return isinstance(value, (bool, np.bool_))

    admits = admits_type

    def describe(self):
        return "True or False"


def validate_params(estimator, names=None):
    """Check an estimator's parameters against the rules it declares.

    Parameters
    ----------
    estimator : BaseEstimator
        Its ``get_params(deep=False)`` are checked against its class's
        ``_parameter_constraints``, which must declare every parameter (an
        undeclared one is a programming error: ValueError).
    names : iterable of str, default=None
        Check only these parameters (e.g. those prediction reads, on a
        fitted estimator); None: all.

    Raises
    ------
    TypeError
        If a value's type fits none of its rules ("C must be a real number,
        got 'a'").
    ValueError
        If its type fits a rule and its value none ("C must be > 0, got -1").
    """
    constraints = type(estimator)._parameter_constraints
    params = estimator.get_params(deep=False)
    if names is None:
        undeclared = sorted(set(params) - set(constraints))
        if undeclared:
            raise ValueError(f"{type(estimator).__name__} declares no rule for {undeclared}")
        names = constraints
    for name in names:
        _check_rules(params[name], name, constraints[name])


def _check_rules(value, name, rules):
    rules = [_rule(r) for r in rules]
    if any(rule.admits(value) for rule in rules):
        return
    typed = [rule for rule in rules if rule.admits_type(value)]
    if not typed:
        kinds = [rule.type_name() if isinstance(rule, Interval) else rule.describe()
                 for rule in rules]
        raise TypeError(f"{name} must be {' or '.join(dict.fromkeys(kinds))}, got {value!r}")
    # the ranges of the rules the value's type fits first: "n_epochs must be > 0 or 'auto'"
    wanted = [rule.describe() for rule in typed]
    wanted += [rule.type_name() + " " + rule.describe() if isinstance(rule, Interval)
               else rule.describe() for rule in rules if rule not in typed]
    number = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
    finite = "finite and " if number and not np.isfinite(value) else ""
    raise ValueError(f"{name} must be {finite}{' or '.join(wanted)}, got {value!r}")


RANDOM_STATE = [None, Interval(numbers.Integral, 0, 2 ** 32 - 1, closed="both"),
                InstanceOf(np.random.RandomState, name="a RandomState")]
"""The rules of every ``random_state`` parameter (scikit-learn's convention)."""

N_JOBS = [None, Interval(numbers.Integral, 1, None), Interval(numbers.Integral, None, -1,
                                                              closed="right")]
"""The rules of every ``n_jobs`` parameter (joblib's: -1 all cores, 0 is no count)."""

VERBOSE = ["boolean", Interval(numbers.Integral, 0, None)]
"""The rules of every ``verbose`` parameter."""
