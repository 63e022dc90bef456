"""Boundary checks shared by every inference path (one place, one wording)."""

import numbers

import numpy as np

from ..skeleton import Skeleton
from ..utils.validation import check_positive

__all__ = ["check_skeleton", "check_tree_inputs", "check_mixture_inputs", "check_configs",
           "check_scale", "check_temperature", "check_chunk_size"]


def check_skeleton(skeleton):
    """Return a :class:`Skeleton`; a parents sequence is turned into one (and checked)."""
    if isinstance(skeleton, Skeleton):
        return skeleton
    if isinstance(skeleton, (str, bytes)) or skeleton is None:
        raise TypeError(f"skeleton must be a Skeleton or a parents sequence, got {skeleton!r}")
    parents = np.asarray(skeleton)
    if parents.ndim != 1 or not np.issubdtype(parents.dtype, np.integer):
        raise TypeError(
            f"skeleton must be a Skeleton or a 1-d int parents sequence, got {skeleton!r}")
    try:
        return Skeleton([f"joint{k}" for k in range(parents.size)], parents)
    except ValueError as exc:
        raise ValueError(f"skeleton: {exc}") from None


def _as_real(x, name):
    x = np.asarray(x)
    if x.dtype == object or not (np.issubdtype(x.dtype, np.floating)
                                 or np.issubdtype(x.dtype, np.integer)
                                 or x.dtype == bool):
        raise TypeError(f"{name} must hold real numbers, got dtype {x.dtype}")
    return x


def check_tree_inputs(unary, positions, deformation, skeleton):
    """Validate the inputs of a tree max-sum problem.

    Returns
    -------
    unary : ndarray of shape (B, K, n)
        In the working dtype: float32 when unary and positions are both
        float32 and no score can come near float32's range, float64
        otherwise (so the DP never sums to inf and picks among ties).

    Raises
    ------
    ValueError
        Also when the scores could overflow even float64.
    positions : ndarray of shape (B, K, n, 3), same dtype
    deformation : ndarray of shape (K - 1, 6), same dtype
    skeleton : Skeleton
    """
    skeleton = check_skeleton(skeleton)
    K = skeleton.n_joints
    unary = _as_real(unary, "unary")
    positions = _as_real(positions, "positions")
    if unary.ndim != 3 or unary.shape[1] != K or 0 in unary.shape:
        raise ValueError(
            f"unary must have shape (n_images, {K}, n_candidates) with n_images, "
            f"n_candidates >= 1 (K={K} parts of the skeleton), got {unary.shape}")
    B, _, n = unary.shape
    if positions.shape != (B, K, n, 3):
        raise ValueError(
            f"positions must have shape ({B}, {K}, {n}, 3) to match unary "
            f"(n_images, n_parts, n_candidates, (u, v, z)), got {positions.shape}")
    both32 = unary.dtype == np.float32 and positions.dtype == np.float32
    dtype = np.dtype(np.float32 if both32 else np.float64)
    unary = unary.astype(dtype, copy=False)
    positions = positions.astype(dtype, copy=False)
    if np.isnan(unary).any() or (unary == np.inf).any():
        raise ValueError("unary contains NaN or +inf; use -inf to mark unavailable candidates")
    if not np.isfinite(positions).all():
        raise ValueError(
            "positions contains NaN or infinite coordinates; give padded candidates any "
            "finite position and a -inf unary")
    finite = np.isfinite(unary)
    empty = ~finite.any(axis=2)
    if empty.any():
        b, k = np.nonzero(empty)
        pairs = list(zip(b.tolist(), k.tolist()))[:10]
        raise ValueError(
            f"unary has an empty candidate set (all -inf) for (image, part) {pairs}; "
            "every part needs at least one finite candidate")
    deformation = check_deformation(deformation, K, np.float64)
    bound = _score_bound(unary, finite, positions, deformation)
    if not bound <= _SAFE_MAX[np.float64]:
        raise ValueError(
            f"unary, positions and deformation are too large: configuration scores (and the "
            f"messages summing them) reach about {bound:.3g} and would overflow float64; "
            "rescale them")
    if dtype == np.float32 and not bound <= _SAFE_MAX[np.float32]:
        # float32 sums this large overflow to inf, and the DP would then pick
        # among tied infinities: compute in float64, which is exact here.
        dtype = np.dtype(np.float64)
        unary, positions = unary.astype(dtype), positions.astype(dtype)
    return unary, positions, deformation.astype(dtype, copy=False), skeleton


