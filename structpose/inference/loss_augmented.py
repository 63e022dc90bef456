"""Loss-augmented inference: ``argmax_y score(y) + loss(y_true, y)``, exactly."""

import itertools
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning

from .kbest import BestFirstSearch
from .losses import (DECOMPOSABLE_LOSSES, LOSSES, _check_positions, _squared_errors,
                     binarised_mean, configuration_loss, part_losses)
from .tree import make_problem

__all__ = ["loss_augmented_max_sum"]


def loss_augmented_max_sum(unary, positions, deformation, skeleton, y_true, *, loss="hamming",
                           scale=None, tau=0.2, loss_positions=None, method="auto", max_k=1000,
                           chunk_size=None, grid_shape=None, return_exact=False):
    """Most violating configuration: ``argmax_y score(y) + loss(y_true, y)``.

    Parameters
    ----------
    unary, positions, deformation, skeleton, method, chunk_size, grid_shape
        As in :func:`~structpose.inference.tree_max_sum`.
    y_true : array-like of int, shape (B, K)
        Reference configuration (candidate index per part).
    loss : {"hamming", "distance", "binarised_mse"}, default="hamming"
        See :func:`~structpose.inference.configuration_loss`.
    scale : float or array-like of shape (B,), default=None
        Length scale of the ``"distance"`` and ``"binarised_mse"`` losses.
    tau : float, default=0.2
        Threshold of ``"binarised_mse"``.
    loss_positions : array-like of shape (B, K, n, d), default=None
        Coordinates the geometric losses measure, when they differ from the
        deformation's ``positions`` (e.g. ``positions[..., :2]``: an
        image-plane loss with a 3-D deformation). None: ``positions``.
    max_k : int, default=1000
        Most configurations the ``"binarised_mse"`` search pops per image.
    return_exact : bool, default=False
        Also return a (B,) bool array, False where ``max_k`` ran out.

    Returns
    -------
    configs : ndarray of shape (B, K), intp
        Ties go to the lexicographically smallest configuration in
        ``skeleton.order``.
    augmented_scores : ndarray of shape (B,)
        ``score(y) + loss(y_true, y)``, recomputed exactly.
    exact : ndarray of shape (B,), bool
        Only when ``return_exact``.

    Notes
    -----
    Decomposable losses are exact: :func:`part_losses` is added to the
    unaries and one DP pass solves the problem.

    ``"binarised_mse"`` (``h`` in {0, 1}) is exact by a bounded best-first
    search. Let ``y1`` be the plain MAP configuration. If ``h(y1) = 1`` it is
    the answer. Otherwise the answer is the best configuration with ``h = 1``
    if its score is at least ``score(y1) - 1``, else ``y1``. Any
    ``lam >= 0`` gives the upper bound
    ``g(y) = score(y) + lam (mean_sq(y) - tau) >= score(y)`` on configurations
    with ``h = 1``; a few DP passes (``lam`` in powers of 4) pick the ``lam``
    with the smallest ``max_y g``, and configurations are then popped in
    decreasing ``g`` (k-best partitioning) until ``g`` falls below the best
    score with ``h = 1`` found so far (or below ``score(y1) - 1``).
    Subproblems whose largest reachable mean squared error is <= ``tau`` are
    pruned. The result is exact whenever this ends within ``max_k`` pops;
    otherwise a :class:`~sklearn.exceptions.ConvergenceWarning` is issued and
    the best configuration found is returned (a valid, possibly not most
    violating one; ``exact`` is False for that image).
    """
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    if isinstance(max_k, bool) or int(max_k) != max_k or max_k < 1:
        raise ValueError(f"max_k must be a positive int, got {max_k!r}")
    problem = make_problem(unary, positions, deformation, skeleton, method=method,
                           chunk_size=chunk_size, grid_shape=grid_shape)
    B, K, n = problem.unary.shape
    if loss_positions is None:
        positions = problem.positions
    else:
        positions = _check_positions(loss_positions, "loss_positions")
        if positions.shape[:3] != (B, K, n):
            raise ValueError(f"loss_positions must have shape ({B}, {K}, {n}, d) to match "
                             f"unary, got {positions.shape}")

    def augmented(configs):
        return problem.score(configs) + configuration_loss(
            positions, y_true, configs, loss, scale=scale, tau=tau)

    if loss in DECOMPOSABLE_LOSSES:
        table = part_losses(positions, y_true, loss, scale=scale).astype(problem.unary.dtype)
        augmented_problem = problem.subproblem(np.arange(B), unary=problem.unary + table)
        configs = augmented_problem.backtrack(augmented_problem.upward()[0])
        out = (configs, augmented(configs))
        return out + (np.ones(B, bool),) if return_exact else out

    configs, exact = _binarised_mse(problem, _squared_errors(positions, y_true, scale), tau, max_k)
    if not exact.all():
        warnings.warn(
            f"binarised_mse loss-augmented search popped max_k={max_k} configurations without "
            f"settling images {np.flatnonzero(~exact)[:10].tolist()}; returned the best "
            "configuration found (not necessarily the most violating one). Raise max_k.",
            ConvergenceWarning, stacklevel=2)
    out = (configs, augmented(configs))
    return out + (exact,) if return_exact else out


