"""Exact box-constrained (and L1-regularized) weight solves, batched over frames.

Every frame poses the convex problem (paper 001 §5.2: "a constrained linear problem that can be
solved with quadratic programming"; the L1 term is the sparsity prior of §7.6)

    minimize  q(w) = ½ wᵀ G w − gᵀ w + λ Σ_k |w_k|    subject to  lo ≤ w ≤ hi,

on the K×K normal equations: G = DᵀCD (+ l2 I) is formed once, each frame brings only its
g = DᵀC(f − b0) (+ l2 w0). Two exact methods, both ending at a point that satisfies the KKT
conditions (the optimum up to round-off, not a clip of the unconstrained solution):

* ``"pivoting"`` — block principal pivoting (:mod:`blendrig.solve._pivoting`): frame by frame
  in C built at install (no JIT, so nothing to load or compile at run time) for a shared G,
  all frames at once in numpy otherwise. It takes an L1 term where it is linear (a variable
  whose range has one sign).
* ``"active-set"`` — a primal active-set method per frame compiled with numba
  (:mod:`blendrig.solve._active_set`, loaded on first use): any L1 term, warm starts from the
  previous frame, and microseconds per call on a few frames.

``method="auto"`` takes pivoting for batches of at least ``PIVOT_MIN_FRAMES`` frames whose L1
term is linear and the active-set kernel otherwise; a frame pivoting could not finish in its
step cap (degenerate cycling, in principle) is finished by the active-set kernel.
"""

from __future__ import annotations

import numpy as np

from ..validate import as_array, check_choice
from ..errors import BlendrigError, ShapeError
from . import _pivoting

__all__ = ["solve_box_qp", "box_qp_objective", "kkt_violation", "METHODS"]

