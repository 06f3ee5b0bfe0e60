"""Weights for hybrid rigs (paper 001 §3.4): blendshapes plus joints a target drives, skinned.

The face is ``f(w) = LBS(b0 + B W(w), θ(w))`` (:mod:`blendrig.skinning`): no longer a linear
function of the derived weights, so the fit leaves the term space of
:mod:`blendrig.solve.nonlinear` and runs on the observed vertices. Projected Gauss–Newton: at
the iterate w the model ``f(w') ≈ f(w) + J (w' − w)``, with ``J = ∂f/∂w`` the skinning's linear
part applied to ``B ∂W/∂w`` (:func:`blendrig.solve.nonlinear.weights_jacobian`) plus each driven
joint's turn (:func:`blendrig.skinning.skin_jacobian`), makes the subproblem the convex box QP

    minimize ½ w'ᵀ (JᵀCJ + l2 I) w' − (JᵀCJ w + JᵀC r + l2 w0)ᵀ w' + (l1/2)|w'|₁,  lo ≤ w' ≤ hi,

solved exactly (:func:`blendrig.solve.bounded.solve_box_qp`); a backtracking line search on the
true objective keeps each step a descent. The start is the bounded linear solve of the
blendshapes alone (the skin ignored).
"""

from __future__ import annotations

import numpy as np

from ..evaluate import basis, expand_weights
from ..rig import Rig
from ..skinning import skin_jacobian
from .bounded import solve_box_qp
from .linear import check_nan, linear_system, penalty
from .nonlinear import weights_jacobian

__all__ = ["solve_skinned", "skinned_faces"]

MAX_ITER = 50
STEP_TOL = 1e-10
ROUNDOFF = 1e-15
HALVINGS = 30
# bytes of the per-chunk Jacobian (frames × 3L × K float64)
CHUNK_BYTES = 64 << 20


def skinned_faces(rig: Rig, w: np.ndarray, verts) -> np.ndarray:
    """The posed faces (T, L, 3) of slider weights (T, K) at vertices ``verts`` (L,)."""
    from ..skinning import apply_skin, joint_angles, joint_motions

    B = basis(rig).reshape(-1, rig.V, 3)[:, verts]
    q = _blend(B, expand_weights(rig, w))
    R, t = joint_motions(rig.skin, joint_angles(rig.skin, rig.names, rig.muted, w))
    return apply_skin(rig.skin, q, R, t, vertex_ids=verts)


def _blend(B, W):
    """b0 + W B over the vertices of ``B`` (1 + n_all, n, 3): (T, n, 3), one BLAS product."""
    n = B.shape[1]
    return (B[0].reshape(-1)[None] + W @ B[1:].reshape(len(B) - 1, -1)).reshape(len(W), n, 3)


class _Split:
    """The observed vertices in two sets: those the skin moves (fitted on the vertices) and
    those it never moves, which are linear in the derived weights and live in term space as
    in :mod:`blendrig.solve.nonlinear` (``G = BᵀCB``, ``h = BᵀC(x − b0)``), so an iteration
    costs the skinned vertices only."""

    def __init__(self, rig, X, verts, conf):
        moving = rig.skin.weights[verts].any(axis=1)
        B = basis(rig).reshape(-1, rig.V, 3)
        n_all = B.shape[0] - 1
        self.ids = verts[moving]                                   # rig vertex ids that move
        self.Bm = B[:, self.ids]                                   # (1 + n_all, m, 3)
        self.Xm = X[:, moving]
        self.cm = np.repeat(conf[moving], 3)
        still = verts[~moving]
        Bs = B[1:, still].reshape(n_all, -1)                       # (n_all, 3s)
        cs = np.repeat(conf[~moving], 3)
        R0 = (X[:, ~moving] - B[0, still][None]).reshape(len(X), -1)   # x − b0 on the still ones
        self.G = (Bs * cs) @ Bs.T
        self.h = (R0 * cs) @ Bs.T
        self.c0 = (R0 * R0) @ cs