# Lagrange multipliers tried for the relaxation (score units per unit of mean
# squared error); powers of 4 bracket the useful range in a few DP passes.
_MULTIPLIERS = 4.0 ** np.arange(-3, 9)   # lam = 0 is always the first candidate


def _binarised_mse(problem, sq, tau, max_k):
    """Exact ``argmax_y score(y) + [mean_sq(y) > tau]``; see loss_augmented_max_sum.

    Returns the configurations (B, K) and a (B,) bool array, False where the
    search ran out of ``max_k`` pops.
    """
    B, K, n = problem.unary.shape
    order, root = problem.skeleton.order, problem.skeleton.root
    belief, messages = problem.upward()
    configs = problem.backtrack(belief)
    base = problem.score(configs)
    exact = np.ones(B, bool)
    max_sq = np.where(np.isfinite(problem.unary), sq, -np.inf).max(axis=2)      # (B, K)
    margin = 1e-9 * (1 + abs(tau))
    # Images whose MAP already has h = 1 are done; so are those where no
    # configuration can reach h = 1.
    todo = np.flatnonzero((binarised_mean(sq, configs[:, None])[:, 0] <= tau)
                          & (max_sq.sum(axis=1) / K > tau - margin))
    if not todo.size:
        return configs, exact
    sub = problem.subproblem(todo)
    share = sq[todo] / K                   # per-part contributions to the mean
    T = todo.size
    # Lagrangian relaxation: for lam >= 0,
    #   phi(lam) = max_y score(y) + lam (mean_sq(y) - tau)
    # bounds the score of every configuration with h = 1, and its argmax is a
    # configuration with h = 1 once lam is large enough. The smallest phi
    # found orders the search below, which keeps it short. lam = 0 is the
    # plain problem (phi = score(y1)); it wins when scores tie massively
    # (e.g. all-zero weights), where plain score order finds the answer first.
    best_phi = base[todo].copy()
    keep = [(0.0, belief[b], messages[b], configs[b]) for b in todo]
    best_score = np.full(T, -np.inf)       # best h = 1 configuration found so far
    best_config = configs[todo].copy()
    feasible_seen = np.zeros(T, bool)

    def consider(t, config, score):
        lex = tuple(config[order])
        if score > best_score[t] or (score == best_score[t]
                                     and lex < tuple(best_config[t][order])):
            best_score[t], best_config[t] = score, config

    for lam in _MULTIPLIERS:
        relaxed = sub.subproblem(np.arange(T),
                                 unary=(sub.unary + lam * share).astype(sub.unary.dtype))
        bel, msg = relaxed.upward()
        cfg = relaxed.backtrack(bel)
        score = sub.score(cfg)
        mean = binarised_mean(sq[todo], cfg[:, None])[:, 0]
        phi = score + lam * (mean - tau)
        for t in range(T):
            if phi[t] < best_phi[t]:
                best_phi[t] = phi[t]
                keep[t] = (lam, bel[t], msg[t], cfg[t])
            if mean[t] > tau:
                feasible_seen[t] = True
                consider(t, cfg[t], score[t])
        if feasible_seen.all():
            break
    for t, b in enumerate(todo):
        lam, bel, msg, first = keep[t]
        one = np.array([t])
        relaxed = sub.subproblem(
            one, unary=(sub.unary[one] + lam * share[one]).astype(sub.unary.dtype))
        search = BestFirstSearch(relaxed, bel[None], msg[None])
        sq_b = sq[b]
        suffix = np.r_[np.cumsum(max_sq[b, order][::-1])[::-1], 0.0]

        def reachable(config, ranks, sq_b=sq_b, suffix=suffix):
            chosen = sq_b[order, config[order]]
            fixed = np.r_[0.0, np.cumsum(chosen)][ranks]
            return (fixed + suffix[ranks]) / K > tau - margin

        settled = False
        popped = search.configurations(0, first, float(bel[root].max()), bound=reachable)
        for config, key in itertools.islice(popped, max_k):
            threshold = max(best_score[t], base[b] - 1)
            if key - lam * tau < threshold - margin * (1 + abs(threshold)):
                settled = True
                break
            if binarised_mean(sq[b:b + 1], config[None, None])[0, 0] > tau:
                consider(t, config, sub.score(config[None], slice(t, t + 1))[0])
                if lam == 0:
                    # In plain score order (ties lexicographic) the first
                    # configuration with h = 1 is the best one.
                    settled = True
                    break
        else:
            # islice ran out: either every configuration was seen or max_k hit.
            settled = next(popped, None) is None
        exact[b] = settled
        z, z_score = best_config[t], best_score[t]
        if (z_score + 1 > base[b]
                or (z_score + 1 == base[b] and tuple(z[order]) < tuple(configs[b][order]))):
            configs[b] = z
    return configs, exact
