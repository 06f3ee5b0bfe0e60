"""Where a target mesh of another topology sits on the source: marker pairs and the saved
correspondence of deformation transfer (Sumner & Popović 2004 §5, paper 001 §8.1).

A :class:`Correspondence` holds, for each target triangle, the source triangle whose
deformation it copies, and for each target vertex a point on the source surface (a source
triangle and barycentric coordinates), plus the rotation from the source's frame to the
target's (the markers' similarity): deformation gradients are conjugated by it and motion
vectors rotated, so a source and a target posed differently still transfer.
"""

from __future__ import annotations

import csv
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, FormatError, ShapeError, unparsable

__all__ = ["Correspondence", "read_markers", "MIN_MARKERS"]

#: Marker pairs needed at least: a similarity needs 3 points off a line; a few more make the
#: first alignment robust to one badly placed marker.
MIN_MARKERS = 4


def read_markers(path, n_source: int, n_target: int) -> np.ndarray:
    """Marker pairs (P, 2) int of a CSV with header ``source,target`` (an optional third column,
    ``name``, documents each pair); ids must lie on their meshes and not repeat."""
    p = Path(path)
    try:
        rows = [r for r in csv.reader(p.read_text(encoding="utf-8-sig").splitlines()) if r and any(c.strip() for c in r)]
    except UnicodeDecodeError:
        raise FormatError(p, "a marker CSV must be UTF-8 text") from None
    if not rows or [c.strip().lower() for c in rows[0][:2]] != ["source", "target"]:
        raise FormatError(p, "the header must be source,target[,name]")
    pairs = []
    for i, r in enumerate(rows[1:], start=2):
        try:
            a, b = int(r[0]), int(r[1])
        except (ValueError, IndexError):
            raise FormatError(p, f"line {i}: expected two integer vertex ids; got {','.join(r)!r}") from None
        if not 0 <= a < n_source:
            raise FormatError(p, f"line {i}: source vertex {a} is out of range (the source has {n_source} vertices)")
        if not 0 <= b < n_target:
            raise FormatError(p, f"line {i}: target vertex {b} is out of range (the target has {n_target} vertices)")
        pairs.append((a, b))
    arr = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    if len(arr) < MIN_MARKERS:
        raise FormatError(p, f"too few markers: {len(arr)} pairs; at least {MIN_MARKERS} are needed")
    for col, side in ((0, "source"), (1, "target")):
        if len(np.unique(arr[:, col])) != len(arr):
            raise FormatError(p, f"a {side} vertex appears in two marker pairs")
    return arr


@dataclass(frozen=True, eq=False)
class Correspondence:
    """Target -> source correspondence for deformation transfer.

    Attributes
    ----------
    triangles : (M', ) int          source triangle copied by each target triangle
    vertex_triangles : (V',) int    source triangle under each target vertex
    barycentric : (V', 3) array     the point's coordinates in that triangle
    rotation : (3, 3) array         source frame -> target frame
    n_source_vertices, n_source_faces : int   what it was made for (checked on use)
    """

    triangles: np.ndarray
    vertex_triangles: np.ndarray
    barycentric: np.ndarray
    rotation: np.ndarray
    n_source_vertices: int
    n_source_faces: int

    @property
    def n_target_vertices(self) -> int:
        return len(self.vertex_triangles)

    @property
    def n_target_faces(self) -> int:
        return len(self.triangles)

    def _check(self, faces) -> None:
        if len(faces) != self.n_source_faces:
            raise ShapeError(f"the correspondence was made for a source of {self.n_source_faces} "
                             f"triangles; this source has {len(faces)}")

    def values_on(self, values, faces) -> np.ndarray:
        """Per-vertex source values (k, V, c) at the target's vertices: (k, V', c)."""
        self._check(faces)
        v = np.asarray(values)
        corners = np.asarray(faces)[self.vertex_triangles]  # (V', 3)
        return np.einsum("kvjc,vj->kvc", v[:, corners], self.barycentric)

    def vectors_on(self, deltas, faces) -> np.ndarray:
        """Source motion vectors (k, V, 3) at the target's vertices, in the target's frame."""
        return self.values_on(deltas, faces) @ self.rotation.T

    def points_on(self, positions, faces) -> np.ndarray:
        """The source surface points (V', 3) of the target's vertices, rotated into the
        target's frame (not scaled: the size ratio stays measurable)."""
        return self.values_on(np.asarray(positions)[None], faces)[0] @ self.rotation.T

    def save(self, path) -> Path:
        from ..atomic import atomic_path

        p = Path(path)
        with atomic_path(p, suffix=".npz.tmp") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, kind=np.array("blendrig.correspondence"), triangles=self.triangles,
                         vertex_triangles=self.vertex_triangles, barycentric=self.barycentric,
                         rotation=self.rotation,
                         source=np.array([self.n_source_vertices, self.n_source_faces]))
        return p

    @classmethod
    def load(cls, path) -> "Correspondence":
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                if str(z["kind"]) != "blendrig.correspondence":
                    raise FormatError(p, "not a blendrig correspondence file")
                out = cls(np.asarray(z["triangles"], np.int64), np.asarray(z["vertex_triangles"], np.int64),
                          np.asarray(z["barycentric"], np.float64), np.asarray(z["rotation"], np.float64),
                          int(z["source"][0]), int(z["source"][1]))
        except (OSError, KeyError, ValueError, IndexError, EOFError, zipfile.BadZipFile, *unparsable()) as exc:
            raise FormatError(p, f"cannot read a correspondence ({type(exc).__name__}: {exc})") from None
        if out.barycentric.shape != (out.n_target_vertices, 3) or out.rotation.shape != (3, 3):
            raise FormatError(p, "the correspondence's arrays do not fit together")
        for arr in (out.triangles, out.vertex_triangles):
            if arr.size and (arr.min() < 0 or arr.max() >= out.n_source_faces):
                raise FormatError(p, "the correspondence names source triangles out of range")
        if not np.isfinite(out.barycentric).all() or not np.isfinite(out.rotation).all():
            raise FormatError(p, "the correspondence holds NaN or inf")
        return out

    def check_source(self, n_vertices: int, n_faces: int) -> None:
        if (n_vertices, n_faces) != (self.n_source_vertices, self.n_source_faces):
            raise BlendrigError(f"the correspondence is for a source of {self.n_source_vertices} vertices "
                                f"and {self.n_source_faces} triangles; this source has {n_vertices} and {n_faces}")