def _fit(rig, sp, rows, wa, active, lo_a, hi_a, l2, t_act, l1, limit, ridge=0.0):
    """Projected Gauss–Newton for the frames ``rows`` of the split ``sp`` from ``wa`` (n, na)."""
    K, na = rig.K, len(active)
    n = len(rows)
    full = lambda a: _embed(a, active, K)  # noqa: E731
    phi = _objective(rig, sp, rows, full(wa), active, l2, t_act, l1)
    iterations = np.zeros(n, np.int64)
    converged = np.zeros(n, bool)
    stalled = np.zeros(n, bool)
    heading = np.zeros((n, na))
    todo = np.arange(n)
    Bm = sp.Bm[1:].reshape(len(sp.Bm) - 1, -1)                     # (n_all, 3m)
    m = sp.ids.size
    for _ in range(limit):
        if todo.size == 0:
            break
        iterations[todo] += 1
        w = wa[todo]
        wf = full(w)
        fr = rows[todo]
        E = weights_jacobian(rig, wf, full(heading[todo]))[:, :, active]      # (t, n_all, na)
        W = expand_weights(rig, wf)
        # the still vertices, in term space: JᵀCJ = EᵀGE, JᵀCr = Eᵀ(h − GW)
        GE = np.matmul(sp.G[None], E)
        JtJ = np.matmul(E.transpose(0, 2, 1), GE)
        g = np.einsum("tak,ta->tk", E, sp.h[fr] - W @ sp.G)
        if m:  # the skinned vertices, on the vertices
            q = _blend(sp.Bm, W)
            dq = np.zeros((len(todo), m, 3, K))
            # B ∂W/∂w for every frame as one product (batched matmul over views is slow)
            dq[..., active] = (E.transpose(0, 2, 1).reshape(-1, E.shape[1]) @ Bm).reshape(
                len(todo), na, m, 3).transpose(0, 2, 3, 1)
            fcur, Jf = skin_jacobian(rig.skin, rig.names, rig.muted, wf, q, dq, vertex_ids=sp.ids)
            J = Jf[..., active].reshape(len(todo), -1, na)                    # (t, 3m, na)
            CJ = J * sp.cm[None, :, None]
            JtJ = JtJ + np.stack([c.T @ j for c, j in zip(CJ, J)])   # one BLAS product per frame
            g = g + np.einsum("tik,ti->tk", CJ, (sp.Xm[fr] - fcur).reshape(len(todo), -1))
        # the linear start's repair of a rank-deficient rig (a target that moves nothing)
        H = JtJ + (l2 + ridge) * np.eye(na)
        rhs = np.einsum("tkl,tl->tk", JtJ, w) + ridge * w + g
        tt = None if t_act is None else t_act[todo]
        if l2 and tt is not None:
            rhs += l2 * tt
        w_qp, _, _ = solve_box_qp(H, rhs, lo_a, hi_a, l1=0.5 * l1, w0=np.clip(w, lo_a, hi_a), warm=False)
        step = w_qp - w
        alpha = np.ones(len(todo))
        accepted = np.max(np.abs(step) / (1.0 + np.abs(w)), axis=1, initial=0.0) < STEP_TOL
        if accepted.any():
            sel = todo[accepted]
            wa[sel] = w_qp[accepted]
            converged[sel] = True
        for _h in range(HALVINGS):
            trial = w + alpha[:, None] * step
            phi_t = _objective(rig, sp, fr, full(trial), active, l2, tt, l1)
            good = (phi_t <= phi[todo] + ROUNDOFF * np.abs(phi[todo])) & ~accepted
            if good.any():
                sel = todo[good]
                wa[sel] = trial[good]
                phi[sel] = phi_t[good]
                heading[sel] = np.sign(step[good])
                small = np.max(np.abs(alpha[good, None] * step[good]) / (1.0 + np.abs(trial[good])), axis=1) < STEP_TOL
                converged[sel[small]] = True
                accepted |= good
            if accepted.all():
                break
            alpha = np.where(accepted, alpha, 0.5 * alpha)
        stalled[todo[~accepted]] = True
        todo = todo[~(converged[todo] | stalled[todo])]
    return wa, iterations, converged


