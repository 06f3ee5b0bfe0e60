"""Exact box-constrained (and L1-regularized) weight solves, batched over frames.

Every frame poses the convex problem (paper 001 §5.2: "a constrained linear problem that can be
solved with quadratic programming"; the L1 term is the sparsity prior of §7.6)

    minimize  q(w) = ½ wᵀ G w − gᵀ w + λ Σ_k |w_k|    subject to  lo ≤ w ≤ hi,

on the K×K normal equations: G = DᵀCD (+ l2 I) is formed once, each frame brings only its
g = DᵀC(f − b0) (+ l2 w0). The solver is a primal active-set method in the spirit of BVLS
(Stark & Parker) working on G instead of on D: a variable is either *bound* (at lo, at hi, or —
when λ > 0 and lo < 0 < hi — at the kink 0) or *free* inside one *segment* of its range on which
|w_k| is linear ([lo, 0] with sign −1 or [0, hi] with sign +1). On a fixed set of bound variables
and segments the problem is an equality-free quadratic whose minimizer solves a small Cholesky
system; a ratio test keeps the iterate feasible; a bound variable whose one-sided derivative
shows descent is freed. The method stops at a point that satisfies the KKT conditions, so the
result is the exact optimum up to round-off, not a clip of the unconstrained solution.

The per-frame loop is compiled with numba (``njit(cache=True, parallel=True)``), frames in
contiguous blocks over the cores. Each frame starts from the caller's point clipped into the box
(by default the unconstrained minimizer), which on a real take needs about four active-set
changes; the Cholesky factor of the free block is updated, not recomputed, at each change
(:mod:`blendrig.solve._cholesky`). With a shared G the first factor of a frame comes from one
factorization of all of G, its variables ordered most-often-free first, by deleting the bound
ones (cheap: they sit near the end).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numba import njit, prange

from ..validate import as_array
from ..errors import BlendrigError, ShapeError
from ._cholesky import chol_append, chol_delete, chol_factor, chol_solve

__all__ = ["solve_box_qp", "box_qp_objective", "kkt_violation"]

# Relative tolerance of the KKT test: a one-sided derivative counts as descent when it is below
# -TOL * (max|g| + λ + max diag(G) · max|w|).
TOL = 1e-12
# Frames per parallel task (small enough to balance two cores, large enough to warm-start).
BLOCK = 32


# ---------------------------------------------------------------------------- numba kernels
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


@njit(cache=True, parallel=True)
def _objectives(G, g, lam, w):
    T = w.shape[0]
    out = np.empty(T)
    for t in prange(T):
        out[t] = _objective(G[t if G.shape[0] > 1 else 0], g[t], lam[t if lam.shape[0] > 1 else 0], w[t])
    return out


# ---------------------------------------------------------------------------- public wrappers
def _per_frame(value, name: str, T: int, K: int, ndim_one: int) -> np.ndarray:
    """Broadcast a shared (…) or per-frame (T, …) input to a C-contiguous (1 or T, …) array."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == ndim_one:
        arr = arr[None]
    if arr.ndim != ndim_one + 1 or arr.shape[0] not in (1, T) or arr.shape[1:] != (K,) * ndim_one:
        shape = "(K, K) or (T, K, K)" if ndim_one == 2 else "(K,) or (T, K)"
        raise ShapeError(f"{name} must have shape {shape} with T={T}, K={K}; got {np.shape(value)}")
    return _plain(arr)


def _plain(arr) -> np.ndarray:
    # C-contiguous and writeable: numba compiles a separate specialization for read-only arrays
    return np.require(arr, np.float64, ["C", "W"])


