"""Mesh helpers: triangulating polygons and vertex normals of evaluated frames."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ._validate import as_array
from .errors import ShapeError

__all__ = ["triangulate", "vertex_normals", "face_normals"]


def triangulate(polygons: Sequence[Sequence[int]]) -> tuple[np.ndarray, np.ndarray]:
    """Fan-split polygons consistently: (a,b,c,d) -> (a,b,c), (a,c,d).

    Returns ``faces (M,3)`` and ``polygon_ids (M,)`` (the source polygon of each triangle), so a
    writer can merge the fans back into the original polygons.
    """
    sizes = np.fromiter((len(p) for p in polygons), dtype=np.int64, count=len(polygons))
    if sizes.size and sizes.min() < 3:
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise ShapeError(f"polygon {bad} has {sizes[bad]} corners; faces need at least 3")
    if sizes.size and (sizes == sizes[0]).all():
        P = np.asarray(polygons, dtype=np.int64)
        n = sizes[0]
        fans = np.stack([np.repeat(P[:, :1], n - 2, 1), P[:, 1:-1], P[:, 2:]], axis=-1)
        return fans.reshape(-1, 3), np.repeat(np.arange(len(P)), n - 2)
    faces, ids = [], []
    for i, p in enumerate(polygons):
        for j in range(1, len(p) - 1):
            faces.append((p[0], p[j], p[j + 1]))
            ids.append(i)
    return np.asarray(faces, dtype=np.int64).reshape(-1, 3), np.asarray(ids, dtype=np.int64)


def face_normals(positions, faces) -> np.ndarray:
    """Unnormalized face normals (area-weighted), (..., M, 3)."""
    p = np.asarray(positions)
    f = np.asarray(faces)
    a, b, c = p[..., f[:, 0], :], p[..., f[:, 1], :], p[..., f[:, 2], :]
    return np.cross(b - a, c - a)


def vertex_normals(positions, faces) -> np.ndarray:
    """Area-weighted unit vertex normals for one frame (V,3) or a batch (T,V,3).

    Vertices on no face get a zero normal.
    """
    p = as_array(positions, "positions", (None,) * np.ndim(positions))
    if p.ndim not in (2, 3) or p.shape[-1] != 3:
        raise ShapeError(f"positions must have shape (V, 3) or (T, V, 3); got {p.shape}")
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ShapeError(f"faces must have shape (M, 3); got {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= p.shape[-2]):
        raise ShapeError(f"faces must index vertices 0..{p.shape[-2] - 1}; got values {f.min()}..{f.max()}")
    batch = p if p.ndim == 3 else p[None]
    fn = face_normals(batch, f)
    V, M, T = batch.shape[1], f.shape[0], batch.shape[0]
    import scipy.sparse as sp

    # vertex-face incidence (V, M): each vertex sums the area-weighted normals of its faces
    A = sp.csr_matrix((np.ones(3 * M), (f.ravel(), np.repeat(np.arange(M), 3))), shape=(V, M))
    out = (A @ fn.transpose(1, 0, 2).reshape(M, 3 * T)).reshape(V, T, 3).transpose(1, 0, 2).copy()
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    np.divide(out, norm, out=out, where=norm > 0)
    return out if p.ndim == 3 else out[0]
