"""Compiled loops of the inference messages (numba).

Private. The Python wrappers validate the inputs and pass C-contiguous arrays
of one float dtype (float32 or float64) with intp indices, so each kernel
compiles at most two signatures; ``cache=True`` keeps the machine code in
``__pycache__`` so only the first run in a clean checkout pays the compile.

Every kernel works line by line (one edge of one image, or one 1-D line of a
distance transform) in O(line) scratch memory, so no (lines x n x n) or
(lines x depth groups x n) temporaries exist. No ``fastmath`` except
fused multiply-adds in the pair scores of :func:`matrix_messages`: the 1-D
transform rounds exactly as the NumPy code it replaced (its tests compare
bit for bit with an O(n^2) reference), and integer-valued data stays exact
everywhere, so exact ties follow the tie rule of
:mod:`structpose.inference.tree`.
"""

import numba
import numpy as np

__all__ = ["kernel_array", "part_table", "transform_lines", "depth_groups", "grid_messages",
           "matrix_messages", "pair_expectations", "backtrack"]

# error_model="numpy": a float division by zero gives inf/NaN as in NumPy
# (equal slopes after underflow) instead of raising, and keeps loops
# vectorisable.
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


def kernel_array(a, dtype=None):
    """``a`` as a writeable C-contiguous array, copied only when it is not one.

    numba compiles one signature per array type, and read-only (broadcast)
    or strided arrays are other types: passing only this kind keeps one
    compile per kernel and dtype.
    """
    return np.require(a, dtype, ["C_CONTIGUOUS", "WRITEABLE"])


def part_table(positions):
    """Candidate positions (B, K, n, 3) as the kernels' (image, part) table.

    When every part has the same candidates (dense heat maps pass a broadcast
    view, stride 0 along parts) the table holds them once: shape (B, 1, n, 3).
    """
    if positions.shape[1] > 1 and positions.strides[1] == 0:
        return positions[:, :1]
    return positions


@_jit
def _line_transform(f, x, t, a, b, D, arg, stack, start, top_c, top_s):
    """Max-form distance transform of one line (Felzenszwalb & Huttenlocher).

    ``D[j] = max_i f[i] - a (t[j] - x[i])^2 - b (t[j] - x[i])`` and ``arg[j]``
    its first best ``i``; ``-inf`` and ``-1`` when no source is finite.

    Parameters
    ----------
    f : (n,) finite or -inf
    x : (n,) strictly increasing
    t : (m,) non-decreasing
    a, b : scalars, a >= 0
    D : (m,) output, arg : (m,) intp output
    stack : (n,) intp, start : (n + 1,), top_c, top_s : (n,) scratch
    """
    n, m = f.shape[0], t.shape[0]
    if a == 0:
        # Parallel lines: the best source does not depend on the query.
        best, top = -1, -np.inf
        for i in range(n):
            if f[i] != -np.inf:
                v = f[i] + b * x[i]
                if best < 0 or v > top:
                    best, top = i, v
        for j in range(m):
            D[j] = top - b * t[j] if best >= 0 else -np.inf
            arg[j] = best
        return
    # With c_i = f_i - a x_i^2 + b x_i each source is the line 2 a x_i t + c_i
    # (plus -a t^2 - b t, common to all): the upper hull of lines of
    # increasing slope. start[k] is where stack line k starts being best.
    size = 0
    for i in range(n):
        fi = f[i]
        if fi == -np.inf:
            continue
        xi = x[i]
        ci = fi + (b - a * xi) * xi
        si = (a + a) * xi
        z = -np.inf
        while size > 0:
            z = (top_c[size - 1] - ci) / (si - top_s[size - 1])
            # A top line that is nowhere strictly best any more is dropped (a
            # tie at its start goes to the line below, of smaller index); the
            # bottom line is best towards -inf and is never dropped.
            if size > 1 and z <= start[size - 1]:
                size -= 1
            else:
                break
        stack[size], start[size], top_c[size], top_s[size] = i, z, ci, si
        size += 1
    if size == 0:
        for j in range(m):
            D[j] = -np.inf
            arg[j] = -1
        return
    start[size] = np.inf
    # Sweep the sorted queries; a query exactly on a boundary stays with the
    # line of smaller source index.
    k = 0
    for j in range(m):
        tj = t[j]
        while start[k + 1] < tj:
            k += 1
        src = stack[k]
        d = tj - x[src]
        D[j] = f[src] - a * d * d - b * d
        arg[j] = src


