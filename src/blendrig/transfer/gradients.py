"""Deformation gradients per triangle and the Poisson system of deformation transfer.

Sumner & Popović 2004 (cited by paper 001 §8.1): a triangle (v1, v2, v3) gets a fourth vertex
``v4 = v1 + n / sqrt(|n|)`` (n = (v2 - v1) x (v3 - v1)), so its frame
``F = [v2 - v1, v3 - v1, v4 - v1]`` is invertible, and the deformation gradient from the neutral
frame ``F0`` to a deformed frame ``F`` is ``S = F F0^-1``. The target mesh's displacement ``u``
minimizes ``sum_j a_j |T_j(u) - (S_j - I)|_F^2`` with ``T_j(u) = [u2 - u1, u3 - u1, u4 - u1] F0_j^-1``
(area-weighted so the energy does not depend on how finely a face is tessellated). Paper 001
§8.1 after [BSPG06]: this is a Poisson equation.

The fourth vertices appear in one triangle each, so they are eliminated exactly (a Schur
complement with a diagonal block): each triangle's corner coefficients are projected off the
fourth-vertex direction and the system is on the mesh vertices only, with the sparsity of the
vertex adjacency. It is factored once and every right-hand side (all targets, in-betweens and
combinations, three coordinates each) goes through one back-substitution.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

from ..errors import BlendrigError, ShapeError

__all__ = ["frames", "frame_inverses", "gradients", "PoissonSystem", "components", "flipped"]

# a triangle whose area is below this fraction of the median area is degenerate: its frame
# cannot be inverted reliably, so it is left out of the energy (and reported)
DEGENERATE = 1e-10
# fewest right-hand-side columns per back-substitution thread: a sweep reads the factors once
# per block, so few wide blocks beat many narrow ones (ICT, 171 columns, this machine: 8-column
# blocks 1.2 s, 32: 0.9 s, two of 86: 0.36-0.8 s, one of 171: 0.34-0.5 s, under a shared load)
MIN_BLOCK = 32


def frames(positions, faces) -> np.ndarray:
    """Triangle frames ``[v2 - v1, v3 - v1, n / sqrt|n|]`` as columns, (..., M, 3, 3)."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a = p[..., f[:, 0], :]
    e1 = p[..., f[:, 1], :] - a
    e2 = p[..., f[:, 2], :] - a
    n = np.cross(e1, e2)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    # the square root keeps the fourth edge's length comparable to the other two (Sumner 2004)
    scale = np.sqrt(length)
    e3 = np.divide(n, scale, out=np.zeros_like(n), where=scale > 0)
    return np.stack([e1, e2, e3], axis=-1)


def frame_inverses(positions, faces) -> tuple[np.ndarray, np.ndarray]:
    """``(inverses (M, 3, 3), valid (M,) bool)``: F0^-1 of each neutral triangle, identity where
    the triangle is degenerate (area below ``DEGENERATE`` times the median)."""
    F = frames(positions, faces)
    area = 0.5 * np.linalg.norm(np.cross(F[:, :, 0], F[:, :, 1]), axis=-1)
    ref = np.median(area) if area.size else 0.0
    valid = area > DEGENERATE * max(ref, np.finfo(float).tiny)
    inv = np.broadcast_to(np.eye(3), F.shape).copy()
    if valid.any():
        inv[valid] = _inv3(F[valid])
    return inv, valid


def _inv3(F) -> np.ndarray:
    """Inverses of (n, 3, 3) matrices by the adjugate (np.linalg.inv's LAPACK call per matrix
    costs ~10x more for 3x3s)."""
    a, b, c = F[:, :, 0], F[:, :, 1], F[:, :, 2]
    bc, ca, ab = np.cross(b, c), np.cross(c, a), np.cross(a, b)
    det = np.einsum("ni,ni->n", a, bc)
    return np.stack([bc, ca, ab], axis=1) / det[:, None, None]


def gradients(inverses, shapes, faces) -> np.ndarray:
    """Deformation gradients ``S = F F0^-1`` of deformed ``shapes`` (k, V, 3): (k, M, 3, 3)."""
    return np.matmul(frames(shapes, faces), inverses)


def components(V: int, faces) -> tuple[int, np.ndarray]:
    """``(count, label (V,))``: connected pieces of the mesh (a vertex on no face is its own)."""
    f = np.asarray(faces, dtype=np.int64)
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    adj = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(V, V))
    return connected_components(adj, directed=False)


