"""Exact max-sum on a tree of parts with mixture types (Yang & Ramanan's flexible mixtures).

Every part takes a *state* ``s = t * n + i``: candidate ``i`` (of ``n``) in
type ``t`` (of ``T``). For image ``b`` and states ``s`` the score is::

    score(s) = sum_k unary[b, k, t_k, i_k]
               - sum_e deformation[e, t_c] . psi(pos[b, c, i_c] - pos[b, p, i_p] - offsets[e, t_c])
               + sum_e cooccurrence[e, t_p, t_c]

with ``(c, p) = skeleton.edges[e]`` and ``psi`` as in
:mod:`structpose.inference.tree`. The child's type picks its edge's
deformation weights and the rest offset they are measured from (e.g. an
elbow above or below its shoulder); the co-occurrence table couples the types
of both ends of an edge (its entries are also the type biases). With one type
and zero offsets the model is :func:`~structpose.inference.tree_max_sum`'s
plus one constant per edge.

Tie rule: as in :mod:`structpose.inference.tree`, on states: among optimal
configurations the one whose states are lexicographically smallest in
``skeleton.order``.

Messages reuse the candidate-set kernel of the single-type model, once per
child type: ``M_t(j) = max_i belief[c, t, i] - cost_t(i, j)``, then
``max_t M_t(j) + cooccurrence[e, t_p, t]`` for every parent type, which costs
``T`` single-type messages and ``T^2 n`` additions per edge.
"""

import numpy as np

from ._kernels import backtrack, kernel_array, part_table
from ._validation import check_chunk_size, check_configs, check_mixture_inputs
from .losses import DECOMPOSABLE_LOSSES, part_losses
from .tree import TreePasses, expanded_weights, matrix_message, pair_cost

__all__ = ["mixture_max_sum", "mixture_score", "mixture_loss_augmented_max_sum"]


class MixtureProblem(TreePasses):
    """Validated inputs of a mixture tree and its typed messages.

    Beliefs and messages carry a type axis, ``(B, K, T, n)`` and
    ``(B, K - 1, T, n)``; the passes are the single-type model's
    (:class:`~structpose.inference.tree.TreePasses`).
    """

    def __init__(self, unary, positions, W, cooccurrence, offsets, skeleton, chunk_size=None):
        B, K, T, n = unary.shape
        # Per image and edge: the T x T x n type table and a few T x n arrays (float64).
        super().__init__(unary, skeleton, chunk_size, 8 * (T * T + 4 * T) * n)
        self.positions, self.W = positions, W
        self.cooccurrence, self.offsets = cooccurrence, offsets
        self._positions = kernel_array(part_table(positions))
        self._table = self._positions.reshape(-1, n, 3)
        self._width = self._positions.shape[1]
        self._expanded, self._constant = expanded_weights(W, offsets)

    def _typed_message(self, values, sl, src, dst, edges, sign):
        """Messages (C, E, T, n): per line type ``t``, ``max_i values[i] - cost_t``.

        ``values`` has shape (C, E, T, n) over the source's candidates; the
        type of every line is the child's (its edge's deformation and offset).
        """
        C, E, T, n = values.shape
        w = np.broadcast_to(self._expanded[edges], (C, E, T, 6)).reshape(-1, 6)
        # one line per (image, edge, type): each image-major row repeated per type
        src_rows = np.repeat(self._rows(sl, src, self._width), T)
        dst_rows = np.repeat(self._rows(sl, dst, self._width), T)
        out = matrix_message(np.ascontiguousarray(values.reshape(-1, n)), self._table,
                             src_rows, dst_rows, w, sign)
        return out.reshape(C, E, T, -1) - self._constant[edges][None, :, :, None]

    def _upward_message(self, values, sl, child, parent, edges):
        """(C, E, T_parent, n): the child's best type and candidate per parent state."""
        per_type = self._typed_message(values, sl, child, parent, edges, +1)
        table = self.cooccurrence[edges][None, :, :, :, None]           # (1, E, Tp, Tc, 1)
        return (per_type[:, :, None] + table).max(3)

    def _downward_message(self, rest, sl, parent, child, edges):
        """(C, E, T_child, n): the parent's best type and candidate per child state."""
        table = self.cooccurrence[edges][None, :, :, :, None]
        return self._typed_message((rest[:, :, :, None] + table).max(2), sl, parent, child,
                                   edges, -1)

    def backtrack(self, belief):
        """Lexicographically smallest optimal states, int array of shape (B, K)."""
        return backtrack(kernel_array(belief), self._positions, kernel_array(self.W),
                         kernel_array(self.offsets), kernel_array(self.cooccurrence),
                         self._order, self._parents, self.edge_of)


def _score(unary, positions, W, cooccurrence, offsets, skeleton, states):
    """Exact scores of states (B, ..., K) on validated inputs."""
    B, K, T, n = unary.shape
    extra = states.shape[1:-1]
    flat = states.reshape(B, -1, K)
    t, i = np.divmod(flat, n)
    b = np.arange(B)[:, None, None]
    k = np.arange(K)[None, None, :]
    total = unary[b, k, t, i].sum(axis=-1)
    chosen = positions[b, k, i]                                    # (B, m, K, 3)
    child, parent = skeleton.edges[:, 0], skeleton.edges[:, 1]
    edge = np.arange(K - 1)
    t_c, t_p = t[:, :, child], t[:, :, parent]
    cost = pair_cost(chosen[:, :, child] - chosen[:, :, parent] - offsets[edge, t_c], 0.0,
                     W[edge, t_c])
    total = total - cost.sum(-1) + cooccurrence[edge, t_p, t_c].sum(-1)
    return total.reshape((B,) + extra)


