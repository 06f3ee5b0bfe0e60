"""The per-frame model of :mod:`blendrig.solve.landmarks` (private): landmark projection, its
Jacobian in the weights and an axis-angle pose increment, the closed-form starting pose, and
the bounded Levenberg–Marquardt loop whose every step is an exact box-constrained QP.

Cameras are :class:`blendrig.camera.Intrinsics` (perspective) or None (weak perspective);
rotation increments go through :func:`blendrig.transform.rotation_from_vector`.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError
from ..transform import rotation_from_vector, skew
from .bounded import solve_box_qp


class _Model:
    """Residuals and Jacobians of one frame's landmarks; θ = [w (K), pose (6)]."""

    def __init__(self, b0, D, cam):
        self.b0, self.D, self.cam = b0, D, cam  # (L, 3), (L, 3, K), Intrinsics or None
        self.K = D.shape[2]

    def project(self, w, R, t, s):
        Y = (self.b0 + self.D @ w) @ R.T
        if self.cam is None:
            return s * Y[:, :2] + t[:2], Y
        return self.cam._project(Y + t), Y

    def jacobian(self, w, R, t, s, Y):
        L, K = self.b0.shape[0], self.K
        RD = np.einsum("ij,ljk->lik", R, self.D)  # (L, 3, K)
        Sk = -skew(Y)  # d(exp([δ]×) Y)/dδ at δ = 0
        if self.cam is None:
            J = np.empty((L, 2, K + 6))
            J[:, :, :K] = s * RD[:, :2]
            J[:, :, K:K + 3] = s * Sk[:, :2]
            J[:, :, K + 3] = s * Y[:, :2]  # d/d log s
            J[:, :, K + 4:] = np.eye(2)
            return J.reshape(2 * L, K + 6)
        Jp = self.cam._jacobian(Y + t)
        M = np.concatenate([RD, Sk, np.broadcast_to(np.eye(3), (L, 3, 3))], axis=2)
        return np.matmul(Jp, M).reshape(2 * L, K + 6)

    def step(self, w, R, t, s, dx):
        K = self.K
        w2 = w + dx[:K]
        R2 = rotation_from_vector(dx[K:K + 3]) @ R
        if self.cam is None:
            s2 = s * np.exp(dx[K + 3])
            t2 = t + np.array([dx[K + 4], dx[K + 5], 0.0])
            return w2, R2, t2, s2
        return w2, R2, t + dx[K + 3:K + 6], s


def _initial_pose(model: _Model, w, pts, cam):
    """Closed-form scaled-orthographic pose of the model landmarks at weights w."""
    X = model.b0 + model.D @ w
    q = pts if cam is None else cam.normalized(pts)
    Xm, qm = X.mean(axis=0), q.mean(axis=0)
    Xc, qc = X - Xm, q - qm
    M = np.linalg.lstsq(Xc, qc, rcond=None)[0].T  # (2, 3): q ≈ M X + c
    n1, n2 = np.linalg.norm(M[0]), np.linalg.norm(M[1])
    if n1 == 0 or n2 == 0:
        raise BlendrigError("the landmarks are degenerate (all at one point); cannot estimate a pose")
    r1, r2 = M[0] / n1, M[1] / n2
    A = np.stack([r1, r2, np.cross(r1, r2)])
    U, _, Vt = np.linalg.svd(A)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    s = 0.5 * (n1 + n2)
    RXm = R @ Xm
    if cam is None:
        return R, np.array([qm[0] - s * RXm[0], qm[1] - s * RXm[1], 0.0]), s
    tz = 1.0 / s  # q ≈ P_xy / P_z and s ≈ 1 / z̄
    centre = np.array([qm[0] * tz, qm[1] * tz, tz])
    return R, centre - RXm, 1.0


def _fit_frame(model, pts, w, R, t, s, lo, hi, l2, prior, max_iter, tol):
    K = model.K
    n = K + 6

    def cost_of(w_, R_, t_, s_):
        proj, Y = model.project(w_, R_, t_, s_)
        if model.cam is not None and np.any(Y[:, 2] + t_[2] <= 0):
            return np.inf, None, None
        r = (proj - pts).reshape(-1)
        return float(r @ r + l2 * np.sum((w_ - prior) ** 2)), r, Y

    cost, r, Y = cost_of(w, R, t, s)
    if not np.isfinite(cost):
        raise BlendrigError("the starting pose puts landmarks behind the camera; give init with a "
                            "translation in front of it (positive z)")
    mu = 1e-3
    lo_d = np.full(n, -np.inf)
    hi_d = np.full(n, np.inf)
    Ew = np.zeros(n)
    Ew[:K] = l2
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        J = model.jacobian(w, R, t, s, Y)
        JtJ = J.T @ J
        grad = J.T @ r
        grad[:K] += l2 * (w - prior)
        diag = np.diag(JtJ).copy() + Ew
        diag = np.maximum(diag, 1e-9 * max(diag.max(), 1e-300))
        lo_d[:K], hi_d[:K] = lo - w, hi - w
        improved = False
        for _ in range(12):
            G = JtJ + np.diag(Ew + mu * diag)
            dx = solve_box_qp(G, -grad[None], lo_d, hi_d, w0=np.zeros((1, n)), warm=False)[0][0]
            cand = model.step(w, R, t, s, dx)
            cost2, r2, Y2 = cost_of(*cand)
            if cost2 < cost:
                improved = True
                break
            mu *= 4.0
        if not improved:
            converged = True  # no descent direction left at this damping: a (local) optimum
            break
        drop = cost - cost2
        w, R, t, s = cand
        w = np.clip(w, lo, hi)
        cost, r, Y = cost2, r2, Y2
        mu = max(mu / 3.0, 1e-12)
        if drop <= tol * max(cost, 1e-12) or np.max(np.abs(dx)) < 1e-12:
            converged = True
            break
    return w, R, t, s, it, converged, r
