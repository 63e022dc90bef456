"""Block-coordinate Frank-Wolfe structural SVM (Lacoste-Julien et al., ICML 2013).

In the paper's scaling the objective is ``lambda/2 ||w||^2 + 1/n sum_i H_i(w)``;
ours (:mod:`structpose.learners.base`) is ``n C`` times it with
``lambda = 1 / (n C)``. The dual variables of sample ``i`` are kept as their
images ``u_i = sum_y alpha_i(y) (psi(x_i, y_i) - psi(x_i, y))`` and
``l_i = sum_y alpha_i(y) loss(x_i, y_i, y)``; then ``v = C sum_i u_i``,
``w = max(v, lower_bounds)`` (the lower bounds enter the dual as the
multipliers that make ``w`` feasible) and the dual objective is
``C sum_i l_i + 0.5||w||^2 - w . v``. A block step moves ``(u_i, l_i)``
towards the block's most violating label with the closed-form line search;
with lower bounds the line search uses the unprojected curvature, an upper
bound, so every step still increases the dual.

The duality gap is certified by a batched oracle pass after each epoch; it is
the stopping criterion and feeds gap sampling (Osokin et al., ICML 2016).

A per-block cache of recent most violating labels (as in multi-plane BCFW,
Shah, Kolmogorov & Lampert 2015) lets a block step skip the oracle when a
cached label still gives at least half the block's last measured gap; a
cached step is exact (the same line search), only its direction may be
slightly worse than the oracle's.
"""

import numpy as np

from ..utils.progress import progress
from ..utils.validation import check_bool, check_choice, check_positive
from .base import BaseSSVM

__all__ = ["FrankWolfeSSVM"]


