"""The per-frame model of :mod:`blendrig.solve.landmarks` (private): the closed-form starting
pose, and the bounded Levenberg–Marquardt loop whose every step is an exact box-constrained QP
(compiled in :mod:`._lmfit_kernel`: projection, its Jacobian in the weights and an axis-angle
pose increment).

Cameras are :class:`blendrig.camera.Intrinsics` (perspective) or None (weak perspective).
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError


class _Model:
    """One frame's landmark model: the neutral b0 (L, 3) and deltas D (L, 3, K) of the observed
    points and the camera (Intrinsics, or None for weak perspective)."""

    def __init__(self, b0, D, cam):
        self.b0, self.D, self.cam = b0, D, cam
        self.K = D.shape[2]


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
    """Levenberg–Marquardt on one frame from (w, R, t, s); every step is the exact
    box-constrained QP of the damped linearization (compiled: :mod:`._lmfit_kernel`).
    Returns (w, R, t, s, iterations, converged, residuals (2L,))."""
    from ._lmfit_kernel import BEHIND, lm_frame

    cam = model.cam
    camv = np.zeros(4) if cam is None else np.array([cam.fx, cam.fy, cam.cx, cam.cy], np.float64)
    w = np.array(w, np.float64)
    R = np.array(R, np.float64)
    t = np.array(t, np.float64)
    r = np.empty(2 * model.b0.shape[0])
    status, s, it, converged = lm_frame(
        np.ascontiguousarray(model.b0, np.float64), np.ascontiguousarray(model.D, np.float64),
        np.ascontiguousarray(pts, np.float64), w, R, t, float(s),
        np.ascontiguousarray(lo, np.float64), np.ascontiguousarray(hi, np.float64), float(l2),
        np.ascontiguousarray(prior, np.float64), int(max_iter), float(tol), camv, r)
    if status == BEHIND:
        raise BlendrigError("the starting pose puts landmarks behind the camera; give init with a "
                            "translation in front of it (positive z)")
    return w, R, t, s, int(it), bool(converged), r
