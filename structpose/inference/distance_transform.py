"""Generalized distance transform (Felzenszwalb & Huttenlocher, 2012), max-form.

For a sampled function ``f`` at sorted source coordinates ``x_i`` and sorted
query coordinates ``t_j`` along one axis::

    D(t_j) = max_i  f(x_i) - a (t_j - x_i)^2 - b (t_j - x_i)        (a >= 0)

computed in O(n + m) per line from the upper envelope of the parabolas (for
``a > 0``; ``a = 0`` is a pure linear term whose best source is the same for
every query). The loop over lines is compiled
(:func:`structpose.inference._kernels.transform_lines`); this module checks
the inputs and lays them out as (lines, points). Separable 2-D/3-D
transforms are successive calls along each axis.
"""

import numpy as np

from ._kernels import kernel_array, transform_lines

__all__ = ["distance_transform"]


def _coordinates(c, name, f_ndim, axis, moved_shape, length, strict):
    """Coordinates along the axis, checked compact, returned as a broadcast view.

    ``c`` is 1-d (shared by every line) or has ``f``'s number of dimensions
    (axis in place) and broadcasts against it; it must be increasing along
    the axis (strictly when ``strict``).
    """
    c = np.asarray(c, dtype=float)
    if c.ndim not in (1, f_ndim):
        raise ValueError(f"{name} must be 1-d or have f's {f_ndim} dimensions, got shape {c.shape}")
    if c.ndim > 1:
        c = np.moveaxis(c, axis, -1)
    if length is not None and c.shape[-1] != length:
        raise ValueError(f"{name} must have length {length} along the transformed axis, "
                         f"got shape {c.shape} (axis moved last)")
    if not np.isfinite(c).all():
        raise ValueError(f"{name} must be finite")
    step = np.diff(c, axis=-1)
    if not ((step > 0).all() if strict else (step >= 0).all()):
        raise ValueError(f"{name} must be {'strictly increasing' if strict else 'non-decreasing'}"
                         " along the axis")
    target = moved_shape[:-1] + (c.shape[-1],)
    try:
        return np.broadcast_to(c, target)
    except ValueError:
        raise ValueError(f"{name} does not broadcast against f: {c.shape} (axis moved last) "
                         f"vs {target}") from None


def distance_transform(f, a, b=0.0, *, axis=-1, coords=None, query=None, return_argmax=True):
    """Max-form generalized distance transform along one axis.

    Parameters
    ----------
    f : array-like of shape (..., n, ...)
        Sampled function values; ``-inf`` marks missing samples, ``+inf``
        dominates every query.
    a : float or array-like
        Quadratic weight, >= 0 (``a < 0`` is not a convex cost and is
        refused). An array gives one weight per line: it has ``f``'s number of
        dimensions with length 1 along ``axis`` and broadcasts against ``f``.
    b : float or array-like, default=0.0
        Linear weight, scalar or per line like ``a``.
    axis : int, default=-1
        Axis of ``f`` to transform.
    coords : array-like, default=None
        Source coordinates ``x_i``: shape (n,), or with ``f``'s number of
        dimensions, broadcasting against ``f`` (per-line coordinates);
        strictly increasing along ``axis``. Default ``arange(n)``. An offset
        or step between the source and the query grids is expressed through
        ``coords`` and ``query``.
    query : array-like, default=None
        Query coordinates ``t_j``: shape (m,) or like ``coords`` with length
        m along ``axis``; non-decreasing. Default: ``coords``.
    return_argmax : bool, default=True
        Also return the best source index per query.

    Returns
    -------
    D : ndarray, shape of ``f`` with ``axis`` of length m
        float32 for float32 input, else float64.
    argmax : ndarray of intp, same shape as ``D``
        Index along ``axis`` of the best source; ties go to the smallest
        index; ``-1`` where ``D`` is ``-inf``. Only when ``return_argmax``.
    """
    f = np.asarray(f)
    if not (np.issubdtype(f.dtype, np.floating) or np.issubdtype(f.dtype, np.integer)):
        raise TypeError(f"f must hold real numbers, got dtype {f.dtype}")
    dtype = np.dtype(np.float32 if f.dtype == np.float32 else np.float64)
    if f.ndim == 0:
        raise ValueError("f must have at least one axis")
    try:
        f = np.moveaxis(f, axis, -1).astype(dtype, copy=False)
    except np.exceptions.AxisError:
        raise ValueError(f"axis {axis} is out of range for f of shape {np.shape(f)}") from None
    if np.isnan(f).any():
        raise ValueError("f contains NaN")
    n = f.shape[-1]
    if n == 0:
        raise ValueError("f has an empty transformed axis")
    x = _coordinates(np.arange(n) if coords is None else coords, "coords", f.ndim, axis,
                     f.shape, n, strict=True)
    t = x if query is None else _coordinates(query, "query", f.ndim, axis, f.shape, None,
                                             strict=False)
    m = t.shape[-1]
    lead = f.shape[:-1]
    a = _line_weight(a, "a", f.ndim, axis, lead, dtype)
    if (a < 0).any():
        raise ValueError(f"a must be >= 0 (a convex quadratic cost), got min {a.min()!r}")
    b = _line_weight(b, "b", f.ndim, axis, lead, dtype)
    F = kernel_array(f.reshape(-1, n))
    # +inf sources dominate every query: those lines are answered directly.
    plus = np.isposinf(F)
    plus_lines = plus.any(axis=1)
    D, arg = transform_lines(np.where(plus, -np.inf, F) if plus_lines.any() else F,
                             _as_lines(x, dtype), _as_lines(t, dtype), a, b)
    if plus_lines.any():
        D[plus_lines] = np.inf
        arg[plus_lines] = plus[plus_lines].argmax(axis=1)[:, None]
    D = np.moveaxis(D.reshape(lead + (m,)), -1, axis)
    if not return_argmax:
        return D
    return D, np.moveaxis(arg.reshape(lead + (m,)), -1, axis)


def _as_lines(c, dtype):
    """Broadcast coordinates (..., length) as (lines, length), or (1, length) if shared."""
    if not any(c.strides[:-1]):
        # One line broadcast to all (the usual 1-d coords): no copy per line.
        return kernel_array(c.reshape(-1, c.shape[-1])[:1], dtype)
    return kernel_array(c.reshape(-1, c.shape[-1]), dtype)


def _line_weight(w, name, ndim, axis, lead, dtype):
    """A scalar or per-line weight as an (R,) array for the R lines of ``lead``."""
    if isinstance(w, bool):
        raise ValueError(f"{name} must be a finite real number or array, got {w!r}")
    w = np.asarray(w, dtype=float)
    if w.ndim:
        if w.ndim != ndim or w.shape[axis] != 1:
            raise ValueError(f"{name} must be a scalar or have f's {ndim} dimensions with "
                             f"length 1 along axis, got shape {w.shape}")
        w = np.moveaxis(w, axis, -1)[..., 0]
    try:
        w = np.broadcast_to(w, lead)
    except ValueError:
        raise ValueError(f"{name} of shape {np.shape(w)} does not broadcast against f's "
                         f"lines {lead}") from None
    if not np.isfinite(w).all():
        raise ValueError(f"{name} must be finite")
    return w.reshape(-1).astype(dtype)