def flipped(neutral, deltas, faces, valid=None) -> np.ndarray:
    """Per shape (k,), how many triangles of ``neutral + deltas`` (k, V, 3) turned over (normal
    against the neutral's); ``valid`` (M,) bool limits the count to some triangles."""
    from ._kernels import count_flipped

    f = np.ascontiguousarray(faces, dtype=np.int64)
    ok = np.ones(len(f), bool) if valid is None else np.asarray(valid, bool)
    out = np.zeros(len(deltas), np.int64)
    count_flipped(np.ascontiguousarray(neutral, dtype=np.float64),
                  np.ascontiguousarray(deltas, dtype=np.float64), f, ok, out)
    return out


class PoissonSystem:
    """The deformation-transfer system of one target mesh, factored once.

    Parameters
    ----------
    neutral : (V, 3) array
        The target's rest positions.
    faces : (M, 3) int array
    fixed : (F,) int array
        Vertices whose displacement is given per right-hand side (pins, rigid parts, vertices
        on no usable triangle). Each connected piece without a fixed vertex gets one more
        (its translation is not determined by gradients; the caller shifts the piece after).

    Attributes
    ----------
    valid : (M,) bool
        Triangles in the energy (degenerate ones are not).
    gauge : (G,) int array
        The vertices fixed only to remove a piece's translation.
    seconds_factor : float
        Time spent building and factoring.
    """

    def __init__(self, neutral, faces, fixed=()):
        import time

        t0 = time.perf_counter()
        self.neutral = np.asarray(neutral, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        V, M = self.neutral.shape[0], self.faces.shape[0]
        if M == 0:
            raise ShapeError("the target mesh has no faces; deformation transfer needs triangles")
        self.inverses, self.valid = frame_inverses(self.neutral, self.faces)
        f = self.faces[self.valid]
        inv = self.inverses[self.valid]
        # corner coefficients: row r of T_j = sum over corners m of C[m, r] * x_m
        C = np.empty((f.shape[0], 4, 3))
        C[:, 1:] = inv
        C[:, 0] = -inv.sum(axis=1)
        c3 = C[:, 3]
        alpha = np.einsum("mkr,mr->mk", C[:, :3], c3) / np.einsum("mr,mr->m", c3, c3)[:, None]
        self._C = C[:, :3] - alpha[..., None] * c3[:, None, :]  # fourth vertex eliminated
        area = 0.5 * np.linalg.norm(np.cross(self.neutral[f[:, 1]] - self.neutral[f[:, 0]],
                                             self.neutral[f[:, 2]] - self.neutral[f[:, 0]]), axis=1)
        self._w = area / area.mean()
        self._f = f
        local = self._w[:, None, None] * np.einsum("mar,mbr->mab", self._C, self._C)
        rows = np.repeat(f, 3, axis=1).ravel()
        cols = np.tile(f, (1, 3)).ravel()
        vals = local.ravel()
        # corner -> vertex scatter of per-triangle right-hand sides
        self._scatter = sp.csr_matrix((np.ones(f.size), (f.ravel(), np.arange(f.size))),
                                      shape=(V, f.size))
        is_fixed = np.zeros(V, bool)
        fixed = np.asarray(fixed, dtype=np.int64)
        is_fixed[fixed] = True
        used = np.zeros(V, bool)
        used[f.ravel()] = True
        self.unused = np.flatnonzero(~used)
        is_fixed[self.unused] = True
        n, label = components(V, f) if f.size else (V, np.arange(V))
        self.n_components, self.label = n, label
        has_fixed = np.zeros(n, bool)
        has_fixed[label[is_fixed]] = True
        first = np.full(n, -1)
        order = np.arange(V)[::-1]
        first[label[order]] = order  # the lowest vertex id of each piece
        self.gauge = np.array(sorted(first[~has_fixed]), dtype=np.int64)
        is_fixed[self.gauge] = True
        self.fixed = np.flatnonzero(is_fixed)
        self.free = np.flatnonzero(~is_fixed)
        if self.free.size == 0:
            raise BlendrigError("every vertex of the target is fixed; nothing is left to transfer")
        # the free and the fixed blocks straight from the triplets (no slicing of the full matrix)
        at = np.full(V, -1)
        at[self.free] = np.arange(self.free.size)
        at_fx = np.full(V, -1)
        at_fx[self.fixed] = np.arange(self.fixed.size)
        r = at[rows]
        keep = r >= 0
        cf, cx = at[cols], at_fx[cols]
        m = keep & (cf >= 0)
        self._L_ff = sp.csc_matrix((vals[m], (r[m], cf[m])), shape=(self.free.size,) * 2)
        m = keep & (cx >= 0)
        self._L_fx = sp.csr_matrix((vals[m], (r[m], cx[m])), shape=(self.free.size, self.fixed.size))
        # SuperLU with a symmetric fill-reducing ordering (the matrix is SPD once gauged)
        lu = splu(self._L_ff, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
        # the factors, swept by our own multi-RHS kernels (SuperLU's solve is slow for many
        # dense right-hand sides); Pr A Pc = L U
        self._L = lu.L.tocsc()
        self._L.sort_indices()
        self._U = lu.U.tocsc()
        self._U.sort_indices()
        self._perm_r, self._perm_c = lu.perm_r, lu.perm_c
        self.factor_nnz = int(self._L.nnz + self._U.nnz)
        self.seconds_factor = time.perf_counter() - t0

    @property
    def V(self) -> int:
        return self.neutral.shape[0]

    def rhs(self, G) -> np.ndarray:
        """Right-hand sides (V, 3k) of gradient offsets ``G = S - I`` (k, M, 3, 3) on every
        triangle of the mesh (degenerate ones ignored); column ``3 i + c`` is coordinate c of
        shape i."""
        G = np.asarray(G)[:, self.valid]
        k, n = G.shape[0], G.shape[1]
        # per triangle corner m and coordinate c: w sum_r C[m, r] G[c, r], one batched matrix
        # product per triangle (corners x r) @ (r x shapes*coordinates); rows (j, m), columns (k, c)
        Gt = G.transpose(1, 3, 0, 2).reshape(n, 3, 3 * k)
        P = np.matmul(self._C, Gt)
        P *= self._w[:, None, None]
        return np.asarray(self._scatter @ P.reshape(3 * n, 3 * k))

    def rhs_from_shapes(self, source_neutral, deltas, source_inverses, source_faces=None,
                        triangles=None, rotation=None) -> np.ndarray:
        """Right-hand sides (V, 3k) of source shapes ``source_neutral + deltas`` (k, Vs, 3).

        ``source_inverses``: the source neutral's frame inverses (Ms, 3, 3). Same topology by
        default; for another, ``source_faces`` (Ms, 3), ``triangles`` (M,) the source triangle
        each target triangle copies and ``rotation`` (3, 3) from the source's frame to the
        target's (gradients are conjugated by it)."""
        from ._kernels import rhs_from_shapes

        sf = self.faces if source_faces is None else np.ascontiguousarray(source_faces, dtype=np.int64)
        tri = np.arange(len(self.faces)) if triangles is None else np.ascontiguousarray(triangles, dtype=np.int64)
        R = np.eye(3) if rotation is None else np.ascontiguousarray(rotation, dtype=np.float64)
        out = np.zeros((3 * deltas.shape[0], self.V))
        rhs_from_shapes(np.ascontiguousarray(source_neutral, dtype=np.float64),
                        np.ascontiguousarray(deltas, dtype=np.float64), sf,
                        np.ascontiguousarray(source_inverses), tri, R, self.faces, self.valid,
                        self._C, self._w, out)
        return out.T

    def back_substitute(self, b) -> np.ndarray:
        """``L_ff^-1 b`` for b (F, r), through the stored factors."""
        from ._kernels import lower_solve, upper_solve
        from ..threads import cores

        F, r = b.shape
        nb = max(1, min(cores(), r // MIN_BLOCK))
        width = -(-r // nb)
        # right-hand sides in nb contiguous blocks (zero-padded), one per thread, permuted rows
        pb = np.zeros((F, nb * width))
        pb[self._perm_r, :r] = b
        y = np.ascontiguousarray(pb.reshape(F, nb, width).transpose(1, 0, 2))
        lower_solve(self._L.indptr, self._L.indices, self._L.data, y)
        upper_solve(self._U.indptr, self._U.indices, self._U.data, y)
        out = y.transpose(1, 0, 2).reshape(F, nb * width)[:, :r]
        return out[self._perm_c]

    def solve(self, rhs, fixed_values) -> np.ndarray:
        """Displacements (k, V, 3) from ``rhs`` (V, 3k) and the fixed vertices' displacements
        ``fixed_values`` (k, len(fixed), 3) (gauge vertices: 0)."""
        k = rhs.shape[1] // 3
        uf = np.asarray(fixed_values).transpose(1, 0, 2).reshape(len(self.fixed), 3 * k)
        b = rhs[self.free] - self._L_fx @ uf
        x = self.back_substitute(b)
        out = np.empty((self.V, 3 * k))
        out[self.free] = x
        out[self.fixed] = uf
        return out.reshape(self.V, k, 3).transpose(1, 0, 2)
