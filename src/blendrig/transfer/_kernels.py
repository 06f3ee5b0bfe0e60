"""numba kernels of deformation transfer (private): right-hand sides straight from the source
shapes, flipped-triangle counts, and triangular solves with many right-hand sides.

Why not numpy: the per-triangle 3x3 products over (shapes x triangles) make (k, M, 3, 3)
temporaries and einsum calls that cost several seconds on ICT's 52k triangles; fused here they
are one pass. SuperLU's own solve with 171 dense right-hand sides took 2.6-4.9 s on this shared
2-core machine; the same factors swept here, the right-hand sides split across threads, take a
fraction of that (benchmarks/bench_transfer.py prints both).

Compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["rhs_from_shapes", "count_flipped", "lower_solve", "upper_solve"]

# a triangle counts as flipped when its normal's component along the rest normal is below
# -FLIP_TOLERANCE times the rest normal's length (both area-weighted)
FLIP_TOLERANCE = 1e-6


@njit(cache=True, parallel=True)
def rhs_from_shapes(neutral, deltas, src_faces, src_inv, tri_map, R, faces, valid, C, w, out):  # pragma: no cover - numba
    """``out (3k, V)`` += the right-hand sides of source shapes ``neutral + deltas[i]``, row
    ``3 i + c`` for coordinate c of shape i (rows, not columns: threads that write one shape
    each then never share a cache line).

    Target triangle j (index t among the valid ones) copies source triangle ``tri_map[j]``:
    ``G = R (F F0^-1) R^T - I`` with F that triangle's frame in the shape, and its corner m,
    coordinate c gets ``w_t sum_r C[t, m, r] G[c, r]`` (see gradients.PoissonSystem). Same
    topology: ``tri_map`` the identity, ``R`` the identity."""
    k = deltas.shape[0]
    M = faces.shape[0]
    for i in prange(k):
        t = -1
        S = np.empty((3, 3))
        G = np.empty((3, 3))
        for j in range(M):
            if not valid[j]:
                continue
            t += 1
            q = tri_map[j]
            a = src_faces[q, 0]
            b = src_faces[q, 1]
            c = src_faces[q, 2]
            ax = neutral[a, 0] + deltas[i, a, 0]
            ay = neutral[a, 1] + deltas[i, a, 1]
            az = neutral[a, 2] + deltas[i, a, 2]
            e1x = neutral[b, 0] + deltas[i, b, 0] - ax
            e1y = neutral[b, 1] + deltas[i, b, 1] - ay
            e1z = neutral[b, 2] + deltas[i, b, 2] - az
            e2x = neutral[c, 0] + deltas[i, c, 0] - ax
            e2y = neutral[c, 1] + deltas[i, c, 1] - ay
            e2z = neutral[c, 2] + deltas[i, c, 2] - az
            nx = e1y * e2z - e1z * e2y
            ny = e1z * e2x - e1x * e2z
            nz = e1x * e2y - e1y * e2x
            sn = np.sqrt(np.sqrt(nx * nx + ny * ny + nz * nz))
            if sn > 0:
                nx /= sn
                ny /= sn
                nz /= sn
            for cc in range(3):
                if cc == 0:
                    f0, f1, f2 = e1x, e2x, nx
                elif cc == 1:
                    f0, f1, f2 = e1y, e2y, ny
                else:
                    f0, f1, f2 = e1z, e2z, nz
                for r in range(3):
                    S[cc, r] = f0 * src_inv[q, 0, r] + f1 * src_inv[q, 1, r] + f2 * src_inv[q, 2, r]
            if identity_rotation(R):
                for cc in range(3):
                    for r in range(3):
                        G[cc, r] = S[cc, r]
            else:
                for cc in range(3):
                    for r in range(3):
                        acc = 0.0
                        for u in range(3):
                            for v in range(3):
                                acc += R[cc, u] * S[u, v] * R[r, v]
                        G[cc, r] = acc
            for cc in range(3):
                G[cc, cc] -= 1.0
            wt = w[t]
            for cc in range(3):
                row = 3 * i + cc
                for m in range(3):
                    out[row, faces[j, m]] += wt * (C[t, m, 0] * G[cc, 0] + C[t, m, 1] * G[cc, 1] + C[t, m, 2] * G[cc, 2])


@njit(cache=True)
def identity_rotation(R):  # pragma: no cover - numba
    for a in range(3):
        for b in range(3):
            if R[a, b] != (1.0 if a == b else 0.0):
                return False
    return True


@njit(cache=True, parallel=True)
def count_flipped(neutral, deltas, faces, valid, out):  # pragma: no cover - numba
    """``out (k,)``: triangles of ``neutral + deltas[i]`` whose normal opposes the neutral's."""
    for i in prange(deltas.shape[0]):
        n = 0
        for j in range(faces.shape[0]):
            if not valid[j]:
                continue
            a = faces[j, 0]
            b = faces[j, 1]
            c = faces[j, 2]
            p1x = neutral[b, 0] - neutral[a, 0]
            p1y = neutral[b, 1] - neutral[a, 1]
            p1z = neutral[b, 2] - neutral[a, 2]
            p2x = neutral[c, 0] - neutral[a, 0]
            p2y = neutral[c, 1] - neutral[a, 1]
            p2z = neutral[c, 2] - neutral[a, 2]
            q1x = p1x + deltas[i, b, 0] - deltas[i, a, 0]
            q1y = p1y + deltas[i, b, 1] - deltas[i, a, 1]
            q1z = p1z + deltas[i, b, 2] - deltas[i, a, 2]
            q2x = p2x + deltas[i, c, 0] - deltas[i, a, 0]
            q2y = p2y + deltas[i, c, 1] - deltas[i, a, 1]
            q2z = p2z + deltas[i, c, 2] - deltas[i, a, 2]
            n0x = p1y * p2z - p1z * p2y
            n0y = p1z * p2x - p1x * p2z
            n0z = p1x * p2y - p1y * p2x
            dot = n0x * (q1y * q2z - q1z * q2y) + n0y * (q1z * q2x - q1x * q2z) + n0z * (q1x * q2y - q1y * q2x)
            # turned over by more than rounding: a triangle collapsed to (almost) nothing in
            # the shape has a normal of noise, whose sign says nothing
            if dot < -FLIP_TOLERANCE * (n0x * n0x + n0y * n0y + n0z * n0z):
                n += 1
        out[i] = n


