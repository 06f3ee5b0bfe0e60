"""Local-model reconstruction from 2D feature points seen by a calibrated camera (paper 003 §6.1).

Every patch i has its own weights α_i (N) and pose [R_i | T_i]; its vertices in camera space are
``y_i(v) = R_i (U(v) + G_v α_i) + T_i`` (G_v the (3, N) deltas of vertex v). The energy (paper
003 eqs. 2–4, lost from the stored text) is

    E   = E_M + E_O + E_R
    E_M = λ_M Σ_i Σ_{l : v_l ∈ i} ‖π(K y_i(v_l)) − p_l‖²            (pixels², every patch that
                                                                    holds the point's vertex)
    E_O = λ_O Σ_{i~j} Σ_{v ∈ i∩j} ‖y_i(v) − y_j(v)‖²               (mesh units², neighbours
                                                                    agree on shared vertices)
    E_R = λ_R Σ_i ‖α_i‖²                                            (toward the neutral)

with π(u) = (u_x / u_z, u_y / u_z), K the 3×3 intrinsics, λ_M = 1 and λ_O = 7 (the paper's
values). It is minimized by Levenberg–Marquardt over all patches at once (a sparse Jacobian,
rotations updated multiplicatively ``R ← exp([δω]×) R``), starting from the neutral under one
rigid pose found first from all points.

Well-posed and ill-posed inputs. With a few hundred tracked vertices spread over the face
every patch sees points and the fit recovers the mesh closely. With only the 68 landmarks most
patches see no point at all: their α and pose are then fixed only by the overlap term, which
carries information from the patches that do see points, and by E_R, which keeps them near the
neutral. The result is regularized — better than the neutral, far from exact — and λ_R decides
how far an unseen patch may move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..validate import as_array
from ..errors import BlendrigError, ShapeError

__all__ = ["PointsFit", "fit_points", "project"]


@dataclass(frozen=True, eq=False)
class PointsFit:
    """Result of :func:`fit_points`.

    mesh : (V, 3)       fused face in camera space
    alpha : (P, N)      patch weights
    rotations : (P, 3, 3), translations : (P, 3)   patch poses (model -> camera)
    rmse_px : float     RMS reprojection error of the feature points on the fused face
    cost : float        final E
    iterations : int
    """

    mesh: np.ndarray
    alpha: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    rmse_px: float
    cost: float
    iterations: int


def project(points3d, camera) -> np.ndarray:
    """Pinhole projection π(K y) of (…, 3) camera-space points; returns (…, 2) pixels."""
    u = np.asarray(points3d, dtype=np.float64) @ np.asarray(camera, dtype=np.float64).T
    return u[..., :2] / u[..., 2:3]


def _skew(a: np.ndarray) -> np.ndarray:
    z = np.zeros(a.shape[:-1])
    return np.stack([np.stack([z, -a[..., 2], a[..., 1]], -1),
                     np.stack([a[..., 2], z, -a[..., 0]], -1),
                     np.stack([-a[..., 1], a[..., 0], z], -1)], -2)


def _exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices (…, 3, 3) of rotation vectors (…, 3)."""
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = _skew(w)
    small = th < 1e-12
    s = np.where(small, 1.0, np.sin(th) / np.where(small, 1.0, th))
    c = np.where(small, 0.5, (1 - np.cos(th)) / np.where(small, 1.0, th * th))
    return np.eye(3) + s * K + c * (K @ K)


def _dproj(u: np.ndarray, Kc: np.ndarray) -> np.ndarray:
    """d π(K y) / d y (…, 2, 3) given u = K y (…, 3)."""
    z = u[..., 2]
    J = np.zeros(u.shape[:-1] + (2, 3))
    J[..., 0, 0] = J[..., 1, 1] = 1.0 / z
    J[..., 0, 2] = -u[..., 0] / z**2
    J[..., 1, 2] = -u[..., 1] / z**2
    return J @ Kc


