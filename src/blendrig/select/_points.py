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

with π(u) = (u_x / u_z, u_y / u_z), K the intrinsics (:class:`blendrig.camera.Intrinsics`, the
package's one camera convention: x right, y down, z forward, pixel centres at integers),
λ_M = 1 and λ_O = 7 (the paper's values; by default the model's own ``lambda_o``). It is
minimized by Levenberg–Marquardt over all patches at once (a sparse Jacobian, rotations updated
multiplicatively ``R ← exp([δω]×) R`` through :func:`blendrig.transform.rotation_from_vector`),
starting from the neutral under one rigid pose found first from all points
(:attr:`PointsFitResult.head_pose`).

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

from ..camera import Intrinsics
from ..validate import as_array
from ..errors import BlendrigError, ShapeError
from ..transform import Similarity, rotation_from_vector, skew

__all__ = ["PointsFitResult", "fit_points", "project"]


@dataclass(frozen=True, eq=False)
class PointsFitResult:
    """Result of :func:`fit_points`.

    mesh : (V, 3)       fused face in camera space
    alpha : (P, N)      patch weights
    rotations : (P, 3, 3), translations : (P, 3)   the patch poses (model -> camera), one per
                        patch: the local model gives every patch its own rigid pose, so these
                        are not a head pose and keep their names
    rmse_px : float     RMS reprojection error of the feature points on the fused face
    cost : float        final E
    iterations : int
    head_pose : Similarity  the whole face's rigid pose (model -> camera, scale 1) fitted to all
                        points on the neutral before the patches move (the patch fit's start)
    """

    mesh: np.ndarray
    alpha: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    rmse_px: float
    cost: float
    iterations: int
    head_pose: Similarity | None = None


def project(points3d, camera) -> np.ndarray:
    """Pinhole projection π(K y) of (…, 3) camera-space points; returns (…, 2) pixels.

    ``camera`` is anything :meth:`blendrig.camera.Intrinsics.of` accepts (a 3x3 K, ``(fx, fy,
    cx, cy)`` or an Intrinsics).
    """
    return Intrinsics.of(camera, "camera").project(points3d)


def fit_points(model, points, vertex_ids, camera, *, lambda_m: float = 1.0,
               lambda_o: float | None = None, l2: float = 1.0, initial_pose=None,
               max_iter: int = 50, tol: float = 1e-9) -> PointsFitResult:
    """Fit the local model's α_i and [R_i | T_i] to 2D feature points (see the module docstring).

    Parameters
    ----------
    model : LocalModel
    points : (L, 2) array          observed pixels p_l
    vertex_ids : (L,) int          the model vertex of each point
    camera : 3x3 K, (fx, fy, cx, cy) or Intrinsics   calibrated intrinsics (the convention of
                                   :mod:`blendrig.camera`: x right, y down, +z forward)
    lambda_m : float               weight of E_M (paper: 1)
    lambda_o : float, optional     weight of E_O; default the model's own ``lambda_o`` (paper: 7)
    l2 : float                     weight λ_R of E_R (absolute, in pixels² per weight²; not the
                                   model's relative ``l2`` of the 3D fit)
    initial_pose : Similarity or (R (3, 3), t (3,)), optional   model -> camera start (default:
                                   found from the points with the face looking at the camera)
    max_iter : int                 Levenberg–Marquardt iterations at most
    tol : float                    stop when E falls by less than this fraction

    Returns
    -------
    PointsFitResult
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
    cam = Intrinsics.of(camera, "camera")
    if lambda_o is None:
        lambda_o = model.lambda_o
    for name, value in (("lambda_m", lambda_m), ("lambda_o", lambda_o), ("l2", l2)):
        if not (np.isfinite(value) and value >= 0):
            raise BlendrigError(f"{name} must be a finite number >= 0; got {value!r}")
    U = model.neutral
    G = model.deltas.transpose(1, 2, 0)              # (V, 3, N)
    if initial_pose is None:
        R0, t0 = _initial_pose(U[ids], pts, cam)
    elif isinstance(initial_pose, Similarity):
        if initial_pose.batched or not np.isclose(float(initial_pose.scale), 1.0):
            raise BlendrigError("initial_pose must be one rigid Similarity (scale 1)")
        R0, t0 = np.array(initial_pose.rotation), np.array(initial_pose.translation)
    else:
        R0 = as_array(initial_pose[0], "initial_pose[0]", (3, 3))
        t0 = as_array(initial_pose[1], "initial_pose[1]", (3,))
    R0, t0 = _pnp(U[ids], pts, cam, R0, t0)
    # residual layout: points (l, i) for every patch i holding v_l; overlaps (pair, v)
    pid = np.repeat(np.arange(P), p.sizes)
    M = sp.csr_matrix((np.arange(1, p.index.size + 1), (p.index, pid)), shape=(V, P))
    Mp = M[ids].tocoo()
    obs_l, obs_i = Mp.row, Mp.col                    # (point, patch) incidences
    ov_i = np.concatenate([np.full(s.size, i) for (i, _), s in zip(p.pairs, p.shared)]) if len(p.pairs) else np.zeros(0, int)
    ov_j = np.concatenate([np.full(s.size, j) for (_, j), s in zip(p.pairs, p.shared)]) if len(p.pairs) else np.zeros(0, int)
    ov_v = np.concatenate(p.shared) if len(p.pairs) else np.zeros(0, int)
    sm, so, sr = np.sqrt(lambda_m), np.sqrt(lambda_o), np.sqrt(l2)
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
        r1 = sm * (cam._project(yo) - pts[obs_l]).ravel()
        _, _, yi = posed(ov_i, ov_v, A, Rr, Tt)
        _, _, yj = posed(ov_j, ov_v, A, Rr, Tt)
        r2 = so * (yi - yj).ravel()
        return np.concatenate([r1, r2, sr * A.ravel()])

    def jacobian(A, Rr, Tt):
        rows, cols, vals = [], [], []

        def block(row0, i_arr, v_arr, D, sign):
            # D (k, m, 3): d residual / d y; y's own Jacobian [R G | −[R x]× | I]
            x, Rx, _ = posed(i_arr, v_arr, A, Rr, Tt)
            Jy = np.concatenate([np.einsum("kab,kbn->kan", Rr[i_arr], G[v_arr]), -skew(Rx),
                                 np.broadcast_to(np.eye(3), (len(i_arr), 3, 3))], axis=2)
            Jb = sign * (D @ Jy)                     # (k, m, nb)
            k, m = Jb.shape[:2]
            r = row0 + np.arange(k)[:, None, None] * m + np.arange(m)[None, :, None]
            c = i_arr[:, None, None] * nb + np.arange(nb)[None, None, :]
            r, c = np.broadcast_arrays(r, c)
            rows.append(r.ravel()); cols.append(c.ravel()); vals.append(Jb.ravel())

        _, _, yo = posed(obs_i, ids[obs_l], A, Rr, Tt)
        block(0, obs_i, ids[obs_l], sm * cam._jacobian(yo), 1.0)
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
            R2 = rotation_from_vector(step[:, N:N + 3]) @ Rs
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
    rmse = float(np.sqrt(np.mean(np.sum((cam._project(mesh[ids]) - pts) ** 2, axis=1))))
    return PointsFitResult(mesh, alpha, Rs, Ts, rmse, cost, it, Similarity(R0, t0, 1.0))


def _initial_pose(X: np.ndarray, pts: np.ndarray, cam: Intrinsics):
    """Face looking at the camera (model +z toward it, y up), centred on the points, at the depth
    where its spread matches theirs."""
    R = np.diag([1.0, -1.0, -1.0])
    Xc = X - X.mean(axis=0)
    f = 0.5 * (cam.fx + cam.fy)
    spread3 = np.sqrt(np.mean(np.sum(Xc[:, :2] ** 2, axis=1)))
    spread2 = np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1)))
    z = f * spread3 / max(spread2, 1e-12)
    c = np.append(cam.normalized(pts.mean(axis=0)), 1.0) * z
    return R, c - R @ X.mean(axis=0)


def _pnp(X: np.ndarray, pts: np.ndarray, cam: Intrinsics, R: np.ndarray, t: np.ndarray,
         iters: int = 30):
    """Rigid pose of the points X (L, 3) by Gauss–Newton on the reprojection error."""
    R, t = R.copy(), t.copy()
    for _ in range(iters):
        Rx = X @ R.T
        y = Rx + t
        res = (cam._project(y) - pts).ravel()
        D = cam._jacobian(y)                           # (L, 2, 3)
        J = np.concatenate([D @ -skew(Rx), D], axis=2).reshape(-1, 6)
        step = np.linalg.lstsq(J, -res, rcond=None)[0]
        R = rotation_from_vector(step[:3]) @ R
        t = t + step[3:]
        if np.linalg.norm(step) < 1e-12:
            break
    return R, t