class FrankWolfeSSVM(BaseSSVM):
    """Block-coordinate Frank-Wolfe on the structural SVM dual.

    Parameters
    ----------
    model, C, tol, n_jobs, random_state, verbose
        See :class:`~structpose.learners.base.BaseSSVM`; ``n_jobs`` applies to
        the per-epoch gap pass (block steps are sequential).
    max_iter : int, default=200
        Maximum number of epochs (``n_samples`` block steps each).
    averaging : bool, default=False
        Also track the weighted average of the iterates (weight ``2/(k+2)``
        for block step ``k``, as in the paper; the dual variables are averaged
        alongside). Each epoch both points are then evaluated (a second
        batched oracle pass) and the larger of the two duals certifies the
        gap. Either way the learner returns the evaluated iterate with the
        lowest primal objective (``history_["primal"]`` records that best
        value so far): BCFW increases the dual monotonically, not the primal.
    sampling : {"gap", "perm"}, default="gap"
        Block order: blocks drawn with probability proportional to their
        gap at the last epoch's certification pass (Osokin et al. 2016; the
        first epoch is a permutation), or a fresh random permutation every
        epoch.
    cache_size : int, default=10
        Labels cached per block (0: every block step calls the oracle).
    warm_start : bool, default=False
        Start from the previous dual state when refitting on the same inputs
        (any ``C``, and new labels: the dual images ``u_i`` move by the change
        of ``psi(x_i, y_i)``); on new inputs the dual restarts from zero (a
        dual method cannot start from an arbitrary ``w``).
    """

    def __init__(self, model, C=1.0, max_iter=200, tol=1e-4, averaging=False, sampling="gap",
                 cache_size=10, warm_start=False, n_jobs=None, random_state=None, verbose=0):
        super().__init__(model, C=C, max_iter=max_iter, tol=tol, warm_start=warm_start,
                         n_jobs=n_jobs, random_state=random_state, verbose=verbose)
        self.cache_size = cache_size
        self.averaging = averaging
        self.sampling = sampling

    def _relabel(self, state, shift):
        return dict(state, u=state["u"] + shift)

    def _dual(self, u_sum, l_sum):
        v = self.C * u_sum
        w = np.maximum(v, self._lb)
        return w, self.C * l_sum + 0.5 * w @ w - w @ v

    def _check_params(self):
        super()._check_params()
        check_choice(self.sampling, "sampling", ("perm", "gap"))
        check_positive(self.cache_size, "cache_size", integer=True, allow_zero=True)
        check_bool(self.averaging, "averaging")

    def _solve(self, X, Y, psi_true, w0, state):
        cache_size = int(self.cache_size)
        n, d = psi_true.shape
        C = float(self.C)
        if state is not None:
            u, ell = state["u"].copy(), state["ell"].copy()
        else:
            u, ell = np.zeros((n, d)), np.zeros(n)
        self._average = (u.sum(axis=0), ell.sum())
        self._cache = (np.zeros((n, cache_size, d)), np.full((n, cache_size), -np.inf),
                       np.zeros(n, dtype=int))
        block_gap = None
        k, converged = 0, False
        # BCFW increases the dual monotonically, not the primal: return the
        # certified iterate with the lowest primal objective, not the last.
        best_primal, w_best = np.inf, None
        # epoch 0 only certifies the starting point (a converged warm start stops there)
        for epoch in progress(range(self.max_iter + 1), verbose=self.verbose,
                              desc="FrankWolfeSSVM"):
            if epoch:
                k = self._epoch(X, Y, psi_true, u, ell, block_gap, k)
            # re-summation bounds the drift of running sums
            u_sum, l_sum = u.sum(axis=0), ell.sum()
            w, dual = self._dual(u_sum, l_sum)
            dpsi, loss = self._oracle(X, Y, w, psi_true)
            block_gap = np.maximum(C * (loss - ell - (dpsi - u) @ w), 0.0)
            primal = self._primal(w, dpsi, loss)
            if primal < best_primal:
                best_primal, w_best = primal, w
            if self.averaging and epoch:
                # both duals are lower bounds: certify with the better one
                w_avg, dual_avg = self._dual(*self._average)
                dpsi, loss = self._oracle(X, Y, w_avg, psi_true)
                primal_avg = self._primal(w_avg, dpsi, loss)
                dual = max(dual, dual_avg)
                if primal_avg < best_primal:
                    best_primal, w_best = primal_avg, w_avg
            # the gap certifies the point that would be returned now
            if self._record(best_primal, dual):
                converged = True
                break
        del self._average, self._cache
        return w_best, converged, dict(u=u, ell=ell)

    def _epoch(self, X, Y, psi_true, u, ell, block_gap, k):
        """``n`` block steps, updating ``u``/``ell`` in place; returns the step count."""
        n = len(ell)
        C, lb, rng = float(self.C), self._lb, self._rng
        if self.sampling == "gap" and block_gap is not None and block_gap.sum() > 0:
            order = rng.choice(n, size=n, p=block_gap / block_gap.sum())
        else:
            order = rng.permutation(n)
        u_sum, l_sum = u.sum(axis=0), ell.sum()
        avg_u, avg_l = self._average
        cache_dpsi, cache_loss, cache_next = self._cache
        cache_size = cache_loss.shape[1]
        w = np.maximum(C * u_sum, lb)
        for i in order:
            gap = -np.inf
            if cache_size:
                values = cache_loss[i] - cache_dpsi[i] @ w
                c = int(np.argmax(values))
                du, dl = cache_dpsi[i, c] - u[i], cache_loss[i, c] - ell[i]
                gap = C * (dl - w @ du)
            if block_gap is None or not gap >= 0.5 * block_gap[i] or gap <= 0:
                dpsi, loss = self._oracle(X, Y, w, psi_true, np.array([i]))
                du, dl = dpsi[0] - u[i], loss[0] - ell[i]
                # the block's gap <grad_i, s_i - alpha_i>; the gradient wrt u_i is -C w
                gap = C * (dl - w @ du)
                if cache_size:
                    slot = cache_next[i]
                    cache_dpsi[i, slot], cache_loss[i, slot] = dpsi[0], loss[0]
                    cache_next[i] = (slot + 1) % cache_size
            curvature = C * C * du @ du
            if gap <= 0 or curvature <= 0:
                continue
            gamma = min(gap / curvature, 1.0)
            u[i] += gamma * du
            ell[i] += gamma * dl
            u_sum += gamma * du
            l_sum += gamma * dl
            w = np.maximum(C * u_sum, lb)
            k += 1
            rho = 2.0 / (k + 2.0)
            avg_u = (1 - rho) * avg_u + rho * u_sum
            avg_l = (1 - rho) * avg_l + rho * l_sum
        self._average = (avg_u, avg_l)
        return k
