"""Block principal pivoting for the batched box QP, in numpy (private; used by bounded.py).

Each frame solves ``min ½ wᵀGw − gᵀw  s.t.  lo ≤ w ≤ hi`` (an L1 term on a variable whose range
has one sign is linear there, so it is folded into g). The variables are split into free ones
and ones held at a bound; for that split the optimum has a closed form in H = G⁻¹ and the
unconstrained minimizer u = H g: with B the held variables at values c_B,

    μ = (H_BB)⁻¹ (c_B − u_B),     w = u + H[:, B] μ,     ∇q(w) = G w − g = μ on B, 0 elsewhere,

so a frame costs one |B|×|B| solve per step, and on a face take |B| is small (a few sliders at 0
or 1, most in between). A split is optimal when every free variable lies in its box and every
held one has a multiplier of the right sign (μ ≥ 0 at lo, ≤ 0 at hi). Block principal pivoting
(Júdice & Pires 1994, for box-constrained LCPs; the backup rule of Kim & Park 2011, "Fast
nonnegative matrix factorization", §3) moves every violating variable across at once and falls
back to moving only the last one when the number of violations stops falling, which makes it
finite for a positive definite G in theory; in floating point an ill-conditioned frame can still
cycle, so a frame not settled after a dozen steps goes on with primal active-set steps (one
change per step, the objective never rising). Started from the clipped unconstrained
minimizer, a real take needs two or three steps.

With a shared G (a take), the steps run frame by frame in C (``_boxqp.c``, built at install
with the package: no JIT, nothing compiled at run time) without the GIL, so the parts of a take
that :meth:`LinearSystem.stream <blendrig.solve.linear.LinearSystem.stream>` solves on two
threads solve side by side. The numpy steps stay for per-frame Hessians, for an
ill-conditioned G (every step refined) and where the extension was not built: all frames at
once, a handful of vectorized passes over (T, K) arrays and one batched small solve per step,
frames grouped by |B| so a frame pays for its own system size, not the largest. Both take the
same splits; their optima agree to round-off.
"""

from __future__ import annotations

import numpy as np

try:  # the compiled steps (blendrig/solve/_boxqp.c, built at install); numpy's where missing
    from . import _boxqp
except ImportError:  # pragma: no cover - a source tree nobody built
    _boxqp = None

__all__ = ["solve_pivoting", "COMPILED"]

# Whether the compiled steps are there (tests under CI require them).
COMPILED = _boxqp is not None

# Relative tolerance of the optimality tests (as the active-set kernel's).
TOL = 1e-12
# Steps of full exchange allowed without fewer violations before single exchange (Kim & Park).
BACKUP = 3
# Pivoting steps before a frame that has not settled goes on with primal active-set steps.
PIVOT_STEPS = 12
# cond(G) above which every pivoting step is refined.
CAREFUL_COND = 1e7
# Group edges on |B|: a group's systems are padded to its largest |B| (narrow groups where a
# face take's |B| usually lies: on a Live Link take, 3..13 held of 51, this is 15% faster than
# groups four wide).
_EDGES = (0, 3, 5, 7, 9, 11, 13, 16, 20, 24, 32, 48, 64, 96, 128)


