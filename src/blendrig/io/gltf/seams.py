"""Vertex identity across seams (private): splitting at uv seams, and the one weld key of both glTF
normal writers (a new file's, an edited file's authored normals)."""

from __future__ import annotations

import numpy as np

from ...geometry import vertex_normals


def split_at_seams(faces: np.ndarray, uvs: np.ndarray | None, V: int):
    """One output vertex per distinct (vertex, uv) pair of the face corners.

    Returns ``vertex_map (V_out,)`` (original vertex of each output vertex, ascending),
    ``out_faces (M, 3)`` and ``out_uvs (V_out, 2) | None``. Vertices on no face are kept (with uv
    (0, 0)) so that the map covers every original vertex. Without uvs nothing is split.
    """
    if uvs is None:
        return np.arange(V, dtype=np.int64), faces, None
    vid = faces.reshape(-1)
    uv = uvs.reshape(-1, 2) + 0.0  # + 0.0 turns -0.0 into 0.0, so the bit patterns compare equal
    lonely = np.setdiff1d(np.arange(V), vid)
    vid = np.concatenate([vid, lonely])
    uv = np.concatenate([uv, np.zeros((lonely.size, 2))])
    key = np.column_stack([vid, uv.view(np.int64)])
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    vertex_map = uniq[:, 0]
    out_uvs = np.ascontiguousarray(uniq[:, 1:]).view(np.float64)
    return vertex_map, inverse[: faces.size].reshape(-1, 3), out_uvs


def weld(positions: np.ndarray, deltas: np.ndarray, normals: np.ndarray | None = None):
    """The copies of each vertex: ``(first, inverse)`` of the vertices that coincide in
    ``positions`` (V, 3) *and* in every one of ``deltas`` (n, V, 3) — and, when given, whose
    ``normals`` (V, 3) agree to 4 decimals (a hard edge keeps its sides). ``first`` (V',)
    picks one vertex of each group, ``inverse`` (V,) is each vertex's group; the one weld key
    of both glTF normal writers (:func:`target_normals`, ``gltf_keep.authored_normal_deltas``).
    """
    V = positions.shape[0]
    parts = [positions] + ([np.round(normals, 4)] if normals is not None else [])
    key = np.concatenate(parts + [deltas.transpose(1, 0, 2).reshape(V, -1)], axis=1) + 0.0  # -0.0 == 0.0
    key = np.ascontiguousarray(key).view(np.dtype((np.void, key.dtype.itemsize * key.shape[1]))).ravel()
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def welded_normal_deltas(p0: np.ndarray, deltas: np.ndarray, first: np.ndarray, faces: np.ndarray,
                         n0: np.ndarray, *, chunk: int = 32) -> np.ndarray:
    """(n, V', 3) change of the area-weighted vertex normals of the welded mesh ``p0`` (V', 3),
    ``faces`` into it, under each of ``deltas`` (n, V, 3) taken at the welded vertices ``first``
    (:func:`weld`), against its normals ``n0`` (a vertex whose shape has no normal keeps ``n0``:
    a zero delta). ``chunk`` shapes at a time."""
    out = np.empty((deltas.shape[0], p0.shape[0], 3))
    for s in range(0, deltas.shape[0], chunk):
        nk = vertex_normals(p0[None] + deltas[s:s + chunk][:, first], faces)
        nk = np.where(np.any(nk != 0, axis=2, keepdims=True), nk, n0[None])
        out[s:s + chunk] = nk - n0[None]
    return out