def fit_points(model, points, vertex_ids, camera, *, lambda_m: float = 1.0, lambda_o: float = 7.0,
               lambda_r: float = 1.0, initial_pose=None, max_iter: int = 50,
               tol: float = 1e-9) -> PointsFit:
    """Fit the local model's α_i and [R_i | T_i] to 2D feature points (see the module docstring).

    Parameters
    ----------
    model : LocalModel
    points : (L, 2) array          observed pixels p_l
    vertex_ids : (L,) int          the model vertex of each point
    camera : (3, 3) array          intrinsics K (calibrated; OpenCV convention, +z forward)
    lambda_m, lambda_o, lambda_r : float   weights of E_M, E_O (paper: 1 and 7) and E_R
    initial_pose : (R (3, 3), t (3,)), optional   model -> camera start (default: found from
                                   the points with the face looking at the camera)
    max_iter : int                 Levenberg–Marquardt iterations at most
    tol : float                    stop when E falls by less than this fraction

    Returns
    -------
    PointsFit
    """
    p = model.patches
    V, N, P = p.V, model.N, p.P
    pts = as_array(points, "points", (None, 2))
    L = pts.shape[0]
    ids = np.asarray(vertex_ids)
    if ids.shape != (L,) or ids.dtype.kind not in "iu":
        raise ShapeError(f"vertex_ids must be an ({L},) integer array (one per point); got "
                         f"{ids.shape} of {ids.dtype}")
    if L < 4:
        raise BlendrigError(f"fit_points needs at least 4 points; got {L}")
    if ids.min() < 0 or ids.max() >= V:
        raise BlendrigError(f"vertex_ids must lie in 0..{V - 1}")
    Kc = as_array(camera, "camera", (3, 3))
    if min(lambda_m, lambda_o, lambda_r) < 0:
        raise BlendrigError("lambda_m, lambda_o and lambda_r must be >= 0")
    U = model.neutral
    G = model.deltas.transpose(1, 2, 0)              # (V, 3, N)
    R0, t0 = _initial_pose(U[ids], pts, Kc) if initial_pose is None else (
        as_array(initial_pose[0], "initial_pose[0]", (3, 3)), as_array(initial_pose[1], "initial_pose[1]", (3,)))
    R0, t0 = _pnp(U[ids], pts, Kc, R0, t0)
    # residual layout: points (l, i) for every patch i holding v_l; overlaps (pair, v)
    pid = np.repeat(np.arange(P), p.sizes)
    M = sp.csr_matrix((np.arange(1, p.index.size + 1), (p.index, pid)), shape=(V, P))
    Mp = M[ids].tocoo()
    obs_l, obs_i = Mp.row, Mp.col                    # (point, patch) incidences
    ov_i = np.concatenate([np.full(s.size, i) for (i, _), s in zip(p.pairs, p.shared)]) if len(p.pairs) else np.zeros(0, int)
    ov_j = np.concatenate([np.full(s.size, j) for (_, j), s in zip(p.pairs, p.shared)]) if len(p.pairs) else np.zeros(0, int)
    ov_v = np.concatenate(p.shared) if len(p.pairs) else np.zeros(0, int)
    sm, so, sr = np.sqrt(lambda_m), np.sqrt(lambda_o), np.sqrt(lambda_r)
    nb = N + 6

    alpha = np.zeros((P, N))
    Rs = np.broadcast_to(R0, (P, 3, 3)).copy()
    Ts = np.broadcast_to(t0, (P, 3)).copy()

    def posed(i_arr, v_arr, A, Rr, Tt):
        x = U[v_arr] + np.einsum("kcn,kn->kc", G[v_arr], A[i_arr])
        Rx = np.einsum("kab,kb->ka", Rr[i_arr], x)
        return x, Rx, Rx + Tt[i_arr]

    def residuals(A, Rr, Tt):
        _, _, yo = posed(obs_i, ids[obs_l], A, Rr, Tt)
        r1 = sm * (project(yo, Kc) - pts[obs_l]).ravel()
        _, _, yi = posed(ov_i, ov_v, A, Rr, Tt)
        _, _, yj = posed(ov_j, ov_v, A, Rr, Tt)
        r2 = so * (yi - yj).ravel()
        return np.concatenate([r1, r2, sr * A.ravel()])

    def jacobian(A, Rr, Tt):
        rows, cols, vals = [], [], []

        def block(row0, i_arr, v_arr, D, sign):
            # D (k, m, 3): d residual / d y; y's own Jacobian [R G | −[R x]× | I]
            x, Rx, _ = posed(i_arr, v_arr, A, Rr, Tt)
            Jy = np.concatenate([np.einsum("kab,kbn->kan", Rr[i_arr], G[v_arr]), -_skew(Rx),
                                 np.broadcast_to(np.eye(3), (len(i_arr), 3, 3))], axis=2)
            Jb = sign * (D @ Jy)                     # (k, m, nb)
            k, m = Jb.shape[:2]
            r = row0 + np.arange(k)[:, None, None] * m + np.arange(m)[None, :, None]
            c = i_arr[:, None, None] * nb + np.arange(nb)[None, None, :]
            r, c = np.broadcast_arrays(r, c)
            rows.append(r.ravel()); cols.append(c.ravel()); vals.append(Jb.ravel())

        _, _, yo = posed(obs_i, ids[obs_l], A, Rr, Tt)
        block(0, obs_i, ids[obs_l], sm * _dproj(yo @ Kc.T, Kc), 1.0)
        n1 = 2 * len(obs_i)
        eye = np.broadcast_to(so * np.eye(3), (len(ov_v), 3, 3))
        block(n1, ov_i, ov_v, eye, 1.0)
        block(n1, ov_j, ov_v, eye, -1.0)
        n2 = n1 + 3 * len(ov_v)
        ra = n2 + np.arange(P * N)
        ca = (np.arange(P)[:, None] * nb + np.arange(N)[None, :]).ravel()
        rows.append(ra); cols.append(ca); vals.append(np.full(P * N, sr))
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(n2 + P * N, P * nb))

    r = residuals(alpha, Rs, Ts)
    cost = float(r @ r)
    mu = 1e-3
    it = 0
    for it in range(1, max_iter + 1):
        J = jacobian(alpha, Rs, Ts)
        JtJ = (J.T @ J).tocsc()
        g = J.T @ r
        d = JtJ.diagonal()
        improved = False
        for _ in range(10):
            Hd = JtJ + sp.diags(mu * np.maximum(d, 1e-9 * max(d.max(), 1e-300)))
            step = -spla.splu(Hd.tocsc()).solve(g).reshape(P, nb)
            A2 = alpha + step[:, :N]
            R2 = _exp(step[:, N:N + 3]) @ Rs
            T2 = Ts + step[:, N + 3:]
            r2 = residuals(A2, R2, T2)
            c2 = float(r2 @ r2)
            if c2 < cost:
                improved = True
                break
            mu *= 10.0
        if not improved:
            break
        drop = (cost - c2) / max(cost, 1e-300)
        alpha, Rs, Ts, r, cost = A2, R2, T2, r2, c2
        mu = max(mu / 3.0, 1e-9)
        if drop < tol:
            break
    stacked = np.einsum("sab,sb->sa", Rs[pid], U[p.index] + np.einsum("scn,sn->sc", G[p.index], alpha[pid])) + Ts[pid]
    mesh = p.fuse @ stacked
    rmse = float(np.sqrt(np.mean(np.sum((project(mesh[ids], Kc) - pts) ** 2, axis=1))))
    return PointsFit(mesh, alpha, Rs, Ts, rmse, cost, it)


