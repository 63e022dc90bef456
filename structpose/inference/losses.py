"""Losses between configurations of candidates (the structured SVM's Delta)."""

import numpy as np

from ._validation import check_configs, check_scale

__all__ = ["part_losses", "configuration_loss", "DECOMPOSABLE_LOSSES", "LOSSES"]

DECOMPOSABLE_LOSSES = ("hamming", "distance")
LOSSES = DECOMPOSABLE_LOSSES + ("binarised_mse",)


def _check_positions(positions, name="positions"):
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 4 or positions.shape[-1] < 1:
        raise ValueError(f"{name} must have shape (n_images, n_parts, n_candidates, d), "
                         f"got {positions.shape}")
    if not np.isfinite(positions).all():
        raise ValueError(f"{name} contains NaN or infinite coordinates")
    return positions


def _check_reference(y_true, B, K, n):
    """The reference configurations: int (B, K) candidate indices in [0, n)."""
    y_true = check_configs(y_true, B, K, n, name="y_true")
    if y_true.shape != (B, K):
        raise ValueError(f"y_true must have shape ({B}, {K}), got {y_true.shape}")
    return y_true


def _squared_errors(positions, y_true, scale):
    """``||pos[b,k,c] - pos[b,k,y_true[b,k]]||^2 / scale_b^2`` for every candidate: (B, K, n)."""
    B, K, n, _ = positions.shape
    y_true = _check_reference(y_true, B, K, n)
    scale = check_scale(scale, B)
    true_pos = np.take_along_axis(positions, y_true[:, :, None, None], axis=2)[:, :, 0]
    return _sum_of_squares(positions, true_pos[:, :, None]) / (scale * scale)[:, None, None]


def _sum_of_squares(a, b):
    """``||a - b||^2`` over the last axis, with a and b broadcast."""
    # One coordinate at a time: NumPy reduces a short last axis (d = 2, 3)
    # element by element, several times slower than these whole-array ops.
    out = (a[..., 0] - b[..., 0]) ** 2
    for c in range(1, a.shape[-1]):
        out += (a[..., c] - b[..., c]) ** 2
    return out


def part_losses(positions, y_true, loss="hamming", *, scale=None):
    """Per-part, per-candidate loss of a decomposable loss, already divided by K.

    Summing the chosen entries over the parts gives the loss of a
    configuration (the mean over parts), so loss-augmented inference only adds
    this array to the unaries.

    Parameters
    ----------
    positions : array-like of shape (B, K, n, d)
        Coordinates the loss measures (e.g. ``d = 2``: the image plane only).
    y_true : array-like of int, shape (B, K)
        The reference configuration (candidate index per part).
    loss : {"hamming", "distance"}
        ``"hamming"``: ``[c != y_true[b, k]] / K``.
        ``"distance"``: ``min(||pos[b,k,c] - pos[b,k,y_true]||^2 / scale_b^2, 1) / K``.
    scale : float or array-like of shape (B,), default=None
        Length scale per image (in the units of positions); 1 when None.

    Returns
    -------
    losses : ndarray of shape (B, K, n), float64
    """
    positions = _check_positions(positions)
    B, K, n, _ = positions.shape
    if loss == "hamming":
        y_true = _check_reference(y_true, B, K, n)
        out = np.ones((B, K, n)) / K
        np.put_along_axis(out, y_true[:, :, None], 0.0, axis=2)
        return out
    if loss == "distance":
        return np.minimum(_squared_errors(positions, y_true, scale), 1.0) / K
    raise ValueError(f"loss must be one of {DECOMPOSABLE_LOSSES} for part_losses, got {loss!r}")


def configuration_loss(positions, y_true, y_pred, loss="hamming", *, scale=None, tau=0.2):
    """Loss of predicted configurations against reference ones.

    Parameters
    ----------
    positions : array-like of shape (B, K, n, d)
        Coordinates the loss measures (e.g. ``d = 2``: the image plane only).
    y_true : array-like of int, shape (B, K)
    y_pred : array-like of int, shape (B, K) or (B, m, K)
    loss : {"hamming", "distance", "binarised_mse"}
        The two decomposable losses of :func:`part_losses` (mean over parts),
        or the paper's binarised loss ``h = 1`` iff
        ``mean_k ||pos[b,k,y_pred_k] - pos[b,k,y_true_k]||^2 / scale_b^2 > tau``.
    scale : float or array-like of shape (B,), default=None
    tau : float, default=0.2
        Threshold of ``"binarised_mse"`` (in units of ``scale^2``).

    Returns
    -------
    loss : ndarray of shape (B,) or (B, m), float64
    """
    positions = _check_positions(positions)
    B, K, n, _ = positions.shape
    y_pred = check_configs(y_pred, B, K, n, name="y_pred")
    y_true = _check_reference(y_true, B, K, n)
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    flat = y_pred.reshape(B, -1, K)
    if loss == "hamming":
        out = (flat != y_true[:, None, :]).mean(axis=-1)
    else:
        # Only the chosen candidates: (B, m, K) squared errors, not the whole (B, K, n) table.
        k = np.arange(K)[None, None, :]
        b = np.arange(B)[:, None, None]
        scale = check_scale(scale, B)
        sq = _sum_of_squares(positions[b, k, flat], positions[b, k, y_true[:, None, :]])
        sq /= (scale * scale)[:, None, None]
        if loss == "distance":
            out = np.minimum(sq, 1.0).mean(axis=-1)
        else:
            out = (sq.mean(axis=-1) > tau) * 1.0
    return out.reshape(y_pred.shape[:-1])


def binarised_mean(sq_errors, configs):
    """Mean over parts of ``sq_errors[b, k, configs[b, m, k]]``: (B, m)."""
    B, K, _ = sq_errors.shape
    b = np.arange(B)[:, None, None]
    k = np.arange(K)[None, None, :]
    return sq_errors[b, k, configs].mean(axis=-1)