@_jit
def _scratch(n, dtype):
    """Work arrays of :func:`_line_transform` for lines of n sources."""
    return (np.empty(n, np.intp), np.empty(n + 1, dtype), np.empty(n, dtype),
            np.empty(n, dtype))


@_jit
def transform_lines(F, X, T, a, b):
    """Distance transforms of R lines.

    Parameters
    ----------
    F : ndarray of shape (R, n)
        Finite or -inf.
    X : ndarray of shape (R, n) or (1, n)
        Source coordinates per line (one row: shared by every line).
    T : ndarray of shape (R, m) or (1, m)
        Query coordinates per line or shared.
    a, b : ndarray of shape (R,)

    Returns
    -------
    D : ndarray of shape (R, m)
    arg : ndarray of shape (R, m), intp
    """
    R, n = F.shape
    m = T.shape[1]
    D = np.empty((R, m), F.dtype)
    arg = np.empty((R, m), np.intp)
    stack, start, top_c, top_s = _scratch(n, F.dtype)
    for r in range(R):
        x = X[r] if X.shape[0] > 1 else X[0]
        t = T[r] if T.shape[0] > 1 else T[0]
        _line_transform(F[r], x, t, a[r], b[r], D[r], arg[r], stack, start, top_c, top_s)
    return D, arg


@_jit
def depth_groups(z, z_sorted, n_max):
    """Distinct depths of each row and every cell's index among them.

    Parameters
    ----------
    z : ndarray of shape (P, n)
    z_sorted : ndarray of shape (P, n)
        ``z`` sorted along each row.
    n_max : int
        Largest number of distinct values in a row.

    Returns
    -------
    label : ndarray of shape (P, n), intp
        ``zeta[p, label[p, i]] == z[p, i]``.
    zeta : ndarray of shape (P, n_max)
        Distinct depths, ascending (zero padded).
    count : ndarray of shape (P,), intp
    """
    P, n = z.shape
    label = np.empty((P, n), np.intp)
    zeta = np.zeros((P, n_max), z.dtype)
    count = np.empty(P, np.intp)
    for p in range(P):
        g = 0
        zeta[p, 0] = z_sorted[p, 0]
        for i in range(1, n):
            if z_sorted[p, i] != zeta[p, g]:
                g += 1
                zeta[p, g] = z_sorted[p, i]
        count[p] = g + 1
        for i in range(n):
            # Binary search: the first distinct depth >= z (equal to it).
            lo, hi = 0, g
            while lo < hi:
                mid = (lo + hi) // 2
                if zeta[p, mid] < z[p, i]:
                    lo = mid + 1
                else:
                    hi = mid
            label[p, i] = lo
    return label, zeta, count


@_jit
def _pairs(values, label, merged, rows, cols, by_row, last):
    """Number of (grid line, depth group) pairs holding a finite candidate.

    Lines are rows when ``by_row``, else columns; ``last`` is (groups,) scratch.
    """
    for g in range(last.shape[0]):
        last[g] = -1
    pairs = 0
    outer, inner = (rows, cols) if by_row else (cols, rows)
    for a in range(outer):
        for b in range(inner):
            i = a * cols + b if by_row else b * cols + a
            if values[i] != -np.inf:
                g = 0 if merged else label[i]
                if last[g] != a:
                    last[g] = a
                    pairs += 1
    return pairs