@njit(cache=True, parallel=True)
def lower_solve(indptr, indices, data, x):  # pragma: no cover - numba
    """Solve L y = x in place for every block x[b] (n, r); L lower triangular in CSC with the
    diagonal first in each column. One thread per block: a block of a few columns stays in
    cache through the whole sweep (the sweep is memory-bound on the right-hand sides)."""
    n = x.shape[1]
    r = x.shape[2]
    for b in prange(x.shape[0]):
        xb = x[b]
        for j in range(n):
            p0 = indptr[j]
            dj = data[p0]
            for c in range(r):
                xb[j, c] /= dj
            for p in range(p0 + 1, indptr[j + 1]):
                i = indices[p]
                v = data[p]
                for c in range(r):
                    xb[i, c] -= v * xb[j, c]


@njit(cache=True, parallel=True)
def upper_solve(indptr, indices, data, x):  # pragma: no cover - numba
    """Solve U y = x in place for every block x[b]; U upper triangular in CSC with the diagonal
    last in each column."""
    n = x.shape[1]
    r = x.shape[2]
    for b in prange(x.shape[0]):
        xb = x[b]
        for j in range(n - 1, -1, -1):
            p1 = indptr[j + 1] - 1
            dj = data[p1]
            for c in range(r):
                xb[j, c] /= dj
            for p in range(indptr[j], p1):
                i = indices[p]
                v = data[p]
                for c in range(r):
                    xb[i, c] -= v * xb[j, c]