def mixture_score(unary, positions, deformation, cooccurrence, skeleton, states, *,
                  offsets=None):
    """Score of given state configurations under the mixture model.

    Parameters
    ----------
    unary, positions, deformation, cooccurrence, skeleton, offsets
        As in :func:`mixture_max_sum`.
    states : array-like of int, shape (B, K) or (B, m, K)
        One state ``t * n + i`` per part.

    Returns
    -------
    score : ndarray of shape (B,) or (B, m)
    """
    args = check_mixture_inputs(unary, positions, deformation, cooccurrence, offsets, skeleton)
    unary = args[0]
    B, K, T, n = unary.shape
    states = check_configs(states, B, K, T * n, name="states")
    return _score(*args, states)


def mixture_max_sum(unary, positions, deformation, cooccurrence, skeleton, *, offsets=None,
                    return_max_marginals=False, chunk_size=None):
    """Exact MAP states of a tree of parts with mixture types.

    Parameters
    ----------
    unary : array-like of shape (B, K, T, n)
        Score of candidate ``i`` of part ``k`` in type ``t``; ``-inf`` marks
        an unavailable state (every part needs one finite state).
    positions : array-like of shape (B, K, n, 3)
        Candidate coordinates ``(u, v, z)``, shared by the types.
    deformation : array-like of shape (K - 1, T, 6)
        ``[du, du^2, dv, dv^2, dz, dz^2]`` weights per edge (``skeleton.edges``
        order) and type of the edge's child. Any sign.
    cooccurrence : array-like of shape (K - 1, T, T)
        ``cooccurrence[e, t_parent, t_child]``, added per edge.
    skeleton : Skeleton or parents sequence
    offsets : array-like of shape (K - 1, T, 3), default=None
        Rest offset of each edge's child from its parent per child type; the
        deformation measures ``d - offsets[e, t]``. None: zeros.
    return_max_marginals : bool, default=False
        Also return the max-marginals of every state.
    chunk_size : int, default=None
        Images processed together; by default work buffers stay near 4 MB.

    Returns
    -------
    states : ndarray of shape (B, K), intp
        Best state ``t * n + i`` of every part (ties: the module's tie rule).
    scores : ndarray of shape (B,)
        Its score, recomputed exactly.
    max_marginals : ndarray of shape (B, K, T, n)
        Only when ``return_max_marginals``: the best score of a configuration
        with part ``k`` in type ``t`` on candidate ``i``.
    """
    check_chunk_size(chunk_size)
    args = check_mixture_inputs(unary, positions, deformation, cooccurrence, offsets, skeleton)
    problem = MixtureProblem(*args, chunk_size=chunk_size)
    belief, messages = problem.upward()
    states = problem.backtrack(belief)
    scores = _score(*args, states)
    if return_max_marginals:
        return states, scores, problem.downward(belief, messages)
    return states, scores


def mixture_loss_augmented_max_sum(unary, positions, deformation, cooccurrence, skeleton,
                                   y_true, *, offsets=None, loss="hamming", scale=None,
                                   loss_positions=None):
    """Most violating states: ``argmax_s score(s) + loss(y_true, candidates of s)``, exactly.

    The loss sees candidates only (another type on the same candidate costs
    nothing), so a decomposable loss adds
    :func:`~structpose.inference.part_losses` to every type's unaries and one
    DP pass solves the problem.

    Parameters
    ----------
    unary, positions, deformation, cooccurrence, skeleton, offsets
        As in :func:`mixture_max_sum`.
    y_true : array-like of int, shape (B, K)
        Reference candidate index per part.
    loss : {"hamming", "distance"}, default="hamming"
    scale : float or array-like of shape (B,), default=None
        Length scale of ``"distance"``.
    loss_positions : array-like of shape (B, K, n, d), default=None
        Coordinates the loss measures; None: ``positions``.

    Returns
    -------
    states : ndarray of shape (B, K), intp
    augmented_scores : ndarray of shape (B,)
        ``score(s) + loss``, recomputed exactly.
    """
    if loss not in DECOMPOSABLE_LOSSES:
        raise ValueError(f"loss must be a decomposable loss, one of {DECOMPOSABLE_LOSSES}, for "
                         f"mixture types, got {loss!r}")
    unary, positions, W, co, offsets, skeleton = check_mixture_inputs(
        unary, positions, deformation, cooccurrence, offsets, skeleton)
    if loss_positions is not None and np.shape(loss_positions)[:3] != positions.shape[:3]:
        raise ValueError(f"loss_positions must have shape {positions.shape[:3] + ('d',)} to "
                         f"match positions, got {np.shape(loss_positions)}")
    losses = part_losses(positions if loss_positions is None else loss_positions, y_true, loss,
                         scale=scale)
    return mixture_max_sum(unary + losses[:, :, None], positions, W, co, skeleton,
                           offsets=offsets)
