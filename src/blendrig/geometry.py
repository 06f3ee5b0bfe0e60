"""Mesh helpers: triangulating polygons and vertex normals of evaluated frames."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .validate import as_array
from .errors import ShapeError

__all__ = ["triangulate", "fan_corners", "vertex_normals", "face_normals"]

# Frames × faces from which vertex_normals runs the compiled kernel (below it, numpy: no numba
# import for a frame or a few).
NUMBA_WORK = 500_000


def fan_corners(sizes) -> tuple[np.ndarray, np.ndarray]:
    """The fan split of polygons stored flat: ``sizes`` (P,) corners per polygon, corners of
    polygon p at ``offset_p .. offset_p + sizes[p] - 1`` of one corner array.

    Returns ``corners (M, 3)`` (positions in the flat corner array: (a,b,c,d) -> (a,b,c),
    (a,c,d)) and ``polygon_ids (M,)``. The one fan split of blendrig: :func:`triangulate`, the
    OBJ and PLY readers use it, so every reader splits a polygon the same way and writers can
    merge the fans back.
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    if sizes.size and sizes.min() < 3:
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise ShapeError(f"polygon {bad} has {sizes[bad]} corners; faces need at least 3")
    ntri = sizes - 2
    offsets = np.cumsum(sizes) - sizes
    poly = np.repeat(np.arange(sizes.shape[0], dtype=np.int64), ntri)
    j = np.arange(poly.shape[0], dtype=np.int64) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
    c0 = offsets[poly]
    return np.stack([c0, c0 + j, c0 + j + 1], axis=1), poly


def triangulate(polygons: Sequence[Sequence[int]]) -> tuple[np.ndarray, np.ndarray]:
    """Fan-split polygons consistently: (a,b,c,d) -> (a,b,c), (a,c,d).

    Returns ``faces (M,3)`` and ``polygon_ids (M,)`` (the source polygon of each triangle), so a
    writer can merge the fans back into the original polygons.
    """
    sizes = np.fromiter((len(p) for p in polygons), dtype=np.int64, count=len(polygons))
    flat = np.fromiter((v for p in polygons for v in p), dtype=np.int64, count=int(sizes.sum()))
    corners, poly = fan_corners(sizes)
    return flat[corners].reshape(-1, 3), poly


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
    if batch.shape[0] * f.shape[0] >= NUMBA_WORK:
        # many frames (a rig's targets): one compiled pass over the faces per frame, the same
        # sums in the same order (bit-identical), ~25x faster than the arrays below
        from ._normals import batch_normals

        out = batch_normals(batch, f)
        return out if p.ndim == 3 else out[0]
    fn = face_normals(batch, f)
    V, M, T = batch.shape[1], f.shape[0], batch.shape[0]
    import scipy.sparse as sp

    # vertex-face incidence (V, M): each vertex sums the area-weighted normals of its faces
    A = sp.csr_matrix((np.ones(3 * M), (f.ravel(), np.repeat(np.arange(M), 3))), shape=(V, M))
    out = (A @ fn.transpose(1, 0, 2).reshape(M, 3 * T)).reshape(V, T, 3).transpose(1, 0, 2).copy()
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    np.divide(out, norm, out=out, where=norm > 0)
    return out if p.ndim == 3 else out[0]