# Largest score magnitude a working dtype is trusted with: its maximum over a
# margin that covers the rounding of the messages' quadratic expansion and the
# loss terms the loss-augmented search adds.
_SAFE_MAX = {np.float32: float(np.finfo(np.float32).max) / 64,
             np.float64: float(np.finfo(np.float64).max) / 64}


def _score_bound(unary, finite, positions, deformation):
    """Upper bound (float64) on the magnitude of the numbers the DP computes.

    ``K max|unary|`` plus, per edge, ``|w| . [2M, 4M^2]`` per axis with ``M``
    the largest absolute coordinate: a bound on every partial configuration
    score, on the deformation cost and on each term of its quadratic
    expansion ``w x_c^2 - 2 w x_c x_p + w x_p^2``. The weights and the
    squared coordinates are themselves computed, so they bound it from below.
    ``inf`` when a square overflows float64.
    """
    K = unary.shape[1]
    with np.errstate(over="ignore", invalid="ignore"):
        top = float(np.max(np.abs(unary), where=finite, initial=0.0))
        M = np.abs(positions).max(axis=(0, 1, 2)).astype(np.float64)     # (3,)
        W = np.abs(deformation)
        cost = (W[:, 0::2] * (2 * M) + W[:, 1::2] * (4 * M * M)).sum()
        # np.max propagates NaN (Python's max would not, depending on order).
        bound = np.max([K * top + cost, np.max(W, initial=0.0), 4 * M.max() ** 2])
    return float(np.inf if np.isnan(bound) else bound)


def check_mixture_inputs(unary, positions, deformation, cooccurrence, offsets, skeleton):
    """Validate the inputs of a mixture tree (see :mod:`structpose.inference.mixture`).

    Returns
    -------
    unary : ndarray of shape (B, K, T, n), float64
    positions : ndarray of shape (B, K, n, 3), float64
    deformation : ndarray of shape (K - 1, T, 6), float64
    cooccurrence : ndarray of shape (K - 1, T, T), float64
    offsets : ndarray of shape (K - 1, T, 3), float64 (zeros when None)
    skeleton : Skeleton
    """
    skeleton = check_skeleton(skeleton)
    K = skeleton.n_joints
    unary = _as_real(unary, "unary").astype(np.float64, copy=False)
    positions = _as_real(positions, "positions").astype(np.float64, copy=False)
    if unary.ndim != 4 or unary.shape[1] != K or 0 in unary.shape:
        raise ValueError(
            f"unary must have shape (n_images, {K}, n_types, n_candidates) with every size "
            f">= 1 (K={K} parts of the skeleton), got {unary.shape}")
    B, _, T, n = unary.shape
    if positions.shape != (B, K, n, 3):
        raise ValueError(
            f"positions must have shape ({B}, {K}, {n}, 3) to match unary "
            f"(n_images, n_parts, n_candidates, (u, v, z)), got {positions.shape}")
    shapes = {"deformation": (K - 1, T, 6), "cooccurrence": (K - 1, T, T),
              "offsets": (K - 1, T, 3)}
    arrays = {}
    for name, value in (("deformation", deformation), ("cooccurrence", cooccurrence),
                        ("offsets", offsets)):
        if value is None and name == "offsets":
            value = np.zeros(shapes[name])
        value = _as_real(value, name).astype(np.float64, copy=False)
        if value.shape != shapes[name]:
            raise ValueError(f"{name} must have shape {shapes[name]} (per skeleton edge, in "
                             f"skeleton.edges order, and per type), got {value.shape}")
        if not np.isfinite(value).all():
            raise ValueError(f"{name} contains NaN or infinite values")
        arrays[name] = value
    if np.isnan(unary).any() or (unary == np.inf).any():
        raise ValueError("unary contains NaN or +inf; use -inf to mark unavailable states")
    if not np.isfinite(positions).all():
        raise ValueError("positions contains NaN or infinite coordinates")
    finite = np.isfinite(unary)
    empty = ~finite.any(axis=(2, 3))
    if empty.any():
        pairs = list(zip(*(a.tolist() for a in np.nonzero(empty))))[:10]
        raise ValueError(f"unary has no finite state for (image, part) {pairs}; every part "
                         "needs at least one")
    # The single-type bound with the offsets folded into the coordinates' range
    # and the co-occurrence terms added.
    span = np.abs(positions).max() + np.abs(arrays["offsets"]).max(initial=0.0)
    bound = (_score_bound(unary.reshape(B, K, T * n), finite.reshape(B, K, T * n),
                          np.full((1, 1, 1, 3), span), arrays["deformation"].reshape(-1, 6))
             + K * np.abs(arrays["cooccurrence"]).max(initial=0.0))
    if not bound <= _SAFE_MAX[np.float64]:
        raise ValueError(f"the scores reach about {bound:.3g} and would overflow float64; "
                         "rescale the inputs")
    return (unary, positions, arrays["deformation"], arrays["cooccurrence"], arrays["offsets"],
            skeleton)


