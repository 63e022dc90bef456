"""Generalized distance transform against an O(n^2) reference."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from structpose.inference import distance_transform


def reference(f, a, b, x, t):
    """Direct max over all sources, first argmax on ties, -1 for -inf."""
    d = t[..., :, None] - x[..., None, :]
    with np.errstate(invalid="ignore"):
        v = f[..., None, :] - a * d * d - b * d
    v = np.where(np.isposinf(f)[..., None, :], np.inf, v)
    best = v.max(axis=-1)
    arg = np.where(np.isneginf(best), -1, v.argmax(axis=-1))
    return best, arg


def integer_line(rng, rows, n, m, p_missing=0.3, *, values=6, span=12, margin=2):
    """Integer scores in [-values, values] (some -inf), sources in [-span, span), queries
    reaching ``margin`` beyond them."""
    f = rng.integers(-values, values + 1, size=(rows, n)).astype(float)
    f[rng.random(f.shape) < p_missing] = -np.inf
    x = np.sort(rng.choice(np.arange(-span, span), n, replace=False)).astype(float)
    t = np.sort(rng.integers(-span - margin, span + margin, m)).astype(float)
    return f, x, t


@pytest.mark.parametrize("seed, repeats, sizes, rows, line, a_max, b_max", [
    (0, 300, (1, 10), 5, dict(), 4, 4),
    # Deep envelopes (many pops) and exact ties on integer data.
    (3, 40, (20, 60), 4, dict(p_missing=0.2, values=20, span=80, margin=10), 3, 3),
], ids=["offsets-steps-ties", "long-lines-ties"])
def test_matches_reference(seed, repeats, sizes, rows, line, a_max, b_max):
    rng = np.random.default_rng(seed)
    for _ in range(repeats):
        n, m = rng.integers(*sizes, size=2)
        f, x, t = integer_line(rng, rows, n, m, **line)
        a, b = float(rng.integers(0, a_max)), float(rng.integers(-b_max, b_max + 1))
        D, arg = distance_transform(f, a, b, coords=x, query=t)
        D_ref, arg_ref = reference(f, a, b, x, t)
        np.testing.assert_array_equal(D, D_ref)
        np.testing.assert_array_equal(arg, arg_ref)


def test_default_grid_and_known_values():
    f = np.array([0.0, -np.inf, 5.0, 1.0])
    D, arg = distance_transform(f, 1.0)
    # D(0) = max(0, 5 - 4, 1 - 9) = 1 from source 2; D(1) = max(-1, 4, -3) = 4
    np.testing.assert_array_equal(D, [1.0, 4.0, 5.0, 4.0])
    np.testing.assert_array_equal(arg, [2, 2, 2, 2])


def test_pure_linear_when_a_is_zero():
    f = np.array([[3.0, 0.0, 2.0, -np.inf]])
    D, arg = distance_transform(f, 0.0, 1.0, query=np.array([0.0, 1.0, 2.0, 3.0]))
    # max_q f(q) - (p - q): best is f(q) + q = 4 at q = 2 for every p.
    np.testing.assert_array_equal(D, [[4.0, 3.0, 2.0, 1.0]])
    np.testing.assert_array_equal(arg, [[2, 2, 2, 2]])


def test_infinite_entries():
    f = np.array([[-np.inf, -np.inf, -np.inf], [1.0, np.inf, np.inf], [-np.inf, 2.0, -np.inf]])
    D, arg = distance_transform(f, 0.5)
    np.testing.assert_array_equal(D[0], [-np.inf] * 3)
    np.testing.assert_array_equal(arg[0], [-1] * 3)
    np.testing.assert_array_equal(D[1], [np.inf] * 3)
    np.testing.assert_array_equal(arg[1], [1, 1, 1])
    np.testing.assert_array_equal(D[2], [1.5, 2.0, 1.5])


def test_any_axis_and_per_line_coordinates():
    rng = np.random.default_rng(1)
    f = rng.normal(size=(3, 7, 4))
    x = np.cumsum(rng.uniform(0.5, 2.0, size=(3, 7, 1)), axis=1)     # per-line sources
    t = np.linspace(-1.0, 12.0, 5)[None, :, None]
    D, arg = distance_transform(f, 0.7, -0.3, axis=1, coords=x, query=t)
    assert D.shape == (3, 5, 4)
    D_ref, arg_ref = reference(np.moveaxis(f, 1, -1), 0.7, -0.3, np.moveaxis(x, 1, -1)[..., :],
                               np.moveaxis(t, 1, -1))
    np.testing.assert_allclose(np.moveaxis(D, 1, -1), D_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.moveaxis(arg, 1, -1), arg_ref)


@pytest.mark.parametrize("dims", [2, 3])
def test_separable_use_matches_full_reference(dims):
    rng = np.random.default_rng(dims)
    shape = (4, 3, 5)[:dims]
    f = rng.integers(-5, 6, size=shape).astype(float)
    f[rng.random(shape) < 0.3] = -np.inf
    a = rng.integers(0, 3, size=dims).astype(float)
    b = rng.integers(-2, 3, size=dims).astype(float)
    offsets = [np.arange(s) * 2.0 + o for s, o in zip(shape, (1.0, -2.0, 0.5))]
    queries = [np.arange(s + 1) * 1.0 - 1.0 for s in shape]
    out = f
    for ax in range(dims):
        qshape = [1] * dims
        qshape[ax] = -1
        out = distance_transform(out, a[ax], b[ax], axis=ax, coords=offsets[ax].reshape(qshape),
                                 query=queries[ax].reshape(qshape), return_argmax=False)
    src = np.stack(np.meshgrid(*offsets, indexing="ij"), -1).reshape(-1, dims)
    dst = np.stack(np.meshgrid(*queries, indexing="ij"), -1).reshape(-1, dims)
    d = dst[:, None, :] - src[None, :, :]
    full = (f.reshape(-1)[None, :] - (a * d * d + b * d).sum(-1)).max(axis=1)
    np.testing.assert_array_equal(out.reshape(-1), full)


def test_per_line_weights():
    rng = np.random.default_rng(2)
    f, x, t = integer_line(rng, 6, 5, 4)
    a = np.array([0.0, 1.0, 2.0, 0.0, 3.0, 1.0])[:, None]
    b = np.array([1.0, -2.0, 0.0, 0.0, 1.0, 2.0])[:, None]
    D, arg = distance_transform(f, a, b, coords=x, query=t)
    for r in range(6):
        D_ref, arg_ref = reference(f[r], a[r, 0], b[r, 0], x, t)
        np.testing.assert_array_equal(D[r], D_ref)
        np.testing.assert_array_equal(arg[r], arg_ref)


def test_float32_is_kept():
    f = np.arange(6, dtype=np.float32)
    D, arg = distance_transform(f, 0.5)
    assert D.dtype == np.float32 and arg.dtype == np.intp


@pytest.mark.parametrize("kwargs, match", [
    (dict(a=-0.1), "a must be >= 0"),
    (dict(a=np.nan), "a must be finite"),
    (dict(a=np.ones(3)), "a must be a scalar or have f's 1 dimensions"),
    (dict(a=1.0, coords=[0.0, 2.0, 1.0, 3.0]), "strictly increasing"),
    (dict(a=1.0, query=[2.0, 1.0]), "non-decreasing"),
    (dict(a=1.0, coords=[0.0, 1.0]), "coords must have length 4"),
    (dict(a=1.0, axis=3), "axis 3 is out of range"),
])
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        distance_transform(np.zeros(4), **kwargs)


def test_nan_refused():
    with pytest.raises(ValueError, match="f contains NaN"):
        distance_transform(np.array([0.0, np.nan]), 1.0)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 12), m=st.integers(1, 12), a=st.floats(0, 5), b=st.floats(-5, 5),
       seed=st.integers(0, 2 ** 31 - 1), p_missing=st.sampled_from([0.0, 0.3, 0.9]))
def test_property_random_lines(n, m, a, b, seed, p_missing):
    rng = np.random.default_rng(seed)
    f = rng.normal(size=(3, n)) * 5
    f[rng.random(f.shape) < p_missing] = -np.inf
    x = np.cumsum(rng.uniform(0.1, 3.0, size=n)) - 5
    t = np.sort(rng.uniform(-8, 8, size=m))
    D, arg = distance_transform(f, a, b, coords=x, query=t)
    D_ref, _ = reference(f, a, b, x, t)
    np.testing.assert_allclose(D, D_ref, rtol=1e-12, atol=1e-9)
    d = t[None, :] - x[arg.clip(0)]
    chosen = np.where(arg >= 0, np.take_along_axis(f, arg.clip(0), 1) - a * d * d - b * d, -np.inf)
    np.testing.assert_allclose(chosen, D_ref, rtol=1e-12, atol=1e-9)


def test_float32_matches_float64_on_integer_data():
    rng = np.random.default_rng(4)
    f, x, t = integer_line(rng, 6, 9, 7)
    D64, arg64 = distance_transform(f, 1.0, -1.0, coords=x, query=t)
    D32, arg32 = distance_transform(f.astype(np.float32), 1.0, -1.0, coords=x, query=t)
    assert D32.dtype == np.float32
    np.testing.assert_array_equal(D32, D64)
    np.testing.assert_array_equal(arg32, arg64)


def test_shared_and_per_line_coordinates_agree():
    rng = np.random.default_rng(5)
    f = rng.normal(size=(4, 6))
    x = np.cumsum(rng.uniform(0.5, 2.0, size=6))
    t = np.linspace(-1.0, 10.0, 8)
    shared = distance_transform(f, 0.3, 0.2, coords=x, query=t)
    per_line = distance_transform(f, 0.3, 0.2, coords=np.tile(x, (4, 1)),
                                  query=np.tile(t, (4, 1)))
    for s, p in zip(shared, per_line):
        np.testing.assert_array_equal(s, p)