METHODS = ("auto", "pivoting", "active-set")
# From this many frames on, 'auto' pivots. Once loaded, the compiled kernel is faster on short
# batches (K = 51, measured here: 64 frames 3 ms against 10 ms; 1,024 frames 49 ms against 41;
# 3,809 frames 0.14 s each), but loading numba costs a first call 0.3 s or more.
PIVOT_MIN_FRAMES = 16
# With a shared G and at least this many frames, the active-set kernel factors G once.
ORDER_MIN_FRAMES = 8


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
                 max_iter: int | None = None, method: str = "auto",
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
        when G is shared, else the clipped zero. Pivoting starts from the split it implies
        (which variables sit on a bound).
    warm : bool
        Active-set only: let each frame also try the previous frame's solution as its start
        when its objective is lower. Off by default: on real takes the clipped unconstrained
        minimizer is the better start even though neighbouring frames are close.
    max_iter : int, optional
        Iterations per frame (default 10 K + 50): active-set changes, or pivoting steps. Under
        ``"pivoting"`` a frame that reaches it reports ``converged`` False; under ``"auto"``
        it goes on with the active-set kernel (with ``max_iter`` of its own).
    method : "auto", "pivoting" or "active-set"
        See the module docstring; every method returns the optimum.

    Returns
    -------
    w : (T, K) array
    iterations : (T,) int array
    converged : (T,) bool array
    """
    check_choice(method, "method", METHODS)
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
    if max_iter is not None and (int(max_iter) != max_iter or max_iter < 1):
        raise BlendrigError(f"max_iter must be a positive integer; got {max_iter!r}")
    if warm and method == "pivoting":
        raise BlendrigError("warm=True needs method='active-set' (or 'auto')")
    if T == 0:
        return np.zeros((0, K)), np.zeros(0, np.int32), np.zeros(0, bool)
    if w0 is not None:
        w0 = _plain(as_array(w0, "w0", (T, K)))
    return solve_prepared(G, g, lo, hi, lam, w0, bool(warm), max_iter, method)


def solve_prepared(G, g, lo, hi, lam, w0, warm: bool, max_iter, method: str, H=None):
    """:func:`solve_box_qp` on validated arrays (G (1|T, K, K), lo/hi (1|T, K), lam (1|T,),
    w0 (T, K) or None, all C-contiguous float64); ``H`` the inverse of a shared G if known.
    ``method`` may also be ``"pivoting+"``: what ``"auto"`` takes for a long batch, whatever
    the size of this one (a caller solving a take in chunks keeps one method)."""
    T, K = g.shape
    linear_l1 = not np.any((lam[:, None] > 0) & (lo < 0) & (hi > 0))
    auto = method in ("auto", "pivoting+")
    if method == "auto":
        method = "pivoting" if T >= PIVOT_MIN_FRAMES and linear_l1 and not warm else "active-set"
    elif method == "pivoting+":  # 'auto' decided by the caller for a whole take, chunk by chunk
        method = "pivoting" if linear_l1 and not warm else "active-set"
    if method == "pivoting" and not linear_l1:
        raise BlendrigError("method='pivoting' takes an L1 term only where it is linear (each "
                            "range with one sign); use method='active-set' for ranges across 0")
    if method == "active-set":
        if w0 is None:
            w0 = _start(G, g)
        return _active_set(G, g, lo, hi, lam, w0, warm, max_iter)
    cap = 10 * K + 50
    if auto:
        return _pivot(G, g, lo, hi, lam, w0, cap, True, max_iter, H)
    return _pivot(G, g, lo, hi, lam, w0, max_iter or cap, False, None, H)


def _start(G, g) -> np.ndarray:
    """The default start: the unconstrained minimizer for a shared G, else zero."""
    if G.shape[0] > 1:
        return np.zeros(g.shape)
    try:
        return np.linalg.solve(G[0], g.T).T
    except np.linalg.LinAlgError:
        raise BlendrigError("G must be symmetric positive definite (add a ridge to a "
                            "rank-deficient G)") from None


def _pivot(G, g, lo, hi, lam, w0, steps_cap: int, finish: bool, max_iter, H):
    """Block principal pivoting (L1 folded into g) of at most ``steps_cap`` steps, started from
    the split of ``w0`` (None: of the unconstrained minimizer); frames it leaves unfinished go
    on with the active-set kernel (``max_iter``) when ``finish``."""
    if lo.shape != hi.shape:
        lo, hi = (np.ascontiguousarray(a) for a in np.broadcast_arrays(lo, hi))
    if np.any(lam):
        # on a one-signed range λ|w| = λ·sign·w: a linear term
        sign = np.where(lo >= 0, 1.0, -1.0)
        g_lin = g - lam[:, None] * sign
    else:
        g_lin = g
    state = None
    if w0 is not None:
        state = np.zeros(w0.shape, np.int8)
        state[w0 >= hi] = 2
        state[w0 <= lo] = 1
    try:
        w, steps, ok = _pivoting.solve_pivoting(G, g_lin, lo, hi, state, int(steps_cap), H=H)
    except np.linalg.LinAlgError:
        raise BlendrigError("G must be symmetric positive definite (add a ridge to a "
                            "rank-deficient G)") from None
    if finish and not ok.all():
        rest = np.flatnonzero(~ok)
        pick = lambda a: a if a.shape[0] == 1 else a[rest]  # noqa: E731
        w2, it2, ok2 = _active_set(pick(G), g[rest], pick(lo), pick(hi), pick(lam), _plain(w[rest]),
                                   False, max_iter)
        w[rest], ok[rest] = w2, ok2
        steps[rest] += it2
    return w, steps, ok


def _active_set(G, g, lo, hi, lam, w0, warm, max_iter):
    from ._active_set import run_active_set

    T, K = g.shape
    if max_iter is None:
        max_iter = 10 * K + 50
    Lfull, order = np.zeros((0, 0)), np.zeros(0, np.int64)
    if G.shape[0] == 1 and T >= ORDER_MIN_FRAMES:
        # shared G: order the variables by how often the start leaves them free, factor once
        inside = (w0 > lo) & (w0 < hi)
        order = np.argsort(-inside.mean(axis=0), kind="stable").astype(np.int64)
        try:
            Lfull = _plain(np.linalg.cholesky(G[0][np.ix_(order, order)]))
        except np.linalg.LinAlgError:
            Lfull, order = np.zeros((0, 0)), np.zeros(0, np.int64)
    return run_active_set(G, _plain(g), lo, hi, _plain(lam), w0, warm, int(max_iter), Lfull, order)


def box_qp_objective(G, g, w, l1=0.0) -> np.ndarray:
    """``½ wᵀGw − gᵀw + l1·|w|₁`` per frame, (T,)."""
    w = as_array(w, "w", (None, None))
    T, K = w.shape
    G = _per_frame(G, "G", T, K, 2)
    g = as_array(g, "g", (T, K))
    lam = np.full(1, float(l1)) if np.ndim(l1) == 0 else as_array(l1, "l1", (T,))
    Gw = w @ G[0] if G.shape[0] == 1 else np.einsum("tij,tj->ti", G, w)
    return np.einsum("ti,ti->t", w, 0.5 * Gw - g) + lam * np.abs(w).sum(axis=1)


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
