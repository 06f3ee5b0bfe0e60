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

from ..evaluate import combination_knots, corrective_table, expand_weights, inbetween_knots, n_terms
from ..rig import Rig
from .bounded import solve_box_qp
from .linear import check_nan, linear_system, penalty

__all__ = ["solve_nonlinear", "weights_jacobian"]

MAX_ITER = 50
# Stop when no weight moves more than this (relative to 1 + |w|).
STEP_TOL = 1e-10
# A trial may raise the objective by this fraction of |phi| (its round-off) and still count.
ROUNDOFF = 1e-15
HALVINGS = 30
# A frame within this fraction of a segment of a knot is restarted RESTART_DEPTH into the
# segment across the knot.
RESTART_WINDOW = 0.25
RESTART_DEPTH = 0.5
# Relative offset at which a kink's one-sided derivative is read.
KINK_PROBE = 1e-9


def weights_jacobian(rig: Rig, weights, direction=None) -> np.ndarray:
    """∂W/∂w of :func:`blendrig.evaluate.expand_weights`, (T, n_all, K) (or (n_all, K)).

    In-betweens are piecewise linear (the segment is the one expand_weights picks); a product
    combination's derivative is the product of the other members, a min combination's is 1 on
    the smallest member. Muted targets have zero columns.

    ``direction`` (same shape as ``weights``), when given, picks the one-sided derivative at a
    kink (a knot, or tied members of a min): the side the weights are moving to.
    """
    w = np.asarray(weights, dtype=np.float64)
    single = w.ndim == 1
    w = np.atleast_2d(w)
    T, K = w.shape
    live = (~rig.muted).astype(np.float64)
    w = w * live
    # where the segment / argmin is read: a hair along the direction of travel
    probe = w if direction is None else w + KINK_PROBE * (1.0 + np.abs(w)) * np.sign(
        np.atleast_2d(direction))
    n_all = n_terms(rig)
    E = np.zeros((T, n_all, K))
    E[:, np.arange(K), np.arange(K)] = live
    rows = np.arange(T)
    for k, knots, terms in inbetween_knots(rig):
        E[:, k, k] = 0.0
        if not live[k]:
            continue
        seg = np.clip(np.searchsorted(knots, probe[:, k], side="right"), 1, len(knots) - 1)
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
            pick = idx[np.argmin(probe[:, idx], axis=1)]
            E[rows, base + j, pick] = live[pick]
    if combination_knots(rig) or rig.correctives:
        _extra_jacobian(rig, w, probe, live, E)
    return E[0] if single else E


def _extra_jacobian(rig: Rig, w, probe, live, E) -> None:
    """The rows of a combination's own in-betweens (the chain rule through its driving value s:
    the hat functions' slopes in s times ∂s/∂w, the combination's row as computed above) and of
    the pose correctives (:func:`blendrig.rbf.rbf_gradient` on the driver columns)."""
    rows = np.arange(w.shape[0])
    base = rig.K + len(rig.inbetweens)
    table = dict((j, (kn, t)) for j, kn, t in combination_knots(rig))
    for j, c in enumerate(rig.combinations):
        if j not in table:
            continue
        knots, terms = table[j]
        idx = np.array([rig.index(m) for m in c.members])
        ds = E[:, base + j, :].copy()  # ∂s/∂w
        s = np.prod(w[:, idx], axis=1) if c.method == "product" else np.min(w[:, idx], axis=1)
        sp = np.prod(probe[:, idx], axis=1) if c.method == "product" else np.min(probe[:, idx], axis=1)
        seg = np.clip(np.searchsorted(knots, np.where(np.isfinite(sp), sp, s), side="right"), 1, len(knots) - 1)
        inv = 1.0 / (knots[seg] - knots[seg - 1])
        E[:, base + j, :] = 0.0
        for side, coef in ((seg - 1, -inv), (seg, inv)):
            term = terms[side]
            ok = term >= 0
            E[rows[ok], term[ok], :] += coef[ok, None] * ds[ok]
    if rig.correctives:
        from ..rbf import rbf_gradient

        for start, idx, poses, kern, width, affine, card, _ in corrective_table(rig):
            g = np.einsum("tsd,sn->tnd", rbf_gradient(w[:, idx], poses, kern, width, affine), card)
            E[:, start:start + card.shape[1], idx] = g * live[idx][None, None, :]


def _kink_alpha(rig: Rig, w, step) -> np.ndarray:
    """Per frame, the first step length in (0, 1) at which ``w + α step`` crosses a kink of
    the derived weights (an interior knot of an in-between schedule, or a tie of a min
    combination); 1 when there is none. Up to there the Gauss-Newton model of the in-betweens is
    exact, so a descent direction always descends that far."""
    alpha = np.ones(w.shape[0])

    def take(a):
        a = np.where(np.isfinite(a) & (a > 1e-12) & (a < 1.0), a, 1.0)
        np.minimum(alpha, a, out=alpha)

    with np.errstate(divide="ignore", invalid="ignore"):
        for k, knots, _ in inbetween_knots(rig):
            for knot in knots[1:-1]:
                take((knot - w[:, k]) / step[:, k])
        for c in rig.combinations:
            if c.method == "min":
                idx = [rig.index(m) for m in c.members]
                for a_ in range(len(idx)):
                    for b_ in range(a_ + 1, len(idx)):
                        i, j = idx[a_], idx[b_]
                        take((w[:, j] - w[:, i]) / (step[:, i] - step[:, j]))
    return alpha