@_jit
def grid_messages(values, src, dst, u, v, depth, label, zeta, count, coef):
    """Max-sum messages between candidate grids, depth handled exactly.

    For line ``l`` from grid ``p = src[l]`` to grid ``q = dst[l]`` (rows of
    the tables), with ``d = x_src - x_dst`` per axis::

        out[l, j] = max_i values[l, i] - c0 du - c1 du^2 - c2 dv - c3 dv^2
                                       - c4 dz - c5 dz^2

    The sources are split by depth group (one group when ``c4 = c5 = 0``).
    Per group: a transform along the first axis on each grid line holding
    one of the group's finite candidates, then along the other axis over
    those lines only, then the group's exact dz cost and a running max. The
    first axis is, per message, the one with fewer (line, group) pairs: the
    transforms are separable, so both orders give the same maximum.

    Parameters
    ----------
    values : ndarray of shape (L, n)
        Sender scores, row-major on a (rows, cols) grid; finite or -inf.
    src, dst : ndarray of shape (L,), intp
        Table rows of the sending and receiving grids.
    u : ndarray of shape (P, cols)
    v : ndarray of shape (P, rows)
    depth : ndarray of shape (P, n)
        Depth of every cell.
    label, zeta, count
        As returned by :func:`depth_groups` for ``depth``.
    coef : ndarray of shape (L, 6)
        ``c0..c5`` per line; ``c1, c3 >= 0``.

    Returns
    -------
    out : ndarray of shape (L, n)
    """
    L, n = values.shape
    cols, rows = u.shape[1], v.shape[1]
    side = max(rows, cols)
    dtype = values.dtype
    out = np.empty((L, n), dtype)
    n_groups = 1
    for c in count:
        n_groups = max(n_groups, c)
    first = np.empty(n_groups + 1, np.intp)           # CSR of the cells by group
    fill = np.empty(n_groups, np.intp)
    cell_line = np.empty(n, np.intp)                  # finite cells by group, line order
    cell_pos = np.empty(n, np.intp)
    cell_f = np.empty(n, dtype)
    line = np.empty(side, dtype)                      # one grid line of one group
    for i in range(side):
        line[i] = -np.inf
    line_out = np.empty(side, dtype)
    plane = np.empty((side, side), dtype)             # first-pass results, per query
    x_lines = np.empty(side, dtype)                   # coordinates of those lines
    group = np.empty(n, dtype)                        # one group's transform, row-major
    arg = np.empty(side, np.intp)
    stack, start, top_c, top_s = _scratch(side, dtype)
    for l in range(L):
        p, q = src[l], dst[l]
        f, lab = values[l], label[p]
        c0, c1, c2, c3, c4, c5 = coef[l, 0], coef[l, 1], coef[l, 2], coef[l, 3], coef[l, 4], \
            coef[l, 5]
        merged = c4 == 0 and c5 == 0
        M = 1 if merged else count[p]
        by_row = (_pairs(f, lab, merged, rows, cols, True, fill) * cols
                  <= _pairs(f, lab, merged, rows, cols, False, fill) * rows)
        if by_row:
            x1_src, x1_dst, a1, b1, x2_src, x2_dst, a2, b2 = u[p], u[q], c1, c0, v[p], v[q], \
                c3, c2
            outer, inner = rows, cols
        else:
            x1_src, x1_dst, a1, b1, x2_src, x2_dst, a2, b2 = v[p], v[q], c3, c2, u[p], u[q], \
                c1, c0
            outer, inner = cols, rows
        # Finite cells ordered by group, then by first-pass line (counting
        # sort of a scan in line order): unavailable candidates add no work
        # and no group.
        for g in range(M + 1):
            first[g] = 0
        for i in range(n):
            if f[i] != -np.inf:
                first[(0 if merged else lab[i]) + 1] += 1
        for g in range(M):
            first[g + 1] += first[g]
            fill[g] = first[g]
        for a in range(outer):
            for b in range(inner):
                i = a * cols + b if by_row else b * cols + a
                if f[i] != -np.inf:
                    g = 0 if merged else lab[i]
                    # (line, position) kept, not recovered by slow integer division.
                    cell_line[fill[g]], cell_pos[fill[g]], cell_f[fill[g]] = a, b, f[i]
                    fill[g] += 1
        o = out[l]
        for j in range(n):
            o[j] = -np.inf
        for g in range(M):
            k, s = 0, first[g]
            while s < first[g + 1]:
                a = cell_line[s]
                e = s
                while e < first[g + 1] and cell_line[e] == a:
                    line[cell_pos[e]] = cell_f[e]
                    e += 1
                _line_transform(line[:inner], x1_src, x1_dst, a1, b1, line_out, arg, stack,
                                start, top_c, top_s)
                for i in range(s, e):
                    line[cell_pos[i]] = -np.inf
                for j in range(inner):
                    plane[j, k] = line_out[j]
                x_lines[k] = x2_src[a]
                k += 1
                s = e
            if k == 0:
                continue
            for j1 in range(inner):
                _line_transform(plane[j1, :k], x_lines[:k], x2_dst, a2, b2, line_out, arg,
                                stack, start, top_c, top_s)
                for j2 in range(outer):
                    group[j2 * cols + j1 if by_row else j1 * cols + j2] = line_out[j2]
            if merged:
                for j in range(n):
                    o[j] = group[j]
                continue
            zg = zeta[p, g]
            dq = depth[q]
            for j in range(n):
                dz = zg - dq[j]
                val = group[j] - c4 * dz - c5 * dz * dz
                o[j] = val if val > o[j] else o[j]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def _running_max(base, gain, h, xd, best):
    """``best[j] = max(best[j], max_i base[i] + gain[:, i] . xd[:, j])`` for i < h.

    Four sources per sweep over the targets: each target's coordinates and
    running max are loaded once per four scores, and the inner loop
    vectorises over targets. Fused multiply-adds ("contract") round once
    instead of twice; integer-valued data stays exact.
    """
    x0, x1, x2 = xd[0], xd[1], xd[2]
    n_dst = best.shape[0]
    i = 0
    while i + 4 <= h:
        c0, c1, c2, c3 = base[i], base[i + 1], base[i + 2], base[i + 3]
        a0, a1, a2, a3 = gain[0, i], gain[0, i + 1], gain[0, i + 2], gain[0, i + 3]
        b0, b1, b2, b3 = gain[1, i], gain[1, i + 1], gain[1, i + 2], gain[1, i + 3]
        e0, e1, e2, e3 = gain[2, i], gain[2, i + 1], gain[2, i + 2], gain[2, i + 3]
        for j in range(n_dst):
            y0, y1, y2 = x0[j], x1[j], x2[j]
            s0 = c0 + a0 * y0 + b0 * y1 + e0 * y2
            s1 = c1 + a1 * y0 + b1 * y1 + e1 * y2
            s2 = c2 + a2 * y0 + b2 * y1 + e2 * y2
            s3 = c3 + a3 * y0 + b3 * y1 + e3 * y2
            s01 = s0 if s0 > s1 else s1
            s23 = s2 if s2 > s3 else s3
            s = s01 if s01 > s23 else s23
            bj = best[j]
            best[j] = s if s > bj else bj
        i += 4
    while i < h:
        c, a, b, e = base[i], gain[0, i], gain[1, i], gain[2, i]
        for j in range(n_dst):
            s = c + a * x0[j] + b * x1[j] + e * x2[j]
            bj = best[j]
            best[j] = s if s > bj else bj
        i += 1


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def _running_log_sum(base, gain, h, xd, best, acc):
    """``best[j] += log sum_i exp(base[i] + gain[:, i] . xd[:, j] - best[j])`` for i < h.

    ``best`` holds the running max of the same scores (:func:`_running_max`),
    so every exponent is <= 0 and the sum >= 1 up to rounding: no overflow
    and no ``log(0)`` whatever the magnitude of the scores. The scores are
    rounded as in :func:`_running_max` (same fused multiply-adds).
    ``acc`` is (n_dst,) scratch.
    """
    x0, x1, x2 = xd[0], xd[1], xd[2]
    n_dst = best.shape[0]
    for j in range(n_dst):
        acc[j] = 0.0
    for i in range(h):
        c, a, b, e = base[i], gain[0, i], gain[1, i], gain[2, i]
        for j in range(n_dst):
            acc[j] += np.exp(c + a * x0[j] + b * x1[j] + e * x2[j] - best[j])
    for j in range(n_dst):
        best[j] += np.log(acc[j])


