"""Stochastic subgradient structural SVM (Pegasos step sizes, Shalev-Shwartz et al. 2011).

In the paper's scaling the objective is ``lambda/2 ||w||^2 + 1/n sum_i
H_i(w)`` with ``lambda = 1 / (n C)`` (ours is ``n C`` times it). A step on a
mini-batch ``B`` at step ``t`` is ``w <- max(w - eta_t g, lower_bounds)`` with
``g = lambda w - 1/|B| sum_{i in B} (psi(x_i, y_i) - psi(x_i, y_hat_i))`` and
``eta_t = 1 / (lambda t)``; the projection onto the box keeps the lower bounds
exactly. The point evaluated after each epoch is the ``t``-weighted average
of the iterates (Lacoste-Julien, Schmidt & Bach 2012), which converges at
``O(1/t)``.

Each epoch ends with one batched oracle pass at the evaluated point ``w``
(the average, or the last iterate), which gives ``J(w)`` and a subgradient
``g = w - C sum_{i: H_i(w) > 0} (psi(x_i, y_i) - psi(x_i, y_hat_i))``. As
``J`` is 1-strongly convex, ``J(v) >= J(w) + g . (v - w) + 0.5 ||v - w||^2``;
minimising the right-hand side over the box ``v >= lower_bounds`` (in closed
form, ``v = max(w - g, lower_bounds)``) gives a certified lower bound on the
optimum. ``history_["dual"]`` records the best such bound, so ``history_["gap"]``
is a certified gap. It is loose, from 0.2 % to 40 % of ``J`` on the test
problems, because ``g`` is an arbitrary subgradient, not the smallest.

The learner stops at the first of:

* the certified gap, ``J_best - bound <= tol * J_best``;
* the halving test, ``J_best(e // 2) - J_best(e) <= tol * J_best(e)``, where
  ``J_best(e)`` is the lowest primal evaluated in the first ``e`` epochs of
  this fit (``e >= 4``). When the error falls as ``c / e`` (the rate of the
  averaged iterate), the decrease over the second half of the run equals the
  error that remains, and it is at least that error whenever the error at
  least halves as ``e`` doubles; so, unlike the
  decrease over one epoch (about ``c / e**2``), it cannot stop the learner
  many times ``tol`` away from the optimum. It is an estimate, not a
  certificate: on small multi-class and pictorial problems, with ``tol``
  from 1e-3 to 1e-1, the runs it stopped were within ``1.3 tol`` of the
  optimum (the one-epoch decrease it replaced stopped some of them up to 8
  times above it).

The returned point is the evaluated one with the lowest primal.
Subgradient methods converge slowly: expect some 1e-3 of relative
suboptimality in a few hundred epochs where the dual methods reach 1e-5.
"""

import numpy as np

from ..utils.progress import progress
from ..utils.validation import check_positive
from .base import BaseSSVM

__all__ = ["SubgradientSSVM"]


class SubgradientSSVM(BaseSSVM):
    """Mini-batch projected subgradient descent with Pegasos steps.

    Parameters
    ----------
    model, C, warm_start, n_jobs, random_state, verbose
        See :class:`~structpose.learners.base.BaseSSVM`; with ``warm_start``
        the previous ``coef_`` is the first iterate and the step counter
        continues on the same data.
    tol : float, default=1e-3
        Relative tolerance of the stopping rules (the certified gap and the
        halving test, see the module docstring).
    max_iter : int, default=200
        Maximum number of epochs.
    batch_size : int, default=10
        Samples per step (one batched oracle call).
    averaging : bool, default=True
        Evaluate (and return the best of) the ``t``-weighted averages of the
        iterates instead of the last iterates.
    """

    def __init__(self, model, C=1.0, max_iter=200, tol=1e-3, batch_size=10, averaging=True,
                 warm_start=False, n_jobs=None, random_state=None, verbose=0):
        super().__init__(model, C=C, max_iter=max_iter, tol=tol, warm_start=warm_start,
                         n_jobs=n_jobs, random_state=random_state, verbose=verbose)
        self.batch_size = batch_size
        self.averaging = averaging

    def _solve(self, X, Y, psi_true, w0, state):
        batch_size = int(check_positive(self.batch_size, "batch_size", integer=True))
        n = psi_true.shape[0]
        lam = 1.0 / (n * self.C)
        lb, rng = self._lb, self._rng
        t = state["t"] if state is not None else 0
        w = w0.copy()
        w_avg = w.copy()
        # best[e]: the lowest primal evaluated in the first e epochs of this fit
        best, w_best, bound, converged = [np.inf], w0, -np.inf, False
        for epoch in progress(range(1, self.max_iter + 1), verbose=self.verbose,
                              desc="SubgradientSSVM"):
            order = rng.permutation(n)
            for start in range(0, n, batch_size):
                batch = order[start:start + batch_size]
                dpsi, _ = self._oracle(X, Y, w, psi_true, batch)
                t += 1
                eta = 1.0 / (lam * t)
                w = np.maximum((1.0 - eta * lam) * w + eta * dpsi.mean(axis=0), lb)
                w_avg += (2.0 / (t + 1.0)) * (w - w_avg)
            w_eval = w_avg if self.averaging else w
            dpsi, loss = self._oracle(X, Y, w_eval, psi_true)
            primal = self._primal(w_eval, dpsi, loss)
            bound = max(bound, _strong_convexity_bound(w_eval, primal, dpsi, loss, self.C, lb))
            if primal < best[-1]:
                w_best = w_eval.copy()          # w_avg is updated in place
            best.append(min(best[-1], primal))
            if self._record(best[-1], bound):
                converged = True
                break
            if (epoch >= _MIN_EPOCHS
                    and best[epoch // 2] - best[epoch] <= self.tol * best[epoch]):
                converged = True
                break
        return w_best, converged, dict(t=t)


# the halving test compares windows of at least two epochs
_MIN_EPOCHS = 4


def _strong_convexity_bound(w, primal, dpsi, loss, C, lb):
    """Lower bound on ``min_{v >= lb} J(v)`` from ``J(w)`` and one subgradient at ``w``.

    ``dpsi`` (n_samples, size_joint_feature) and ``loss`` (n_samples,) are the
    oracle's answers at ``w``; exact only when the oracle is.
    """
    active = loss - dpsi @ w > 0
    g = w - C * dpsi[active].sum(axis=0)
    step = np.maximum(w - g, lb) - w
    return float(primal + g @ step + 0.5 * step @ step)
