"""Vertex normals of many frames at once: the kernel behind :func:`blendrig.geometry.vertex_normals`
for batches (a rig's every target, written as glTF NORMAL deltas).

One pass over the faces per frame, adding each face's area-weighted normal to its three
corners in face order (the order the sparse vertex-face product of the small-batch path sums in),
then normalizing: no (T, M, 3) face-normal array and no (T, M, 3) temporaries.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _accumulate(p, f, out):  # pragma: no cover - numba
    T, M, V = p.shape[0], f.shape[0], p.shape[1]
    for t in range(T):
        for m in range(M):
            a, b, c = f[m, 0], f[m, 1], f[m, 2]
            ux = p[t, b, 0] - p[t, a, 0]
            uy = p[t, b, 1] - p[t, a, 1]
            uz = p[t, b, 2] - p[t, a, 2]
            vx = p[t, c, 0] - p[t, a, 0]
            vy = p[t, c, 1] - p[t, a, 1]
            vz = p[t, c, 2] - p[t, a, 2]
            nx = uy * vz - uz * vy
            ny = uz * vx - ux * vz
            nz = ux * vy - uy * vx
            for k in (a, b, c):
                out[t, k, 0] += nx
                out[t, k, 1] += ny
                out[t, k, 2] += nz
        for v in range(V):
            n = np.sqrt(out[t, v, 0] ** 2 + out[t, v, 1] ** 2 + out[t, v, 2] ** 2)
            if n > 0:
                out[t, v, 0] /= n
                out[t, v, 1] /= n
                out[t, v, 2] /= n


def batch_normals(p: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(T, V, 3) float64 unit vertex normals of (T, V, 3) positions (zero on no face); inputs
    already checked by the caller."""
    out = np.zeros(p.shape, np.float64)
    _accumulate(np.ascontiguousarray(p, np.float64), np.ascontiguousarray(faces, np.int64), out)
    return out
