"""Weights for rigs that are not linear in their sliders: in-betweens and combination shapes.

The face is ``b0 + B W(w)`` where ``W = expand_weights(rig, w)`` are the derived weights of every
linear term (paper 001 §3.2 in-betweens: piecewise linear in w; §3.3 combination shapes: products
or minima of member weights). The fit is solved by projected Gauss–Newton: at the iterate w the
model ``W(w') ≈ W(w) + E (w' − w)`` with E = ∂W/∂w (n_all × K) makes the subproblem the convex
box QP

    minimize ½ w'ᵀ (EᵀG E + l2 I) w' − (EᵀG E w + Eᵀq + l2 w0)ᵀ w' + (l1/2)|w'|₁,  lo ≤ w' ≤ hi,

with ``G = BᵀCB`` over all terms (formed once) and ``q = BᵀC(x − B W(w)) = h − G W(w)``, so no
iteration touches the vertices again: a frame lives in the n_all-dimensional term space. The
subproblem is solved exactly (:func:`blendrig.solve.bounded.solve_box_qp`, per-frame Hessians),
and a backtracking line search on the true objective keeps every step a descent and feasible.
The start is the bounded linear solve over the base targets only.
"""

from __future__ import annotations

import numpy as np

from ..evaluate import expand_weights
from ..rig import Rig
from .bounded import solve_box_qp
from .linear import linear_system

__all__ = ["solve_nonlinear", "weights_jacobian"]

MAX_ITER = 50
# Stop when no weight moves more than this (relative to 1 + |w|).
STEP_TOL = 1e-10
# A trial may raise the objective by this fraction of |phi| (its round-off) and still count.
ROUNDOFF = 1e-15
HALVINGS = 30


def weights_jacobian(rig: Rig, weights) -> np.ndarray:
    """∂W/∂w of :func:`blendrig.evaluate.expand_weights`, (T, n_all, K) (or (n_all, K)).

    In-betweens are piecewise linear (the segment is the one expand_weights picks); a product
    combination's derivative is the product of the other members, a min combination's is 1 on
    the smallest member. Muted targets have zero columns.
    """
    w = np.asarray(weights, dtype=np.float64)
    single = w.ndim == 1
    w = np.atleast_2d(w)
    T, K = w.shape
    live = (~rig.muted).astype(np.float64)
    w = w * live
    n_all = K + len(rig.inbetweens) + len(rig.combinations)
    E = np.zeros((T, n_all, K))
    E[:, np.arange(K), np.arange(K)] = live
    rows = np.arange(T)
    for k, knots, terms in _knots(rig):
        E[:, k, k] = 0.0
        if not live[k]:
            continue
        x = w[:, k]
        seg = np.clip(np.searchsorted(knots, x, side="right"), 1, len(knots) - 1)
        inv = 1.0 / (knots[seg] - knots[seg - 1])
        for side, coef in ((seg - 1, -inv), (seg, inv)):
            term = terms[side]
            ok = term >= 0
            np.add.at(E, (rows[ok], term[ok], np.full(ok.sum(), k)), coef[ok])
    base = K + len(rig.inbetweens)
    for j, c in enumerate(rig.combinations):
        idx = np.array([rig.index(m) for m in c.members])
        vals = w[:, idx]
        if c.method == "product":
            for m, i in enumerate(idx):
                others = np.delete(vals, m, axis=1)
                E[:, base + j, i] = np.prod(others, axis=1) * live[i]
        else:
            pick = idx[np.argmin(vals, axis=1)]
            E[rows, base + j, pick] = live[pick]
    return E[0] if single else E


def _knots(rig: Rig):
    """Per target with in-betweens: (k, sorted knots, term of each knot; -1 the neutral).

    The same piecewise-linear schedule expand_weights evaluates (neutral at 0, the in-betweens,
    the full target at 1); built here so the derivative never drifts from a private table.
    """
    key = "solve.knots"
    if key not in rig.cache:
        by_target: dict[int, list[tuple[float, int]]] = {}
        for j, b in enumerate(rig.inbetweens):
            by_target.setdefault(rig.index(b.target), []).append((b.weight, rig.K + j))
        table = []
        for k, items in by_target.items():
            knots = np.array([0.0, 1.0] + [w for w, _ in items])
            terms = np.array([-1, k] + [t for _, t in items])
            order = np.argsort(knots, kind="stable")
            table.append((k, knots[order], terms[order]))
        rig.cache[key] = table
    return rig.cache[key]


def _phi(G, h, W, w, l2, target, l1):
    """Objective up to the constant |x|²: −2hᵀW + WᵀGW + l2|w − w0|² + l1|w|₁, per frame."""
    out = np.einsum("ti,ti->t", W @ G, W) - 2.0 * np.einsum("ti,ti->t", h, W)
    if l2:
        out += l2 * np.sum((w if target is None else w - target) ** 2, axis=1)
    if l1:
        out += l1 * np.sum(np.abs(w), axis=1)
    return out