@_jit
def matrix_messages(values, positions, src, dst, coef, log_sum):
    """Max-sum or sum-product messages between candidate sets by the quadratic expansion.

    ``out[l, j] = max_i values[l, i] - sum_k c_{2k} d_k + c_{2k+1} d_k^2``
    with ``d = positions[src[l], i] - positions[dst[l], j]``, computed as one
    rank-4 score per pair (``w d^2 = w x_s^2 - 2 w x_s x_d + w x_d^2``) and a
    running max, never an (n, n) matrix. With ``log_sum`` the max over ``i``
    becomes a log-sum-exp (the log semiring), taken relative to that max.

    Parameters
    ----------
    values : ndarray of shape (L, n)
        Finite or -inf, at least one finite per line.
    positions : ndarray of shape (P, n, 3)
        Candidate positions of every (image, part).
    src, dst : ndarray of shape (L,), intp
        Rows of ``positions`` of the sending and the receiving part.
    coef : ndarray of shape (L, 6)
    log_sum : bool

    Returns
    -------
    out : ndarray of shape (L, n)
    """
    L, n_src = values.shape
    n_dst = positions.shape[1]
    dtype = values.dtype
    out = np.empty((L, n_dst), dtype)
    gain = np.empty((3, n_src), dtype)                # 2 w_q x_s per axis
    base = np.empty(n_src, dtype)                     # f - w_l x_s - w_q x_s^2
    xd = np.empty((3, n_dst), dtype)
    best = np.empty(n_dst, dtype)
    acc = np.empty(n_dst, dtype)
    centre = np.empty(3, dtype)
    for l in range(L):
        src_pos, dst_pos = positions[src[l]], positions[dst[l]]
        # Centring on a rounded common origin keeps the expanded squares small
        # (less cancellation, notably in float32) and integer data integer.
        for k in range(3):
            total = 0.0
            for j in range(n_dst):
                total += dst_pos[j, k]
            centre[k] = np.floor(total / n_dst + 0.5)
        wl0, wq0, wl1, wq1, wl2, wq2 = coef[l, 0], coef[l, 1], coef[l, 2], coef[l, 3], \
            coef[l, 4], coef[l, 5]
        h = 0                                         # finite sources only
        for i in range(n_src):
            f = values[l, i]
            if f == -np.inf:
                continue
            s0 = src_pos[i, 0] - centre[0]
            s1 = src_pos[i, 1] - centre[1]
            s2 = src_pos[i, 2] - centre[2]
            gain[0, h] = s0 * (wq0 + wq0)
            gain[1, h] = s1 * (wq1 + wq1)
            gain[2, h] = s2 * (wq2 + wq2)
            base[h] = f - (s0 * (wl0 + s0 * wq0) + s1 * (wl1 + s1 * wq1)
                           + s2 * (wl2 + s2 * wq2))
            h += 1
        for j in range(n_dst):
            for k in range(3):
                xd[k, j] = dst_pos[j, k] - centre[k]
        for j in range(n_dst):
            best[j] = -np.inf
        _running_max(base, gain, h, xd, best)
        if log_sum:
            _running_log_sum(base, gain, h, xd, best, acc)
        for j in range(n_dst):
            d0, d1, d2 = xd[0, j], xd[1, j], xd[2, j]
            out[l, j] = best[j] + (d0 * (wl0 - d0 * wq0) + d1 * (wl1 - d1 * wq1)
                                   + d2 * (wl2 - d2 * wq2))
    return out


