"""n-slack structural SVM by dual coordinate descent over per-sample working sets.

The sequential dual method of liblinear's Crammer-Singer solver (Keerthi et
al., KDD 2008), generalised to any structured model: the labels of a sample
are too many to enumerate, so each sample keeps a working set of the most
violating labels the oracle has returned (as the n-slack cutting-plane
learner does), and the dual is maximised over those by exact block steps.

Dual (see :mod:`structpose.learners.base` for the primal): sample ``i`` owns
``alpha_ij >= 0`` with ``sum_j alpha_ij <= C``, one per working-set label
``j`` with plane ``p_ij = psi(x_i, y_i) - psi(x_i, y_ij)`` and loss ``l_ij``;
``v = sum alpha_ij p_ij``, ``w = max(v, lower_bounds)`` and
``D(alpha) = sum alpha_ij l_ij + 0.5 ||w||^2 - w . v``. The gradient on
``alpha_ij`` is ``l_ij - p_ij . w``, the sample's hinge for that label.

One iteration is one batched oracle pass at the current ``w`` (which also
certifies the duality gap exactly: the primal needs every sample's most
violating label), the new labels join their samples' working sets, then
sweeps of block steps over the working sets, compiled with numba, until the
working-set problem is solved to a fraction of the gap just certified. A
block step is the SMO step of the sample's simplex (mass moves between the
labels with the largest and smallest gradient, or to and from the unused
slack), with the curvature ``||p_up - p_down||^2``: exact without lower
bounds, an upper bound with them (the projection only flattens the dual), so
every step increases the dual. Labels whose dual stayed zero for
``inactive_window`` iterations leave the working set (shrinking); they come
back through the oracle when they are violated again.
"""

import numba
import numpy as np

from ..utils.progress import progress
from ..utils.validation import check_positive
from .base import BaseSSVM

__all__ = ["DualCoordinateSSVM"]

# the working-set problem is solved until its gap is this fraction of the gap
# certified by the last oracle pass: tighter costs sweeps, looser costs passes
_INNER_FRACTION = 0.1


class DualCoordinateSSVM(BaseSSVM):
    """n-slack structural SVM solved by dual coordinate descent (liblinear's method).

    Parameters
    ----------
    model, C, tol, n_jobs, random_state, verbose
        See :class:`~structpose.learners.base.BaseSSVM`; ``n_jobs`` applies to
        the oracle passes (the block steps are sequential and compiled).
    max_iter : int, default=100
        Maximum number of oracle passes over the data.
    max_sweeps : int, default=200
        Maximum sweeps of block steps over the working sets between two
        oracle passes.
    inner_steps : int, default=10
        Maximum SMO steps per sample and sweep (a sample's block problem is
        solved exactly when it stops earlier).
    inactive_window : int or None, default=3
        Oracle passes a label may keep a zero dual before it leaves its
        sample's working set; None keeps every label.
    warm_start : bool, default=False
        Start from the previous working sets and duals when refitting on the
        same inputs (any ``C``; new labels of the same inputs move the planes
        by the change of ``psi(x_i, y_i)``, see :meth:`BaseSSVM._relabel`).

    Attributes
    ----------
    See :class:`~structpose.learners.base.BaseSSVM`; ``history_`` has one
    entry per oracle pass.
    """

    def __init__(self, model, C=1.0, max_iter=100, tol=1e-3, max_sweeps=200, inner_steps=10,
                 inactive_window=3, warm_start=False, n_jobs=None, random_state=None,
                 verbose=0):
        super().__init__(model, C=C, max_iter=max_iter, tol=tol, warm_start=warm_start,
                         n_jobs=n_jobs, random_state=random_state, verbose=verbose)
        self.max_sweeps = max_sweeps
        self.inner_steps = inner_steps
        self.inactive_window = inactive_window

    def _check_params(self):
        super()._check_params()
        check_positive(self.max_sweeps, "max_sweeps", integer=True)
        check_positive(self.inner_steps, "inner_steps", integer=True)
        if self.inactive_window is not None:
            check_positive(self.inactive_window, "inactive_window", integer=True)

    def _relabel(self, dual, shift):
        planes = dual["planes"] + shift[:, None, :] * dual["valid"][..., None]
        return dict(dual, planes=planes)

    def _solve(self, X, Y, psi_true, w0, dual):
        n, d = psi_true.shape
        C, lb = float(self.C), self._lb
        window = None if self.inactive_window is None else int(self.inactive_window)
        if dual is not None:
            planes, losses, alpha, valid = (dual[k].copy() for k in
                                            ("planes", "losses", "alpha", "valid"))
        else:
            planes, losses = np.zeros((n, 4, d)), np.zeros((n, 4))
            alpha, valid = np.zeros((n, 4)), np.zeros((n, 4), dtype=bool)
        age = np.zeros(alpha.shape, dtype=np.int64)
        v = np.einsum("nm,nmd->d", alpha, planes)
        w = w0 if dual is None else np.maximum(v, lb)
        best_primal, w_best, converged = np.inf, w, False
        target = np.inf
        for _ in progress(range(self.max_iter), verbose=self.verbose,
                          desc=type(self).__name__):
            dpsi, loss = self._oracle(X, Y, w, psi_true)
            hinge = loss - dpsi @ w
            primal = self._primal(w, dpsi, loss)
            dual_value = _dual(alpha, losses, v, lb)
            if primal < best_primal:
                best_primal, w_best = primal, w
            # the gap certifies the point that would be returned now
            if self._record(best_primal, dual_value):
                converged = True
                break
            # a label joins when it beats every label the sample already holds
            held = np.where(valid, losses - planes @ w, -np.inf).max(axis=1)
            new = np.flatnonzero(hinge > np.maximum(held, 0.0) + 1e-12 * np.maximum(1.0, hinge))
            gap = primal - dual_value
            if new.size:
                planes, losses, alpha, valid, age = _insert(planes, losses, alpha, valid, age,
                                                            new, dpsi[new], loss[new])
                target = _INNER_FRACTION * max(gap, self.tol * abs(primal))
            else:
                # the working sets hold every violated label: the gap left is the
                # working-set problem's own, so solve that more tightly
                target = _INNER_FRACTION * min(target, gap)
            order_seed = int(self._rng.randint(2 ** 31 - 1))
            v = np.einsum("nm,nmd->d", alpha, planes)      # re-summed: no drift
            _sweeps(planes, losses, alpha, valid, v, lb, C, target, int(self.max_sweeps),
                    int(self.inner_steps), order_seed)
            w = np.maximum(v, lb)
            if window is not None:
                age = np.where(alpha > 0, 0, age + 1)
                drop = valid & (age > window)
                valid &= ~drop
                alpha[drop] = 0.0
        return w_best, converged, dict(planes=planes, losses=losses, alpha=alpha, valid=valid)