def _initial_pose(X: np.ndarray, pts: np.ndarray, Kc: np.ndarray):
    """Face looking at the camera (model +z toward it, y up), centred on the points, at the depth
    where its spread matches theirs."""
    R = np.diag([1.0, -1.0, -1.0])
    Xc = X - X.mean(axis=0)
    f = 0.5 * (Kc[0, 0] + Kc[1, 1])
    spread3 = np.sqrt(np.mean(np.sum(Xc[:, :2] ** 2, axis=1)))
    spread2 = np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1)))
    z = f * spread3 / max(spread2, 1e-12)
    c = np.linalg.solve(Kc, np.append(pts.mean(axis=0), 1.0)) * z
    return R, c - R @ X.mean(axis=0)


def _pnp(X: np.ndarray, pts: np.ndarray, Kc: np.ndarray, R: np.ndarray, t: np.ndarray,
         iters: int = 30):
    """Rigid pose of the points X (L, 3) by Gauss–Newton on the reprojection error."""
    R, t = R.copy(), t.copy()
    for _ in range(iters):
        Rx = X @ R.T
        u = (Rx + t) @ Kc.T
        res = (u[:, :2] / u[:, 2:3] - pts).ravel()
        D = _dproj(u, Kc)                              # (L, 2, 3)
        J = np.concatenate([D @ -_skew(Rx), D], axis=2).reshape(-1, 6)
        step = np.linalg.lstsq(J, -res, rcond=None)[0]
        R = _exp(step[:3]) @ R
        t = t + step[3:]
        if np.linalg.norm(step) < 1e-12:
            break
    return R, t