def solve_pivoting(G, g, lo, hi, state0, max_steps: int, H=None):
    """Block principal pivoting from the split ``state0``.

    Parameters
    ----------
    G : (1, K, K) or (T, K, K) float64
        Symmetric positive definite.
    g : (T, K) float64
        Linear terms (an L1 term already folded in).
    lo, hi : (1, K) or (T, K) float64
    state0 : (T, K) int8 or None
        Start: 0 free, 1 held at lo, 2 held at hi; None: the split of the unconstrained
        minimizer clipped into the box.
    max_steps : int
    H : (K, K) array, optional
        The inverse of a shared G, when the caller has it.

    Returns
    -------
    w : (T, K), steps : (T,) int32, converged : (T,) bool
    """
    T, K = g.shape
    shared = G.shape[0] == 1
    if H is None:
        H = np.linalg.inv(G)
        H = 0.5 * (H + np.swapaxes(H, -1, -2))
    elif H.ndim == 2:
        H = H[None]
    if shared and COMPILED:
        H = np.ascontiguousarray(H[0], dtype=np.float64)
        u = g @ H
    elif shared:
        u = g @ H[0]
        # padded with an identity block: the dummy variables that fill short systems
        Hx = np.eye(2 * K)
        Hx[:K, :K] = H[0]
        H = Hx
    else:
        u = np.einsum("tk,tkj->tj", g, H)
    # through H = G⁻¹ the multipliers lose digits with cond(G); past this the signs they are
    # tested on need every step refined (a rank-deficient rig with its ridge is ~1e10)
    if shared:
        eig = np.linalg.eigvalsh(G[0])  # G is symmetric positive definite
        careful = bool(eig[0] <= 0 or eig[-1] > CAREFUL_COND * eig[0])
    else:
        careful = False
    if shared and COMPILED and not careful:
        return _compiled(G[0], g, lo, hi, state0, max_steps, H, u)
    fixed = lo == hi
    size = _bound_size(lo, hi)
    dmax = np.max(np.diagonal(G, axis1=1, axis2=2), axis=1)
    tol_g = TOL * (np.abs(g).max(axis=1) + dmax * np.maximum(np.abs(u).max(axis=1), size)) + 1e-300
    tol_w = TOL * (1.0 + size)
    lo_t = np.broadcast_to(lo, (T, K))
    hi_t = np.broadcast_to(hi, (T, K))
    per_frame = lo.shape[0] > 1

    if state0 is None:
        state = np.zeros((T, K), np.int8)
        state[u >= hi] = 2
        state[u <= lo] = 1
    else:
        state = np.array(state0, dtype=np.int8)
    state[np.broadcast_to(fixed, (T, K))] = 1
    w = np.empty((T, K))
    steps = np.zeros(T, np.int32)
    done = np.zeros(T, bool)
    best = np.full(T, K + 1)
    tries = np.full(T, BACKUP)
    act = np.arange(T)
    for _ in range(min(max_steps, PIVOT_STEPS)):
        if act.size == 0:
            break
        st = state[act]
        wa, za = _split_solution(H, shared, u, act, st, lo_t, hi_t)
        if careful:
            wa, za = _refine(G, H, True, g[act], wa, st, lo_t[act], hi_t[act])
        lo_a, hi_a = (lo[act], hi[act]) if per_frame else (lo, hi)
        tw = tol_w[act, None] if per_frame else tol_w[0]
        tg = tol_g[act, None]
        free = st == 0
        below = free & (wa < lo_a - tw)
        above = free & (wa > hi_a + tw)
        wrong = (st == 1) & (za < -tg) | (st == 2) & (za > tg)
        bad = below | above | wrong
        nbad = bad.sum(axis=1)
        steps[act] += 1
        w[act] = wa
        ok = nbad == 0
        done[act[ok]] = True
        # Kim & Park's backup rule: full exchange while the violations fall (or a few steps
        # more), then move only the last violating variable until they fall again
        fewer = nbad < best[act]
        full = fewer | (tries[act] > 0)
        best[act] = np.where(fewer, nbad, best[act])
        tries[act] = np.where(fewer, BACKUP, np.where(full, tries[act] - 1, tries[act]))
        single = np.flatnonzero(~full)
        move = bad & full[:, None]
        if single.size:
            move[single, K - 1 - np.argmax(bad[single, ::-1], axis=1)] = True
        st[move & ~free] = 0
        st[move & below] = 1
        st[move & above] = 2
        state[act] = st
        act = act[~ok]
    rest = np.flatnonzero(~done)
    if rest.size and max_steps > steps[rest].max():
        # frames pivoting did not settle (it can cycle on hard, ill-conditioned frames): a
        # primal active-set method from the clipped last iterate, one change per step and the
        # objective never rising, so it cannot cycle
        _primal(G, H, shared, u, g, w, state, lo_t, hi_t, tol_g, tol_w, rest, steps, done,
                max_steps, careful)
    # the held multipliers came through H = G⁻¹: one step of iterative refinement on the free
    # variables where the gradient shows that round-off grew with cond(G)
    if done.any() and not careful:
        if done.all():  # the usual case: every frame settled, no copies
            w, _ = _refine(G, H, shared, g, w, state, lo_t, hi_t, tol_g, False)
        else:
            fin = np.flatnonzero(done)
            w[fin], _ = _refine(G if shared else G[fin], H if shared else H[fin], shared, g[fin],
                                w[fin], state[fin], lo_t[fin], hi_t[fin], tol_g[fin], False)
    np.clip(w, lo_t, hi_t, out=w)
    return w, steps, done