def _dual(alpha, losses, v, lb):
    w = np.maximum(v, lb)
    return float(np.sum(alpha * losses) + 0.5 * w @ w - w @ v)


def _insert(planes, losses, alpha, valid, age, rows, new_planes, new_losses):
    """Put each new label into a free slot of its sample, growing the slots when full."""
    free = ~valid[rows]
    if not free.any(axis=1).all():
        n, m, d = planes.shape
        grow = m
        planes = np.concatenate([planes, np.zeros((n, grow, d))], axis=1)
        losses = np.concatenate([losses, np.zeros((n, grow))], axis=1)
        alpha = np.concatenate([alpha, np.zeros((n, grow))], axis=1)
        valid = np.concatenate([valid, np.zeros((n, grow), dtype=bool)], axis=1)
        age = np.concatenate([age, np.zeros((n, grow), dtype=age.dtype)], axis=1)
        free = ~valid[rows]
    slot = np.argmax(free, axis=1)
    planes[rows, slot] = new_planes
    losses[rows, slot] = new_losses
    alpha[rows, slot] = 0.0
    valid[rows, slot] = True
    age[rows, slot] = 0
    return planes, losses, alpha, valid, age


@numba.njit(cache=True)
def _project(v, lb, w):
    for k in range(v.shape[0]):
        w[k] = v[k] if v[k] > lb[k] else lb[k]


@numba.njit(cache=True)
def _sweeps(planes, losses, alpha, valid, v, lb, C, target, max_sweeps, inner_steps, seed):
    """Block SMO sweeps, in place on ``alpha`` and ``v``, until the working-set gap <= target.

    Returns the number of sweeps run.
    """
    n, m, d = planes.shape
    np.random.seed(seed)
    w = np.empty(d)
    _project(v, lb, w)
    sqnorm = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            if valid[i, j]:
                sqnorm[i, j] = planes[i, j] @ planes[i, j]
    sweep = 0
    for sweep in range(1, max_sweeps + 1):
        for i in np.random.permutation(n):
            for _ in range(inner_steps):
                used = 0.0
                # -1 is the unused slack (gradient 0): it can always take mass
                # back, and give mass while some is free
                up, up_grad = -1, 0.0
                down, down_grad = -1, np.inf
                for j in range(m):
                    if not valid[i, j]:
                        continue
                    g = losses[i, j] - planes[i, j] @ w
                    used += alpha[i, j]
                    if g > up_grad:
                        up, up_grad = j, g
                    if alpha[i, j] > 0 and g < down_grad:
                        down, down_grad = j, g
                free = C - used
                if free > 0 and down_grad > 0:
                    down, down_grad = -1, 0.0
                if up == down or up_grad - down_grad <= 1e-12 * (1.0 + abs(up_grad)):
                    break
                if up >= 0 and down >= 0:
                    curvature = (sqnorm[i, up] + sqnorm[i, down]
                                 - 2.0 * (planes[i, up] @ planes[i, down]))
                    available = alpha[i, down]
                elif up >= 0:
                    curvature, available = sqnorm[i, up], free
                else:
                    curvature, available = sqnorm[i, down], alpha[i, down]
                step = available
                if curvature > 0:
                    step = min(available, (up_grad - down_grad) / curvature)
                if step <= 0:
                    break
                if up >= 0:
                    alpha[i, up] += step
                    v += step * planes[i, up]
                if down >= 0:
                    alpha[i, down] = max(alpha[i, down] - step, 0.0)
                    v -= step * planes[i, down]
                _project(v, lb, w)
        # working-set primal against the dual at the current point
        hinge_sum = 0.0
        dual = 0.5 * (w @ w) - w @ v
        for i in range(n):
            best = 0.0
            for j in range(m):
                if valid[i, j]:
                    dual += alpha[i, j] * losses[i, j]
                    g = losses[i, j] - planes[i, j] @ w
                    if g > best:
                        best = g
            hinge_sum += best
        primal = 0.5 * (w @ w) + C * hinge_sum
        if primal - dual <= target:
            break
    return sweep
