"""The primal active-set kernel of the box QP, compiled with numba (private; bounded.py loads it
only when a call needs it: a few frames, per-frame L1 kinks, or a frame block pivoting could not
finish).

A variable is either *bound* (at lo, at hi, or — when λ > 0 and lo < 0 < hi — at the kink 0) or
*free* inside one *segment* of its range on which |w_k| is linear ([lo, 0] with sign −1 or
[0, hi] with sign +1). On a fixed set of bound variables and segments the problem is an
equality-free quadratic whose minimizer solves a small Cholesky system; a ratio test keeps the
iterate feasible; a bound variable whose one-sided derivative shows descent is freed (in the
spirit of BVLS, Stark & Parker, working on G instead of on D). The Cholesky factor of the free
block is updated, not recomputed, at each change (:mod:`blendrig.solve._cholesky`); with a
shared G the first factor of a frame comes from one factorization of all of G, its variables
ordered most-often-free first, by deleting the bound ones. Frames run in contiguous blocks over
the cores.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._cholesky import chol_append, chol_delete, chol_factor, chol_solve

__all__ = ["run_active_set", "ORDER_MIN_FRAMES"]

# Relative tolerance of the KKT test: a one-sided derivative counts as descent when it is below
# -TOL * (max|g| + λ + max diag(G) · max|w|).
TOL = 1e-12
# Frames per parallel task (small enough to balance two cores, large enough to warm-start).
BLOCK = 32


@njit(cache=True, nogil=True)
def _segment(lo, hi, lam, p, up):
    """The segment (a, b, sign) a variable at ``p`` enters when it moves up (or down)."""
    if lam > 0.0 and lo < 0.0 < hi:
        if up:
            if p < 0.0:
                return lo, 0.0, -1.0
            return 0.0, hi, 1.0
        if p > 0.0:
            return 0.0, hi, 1.0
        return lo, 0.0, -1.0
    if lam > 0.0:
        return lo, hi, (1.0 if lo >= 0.0 else -1.0)
    return lo, hi, 0.0


@njit(cache=True, nogil=True)
def _objective(G, g, lam, w):
    K = w.shape[0]
    q = 0.0
    for i in range(K):
        s = 0.0
        for j in range(K):
            s += G[i, j] * w[j]
        q += w[i] * (0.5 * s - g[i]) + lam * abs(w[i])
    return q


# With a shared G and at least this many frames, factor G once and start each frame by deleting.
ORDER_MIN_FRAMES = 8
# Refactor L from scratch after this many updates (bounds the drift of the updates).
REFACTOR = 32


@njit(cache=True, nogil=True)
def _frame(G, g, lo, hi, lam, w, max_iter, free, a, b, sg, idx, bidx, L, rhs, z, blocked, Lfull,
           order):
    """Solve one frame in place on ``w`` (a feasible start). Returns (iterations, converged)."""
    K = w.shape[0]
    gmax = 0.0
    dmax = 0.0
    wmax = 0.0
    n = 0
    for k in range(K):
        gmax = max(gmax, abs(g[k]))
        dmax = max(dmax, G[k, k])
        wmax = max(wmax, abs(w[k]))
        blocked[k] = False
        p = w[k]
        mixed = lam > 0.0 and lo[k] < 0.0 < hi[k]
        if lo[k] == hi[k] or p <= lo[k] or p >= hi[k] or (mixed and p == 0.0):
            free[k] = False
            if p <= lo[k]:
                w[k] = lo[k]
            elif p >= hi[k]:
                w[k] = hi[k]
        else:
            free[k] = True
            a[k], b[k], sg[k] = _segment(lo[k], hi[k], lam, p, p > 0.0 or not mixed)
            n += 1
    for k in range(K):
        if np.isfinite(lo[k]):
            wmax = max(wmax, abs(lo[k]))
        if np.isfinite(hi[k]):
            wmax = max(wmax, abs(hi[k]))
    tol = TOL * (gmax + lam + dmax * wmax) + 1e-300
    if order.shape[0] == K:
        # start from the factor of all of G (variables ordered most-often-free first) and
        # delete the bound ones, from the end: cheap when they sit near the end
        for i in range(K):
            idx[i] = order[i]
            for k in range(i + 1):
                L[i, k] = Lfull[i, k]
        m = K
        for i in range(K - 1, -1, -1):
            if not free[idx[i]]:
                chol_delete(idx, m, i, L)
                m -= 1
    else:
        m = 0
        for k in range(K):
            if free[k]:
                idx[m] = k
                m += 1
        chol_factor(G, idx, n, L)
    updates = 0
    last = -1
    it = 0
    while it < max_iter:
        it += 1
        if updates >= REFACTOR:
            chol_factor(G, idx, n, L)
            updates = 0
        # 1. minimizer z of q over the free variables, the bound ones held where they are
        nb = 0
        for k in range(K):
            if not free[k]:
                bidx[nb] = k
                nb += 1
        for i in range(n):
            ki = idx[i]
            s = g[ki] - lam * sg[ki]
            for p in range(nb):
                s -= G[ki, bidx[p]] * w[bidx[p]]
            rhs[i] = s
        chol_solve(L, n, rhs, z)
        # 2. ratio test: the longest step toward z that stays inside every free segment
        alpha = 1.0
        for i in range(n):
            ki = idx[i]
            if z[i] < a[ki]:
                alpha = min(alpha, (w[ki] - a[ki]) / (w[ki] - z[i]))
            elif z[i] > b[ki]:
                alpha = min(alpha, (b[ki] - w[ki]) / (z[i] - w[ki]))
        if alpha < 1.0:
            alpha = max(alpha, 0.0)
            hit_last = False
            for i in range(n - 1, -1, -1):  # from the end, so deletions keep positions valid
                ki = idx[i]
                if z[i] < a[ki] and (w[ki] - a[ki]) <= alpha * (w[ki] - z[i]) * (1.0 + 1e-12):
                    w[ki] = a[ki]
                elif z[i] > b[ki] and (b[ki] - w[ki]) <= alpha * (z[i] - w[ki]) * (1.0 + 1e-12):
                    w[ki] = b[ki]
                else:
                    w[ki] += alpha * (z[i] - w[ki])
                    continue
                free[ki] = False
                hit_last = hit_last or ki == last
                chol_delete(idx, n, i, L)
                n -= 1
                updates += 1
            if alpha == 0.0 and hit_last:
                # the variable just freed went straight back: round-off, not descent
                blocked[last] = True
            elif alpha > 0.0:
                for k in range(K):
                    blocked[k] = False
            continue
        moved = False
        for i in range(n):
            moved = moved or w[idx[i]] != z[i]
            w[idx[i]] = z[i]
        if moved:  # the objective went down: earlier round-off failures may now succeed
            for k in range(K):
                blocked[k] = False
        # 3. KKT test on the bound variables: free the one with the steepest one-sided descent
        best = -tol
        j = -1
        up = True
        for k in range(K):
            if free[k] or blocked[k]:
                continue
            r = -g[k]
            for m in range(K):
                r += G[k, m] * w[m]
            p = w[k]
            if p < hi[k]:
                d = r + (lam if p >= 0.0 else -lam)
                if d < best:
                    best, j, up = d, k, True
            if p > lo[k]:
                d = -r + (lam if p <= 0.0 else -lam)
                if d < best:
                    best, j, up = d, k, False
        if j < 0:
            return it, True
        free[j] = True
        a[j], b[j], sg[j] = _segment(lo[j], hi[j], lam, w[j], up)
        chol_append(G, idx, n, j, L)
        n += 1
        updates += 1
        last = j
    return it, False


@njit(cache=True, nogil=True)
def _run_block(G, g, lo, hi, lam, w0, warm, max_iter, Lfull, order, start, stop, w, iters, ok):
    K = g.shape[1]
    free = np.zeros(K, np.bool_)
    blocked = np.zeros(K, np.bool_)
    a = np.empty(K)
    b = np.empty(K)
    sg = np.empty(K)
    idx = np.empty(K, np.int64)
    bidx = np.empty(K, np.int64)
    L = np.zeros((K, K))
    rhs = np.empty(K)
    z = np.empty(K)
    cand = np.empty(K)
    for t in range(start, stop):
        Gt = G[t if G.shape[0] > 1 else 0]
        lt = lo[t if lo.shape[0] > 1 else 0]
        ht = hi[t if hi.shape[0] > 1 else 0]
        lamt = lam[t if lam.shape[0] > 1 else 0]
        for k in range(K):
            w[t, k] = min(max(w0[t, k], lt[k]), ht[k])
        if warm and t > start:
            for k in range(K):
                cand[k] = min(max(w[t - 1, k], lt[k]), ht[k])
            if _objective(Gt, g[t], lamt, cand) < _objective(Gt, g[t], lamt, w[t]):
                for k in range(K):
                    w[t, k] = cand[k]
        n_it, conv = _frame(Gt, g[t], lt, ht, lamt, w[t], max_iter, free, a, b, sg, idx,
                            bidx, L, rhs, z, blocked, Lfull, order)
        iters[t] = n_it
        ok[t] = conv


@njit(cache=True, parallel=True)
def _batch(G, g, lo, hi, lam, w0, warm, max_iter, block, Lfull, order):
    T, K = g.shape
    w = np.empty((T, K))
    iters = np.zeros(T, np.int32)
    ok = np.zeros(T, np.bool_)
    nblocks = (T + block - 1) // block
    for bi in prange(nblocks):
        _run_block(G, g, lo, hi, lam, w0, warm, max_iter, Lfull, order, bi * block,
                   min(T, (bi + 1) * block), w, iters, ok)
    return w, iters, ok


@njit(cache=True, nogil=True)
def _batch_serial(G, g, lo, hi, lam, w0, warm, max_iter, Lfull, order):
    # one block on the calling thread: a parallel region costs more than a few frames' solves
    T, K = g.shape
    w = np.empty((T, K))
    iters = np.zeros(T, np.int32)
    ok = np.zeros(T, np.bool_)
    _run_block(G, g, lo, hi, lam, w0, warm, max_iter, Lfull, order, 0, T, w, iters, ok)
    return w, iters, ok


def run_active_set(G, g, lo, hi, lam, w0, warm: bool, max_iter: int, Lfull, order):
    """Solve every frame from ``w0``; arrays as :func:`blendrig.solve.bounded.solve_box_qp`
    prepares them (C-contiguous float64, (1 or T, ...) leading axes)."""
    if g.shape[0] <= BLOCK:
        return _batch_serial(G, g, lo, hi, lam, w0, warm, max_iter, Lfull, order)
    return _batch(G, g, lo, hi, lam, w0, warm, max_iter, BLOCK, Lfull, order)