def _compiled(G, g, lo, hi, state0, max_steps, H, u):
    """:func:`solve_pivoting` for a shared, well-conditioned G (K, K): the start and the
    pivoting steps frame by frame in C without the GIL; frames that do not settle go on with
    the numpy primal steps, as in numpy's own path."""
    T, K = g.shape
    size = _bound_size(lo, hi)
    fresh = state0 is None
    state = np.empty((T, K), np.int8) if fresh else np.array(state0, dtype=np.int8)
    if not fresh:
        state[np.broadcast_to(lo == hi, (T, K))] = 1
    w = np.empty((T, K))
    tol_g = np.empty(T)
    steps = np.zeros(T, np.int32)
    done8 = np.zeros(T, np.uint8)
    _boxqp.pivot(T, K, H, _c(g), _c(u), _c(lo), _c(hi), lo.shape[0], _c(size),
                 float(np.max(np.diagonal(G))), TOL, state, int(fresh), w, tol_g, steps, done8,
                 min(max_steps, PIVOT_STEPS))
    done = done8.view(bool)
    lo_t, hi_t = np.broadcast_to(lo, (T, K)), np.broadcast_to(hi, (T, K))
    rest = np.flatnonzero(~done)
    if rest.size and max_steps > steps[rest].max():
        _primal(G[None], H, True, u, g, w, state, lo_t, hi_t, tol_g, TOL * (1.0 + size), rest,
                steps, done, max_steps, False)
    # the refinement of every settled frame: one product over all frames (BLAS), a split
    # again (in C) only where round-off shows in the free gradient
    if done.all():
        w, _ = _refine(G[None], H, True, g, w, state, lo_t, hi_t, tol_g, False)
    elif done.any():
        fin = np.flatnonzero(done)
        w[fin], _ = _refine(G[None], H, True, g[fin], w[fin], state[fin], lo_t[fin], hi_t[fin],
                            tol_g[fin], False)
    np.clip(w, lo_t, hi_t, out=w)
    return w, steps, done