@_jit
def pair_expectations(values, column, positions, src, dst, coef):
    """Expected deformation features under the pairwise probabilities of L edges.

    For line ``l`` with ``d = positions[src[l], i] - positions[dst[l], j]``::

        p[i, j] = exp(values[l, i] + column[l, j] - sum_k c_{2k} d_k + c_{2k+1} d_k^2)
        out[l] = sum_ij p[i, j] [d_0, d_0^2, d_1, d_1^2, d_2, d_2^2]

    The caller passes log-probabilities split this way (each ``p <= 1``), so
    the exponentials need no rescaling. ``-inf`` entries contribute 0.

    Parameters
    ----------
    values : ndarray of shape (L, n)
        Log-probability terms of the source candidates.
    column : ndarray of shape (L, n)
        Log-probability terms of the destination candidates.
    positions : ndarray of shape (P, n, 3)
    src, dst : ndarray of shape (L,), intp
        Rows of ``positions`` of each line's two parts.
    coef : ndarray of shape (L, 6)

    Returns
    -------
    out : ndarray of shape (L, 6)
    """
    L, n_src = values.shape
    n_dst = column.shape[1]
    dtype = values.dtype
    out = np.empty((L, 6), dtype)
    # Per-target sums (reduced at the end) and target coordinates by axis:
    # the loop over targets has no carried dependency and vectorises.
    acc = np.empty((6, n_dst), dtype)
    xd = np.empty((3, n_dst), dtype)
    for l in range(L):
        src_pos, dst_pos = positions[src[l]], positions[dst[l]]
        c0, c1, c2, c3, c4, c5 = coef[l, 0], coef[l, 1], coef[l, 2], coef[l, 3], coef[l, 4], \
            coef[l, 5]
        g = column[l]
        for j in range(n_dst):
            for k in range(3):
                xd[k, j] = dst_pos[j, k]
        acc[:] = 0.0
        for i in range(n_src):
            f = values[l, i]
            if f == -np.inf:
                continue
            s0, s1, s2 = src_pos[i, 0], src_pos[i, 1], src_pos[i, 2]
            for j in range(n_dst):
                d0, d1, d2 = s0 - xd[0, j], s1 - xd[1, j], s2 - xd[2, j]
                p = np.exp(f + g[j] - (d0 * (c0 + d0 * c1) + d1 * (c2 + d1 * c3)
                                       + d2 * (c4 + d2 * c5)))
                pd0, pd1, pd2 = p * d0, p * d1, p * d2
                acc[0, j] += pd0
                acc[1, j] += pd0 * d0
                acc[2, j] += pd1
                acc[3, j] += pd1 * d1
                acc[4, j] += pd2
                acc[5, j] += pd2 * d2
        for k in range(6):
            out[l, k] = acc[k].sum()
    return out