def solve_nonlinear(rig: Rig, frames, *, active, lo, hi, l2, target, l1, vertices, confidences,
                    dtype, nan, max_iter):
    """Projected Gauss–Newton over all frames; returns the tuple solve_weights unpacks."""
    from .weights import _check_nan, penalty

    T, K = frames.shape[0], rig.K
    n_all = K + len(rig.inbetweens) + len(rig.combinations)
    system = linear_system(rig, np.arange(n_all), vertices, confidences, dtype)
    h_all, bad = system.project(frames)
    skipped = _check_nan(bad, nan)
    ok = ~bad
    h = h_all[ok]
    G = system.G
    na = len(active)
    t_act = None if target is None else np.asarray(target)[:, active][ok]
    lo_a, hi_a = lo[active], hi[active]

    # start: the bounded linear solve over the base targets (their block of G and h)
    Gb = G[np.ix_(active, active)] + l2 * np.eye(na)
    gb = h[:, active] + (l2 * t_act if l2 and t_act is not None else 0.0)
    wa, _, _ = solve_box_qp(Gb, gb, lo_a, hi_a, l1=0.5 * l1, w0=np.linalg.solve(Gb, gb.T).T
                            if len(gb) else np.zeros((0, na)), max_iter=None)
    limit = MAX_ITER if max_iter is None else int(max_iter)
    n_ok = h.shape[0]
    W = expand_weights(rig, _embed(wa, active, K)) if n_ok else np.zeros((0, n_all))
    phi = _phi(G, h, W, wa, l2, t_act, l1)
    iterations = np.zeros(n_ok, np.int64)
    converged = np.zeros(n_ok, bool)
    todo = np.arange(n_ok)
    for _ in range(limit):
        if todo.size == 0:
            break
        iterations[todo] += 1
        w = wa[todo]
        full_t = np.zeros((todo.size, K))
        full_t[:, active] = w
        E = weights_jacobian(rig, full_t)[:, :, active]            # (t, n_all, na)
        q = h[todo] - W[todo] @ G                                   # BᵀC residual in term space
        GE = np.einsum("ab,tbk->tak", G, E)
        JtJ = np.einsum("tak,tal->tkl", E, GE)
        H = JtJ + l2 * np.eye(na)
        rhs = np.einsum("tkl,tl->tk", JtJ, w) + np.einsum("tak,ta->tk", E, q)
        if l2 and t_act is not None:
            rhs += l2 * t_act[todo]
        w_qp, _, _ = solve_box_qp(H, rhs, lo_a, hi_a, l1=0.5 * l1, w0=w, warm=False)
        step = w_qp - w
        alpha = np.ones(todo.size)
        # a frame whose subproblem keeps it in place is at a (projected) stationary point
        # (the tiny last step is taken as it is: no line search can see it through round-off)
        accepted = np.max(np.abs(step) / (1.0 + np.abs(w)), axis=1, initial=0.0) < STEP_TOL
        if accepted.any():
            sel = todo[accepted]
            wa[sel] = w_qp[accepted]
            W[sel] = expand_weights(rig, _embed(w_qp[accepted], active, K))
            phi[sel] = _phi(G, h[sel], W[sel], wa[sel], l2, None if t_act is None else t_act[sel], l1)
            converged[sel] = True
        tt = None if t_act is None else t_act[todo]
        for _h in range(HALVINGS):
            trial = w + alpha[:, None] * step
            Wt_all = expand_weights(rig, _embed(trial, active, K))
            phi_t = _phi(G, h[todo], Wt_all, trial, l2, tt, l1)
            # phi carries the constant −|x|², so its round-off is relative to |phi|: a step
            # within that noise still counts, and the step size decides convergence
            good = phi_t <= phi[todo] + ROUNDOFF * np.abs(phi[todo])
            newly = good & ~accepted
            if newly.any():
                sel = todo[newly]
                wa[sel] = trial[newly]
                W[sel] = Wt_all[newly]
                phi[sel] = phi_t[newly]
                small = np.max(np.abs(alpha[newly, None] * step[newly]) /
                               (1.0 + np.abs(trial[newly])), axis=1) < STEP_TOL
                converged[sel[small]] = True
                accepted |= newly
            if accepted.all():
                break
            alpha = np.where(accepted, alpha, 0.5 * alpha)
        converged[todo[~accepted]] = True  # no descent along the GN direction: a stationary point
        todo = todo[~converged[todo]]

    weights = np.full((T, K), np.nan)
    weights[ok] = 0.0
    weights[np.ix_(np.flatnonzero(ok), active)] = wa
    W_all = np.full((T, n_all), np.nan)
    W_all[ok] = W
    rmse, worst, wsse = system.residuals(frames, W_all, bad)
    objective = np.full(T, np.nan)
    objective[ok] = wsse[ok] + penalty(wa, l2, t_act, l1)
    it_full = np.zeros(T, np.int64)
    it_full[ok] = iterations
    conv_full = np.ones(T, bool)
    conv_full[ok] = converged
    return weights, rmse, worst, objective, it_full, conv_full, skipped, "nonlinear"


def _embed(x, active, K):
    out = np.zeros((x.shape[0], K))
    out[:, active] = x
    return out