def check_deformation(deformation, n_joints, dtype=np.float64):
    """Deformation weights as an (n_joints - 1, 6) array (a (6,) row is shared by all edges)."""
    deformation = _as_real(deformation, "deformation").astype(dtype, copy=False)
    n_edges = n_joints - 1
    if deformation.shape == (6,):
        deformation = np.broadcast_to(deformation, (n_edges, 6))
    if deformation.shape != (n_edges, 6):
        raise ValueError(
            f"deformation must have shape ({n_edges}, 6) (one [dx, dx^2, dy, dy^2, dz, dz^2] "
            f"row per skeleton edge, in skeleton.edges order) or (6,), got {deformation.shape}")
    if not np.isfinite(deformation).all():
        raise ValueError("deformation contains NaN or infinite weights")
    return deformation


def check_configs(configs, n_images, n_joints, n_candidates, name="configs"):
    """Validate configurations of shape (B, ..., K) with indices in [0, n)."""
    configs = np.asarray(configs)
    if not np.issubdtype(configs.dtype, np.integer):
        raise TypeError(f"{name} must hold candidate indices (int), got dtype {configs.dtype}")
    if configs.ndim < 2 or configs.shape[0] != n_images or configs.shape[-1] != n_joints:
        raise ValueError(
            f"{name} must have shape ({n_images}, ..., {n_joints}) (one candidate index per "
            f"part), got {configs.shape}")
    if configs.size and (configs.min() < 0 or configs.max() >= n_candidates):
        raise ValueError(f"{name} must hold indices in [0, {n_candidates}), got values in "
                         f"[{configs.min()}, {configs.max()}]")
    return configs.astype(np.intp, copy=False)


def check_scale(scale, n_images, dtype=np.float64):
    """Per-image length scale: None (1), a scalar or an (n_images,) array, all > 0."""
    if scale is None:
        return np.ones(n_images, dtype)
    if isinstance(scale, numbers.Number):
        scale = np.full(n_images, scale, dtype)
    scale = _as_real(scale, "scale").astype(dtype, copy=False)
    if scale.shape != (n_images,):
        raise ValueError(f"scale must be a scalar or have shape ({n_images},), got {scale.shape}")
    if not (np.isfinite(scale).all() and (scale > 0).all()):
        raise ValueError("scale must be finite and > 0")
    return scale


def check_chunk_size(chunk_size):
    """Images per chunk of a DP pass: a positive int, or None (chosen from the sizes)."""
    if chunk_size is not None:
        check_positive(chunk_size, "chunk_size", integer=True)


def check_temperature(temperature):
    """The temperature of a sum-product call as a float: a finite number > 0."""
    return float(check_positive(temperature, "temperature"))