@_jit
def backtrack(belief, positions, W, offsets, cooccurrence, order, parents, edge_of):
    """Lexicographically smallest optimal states (the tie rule of tree.py and mixture.py).

    The root takes its first best state, then each part (in ``order``) its
    first best ``belief - w_t . psi(pos - parent_pos - offset_t) +
    cooccurrence[t_parent, t]`` given its parent's state, the cost rounded as
    :func:`structpose.inference.tree.pair_cost`. States are ``t * n + i``;
    one type (``T = 1``, zero offsets and co-occurrence) is the single-type
    tree's candidate index.

    Parameters
    ----------
    belief : ndarray of shape (B, K, T, n)
    positions : ndarray of shape (B, Kp, n, 3)
        ``Kp = 1`` when every part has the same candidates.
    W : ndarray of shape (K - 1, T, 6)
    offsets : ndarray of shape (K - 1, T, 3)
    cooccurrence : ndarray of shape (K - 1, T, T)
    order, parents, edge_of : ndarray of shape (K,), intp
        Parts root first, each part's parent and the edge it is the child of.

    Returns
    -------
    states : ndarray of shape (B, K), intp
    """
    B, K, T, n = belief.shape
    shared = positions.shape[1] == 1
    states = np.empty((B, K), np.intp)
    for b in range(B):
        root = order[0]
        best, top = 0, -np.inf
        for t in range(T):
            for i in range(n):
                if (t == 0 and i == 0) or belief[b, root, t, i] > top:
                    best, top = t * n + i, belief[b, root, t, i]
        states[b, root] = best
        for r in range(1, K):
            k = order[r]
            p, e = parents[k], edge_of[k]
            t_p, i_p = states[b, p] // n, states[b, p] % n
            pp = positions[b, 0 if shared else p, i_p]
            pk = positions[b, 0 if shared else k]
            best, top = 0, -np.inf
            for t in range(T):
                w0, w1, w2, w3, w4, w5 = W[e, t, 0], W[e, t, 1], W[e, t, 2], W[e, t, 3], \
                    W[e, t, 4], W[e, t, 5]
                o0, o1, o2 = offsets[e, t, 0], offsets[e, t, 1], offsets[e, t, 2]
                bonus = cooccurrence[e, t_p, t]
                for i in range(n):
                    d0 = pk[i, 0] - pp[0] - o0
                    d1 = pk[i, 1] - pp[1] - o1
                    d2 = pk[i, 2] - pp[2] - o2
                    val = belief[b, k, t, i] - (d0 * (w0 + d0 * w1) + d1 * (w2 + d1 * w3)
                                                + d2 * (w4 + d2 * w5)) + bonus
                    if (t == 0 and i == 0) or val > top:
                        best, top = t * n + i, val
            states[b, k] = best
    return states