def _primal(G, H, shared, u, g, w, state, lo_t, hi_t, tol_g, tol_w, rest, steps, done,
            max_steps, careful) -> None:
    """Primal active-set steps for the frames ``rest`` (in place on w, state, steps, done).

    From a feasible point with the split {held at a bound, free inside}: move toward the split
    solution z until a free variable meets a bound (it is held there), or reach z and free the
    held variable whose multiplier shows the steepest descent; stop when none does."""
    per_frame = tol_w.shape[0] > 1
    w[rest] = np.clip(w[rest], lo_t[rest], hi_t[rest])
    fixed = lo_t == hi_t
    st = state[rest]
    wr = w[rest]
    st[:] = 0
    st[wr <= lo_t[rest]] = 1
    st[(wr >= hi_t[rest]) & (st == 0)] = 2
    st[fixed[rest]] = 1
    state[rest] = st
    act = rest
    while act.size and steps[act].max() < max_steps:
        st = state[act]
        wa = w[act]
        z, mu = _split_solution(H, shared, u, act, st, lo_t, hi_t)
        if careful:
            z, mu = _refine(G, H, True, g[act], z, st, lo_t[act], hi_t[act])
        lo_a, hi_a = lo_t[act], hi_t[act]
        tw = tol_w[act, None] if per_frame else tol_w[0]
        free = st == 0
        with np.errstate(divide="ignore", invalid="ignore"):
            to_lo = np.where(free & (z < lo_a - tw), (wa - lo_a) / (wa - z), np.inf)
            to_hi = np.where(free & (z > hi_a + tw), (hi_a - wa) / (z - wa), np.inf)
        ratio = np.minimum(to_lo, to_hi)
        alpha = np.clip(ratio.min(axis=1), 0.0, 1.0)
        steps[act] += 1
        blocked = alpha < 1.0
        step = np.where(free, z - wa, 0.0)
        wa = wa + alpha[:, None] * step
        hit = blocked[:, None] & (ratio <= alpha[:, None] * (1.0 + 1e-12) + 1e-300)
        lo_hit = hit & (to_lo <= to_hi)
        hi_hit = hit & ~lo_hit
        wa[lo_hit] = lo_a[lo_hit]
        wa[hi_hit] = hi_a[hi_hit]
        st[lo_hit] = 1
        st[hi_hit] = 2
        # frames at their split solution: free the held variable with the steepest descent
        tg = tol_g[act, None]
        descent = np.where((st == 1) & ~fixed[act], -mu, np.where(st == 2, mu, 0.0))
        descent[blocked] = 0.0
        best = descent.argmax(axis=1)
        gain = descent[np.arange(act.size), best]
        release = ~blocked & (gain > tg[:, 0])
        st[release, best[release]] = 0
        finished = ~blocked & ~release
        w[act] = wa
        state[act] = st
        done[act[finished]] = True
        act = act[~finished]


def _refine(G, H, shared, g, w, st, lo_t, hi_t, tol=None, multipliers=True):
    """One step of iterative refinement of split solutions: ``w − G_FF⁻¹ ∇_F q(w)`` on the free
    variables (through the same Schur solve), and the multipliers ``∇_B q`` from the refined w
    (None without ``multipliers``). With ``tol`` (n,) only frames whose free gradient exceeds it
    are refined. ``w`` is refined in place."""
    K = w.shape[1]
    grad = w @ G[0] if shared else np.einsum("tij,tj->ti", G, w)
    grad -= g
    held = st != 0
    grad *= ~held  # a product, not a masked store: one pass
    sel = np.arange(len(w)) if tol is None else np.flatnonzero(np.abs(grad).max(axis=1) > tol)
    if sel.size == 0:
        return w, None
    Hs = H if shared else H[sel]
    step = grad[sel] @ H[:K, :K] if shared else np.einsum("tk,tkj->tj", grad[sel], Hs)
    w[sel], _ = _split_solution(Hs, shared, w[sel] - step, np.arange(sel.size), st[sel],
                                lo_t[sel], hi_t[sel], index=False)
    if not multipliers:
        return w, None
    z = w @ G[0] - g if shared else np.einsum("tij,tj->ti", G, w) - g
    z[~held] = 0.0
    return w, z


def _bound_size(lo, hi) -> np.ndarray:
    """Per row, the largest finite bound magnitude (the scale of the weights)."""
    a = np.where(np.isfinite(lo), np.abs(lo), 0.0)
    b = np.where(np.isfinite(hi), np.abs(hi), 0.0)
    return np.maximum(a, b).max(axis=1)


# Systems up to this size are solved by elimination vectorized over frames (frames on the last
# axis, so every operation is one contiguous pass) when there are at least ELIMINATE_FRAMES
# frames per unknown (the elimination's cost is its m steps of numpy calls, LAPACK's about a
# microsecond per frame); others by LAPACK, frame by frame.
ELIMINATE_MAX = 14
ELIMINATE_FRAMES = 40


