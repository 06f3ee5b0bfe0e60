"""The local (patch) blendshape model of paper 003 §5 and its reconstruction from a 3D mesh (§6.1).

The face is split into P overlapping patches. Patch i is its own blendshape model (paper 003
eq. 1, lost from the stored text)::

    X_i = U_i + Σ_n α_i^n D_i^n,        D_i^n = S_i^n − U_i

with U_i the neutral's vertices of patch i, S_i^n those of the n-th base expression and α_i^n
the patch's own weights. Patches overlap (about 20% of a patch's vertices are shared with its
neighbours, "by adjusting the patch size"), and the fused face puts each vertex at the average
of the patches holding it, weighted by a weight that falls off with the vertex's distance from
each patch's centre, so patch borders leave no seams::

    x_v = Σ_{i ∋ v} w_i(v) X_i(v) / Σ_{i ∋ v} w_i(v),   w_i(v) = (1 − d(v, c_i) / r_i)² + ε

(c_i the centroid of patch i on the neutral, r_i slightly more than its largest distance).

Reconstruction from a 3D target (:meth:`LocalModel.fit_mesh`): one similarity alignment of the
whole target onto the neutral (:func:`blendrig.solve.rigid.procrustes`), then the α of every
patch from ONE sparse linear least-squares problem::

    E(α) = Σ_i ‖U_i + D_i α_i − Y_i‖²  +  λ_O Σ_{i~j} Σ_{v ∈ i∩j} ‖X_i(v) − X_j(v)‖²  +  λ_R ‖α‖²

The overlap residual is ``G_v (α_i − α_j)`` with ``G_v`` (3, N) the deltas of vertex v, so the
normal equations are block-sparse: (N, N) Gram blocks on the diagonal and one coupling block per
neighbouring pair. They are factored once per model and reused for every target.

With ``pose="patch"`` the fit gives every patch its own rigid pose as well, as the paper's §6.1
does (eqs. 2–4, written there for 2D feature points; here every vertex of the 3D scan is a
feature point, so its 3D position replaces the projection)::

    E   = E_M + E_O
    E_M = λ_M Σ_i Σ_{v ∈ i} ‖y_i(v) − Y(v)‖²,    y_i(v) = R_i (X_i(v) − c_i) + c_i + T_i
    E_O = λ_O Σ_{i~j} Σ_{v ∈ i∩j} ‖y_i(v) − y_j(v)‖²

(λ_M = 1, λ_O = 7; R_i turns about the patch's centroid c_i on the neutral, which only
reparameterizes T_i and keeps the problem well conditioned). No term pulls α toward 0, as in the
paper. It is minimized by Levenberg–Marquardt over all patches at once, started from the
linear solution above (every R_i = I, T_i = 0), rotations updated ``R ← exp([δω]×) R``; the
normal equations keep the linear system's block pattern ((N+6)² blocks) and are assembled block
by block. The fused face is the posed patches fused as above.

Reconstruction from 2D feature points is in :mod:`blendrig.select._points`
(:meth:`LocalModel.fit_points`).
"""

from __future__ import annotations

from dataclasses import dataclass


import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..validate import as_array
from ..errors import BlendrigError, ShapeError
from ..solve.rigid import Similarity, procrustes

__all__ = ["Patches", "make_patches", "LocalModel", "GlobalModel", "MeshFitResult", "vertex_uvs", "POSES"]

POSES = ("face", "patch")

# fusion weight floor: a vertex at a patch's rim still counts a little (no division by zero)
_FUSE_EPS = 1e-3