def _objective(rig, sp, rows, w, active, l2, target, l1):
    """Σ c|x − f(w)|² + the penalties, per frame (w: (t, K) slider weights of frames ``rows``)."""
    from ..skinning import apply_skin, joint_angles, joint_motions

    W = expand_weights(rig, w)
    out = sp.c0[rows] - 2.0 * np.einsum("ti,ti->t", sp.h[rows], W) + np.einsum("ti,ti->t", W @ sp.G, W)
    if sp.ids.size:
        R, t = joint_motions(rig.skin, joint_angles(rig.skin, rig.names, rig.muted, w))
        f = apply_skin(rig.skin, _blend(sp.Bm, W), R, t, vertex_ids=sp.ids)
        d = (sp.Xm[rows] - f).reshape(len(rows), -1)
        out = out + (d * d) @ sp.cm
    return out + penalty(w[:, active], l2, target, l1)


def solve_skinned(rig: Rig, frames, *, active, lo, hi, l2, target, l1, vertices, confidences,
                  dtype, nan, max_iter):
    """Projected Gauss–Newton through the skin over all frames; returns the tuple
    :func:`blendrig.solve.weights.solve_weights` unpacks."""
    from ..threads import one_blas_thread

    # many small and skinny products: threaded OpenBLAS ran them up to 30x slower on the shared
    # 2-core machine (blendrig.threads)
    with one_blas_thread():
        return _solve(rig, frames, active, lo, hi, l2, target, l1, vertices, confidences, dtype, nan, max_iter)


def _solve(rig, frames, active, lo, hi, l2, target, l1, vertices, confidences, dtype, nan, max_iter):
    T, K = frames.shape[0], rig.K
    verts = np.arange(rig.V) if vertices is None else np.asarray(vertices)
    L = len(verts)
    X = np.asarray(frames if frames.shape[1] == L else frames[:, verts], dtype=np.float64)
    bad = ~np.isfinite(X.reshape(T, -1)).all(axis=1)
    skipped = check_nan(bad, nan)
    ok = np.flatnonzero(~bad)
    conf = np.ones(L) if confidences is None else np.asarray(confidences, np.float64)
    na = len(active)
    t_act = None if target is None else np.asarray(target)[:, active]
    lo_a, hi_a = lo[active], hi[active]
    # start: the bounded linear solve of the blendshapes alone (the skin ignored)
    system = linear_system(rig, active, vertices, confidences, dtype)
    system.warn_rank(l2)
    h, _ = system.project(frames[ok])
    Gb = system.G + l2 * np.eye(na)
    gb = h + (l2 * t_act[ok] if l2 and t_act is not None else 0.0)
    w0 = np.zeros((len(ok), na))
    if len(ok):
        w0, _, _ = solve_box_qp(Gb, gb, lo_a, hi_a, l1=0.5 * l1, w0=np.linalg.solve(Gb, gb.T).T)
    limit = MAX_ITER if max_iter is None else int(max_iter)
    iterations = np.zeros(T, np.int64)
    conv = np.ones(T, bool)
    wa = np.array(w0)
    if len(ok):
        sp = _Split(rig, X[ok], verts, conf)
        per = max(1, CHUNK_BYTES // max(1, 8 * 3 * max(1, sp.ids.size) * K * 3))
        for a in range(0, len(ok), per):
            rows = np.arange(a, min(len(ok), a + per))
            tt = None if t_act is None else t_act[ok][rows]
            wa[rows], it, cv = _fit(rig, sp, rows, wa[rows], active, lo_a, hi_a, l2, tt, l1, limit,
                                    system.ridge)
            iterations[ok[rows]], conv[ok[rows]] = it, cv
    weights = np.full((T, K), np.nan)
    weights[ok] = 0.0
    weights[np.ix_(ok, active)] = wa
    rmse, worst, objective = (np.full(T, np.nan) for _ in range(3))
    if len(ok):
        d2 = np.sum((X[ok] - skinned_faces(rig, weights[ok], verts)) ** 2, axis=2)
        rmse[ok] = np.sqrt(d2.sum(axis=1) / L)
        worst[ok] = np.sqrt(d2.max(axis=1))
        objective[ok] = d2 @ conf + penalty(wa, l2, None if t_act is None else t_act[ok], l1)
    return weights, rmse, worst, objective, iterations, conv, skipped, "nonlinear"


def _embed(x, active, K):
    out = np.zeros((x.shape[0], K))
    out[:, active] = x
    return out