def solve_box_qp(G, g, lo, hi, *, l1=0.0, w0=None, warm: bool = False,
                 max_iter: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact minimizers of ``½ wᵀGw − gᵀw + l1·|w|₁`` subject to ``lo ≤ w ≤ hi``, per frame.

    Parameters
    ----------
    G : (K, K) or (T, K, K) array
        Symmetric positive definite Hessian, shared by all frames or one per frame.
    g : (T, K) array
        Linear terms, one row per frame.
    lo, hi : (K,) or (T, K) arrays
        Bounds (may be -inf / inf); ``lo <= hi``.
    l1 : float or (T,) array
        Weight λ of the L1 term (>= 0).
    w0 : (T, K) array, optional
        Starting points (clipped into the box); default the clipped unconstrained minimizer
        when G is shared, else the clipped zero.
    warm : bool
        Let each frame also try the previous frame's solution as its start when its objective
        is lower. Off by default: on real takes the clipped unconstrained minimizer is the
        better start (fewer active-set changes) even though neighbouring frames are close.
    max_iter : int, optional
        Active-set iterations per frame (default 10 K + 50).

    Returns
    -------
    w : (T, K) array
    iterations : (T,) int array
    converged : (T,) bool array
    """
    g = as_array(g, "g", (None, None))
    T, K = g.shape
    G = _per_frame(G, "G", T, K, 2)
    lo = _per_frame(lo, "lo", T, K, 1)
    hi = _per_frame(hi, "hi", T, K, 1)
    if np.isnan(lo).any() or np.isnan(hi).any():
        raise ShapeError("lo and hi must not contain NaN (use -inf / inf for no bound)")
    if np.any(lo > hi):
        raise BlendrigError("bounds must have lo <= hi for every target")
    lam = np.full(1, float(l1)) if np.ndim(l1) == 0 else as_array(l1, "l1", (T,), finite=False)
    if np.any(lam < 0) or not np.isfinite(lam).all():
        raise BlendrigError(f"l1 must be finite and >= 0; got {l1}")
    if w0 is None:
        if G.shape[0] == 1 and T:
            try:
                w0 = scipy.linalg.solve(G[0], g.T, assume_a="pos").T
            except np.linalg.LinAlgError:
                raise BlendrigError("G must be symmetric positive definite (add a ridge to a "
                                    "rank-deficient G)") from None
        else:
            w0 = np.zeros((T, K))
    w0 = _plain(as_array(w0, "w0", (T, K)))
    if max_iter is None:
        max_iter = 10 * K + 50
    if T == 0:
        return np.zeros((0, K)), np.zeros(0, np.int32), np.zeros(0, bool)
    Lfull, order = np.zeros((0, 0)), np.zeros(0, np.int64)
    if G.shape[0] == 1 and T >= ORDER_MIN_FRAMES:
        # shared G: order the variables by how often the start leaves them free, factor once
        inside = (w0 > lo) & (w0 < hi)
        order = np.argsort(-inside.mean(axis=0), kind="stable").astype(np.int64)
        try:
            Lfull = _plain(np.linalg.cholesky(G[0][np.ix_(order, order)]))
        except np.linalg.LinAlgError:
            Lfull, order = np.zeros((0, 0)), np.zeros(0, np.int64)
    if T <= BLOCK:
        return _batch_serial(G, _plain(g), lo, hi, _plain(lam), w0, bool(warm), int(max_iter),
                             Lfull, order)
    return _batch(G, _plain(g), lo, hi, _plain(lam), w0, bool(warm), int(max_iter), BLOCK,
                  Lfull, order)


def box_qp_objective(G, g, w, l1=0.0) -> np.ndarray:
    """``½ wᵀGw − gᵀw + l1·|w|₁`` per frame, (T,)."""
    w = as_array(w, "w", (None, None))
    T, K = w.shape
    G = _per_frame(G, "G", T, K, 2)
    g = _plain(as_array(g, "g", (T, K)))
    lam = np.full(1, float(l1)) if np.ndim(l1) == 0 else as_array(l1, "l1", (T,))
    return _objectives(G, g, _plain(lam), _plain(w))


def kkt_violation(G, g, lo, hi, w, l1=0.0) -> np.ndarray:
    """Largest violation of the optimality conditions per frame (0 at an exact optimum), (T,).

    A bound or kink variable violates by how much a one-sided derivative is negative; a free one
    by the size of its (sub)gradient. Handy to check any solver's output.
    """
    w = as_array(w, "w", (None, None))
    T, K = w.shape
    G = _per_frame(G, "G", T, K, 2)
    lo = _per_frame(lo, "lo", T, K, 1)
    hi = _per_frame(hi, "hi", T, K, 1)
    r = np.einsum("tij,tj->ti", np.broadcast_to(G, (T, K, K)), w) - g
    lam = np.asarray(l1, dtype=np.float64).reshape(-1, 1)
    up = r + np.where(w >= 0, lam, -lam)   # derivative when w_k moves up
    down = -r + np.where(w <= 0, lam, -lam)  # ... when it moves down
    viol_up = np.where(w < hi, np.maximum(-up, 0), 0)
    viol_down = np.where(w > lo, np.maximum(-down, 0), 0)
    infeasible = np.maximum(lo - w, 0) + np.maximum(w - hi, 0)
    return np.max(np.maximum(np.maximum(viol_up, viol_down), infeasible), axis=1, initial=0.0)