# ---------------------------------------------------------------------------- patches
@dataclass(frozen=True, eq=False)
class Patches:
    """P overlapping vertex sets over V vertices.

    Attributes
    ----------
    index : (S,) int      the patches' vertex ids, concatenated (S = Σ_i n_i)
    ptr : (P+1,) int      patch i is ``index[ptr[i]:ptr[i+1]]``
    V : int               vertices of the mesh
    fuse : scipy.sparse (V, S)  fusion matrix: fused = fuse @ stacked patch positions
    pairs : (Q, 2) int    neighbouring patches (i < j) that share vertices
    shared : list of Q (m,) int  the shared vertex ids of each pair
    """

    index: np.ndarray
    ptr: np.ndarray
    V: int
    fuse: sp.csr_matrix
    pairs: np.ndarray
    shared: tuple

    @property
    def P(self) -> int:
        return len(self.ptr) - 1

    def members(self, i: int) -> np.ndarray:
        return self.index[self.ptr[i]:self.ptr[i + 1]]

    @property
    def sizes(self) -> np.ndarray:
        return np.diff(self.ptr)

    @property
    def shared_fraction(self) -> np.ndarray:
        """(P,) fraction of each patch's vertices that some other patch also holds."""
        count = np.bincount(self.index, minlength=self.V)
        return np.add.reduceat((count[self.index] > 1).astype(float), self.ptr[:-1]) / self.sizes

    @classmethod
    def from_members(cls, members, neutral) -> "Patches":
        """Patches from explicit vertex lists over ``neutral`` (V, 3).

        Raises when a patch is empty, an id is out of range, or a vertex is in no patch.
        """
        X = as_array(neutral, "neutral", (None, 3))
        V = X.shape[0]
        lists = [np.unique(np.asarray(m, dtype=np.int64).ravel()) for m in members]
        if not lists:
            raise BlendrigError("patches must hold at least one patch; got none")
        for i, m in enumerate(lists):
            if m.size == 0:
                raise BlendrigError(f"patch {i} is empty; every patch needs at least one vertex")
            if m[0] < 0 or m[-1] >= V:
                raise BlendrigError(f"patch {i} holds vertex ids outside 0..{V - 1}")
        index = np.concatenate(lists)
        ptr = np.concatenate([[0], np.cumsum([m.size for m in lists])])
        missing = np.flatnonzero(np.bincount(index, minlength=V) == 0)
        if missing.size:
            raise BlendrigError(f"{missing.size} vertices are in no patch (first: "
                                f"{', '.join(map(str, missing[:8]))}); every vertex needs one")
        return cls(index, ptr, V, _fusion(X, index, ptr), *_neighbours(index, ptr, V))


def vertex_uvs(faces, uvs, V: int) -> np.ndarray:
    """(V, 2) one UV per vertex: a vertex with several UVs takes its first face corner's.

    Vertices on no face get NaN.
    """
    F = np.asarray(faces, dtype=np.int64)
    UV = as_array(uvs, "uvs", (F.shape[0], 3, 2))
    flat = F.ravel()
    order = np.arange(flat.size)[::-1]  # assign in reverse so the first corner is written last
    out = np.full((V, 2), np.nan)
    out[flat[order]] = UV.reshape(-1, 2)[order]
    return out