def _phi(G, h, W, w, l2, target, l1):
    """Objective up to the constant |x|²: −2hᵀW + WᵀGW + l2|w − w0|² + l1|w|₁, per frame."""
    out = np.einsum("ti,ti->t", W @ G, W) - 2.0 * np.einsum("ti,ti->t", h, W)
    if l2:
        out += l2 * np.sum((w if target is None else w - target) ** 2, axis=1)
    if l1:
        out += l1 * np.sum(np.abs(w), axis=1)
    return out


def _gauss_newton(rig, G, h, wa, active, lo_a, hi_a, l2, t_act, l1, limit):
    """Projected Gauss-Newton from ``wa`` (n, na) for the frames of ``h``; returns
    (weights, derived weights W, phi, iterations, converged)."""
    K, na = rig.K, len(active)
    n_all = G.shape[0]
    wa = np.array(wa)
    n_ok = h.shape[0]
    W = expand_weights(rig, _embed(wa, active, K)) if n_ok else np.zeros((0, n_all))
    phi = _phi(G, h, W, wa, l2, t_act, l1)
    iterations = np.zeros(n_ok, np.int64)
    converged = np.zeros(n_ok, bool)
    stalled = np.zeros(n_ok, bool)
    todo = np.arange(n_ok)
    heading = np.zeros((n_ok, na))  # sign of each frame's last step: the side of a kink it is on
    for _ in range(limit):
        if todo.size == 0:
            break
        iterations[todo] += 1
        w = wa[todo]
        full_t = np.zeros((todo.size, K))
        full_t[:, active] = w
        E = weights_jacobian(rig, full_t, _embed(heading[todo], active, K))[:, :, active]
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
        kink = _kink_alpha(rig, _embed(w, active, K), _embed(step, active, K))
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
                heading[sel] = np.sign(step[newly])
                small = np.max(np.abs(alpha[newly, None] * step[newly]) /
                               (1.0 + np.abs(trial[newly])), axis=1) < STEP_TOL
                converged[sel[small]] = True
                accepted |= newly
            if accepted.all():
                break
            # a failed full step first retreats to the nearest kink, then halves
            alpha = np.where(accepted, alpha, np.where((alpha == 1.0) & (kink < 1.0), kink, 0.5 * alpha))
        # no step along the Gauss-Newton direction lowered the objective: the line search
        # failed, so the frame stops where it is, not known to be at an optimum
        stalled[todo[~accepted]] = True
        todo = todo[~(converged[todo] | stalled[todo])]

    return wa, W, phi, iterations, converged


def solve_nonlinear(rig: Rig, frames, *, active, lo, hi, l2, target, l1, vertices, confidences,
                    dtype, nan, max_iter):
    """Projected Gauss–Newton over all frames; returns the tuple solve_weights unpacks."""
    T, K = frames.shape[0], rig.K
    n_all = n_terms(rig)
    system = linear_system(rig, np.arange(n_all), vertices, confidences, dtype)
    system.warn_rank(l2)
    h_all, bad = system.project(frames)
    skipped = check_nan(bad, nan)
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
    wa, W, phi, iterations, converged = _gauss_newton(rig, G, h, wa, active, lo_a, hi_a, l2,
                                                      t_act, l1, limit)
    # The objective is only piecewise smooth along an in-between schedule and can hold a
    # local minimum on each side of a knot: a frame that settled near a knot is restarted
    # inside the segment across it, and keeps whichever end is lower.
    pos = {int(k): i for i, k in enumerate(active)}
    for k, knots, _ in inbetween_knots(rig):
        if k not in pos:
            continue
        ka = pos[k]
        x = wa[:, ka]
        inner = knots[1:-1]
        if inner.size == 0 or x.size == 0:
            continue
        near = np.argmin(np.abs(x[:, None] - inner[None]), axis=1)
        kappa = inner[near]
        left, right = knots[near], knots[near + 2]  # the knots on either side of kappa
        width = np.where(x >= kappa, right - kappa, kappa - left)
        close = np.abs(x - kappa) < RESTART_WINDOW * width
        if not close.any():
            continue
        sel = np.flatnonzero(close)
        start = wa[sel].copy()
        across = np.where(x[sel] >= kappa[sel], kappa[sel] - RESTART_DEPTH * (kappa[sel] - left[sel]),
                          kappa[sel] + RESTART_DEPTH * (right[sel] - kappa[sel]))
        start[:, ka] = np.clip(across, lo_a[ka], hi_a[ka])
        tt = None if t_act is None else t_act[sel]
        w2, W2, phi2, it2, conv2 = _gauss_newton(rig, G, h[sel], start, active, lo_a, hi_a, l2,
                                                 tt, l1, limit)
        better = phi2 < phi[sel]
        b = sel[better]
        wa[b], W[b], phi[b], converged[b] = w2[better], W2[better], phi2[better], conv2[better]
        iterations[sel] += it2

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