def _solve_small(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve M[:, :, t] x[:, t] = b[:, t] for SPD M (m, m, n), b (m, n), in place on M and b.

    Gaussian elimination without pivoting, which is stable on positive definite matrices."""
    m = M.shape[0]
    for j in range(m - 1):
        f = M[j + 1:, j] / M[j, j]
        M[j + 1:, j + 1:] -= f[:, None] * M[j, None, j + 1:]
        b[j + 1:] -= f * b[j]
    x = b
    for j in range(m - 1, -1, -1):
        if j + 1 < m:
            x[j] -= np.einsum("kn,kn->n", M[j, j + 1:], x[j + 1:])
        x[j] /= M[j, j]
    return x


def _c(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _rows(a, act) -> np.ndarray:
    """Rows ``act`` of a (T, K) array, or its one row where it is broadcast, C-contiguous."""
    return _c(a[:1]) if a.strides[0] == 0 else _c(a[act])


def _split_solution(H, shared, u, act, st, lo_t, hi_t, index: bool = True):
    """Optimum of the frames ``act`` for their splits ``st``: (w, multipliers), (n, K) each.

    ``u`` holds the unconstrained minimizers of all frames (``index``) or of ``act`` alone.

    The held variables of all frames are listed once (row-major, so a frame's own are
    consecutive); each group of frames with similar |B| gathers its padded systems from that
    list, and the multipliers of every group go back in one scatter, so the update
    ``w = u + H[:, B] μ`` is one product over all frames (μ is zero off B)."""
    n, K = st.shape
    if shared and H.shape[0] == K:  # compiled (H not padded)
        ua = _c(u[act] if index else u)
        lo_a, hi_a = _rows(lo_t, act), _rows(hi_t, act)
        w, z = np.empty((n, K)), np.empty((n, K))
        st8 = np.ascontiguousarray(st, dtype=np.int8)
        if _boxqp.split(n, K, H, ua, st8, lo_a, hi_a, lo_a.shape[0], w, z):
            raise np.linalg.LinAlgError("a held block of G's inverse is not positive definite")
        return w, z
    held = st != 0
    size = held.sum(axis=1)
    w = u[act] if index else np.array(u)
    z = np.zeros((n, K))
    r, c = np.nonzero(held)
    if r.size == 0:
        return w, z
    frames = act[r]
    target = np.where(st[r, c] == 1, lo_t[frames, c], hi_t[frames, c])
    gap = target - w[r, c]
    first = np.cumsum(size) - size  # where each frame's held variables start in (r, c)
    mu_e = np.empty(r.size)
    order = np.argsort(size, kind="stable")
    sizes = size[order]
    start = int(np.searchsorted(sizes, 0, side="right"))  # frames holding nothing: w = u
    cuts = sorted(set(np.searchsorted(sizes, _EDGES[1:], side="right").tolist()) | {n})
    slot = np.arange(int(sizes[-1]))[:, None]
    width = H.shape[-1]
    for stop in cuts:
        if stop <= start:
            continue
        rows = order[start:stop]
        m = int(sizes[stop - 1])
        start = stop
        k = len(rows)
        p = slot[:m]
        valid = p < size[rows][None, :]
        entry = np.minimum(first[rows][None, :] + p, r.size - 1)  # (m, k) into (r, c)
        # padding slots point at distinct dummy variables K, K+1, ... with an identity block
        idx = np.where(valid, c[entry], K + p)
        rhs = np.where(valid, gap[entry], 0.0)
        if shared:
            M = H.take(idx[:, None, :] * width + idx[None, :, :])
        else:
            real = np.minimum(idx, K - 1)
            fr = act[rows]
            M = H[fr[None, None, :], real[:, None, :], real[None, :, :]]
            dummy = ~valid
            M[dummy[:, None, :] | dummy[None, :, :]] = 0.0
            dr, dc = np.nonzero(dummy)
            M[dr, dr, dc] = 1.0
        if m <= ELIMINATE_MAX and k >= ELIMINATE_FRAMES * m:
            mu = _solve_small(M, rhs)
        else:
            mu = np.linalg.solve(M.transpose(2, 0, 1), rhs.T[:, :, None])[:, :, 0].T
        mu_e[entry[valid]] = mu[valid]
    z[r, c] = mu_e
    if shared:
        w += z @ H[:K, :K]
    else:
        w += np.einsum("tk,tkj->tj", z, H[act] if index else H)
    w[r, c] = target  # held variables sit exactly on their bounds
    return w, z