def make_patches(neutral, *, faces=None, uvs=None, n_patches: int = 100, overlap: float = 0.2,
                 min_vertices: int = 4) -> Patches:
    """Split a face into about ``n_patches`` overlapping grid patches (paper 003 §5).

    The grid is laid over the UV square when ``uvs`` (M, 3, 2) with ``faces`` (M, 3) are given
    (paper 003 / Wu et al.: the face area of the UV map cut horizontally and vertically),
    else over the neutral's two principal axes (a spatial grid). Cells are then grown by the
    same margin on every side until on average ``overlap`` of each patch's vertices are shared
    with its neighbours (bisection on the margin). Cells with fewer than ``min_vertices`` own
    vertices are dropped and their vertices given to the nearest kept patch.

    Parameters
    ----------
    neutral : (V, 3) array
    faces, uvs : optional, (M, 3) int and (M, 3, 2) per-corner UVs
    n_patches : int >= 1
    overlap : float in [0, 0.9)
    min_vertices : int >= 1

    Returns
    -------
    Patches
    """
    X = as_array(neutral, "neutral", (None, 3))
    V = X.shape[0]
    if int(n_patches) != n_patches or n_patches < 1:
        raise BlendrigError(f"n_patches must be a positive integer; got {n_patches!r}")
    if not 0.0 <= float(overlap) < 0.9:
        raise BlendrigError(f"overlap must be a fraction in [0, 0.9); got {overlap!r}")
    if V < 3:
        raise ShapeError(f"neutral must have at least 3 vertices; got {V}")
    if uvs is not None:
        if faces is None:
            raise BlendrigError("uvs need faces (which vertex each UV corner belongs to)")
        Q = vertex_uvs(faces, uvs, V)
        if np.isnan(Q).any():  # vertices on no face: fall back on their spatial position
            Q = _spatial(X) if np.isnan(Q).all() else _fill_nan(Q, X)
    else:
        Q = _spatial(X)
    lo, hi = Q.min(axis=0), Q.max(axis=0)
    ext = np.maximum(hi - lo, 1e-12)
    # grid shape close to the aspect ratio of the occupied rectangle
    gx = max(1, int(round(np.sqrt(n_patches * ext[0] / ext[1]))))
    gy = max(1, int(round(n_patches / gx)))
    G = (Q - lo) / ext * [gx, gy]
    G = np.minimum(G, [gx - 1e-9, gy - 1e-9])
    cell = np.floor(G).astype(np.int64)
    own = cell[:, 0] * gy + cell[:, 1]
    counts = np.bincount(own, minlength=gx * gy)
    keep = np.flatnonzero(counts >= min_vertices)
    if keep.size == 0:
        raise BlendrigError(f"no grid cell holds {min_vertices} vertices; use fewer patches")
    centre2 = np.stack([(keep // gy) + 0.5, (keep % gy) + 0.5], axis=1)
    lost = counts[own] < min_vertices
    if lost.any():  # give the vertices of dropped cells to the nearest kept cell
        d = np.linalg.norm(G[lost, None, :] - centre2[None], axis=2)
        nearest = keep[np.argmin(d, axis=1)]
        own = own.copy()
        own[lost] = nearest

    def build(margin: float):
        lists = []
        for c in keep:
            cx, cy = divmod(int(c), gy)
            inside = ((G[:, 0] >= cx - margin) & (G[:, 0] <= cx + 1 + margin)
                      & (G[:, 1] >= cy - margin) & (G[:, 1] <= cy + 1 + margin)) | (own == c)
            lists.append(np.flatnonzero(inside))
        return lists

    def frac(lists) -> float:
        index = np.concatenate(lists)
        cnt = np.bincount(index, minlength=V)
        return float(np.mean([np.mean(cnt[m] > 1) for m in lists]))

    lists = build(0.0)
    if overlap > 0 and len(keep) > 1:
        a, b = 0.0, 0.5
        for _ in range(20):
            m = 0.5 * (a + b)
            if frac(build(m)) < overlap:
                a = m
            else:
                b = m
        lists = build(b)
    return Patches.from_members(lists, X)


def _spatial(X: np.ndarray) -> np.ndarray:
    """The neutral's coordinates along its two principal axes (largest spread first)."""
    C = X - X.mean(axis=0)
    _, _, Vt = np.linalg.svd(C, full_matrices=False)
    return C @ Vt[:2].T


def _fill_nan(Q: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Give UV-less vertices the UV of their nearest UV'd vertex (in 3D)."""
    from scipy.spatial import cKDTree

    ok = ~np.isnan(Q).any(axis=1)
    _, j = cKDTree(X[ok]).query(X[~ok])
    Q = Q.copy()
    Q[~ok] = Q[ok][j]
    return Q


def _fusion(X: np.ndarray, index: np.ndarray, ptr: np.ndarray) -> sp.csr_matrix:
    """(V, S) row-normalized distance-to-centre weights (the paper's seamless fusion)."""
    P = len(ptr) - 1
    sizes = np.diff(ptr)
    pid = np.repeat(np.arange(P), sizes)
    sums = np.add.reduceat(X[index], ptr[:-1], axis=0)
    centres = sums / sizes[:, None]
    d = np.linalg.norm(X[index] - centres[pid], axis=1)
    r = np.maximum.reduceat(d, ptr[:-1]) * 1.05 + 1e-12
    w = (1.0 - d / r[pid]) ** 2 + _FUSE_EPS
    V = X.shape[0]
    W = sp.csr_matrix((w, (index, np.arange(index.size))), shape=(V, index.size))
    total = np.asarray(W.sum(axis=1)).ravel()
    return sp.diags(1.0 / total) @ W


def _neighbours(index: np.ndarray, ptr: np.ndarray, V: int):
    """Pairs of patches that share vertices and the shared vertex ids of each pair."""
    P = len(ptr) - 1
    pid = np.repeat(np.arange(P), np.diff(ptr))
    M = sp.csr_matrix((np.ones(index.size, dtype=np.int32), (pid, index)), shape=(P, V))
    C = sp.triu(M @ M.T, k=1).tocoo()
    pairs = np.stack([C.row, C.col], axis=1).astype(np.int64)
    order = np.lexsort((pairs[:, 1], pairs[:, 0])) if len(pairs) else np.arange(0)
    pairs = pairs[order]
    Mc = M.tocsr()
    shared = tuple(np.intersect1d(Mc[i].indices, Mc[j].indices) for i, j in pairs)
    return pairs.reshape(-1, 2), shared


# ---------------------------------------------------------------------------- models
@dataclass(frozen=True, eq=False)
class MeshFitResult:
    """A reconstruction of targets.

    Attributes
    ----------
    mesh : (T, V, 3)       the fused reconstruction, in the target's own frame
    alpha : (T, P, N) or (T, N)  patch weights (local) or whole-face weights (global)
    transform : Similarity  batch of T: neutral frame -> target frame (identity without rigid)
    rotations : (T, P, 3, 3), translations : (T, P, 3)   with ``pose="patch"``: each patch's
                            rigid pose in the neutral's frame (turning about the patch's
                            centroid on the neutral); None otherwise
    energy : (T,)           with ``pose="patch"``: the final E_M + E_O of each target
    """

    mesh: np.ndarray
    alpha: np.ndarray
    transform: Similarity
    rotations: np.ndarray | None = None
    translations: np.ndarray | None = None
    energy: np.ndarray | None = None


def _check_bases(neutral, bases):
    X = as_array(neutral, "neutral", (None, 3))
    B = as_array(bases, "bases", (None, X.shape[0], 3))
    return X, B - X


def _targets(targets, V: int):
    Y = np.asarray(targets, dtype=np.float64)
    single = Y.ndim == 2
    Y = as_array(Y[None] if single else Y, "targets", (None, V, 3))
    return Y, single


def _align(Y: np.ndarray, X: np.ndarray, align: bool) -> tuple[np.ndarray, Similarity]:
    """Targets carried onto the neutral by one whole-face similarity each (and that similarity)."""
    if not align:
        return Y, Similarity.identity(Y.shape[0])
    H = procrustes(Y, X)  # target frame -> neutral frame
    return H.apply(Y), H.inverse()


class LocalModel:
    """Local blendshape model: per-patch weights over N base expressions (paper 003 eq. 1).

    Parameters
    ----------
    neutral : (V, 3) array          U (all patches' U_i at once)
    bases : (N, V, 3) array         the base expressions S^n (whole meshes; N may be 0)
    patches : Patches
    lambda_o : float                overlap weight λ_O of the 3D fit (paper: 7), and the default
                                    of :meth:`fit_points`
    l2 : float                      λ_R, relative to the mean Gram diagonal; keeps patches whose
                                    bases do not move solvable (their α stays 0)
    """

    def __init__(self, neutral, bases, patches: Patches, *, lambda_o: float = 7.0,
                 l2: float = 1e-6):
        self.neutral, self.deltas = _check_bases(neutral, bases)
        if not isinstance(patches, Patches):
            raise BlendrigError(f"patches must be a Patches (see make_patches); got {type(patches).__name__}")
        if patches.V != self.neutral.shape[0]:
            raise ShapeError(f"patches cover {patches.V} vertices; the neutral has {self.neutral.shape[0]}")
        l2 = _l2(l2)
        if not (np.isfinite(lambda_o) and lambda_o >= 0):
            raise BlendrigError(f"lambda_o must be a finite number >= 0; got {lambda_o!r}")
        self.patches = patches
        self.lambda_o = float(lambda_o)
        self.l2 = l2
        self._solver = None

    @property
    def N(self) -> int:
        return self.deltas.shape[0]

    def evaluate(self, alpha) -> np.ndarray:
        """Fused face (V, 3) or (T, V, 3) from patch weights (P, N) or (T, P, N)."""
        P, N = self.patches.P, self.N
        A = as_array(alpha, "alpha", (None,) * np.ndim(alpha))
        single = A.ndim == 2
        A = A[None] if single else A
        if A.shape[1:] != (P, N):
            raise ShapeError(f"alpha must have shape ({P}, {N}) or (T, {P}, {N}); got {np.shape(alpha)}")
        out = self._fuse_alpha(A)
        return out[0] if single else out

    def _patch_deltas(self) -> list:
        """Per patch i its (3 n_i, N) delta matrix D_i (rows: vertex-major x, y, z)."""
        if getattr(self, "_Gi", None) is None:
            p, N = self.patches, self.N
            D = self.deltas.transpose(1, 2, 0)           # (V, 3, N): G_v per vertex
            self._Gi = [np.ascontiguousarray(D[p.members(i)].reshape(3 * p.sizes[i], N))
                        for i in range(p.P)]
        return self._Gi

    def _fuse_alpha(self, A: np.ndarray) -> np.ndarray:
        p = self.patches
        T = A.shape[0]
        stacked = np.empty((T, p.index.size, 3))
        for i, Gi in enumerate(self._patch_deltas()):   # X_i = U_i + D_i α_i (eq. 1)
            stacked[:, p.ptr[i]:p.ptr[i + 1]] = (A[:, i] @ Gi.T).reshape(T, -1, 3)
        stacked += self.neutral[p.index]
        # fusion is linear: fused (V, 3T) = F (V, S) @ stacked (S, 3T)
        flat = stacked.transpose(1, 0, 2).reshape(p.index.size, -1)
        return (p.fuse @ flat).reshape(p.V, T, 3).transpose(1, 0, 2)

    # ---- the one sparse system of the 3D fit
    def _factor(self):
        if self._solver is not None:
            return self._solver
        p, N = self.patches, self.N
        D = self.deltas.transpose(1, 2, 0)               # (V, 3, N): G_v per vertex
        blocks_r, blocks_c, blocks = [], [], []
        diag = [Gi.T @ Gi for Gi in self._patch_deltas()]
        lo = self.lambda_o
        for (i, j), s in zip(p.pairs, p.shared):
            Gs = D[s].reshape(-1, N)
            C = lo * (Gs.T @ Gs)
            diag[i] += C
            diag[j] += C
            blocks_r += [i, j]
            blocks_c += [j, i]
            blocks += [-C, -C]
        scale = np.mean([np.trace(b) for b in diag]) / max(N, 1) if N else 1.0
        lam = self.l2 * (scale if scale > 0 else 1.0) + 1e-300
        for i in range(p.P):
            diag[i] += lam * np.eye(N)
        rows = list(range(p.P)) + blocks_r
        cols = list(range(p.P)) + blocks_c
        data = diag + blocks
        H = _assemble(rows, cols, data, p.P, N)
        # measured on ICT (100 patches): the natural block order fills in no worse than COLAMD
        # here and its triangular solves are twice as fast
        self._solver = spla.splu(H.tocsc(), permc_spec="NATURAL",
                                 options=dict(SymmetricMode=True)) if N else None
        return self._solver

    def solve_alpha(self, aligned) -> np.ndarray:
        """Patch weights (T, P, N) for targets already in the neutral's frame (T, V, 3)."""
        p, N = self.patches, self.N
        Y, _ = _targets(aligned, p.V)
        if N == 0:
            return np.zeros((Y.shape[0], p.P, 0))
        T = Y.shape[0]
        R = (Y - self.neutral)[:, p.index].reshape(T, -1)  # (T, 3S)
        b = np.empty((T, p.P, N))
        for i, Gi in enumerate(self._patch_deltas()):   # D_iᵀ (Y_i − U_i)
            b[:, i] = R[:, 3 * p.ptr[i]:3 * p.ptr[i + 1]] @ Gi
        lu = self._factor()
        sol = lu.solve(np.asfortranarray(b.reshape(T, -1).T))
        return sol.T.reshape(Y.shape[0], p.P, N)

    def fit_mesh(self, targets, *, rigid: bool = True, pose: str = "face",
                 max_iter: int = 30, tol: float = 1e-7) -> MeshFitResult:
        """Reconstruct target meshes (V, 3) or (T, V, 3) (paper 003 §6.1, 3D input).

        ``rigid``: one similarity aligns each whole target onto the neutral first (False for
        targets already in the neutral's frame). ``pose="face"``: the α of all patches then come
        from the one sparse system of the module docstring; ``pose="patch"``: every patch also
        gets its own rigid pose, minimizing the paper's E_M + E_O (module docstring) by
        Levenberg–Marquardt (``max_iter`` iterations at most, stopping when E falls by less
        than the fraction ``tol``). The fused face is carried back into the target's frame.
        """
        from ..validate import check_choice

        check_choice(pose, "pose", POSES)
        Y, _ = _targets(targets, self.neutral.shape[0])
        Ya, H = _align(Y, self.neutral, rigid)
        A = self.solve_alpha(Ya)
        if pose == "face":
            return MeshFitResult(H.apply(self._fuse_alpha(A)), A, H)
        if int(max_iter) != max_iter or max_iter < 0:
            raise BlendrigError(f"max_iter must be an integer >= 0; got {max_iter!r}")
        if not (np.isfinite(tol) and tol >= 0):
            raise BlendrigError(f"tol must be a finite number >= 0; got {tol!r}")
        T, P = Y.shape[0], self.patches.P
        mesh = np.empty_like(Ya)
        Rs = np.empty((T, P, 3, 3))
        Ts = np.empty((T, P, 3))
        cost = np.empty(T)
        for t in range(T):
            A[t], Rs[t], Ts[t], mesh[t], cost[t] = self._fit_posed(Ya[t], A[t], int(max_iter), tol)
        return MeshFitResult(H.apply(mesh), A, H, Rs, Ts, cost)

    # ---- the per-patch pose fit (pose="patch")
    def _posed_layout(self):
        if getattr(self, "_layout", None) is None:
            p = self.patches
            pid = np.repeat(np.arange(p.P), p.sizes)
            centres = np.add.reduceat(self.neutral[p.index], p.ptr[:-1], axis=0) / p.sizes[:, None]
            if len(p.pairs):
                counts = np.array([s.size for s in p.shared])
                pair = np.repeat(np.arange(len(p.pairs)), counts)
                ov_i, ov_j = p.pairs[pair, 0], p.pairs[pair, 1]
                ov_v = np.concatenate(p.shared)
                ov_ptr = np.concatenate([[0], np.cumsum(counts)])[:-1]
            else:
                ov_i = ov_j = ov_v = ov_ptr = np.zeros(0, np.int64)
            self._layout = (pid, centres, ov_i, ov_j, ov_v, ov_ptr)
        return self._layout

    def _fit_posed(self, Y: np.ndarray, alpha: np.ndarray, max_iter: int, tol: float):
        """One target in the neutral's frame: (α (P, N), R (P, 3, 3), T (P, 3), mesh, E)."""
        from ..transform import rotation_from_vector, skew

        p, N, U = self.patches, self.N, self.neutral
        G = self.deltas.transpose(1, 2, 0)               # (V, 3, N)
        pid, c, ov_i, ov_j, ov_v, ov_ptr = self._posed_layout()
        vid = p.index
        P, nb, lo = p.P, N + 6, self.lambda_o
        has_ov = ov_v.size > 0
        eye = np.broadcast_to(np.eye(3), (1, 3, 3))

        def posed(i_arr, v_arr, A, R, Tt):
            x = U[v_arr] + np.matmul(G[v_arr], A[i_arr][:, :, None])[:, :, 0]
            q = np.matmul(R[i_arr], (x - c[i_arr])[:, :, None])[:, :, 0]
            return q, q + c[i_arr] + Tt[i_arr]

        def energy(A, R, Tt):
            _, y = posed(pid, vid, A, R, Tt)
            e = np.sum((y - Y[vid]) ** 2)
            if has_ov:
                _, yi = posed(ov_i, ov_v, A, R, Tt)
                _, yj = posed(ov_j, ov_v, A, R, Tt)
                e += lo * np.sum((yi - yj) ** 2)
            return float(e)

        def jac(i_arr, v_arr, A, R, Tt):
            q, y = posed(i_arr, v_arr, A, R, Tt)
            J = np.concatenate([np.matmul(R[i_arr], G[v_arr]), -skew(q),
                                np.broadcast_to(eye, (len(i_arr), 3, 3))], axis=2)
            return J, y

        R = np.broadcast_to(np.eye(3), (P, 3, 3)).copy()
        Tt = np.zeros((P, 3))
        A = np.array(alpha, dtype=np.float64)
        cost = energy(A, R, Tt)
        # an energy this far below the target's own spread is exact: nothing left to fit
        exact = 1e-24 * float(np.sum((Y - Y.mean(axis=0)) ** 2))
        mu = 1e-4
        ptr = p.ptr
        shared_ptr = np.append(ov_ptr, ov_v.size)
        for _ in range(max_iter):
            if cost <= exact:
                break
            J, y = jac(pid, vid, A, R, Tt)
            r = y - Y[vid]
            # (N+6)² blocks by BLAS, patch by patch (and pair by pair): J_iᵀ J_i, J_iᵀ r_i
            diag = np.empty((P, nb, nb))
            grad = np.empty((P, nb))
            for i in range(P):
                Ji = J[ptr[i]:ptr[i + 1]].reshape(-1, nb)
                diag[i] = Ji.T @ Ji
                grad[i] = Ji.T @ r[ptr[i]:ptr[i + 1]].ravel()
            rows, cols, off = [], [], []
            if has_ov:
                Ji, yi = jac(ov_i, ov_v, A, R, Tt)
                Jj, yj = jac(ov_j, ov_v, A, R, Tt)
                ro = yi - yj
                for q, (i, j) in enumerate(p.pairs):
                    a, b = shared_ptr[q], shared_ptr[q + 1]
                    Jq_i, Jq_j = Ji[a:b].reshape(-1, nb), Jj[a:b].reshape(-1, nb)
                    rq = ro[a:b].ravel()
                    diag[i] += lo * (Jq_i.T @ Jq_i)
                    diag[j] += lo * (Jq_j.T @ Jq_j)
                    grad[i] += lo * (Jq_i.T @ rq)
                    grad[j] -= lo * (Jq_j.T @ rq)
                    C = -lo * (Jq_i.T @ Jq_j)
                    rows += [i, j]
                    cols += [j, i]
                    off += [C, C.T]
            d = np.einsum("pii->pi", diag)
            floor = 1e-12 * max(float(d.max()), 1e-300)
            improved = False
            for _ in range(12):
                damped = diag + mu * np.einsum("pi,ij->pij", np.maximum(d, floor), np.eye(nb))
                Hm = _assemble(list(range(P)) + rows, list(range(P)) + cols,
                               list(damped) + off, P, nb)
                lu = spla.splu(Hm.tocsc(), permc_spec="NATURAL",
                               options=dict(SymmetricMode=True))
                step = -lu.solve(grad.ravel()).reshape(P, nb)
                A2 = A + step[:, :N]
                R2 = rotation_from_vector(step[:, N:N + 3]) @ R
                T2 = Tt + step[:, N + 3:]
                c2 = energy(A2, R2, T2)
                if c2 < cost:
                    improved = True
                    break
                if c2 - cost <= tol * cost:   # a step that changes nothing: at the minimum
                    break
                mu *= 10.0
            if not improved:
                break
            drop = (cost - c2) / max(cost, 1e-300)
            A, R, Tt, cost = A2, R2, T2, c2
            mu = max(mu / 3.0, 1e-12)
            if drop < tol:
                break
        _, y = posed(pid, vid, A, R, Tt)
        # report the pose about the origin: y = R x + (T + c − R c)
        T_out = Tt + c - np.einsum("pab,pb->pa", R, c)
        return A, R, T_out, p.fuse @ y, cost

    def fit_points(self, points, vertex_ids, camera, *, lambda_m: float = 1.0,
                   lambda_o: float | None = None, l2: float = 1.0, initial_pose=None,
                   max_iter: int = 50, tol: float = 1e-9):
        """Reconstruct from 2D feature points (paper 003 §6.1); see
        :func:`blendrig.select._points.fit_points`.

        ``camera`` is a 3x3 K, ``(fx, fy, cx, cy)`` or a :class:`blendrig.camera.Intrinsics`;
        ``lambda_o`` defaults to this model's :attr:`lambda_o`; ``l2`` weighs ‖α‖².
        """
        from ._points import fit_points

        return fit_points(self, points, vertex_ids, camera, lambda_m=lambda_m, lambda_o=lambda_o,
                          l2=l2, initial_pose=initial_pose, max_iter=max_iter, tol=tol)


def _l2(l2) -> float:
    """``l2`` checked: a finite number >= 0."""
    try:
        value = float(l2)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and value >= 0):
        raise BlendrigError(f"l2 must be a finite number >= 0; got {l2!r}")
    return value


def _assemble(rows, cols, data, P: int, N: int) -> sp.csr_matrix:
    """Block-sparse (P·N, P·N) matrix from (N, N) blocks at block positions (rows, cols)."""
    r = np.asarray(rows)[:, None, None] * N + np.arange(N)[None, :, None]
    c = np.asarray(cols)[:, None, None] * N + np.arange(N)[None, None, :]
    vals = np.asarray(data)
    r, c = np.broadcast_arrays(r, c)
    return sp.csr_matrix((vals.ravel(), (r.ravel(), c.ravel())), shape=(P * N, P * N))


class GlobalModel:
    """Ordinary whole-face blendshape model ``x = U + Σ_n α^n D^n`` (for comparison).

    Fitted by one linear least-squares problem per target after the same whole-face
    similarity alignment as :class:`LocalModel`.

    Parameters
    ----------
    neutral : (V, 3) array
    bases : (N, V, 3) array
    l2 : float
        Regularization of α relative to the mean Gram diagonal.
    """

    def __init__(self, neutral, bases, *, l2: float = 1e-9):
        self.neutral, self.deltas = _check_bases(neutral, bases)
        self.l2 = _l2(l2)
        self._pinv = None

    @property
    def N(self) -> int:
        return self.deltas.shape[0]

    def evaluate(self, alpha) -> np.ndarray:
        A = np.atleast_2d(as_array(alpha, "alpha", (None,) * np.ndim(alpha)))
        if A.shape[-1] != self.N:
            raise ShapeError(f"alpha must have shape ({self.N},) or (T, {self.N}); got {np.shape(alpha)}")
        out = self.neutral + np.einsum("tn,nvc->tvc", A, self.deltas)
        return out[0] if np.ndim(alpha) == 1 else out

    def solve_alpha(self, aligned) -> np.ndarray:
        Y, _ = _targets(aligned, self.neutral.shape[0])
        N = self.N
        if N == 0:
            return np.zeros((Y.shape[0], 0))
        D = self.deltas.reshape(N, -1)
        if self._pinv is None:
            Gm = D @ D.T
            lam = self.l2 * np.trace(Gm) / N
            self._pinv = np.linalg.solve(Gm + lam * np.eye(N), D)   # (N, 3V)
        return (Y - self.neutral).reshape(Y.shape[0], -1) @ self._pinv.T

    def fit_mesh(self, targets, *, rigid: bool = True, pose: str = "face") -> MeshFitResult:
        """Reconstruct targets (V, 3) or (T, V, 3): the whole-face similarity (``rigid``), then
        the weights by linear least squares. ``pose`` must be "face" (a whole-face model has no
        patches to pose)."""
        if pose != "face":
            raise BlendrigError(f"GlobalModel has no patches: pose must be 'face'; got {pose!r}")
        Y, _ = _targets(targets, self.neutral.shape[0])
        Ya, H = _align(Y, self.neutral, rigid)
        A = self.solve_alpha(Ya)
        mesh = H.apply(self.neutral + np.einsum("tn,nvc->tvc", A, self.deltas))
        return MeshFitResult(mesh, A, H)
