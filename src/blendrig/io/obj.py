"""Wavefront OBJ meshes and OBJ-folder rigs.

A rig is a neutral OBJ plus target OBJs of the same topology (ARCHITECTURE.md "OBJ folder").
Vertex order and count are kept exactly: OBJ indexes positions and texture coordinates
separately (ICT: 26,719 positions, 28,911 UVs), so UVs are kept per face corner (M,3,2) and
vertices are never split at UV seams here. Polygons are fan-split as
:func:`blendrig.geometry.triangulate` does, with ``polygon_ids`` so writers restore them.

Parsing is vectorised: the lines of one kind (``v``, ``vt``, ``f``) are joined and parsed by numpy
in one call; target files parse only their ``v`` lines and compare their face lines byte-wise
with the neutral's (a full face parse happens only when the bytes differ).

A file cut short is refused as truncated when its last data line (``v``, ``vt``, ``vn``, ``f``
...) has no newline — every writer ends its lines (ICT's, MediaPipe's and blendrig's files do),
and a cut at a random byte lands mid-line in all but one case in ~30 — or when it has texture
coordinates or normals but no faces (writers put faces last). A cut exactly at a line end inside
the vertices cannot be told from a point cloud (a valid OBJ) and reads as one. Texture and
normal indices are checked against the ``vt``/``vn`` lines wherever a corner gives one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, FormatError
from . import _as_path
from ..geometry import fan_corners
from ..rig import Rig
from ._text import _WS, check_complete as _check_complete, check_finite, format_rows, parse_numbers, token_counts

__all__ = ["read_obj", "write_obj", "read_obj_rig", "write_obj_rig"]


@dataclass
class _Obj:
    positions: np.ndarray  # (V,3)
    sizes: np.ndarray | None  # (P,) corners per polygon
    vidx: np.ndarray | None  # (C,) 0-based position index per corner
    tidx: np.ndarray | None  # (C,) 0-based texcoord index per corner, or None
    texcoords: np.ndarray | None  # (N,2)
    face_bytes: bytes = b""

    def triangles(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Fan triangles (M,3), per-corner UVs (M,3,2) or None, polygon_ids (M,)."""
        return _fan(self.sizes, self.vidx, self.tidx, self.texcoords)


def _fan(sizes, vidx, tidx, texcoords):
    """Fan triangles of flat corner arrays (:func:`blendrig.geometry.fan_corners`)."""
    corners, poly = fan_corners(sizes)
    faces = vidx[corners]
    uvs = None if tidx is None else texcoords[tidx[corners]]
    return faces, uvs, poly


class _Lines:
    """The lines of a text file, classified by keyword with numpy (no per-line Python loop).

    The data gets a leading newline so every line (the first too) starts after a ``\\n``; the
    payload of selected lines keeps those newlines as separators.
    """

    def __init__(self, data: bytes):
        if data[:1] in (b" ", b"\t") or b"\n " in data or b"\n\t" in data:
            data = b"\n".join(ln.lstrip() for ln in data.split(b"\n"))
        a = np.frombuffer(b"\n" + data, dtype=np.uint8).copy()
        nl = np.flatnonzero(a == 10)
        self.a, self.nl = a, nl
        self.lengths = np.diff(np.append(nl, a.shape[0]))
        if 35 in a:  # '#': blank inline comments (whole comment lines are never selected)
            hashes = np.flatnonzero(a == 35)
            line = np.searchsorted(nl, hashes, side="right") - 1
            inline = np.unique(line[a[np.minimum(nl[line] + 1, a.shape[0] - 1)] != 35])
            for i in inline.tolist():
                lo, hi = nl[i], nl[i] + self.lengths[i]
                cut = lo + int(np.flatnonzero(a[lo:hi] == 35)[0])
                a[cut:hi] = 32

    def select(self, key: bytes) -> tuple[np.ndarray, bytes]:
        """0-based line numbers and the joined payload (keyword blanked) of lines ``key ...``."""
        a, nl, n = self.a, self.nl, len(key)
        last = a.shape[0] - 1
        sel = np.ones(nl.shape[0], dtype=bool)
        for j, ch in enumerate(key):
            sel &= a[np.minimum(nl + 1 + j, last)] == ch
        sel &= _WS[a[np.minimum(nl + 1 + n, last)]] & (nl + 1 + n <= last)
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            return idx, b""
        for j in range(n):  # blank the keyword in place: no other key matches these lines
            a[nl[idx] + 1 + j] = 32
        return idx, a[np.repeat(sel, self.lengths)].tobytes()


def _rows(path, idx, payload, what, min_tokens, take, dtype=np.float64):
    """Parse the selected lines into (N, take) values; lines with fewer than ``take`` tokens
    (but at least ``min_tokens``) are padded with 0, extra tokens (vertex colours) dropped."""
    n = idx.shape[0]
    if n == 0:
        return np.zeros((0, take), dtype=dtype)
    counts = token_counts(payload, n)
    if counts.min() < min_tokens:
        bad = int(np.flatnonzero(counts < min_tokens)[0])
        raise FormatError(path, f"line {idx[bad] + 1}: a {what} needs at least {min_tokens} numbers; got {counts[bad]}")
    vals = parse_numbers(payload, int(counts.sum()), dtype, path, what, idx + 1)
    if (counts == take).all():
        return vals.reshape(n, take)
    off = np.cumsum(counts) - counts
    out = np.zeros((n, take), dtype=dtype)
    for c in range(take):
        has = counts > c
        out[has, c] = vals[off[has] + c]
    return out


def _read(path: Path) -> bytes:
    from ..validate import check_memory

    try:
        size = path.stat().st_size
    except OSError as exc:
        raise FormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    check_memory(size * OBJ_BYTES_PER_BYTE, f"reading {path.name} ({size:,} bytes of OBJ)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if b"\0" in data[:4096]:
        raise FormatError(path, "not a text OBJ file (binary data)")
    _check_complete(path, data)
    return data


def _parse(path: Path, *, faces: bool = True) -> _Obj:
    lines = _Lines(_read(path))
    vi, vp = lines.select(b"v")
    positions = _rows(path, vi, vp, "vertex", 3, 3)
    check_finite(positions, path, "vertex", vi + 1)
    fi, fp = lines.select(b"f")
    obj = _Obj(positions, None, None, None, None, fp)
    if not faces:
        return obj
    ti, tp = lines.select(b"vt")
    texcoords = _rows(path, ti, tp, "texture coordinate", 1, 2)
    check_finite(texcoords, path, "texture coordinate", ti + 1)
    obj.texcoords = texcoords
    ni, _ = lines.select(b"vn")
    if fi.size == 0 and (ti.size or ni.size):
        # texture coordinates and normals exist for faces, which every writer puts after them
        raise FormatError(path, f"the file has {ti.size} texture coordinates and {ni.size} normals but no "
                                "faces: it looks truncated (faces come last in an OBJ)")
    _parse_faces(path, obj, fi, vi, ti, ni)
    return obj


#: Face lines parsed at a time: each block's indices are checked before the next is read (a
#: bad index is named without parsing the rest), and the parse's temporary arrays stay a
#: block's size, not the file's.
FACE_BLOCK = 1 << 18
#: Peak bytes the reader holds per byte of the file (its copy, the selected lines, a block's
#: temporaries, the arrays it returns): the file's size times this is budgeted against the
#: memory limit before parsing.
OBJ_BYTES_PER_BYTE = 12


def _parse_faces(path, obj: _Obj, fi, vi, ti, ni) -> None:
    P = fi.shape[0]
    joined = obj.face_bytes
    if P <= FACE_BLOCK:
        blocks = [_face_block(path, obj, joined, fi, vi, ti, ni)]
    else:
        # every selected line starts after its own "\n": line k's bytes start at starts[k]
        starts = np.flatnonzero(np.frombuffer(joined, dtype=np.uint8) == 10)
        blocks = []
        for lo in range(0, P, FACE_BLOCK):
            hi = min(P, lo + FACE_BLOCK)
            end = int(starts[hi]) if hi < P else len(joined)
            blocks.append(_face_block(path, obj, joined[int(starts[lo]):end], fi[lo:hi], vi, ti, ni))
        del starts
    obj.sizes = np.concatenate([b[0] for b in blocks])
    obj.vidx = np.concatenate([b[1] for b in blocks])
    if all(b[2] is not None for b in blocks):
        obj.tidx = np.concatenate([b[2] for b in blocks])


def _face_block(path, obj: _Obj, joined: bytes, fi, vi, ti, ni):
    """(sizes, vertex indices, texture indices or None) of the face lines ``fi`` (their bytes
    ``joined``), every index checked."""
    P = fi.shape[0]
    sizes = token_counts(joined, P)
    if P and sizes.min() < 3:
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise FormatError(path, f"line {fi[bad] + 1}: a face needs at least 3 corners; got {sizes[bad]}")
    C = int(sizes.sum())
    fields = np.ones(C, dtype=np.int64)  # numbers per corner: v, v/vt, v/vt/vn (v//vn -> v/0/vn)
    if b"/" in joined:
        # 'v//vn' has no texture index: write 0 there (never a valid OBJ index)
        norm = joined.replace(b"//", b"/0/")
        for ws in (b" ", b"\n", b"\t", b"\r"):
            norm = norm.replace(b"/" + ws, b"/0" + ws)
        if norm.endswith(b"/"):
            norm += b"0"
        a = np.frombuffer(norm, dtype=np.uint8)
        ws = _WS[a]
        starts = ~ws
        starts[1:] &= ws[:-1]
        tok = np.cumsum(starts) - 1
        fields += np.bincount(tok[a == 47], minlength=C)[:C]
        del a, ws, starts, tok
        if (fields > 3).any():
            line = int(np.searchsorted(np.cumsum(sizes), int(np.flatnonzero(fields > 3)[0]), side="right"))
            raise FormatError(path, f"line {fi[line] + 1}: a face corner has more than v/vt/vn")
        joined = norm.replace(b"/", b" ")
        del norm
    ints = parse_numbers(joined, int(fields.sum()), np.int64, path, "face", fi + 1)
    off = np.cumsum(fields) - fields
    line_of_corner = np.repeat(np.arange(P), sizes)
    vidx = _resolve(path, ints[off], vi, fi, line_of_corner, obj.positions.shape[0], "vertex")
    # texture and normal indices are checked wherever they are given (a corner without one
    # is 0 here), so 'f 1/99 2 3' is an error even though these faces keep no UVs
    tidx = None
    has_t = fields >= 2
    t = np.where(has_t, ints[np.minimum(off + 1, ints.shape[0] - 1)], 0) if C else np.zeros(0, np.int64)
    given = t != 0
    if given.any():
        idx = _resolve(path, t[given], ti, fi, line_of_corner[given], obj.texcoords.shape[0], "texture coordinate")
        if given.all():
            tidx = idx
    n = np.where(fields >= 3, ints[np.minimum(off + 2, ints.shape[0] - 1)], 0) if C else np.zeros(0, np.int64)
    if (n != 0).any():
        _resolve(path, n[n != 0], ni, fi, line_of_corner[n != 0], ni.shape[0], "normal")
    return sizes, vidx, tidx


def _resolve(path, raw, decl_lines, face_lines, line_of_corner, n, what) -> np.ndarray:
    """1-based and negative (relative) OBJ indices -> 0-based, checked against ``n`` items."""
    raw = raw.astype(np.int64)
    idx = raw - 1
    neg = raw < 0
    if neg.any():
        # a negative index counts back from the items declared before that face line
        before = np.searchsorted(decl_lines, face_lines, side="left")
        idx[neg] = raw[neg] + before[line_of_corner[neg]]
    bad = (raw == 0) | (idx < 0) | (idx >= n)
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        raise FormatError(
            path, f"line {face_lines[line_of_corner[c]] + 1}: {what} index {raw[c]} is out of range (the file has {n})"
        )
    return idx


# ---------------------------------------------------------------------- single meshes
def read_obj(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Read one OBJ mesh.

    Returns
    -------
    positions : (V, 3) float64
    faces : (M, 3) int64
        Fan-split polygons.
    uvs : (M, 3, 2) float64 or None
        Texture coordinates per face corner, when every corner has one.
    polygon_ids : (M,) int64
        The source polygon of each triangle.
    """
    from . import check_file

    p = _as_path(path, "path")
    check_file(p, "an OBJ")
    obj = _parse(p)
    faces, uvs, poly = obj.triangles()
    return obj.positions, faces, uvs, poly


# ---------------------------------------------------------------------- rigs
def read_obj_rig(path, *, neutral=None, targets=None, units: str | None = None) -> Rig:
    """Read a rig from an OBJ folder (or its neutral OBJ).

    Parameters
    ----------
    path : path
        The neutral .obj, or the folder holding it.
    neutral : path or str, optional
        The neutral file (a name inside the folder, or a path) when no file name says "neutral".
    targets : path or sequence of paths, optional
        A folder of target OBJs or the target files; default the folder rule of ARCHITECTURE.md
        (a subfolder ``expressions``/``targets``/``shapes``/``blendshapes`` beside the neutral,
        else the other OBJs beside it), sorted by file name.
    units : str, optional
        OBJ has no units; "cm" for ICT.

    A ``blendrig.json`` sidecar beside the neutral (written by :func:`write_obj_rig`) restores
    the target order, in-betweens, combinations, limits, masks and metadata.
    """
    from ._folder import count_mismatch, find_rig_files, read_sidecar_rig
    from .npz import check_units

    check_units(units)
    files = find_rig_files(path, ".obj", neutral=neutral, targets=targets)
    base = _parse(files.neutral)
    faces, uvs, poly = base.triangles()

    def load_target(f: Path) -> np.ndarray:
        t = _parse(f, faces=False)
        if t.positions.shape[0] != base.positions.shape[0]:
            raise FormatError(f, count_mismatch(files, f, t.positions.shape[0], base.positions.shape[0]))
        if t.face_bytes != base.face_bytes:
            _same_faces(f, files.neutral, base)
        return t.positions

    return read_sidecar_rig(files, base.positions, faces, uvs, poly, load_target, units)


def _same_faces(f: Path, neutral: Path, base: _Obj) -> None:
    full = _parse(f)
    if full.sizes.shape != base.sizes.shape:
        raise FormatError(f, f"target has {full.sizes.shape[0]} faces; the neutral {neutral.name} has {base.sizes.shape[0]}")
    if not (np.array_equal(full.sizes, base.sizes) and np.array_equal(full.vidx, base.vidx)):
        cf = np.repeat(np.arange(full.sizes.shape[0]), full.sizes)
        diff = np.flatnonzero(full.vidx != base.vidx) if np.array_equal(full.sizes, base.sizes) else np.flatnonzero(full.sizes != base.sizes)
        k = int(cf[diff[0]]) if np.array_equal(full.sizes, base.sizes) else int(diff[0])
        raise FormatError(f, f"target faces differ from the neutral {neutral.name}'s (first at face {k}): a target must have the same topology")


# ---------------------------------------------------------------------- writing
def _polygons(faces: np.ndarray, uvs: np.ndarray | None, polygon_ids: np.ndarray | None):
    """Merge fan triangles back into polygons.

    A triangle joins the previous one when it has the same polygon id and continues its fan
    ((a,b,c) then (a,c,d), UVs alike). Returns the selected corners (C,2) as (triangle, corner)
    pairs in polygon order and the polygon sizes (P,).
    """
    M = faces.shape[0]
    merge = np.zeros(M, dtype=bool)
    if polygon_ids is not None and M > 1:
        f0, f1 = faces[:-1], faces[1:]
        m = (polygon_ids[1:] == polygon_ids[:-1]) & (f1[:, 0] == f0[:, 0]) & (f1[:, 1] == f0[:, 2])
        if uvs is not None:
            m &= (uvs[1:, 0] == uvs[:-1, 0]).all(-1) & (uvs[1:, 1] == uvs[:-1, 2]).all(-1)
        merge[1:] = m
    take = np.zeros((M, 3), dtype=bool)
    take[~merge] = True
    take[merge, 2] = True
    tri, corner = np.nonzero(take)  # row-major: each polygon's corners in fan order
    starts = np.flatnonzero(~merge)
    sizes = np.diff(np.append(starts, M)) + 2
    return tri, corner, sizes


class _FaceBlock:
    """The ``vt`` and ``f`` lines of a mesh, formatted once and shared by all targets."""

    def __init__(self, faces, uvs=None, polygon_ids=None):
        tri, corner, sizes = _polygons(faces, uvs, polygon_ids)
        vidx = faces[tri, corner] + 1
        text = []
        if uvs is not None:
            cu = uvs[tri, corner]
            uniq, first, inv = np.unique(cu, axis=0, return_index=True, return_inverse=True)
            order = np.argsort(first, kind="stable")  # vt in order of first use
            rank = np.empty_like(order)
            rank[order] = np.arange(order.shape[0])
            text.append(format_rows("vt %r %r\n", uniq[order]))
            ints = np.stack([vidx, rank[inv.ravel()] + 1], axis=1).ravel()
            corner_fmt = " %d/%d"
        else:
            ints = vidx
            corner_fmt = " %d"
        template = "".join("f" + corner_fmt * s + "\n" for s in sizes.tolist())
        text.append(template % tuple(ints.tolist()))
        self.text = "".join(text)


def _validate_mesh(positions, faces, uvs, polygon_ids):
    from ..validate import as_array
    from ..errors import ShapeError

    pos = as_array(positions, "positions", (None, 3))
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and f.dtype.kind not in "iu"):
        raise ShapeError(f"faces must be an (M, 3) integer array; got shape {f.shape}, dtype {f.dtype}")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= pos.shape[0]):
        raise ShapeError(f"faces must index vertices 0..{pos.shape[0] - 1}; got {f.min()}..{f.max()}")
    uv = None if uvs is None else as_array(uvs, "uvs", (f.shape[0], 3, 2))
    pid = None if polygon_ids is None else as_array(polygon_ids, "polygon_ids", (f.shape[0],), dtype=np.int64)
    return pos, f, uv, pid


def _write_text(path: Path, header: str, positions: np.ndarray, block: _FaceBlock) -> None:
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(header)
        fh.write(format_rows("v %r %r %r\n", positions))
        fh.write(block.text)


def write_obj(path, positions, faces, uvs=None, polygon_ids=None) -> Path:
    """Write one OBJ mesh (atomically).

    Parameters
    ----------
    positions : (V, 3) array
    faces : (M, 3) int array
    uvs : (M, 3, 2) array, optional
        Per-corner texture coordinates, written as deduplicated ``vt`` lines.
    polygon_ids : (M,) int array, optional
        Fans of one polygon are merged back into that polygon.

    Coordinates are written with Python's shortest round-trip repr, so reading gives the same
    float64 values.
    """
    from ..atomic import atomic_path

    pos, f, uv, pid = _validate_mesh(positions, faces, uvs, polygon_ids)
    block = _FaceBlock(f, uv, pid)
    p = _as_path(path, "path")
    with atomic_path(p) as tmp:
        _write_text(tmp, "# written by blendrig\n", pos, block)
    return p


def single_mesh_path(rig: Rig, path, suffix: str) -> Path | None:
    """The file to write ``rig`` to as one mesh when ``path`` names a mesh file (it ends in
    ``suffix`` and is not an existing folder), else None (write a rig folder).

    A mesh file holds one mesh, so a rig with targets cannot go there: that is a BlendrigError
    naming the folder path that would hold it.
    """
    p = _as_path(path, "path")
    if p.suffix.lower() != suffix or p.is_dir():
        return None
    n = rig.K + len(rig.inbetweens) + len(rig.combinations)
    if n:
        kind = suffix[1:].upper()
        raise BlendrigError(
            f"{p}: a {suffix} file holds one mesh, and this rig has {rig.K} target(s)"
            + (f" and {n - rig.K} in-between/combination shape(s)" if n > rig.K else "")
            + f"; give a folder path (e.g. {p.with_suffix('')}/) to write neutral{suffix} and one "
            f"{kind} per target there")
    return p


def write_obj_rig(rig: Rig, folder, *, overwrite: bool = False) -> Path:
    """Write ``rig`` as an OBJ folder (atomically).

    Layout: ``neutral.obj``; ``expressions/<name>.obj`` per target (whole shapes b0 + d_k);
    ``inbetweens/<target>~<weight>.obj`` and ``combinations/<a>+<b>.obj`` (b0 + the corrective
    delta); ``blendrig.json`` (target order, file-name map, in-between and combination rules,
    limits, muted, default weights, units, parts, metadata) and ``masks.npz`` when the rig has
    masks. :func:`read_obj_rig` restores the rig from it. Names are made file-safe (``*`` ->
    ``+``, ``@`` -> ``~``); the sidecar maps files back to names.

    An existing folder is replaced only when it holds a blendrig sidecar or ``overwrite`` is True.

    A path ending in ``.obj`` that is not an existing folder names one OBJ file, which holds one
    mesh: a rig without targets is written as that mesh (its neutral, with uvs and polygons);
    a rig with targets raises a BlendrigError that asks for a folder path instead.
    """
    from ._folder import write_rig_folder

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    single = single_mesh_path(rig, folder, ".obj")
    if single is not None:
        return write_obj(single, rig.neutral, rig.faces, rig.uvs, rig.polygon_ids)
    block = _FaceBlock(rig.faces, rig.uvs, rig.polygon_ids)
    header = "# written by blendrig\n"
    return write_rig_folder(
        rig, folder, ".obj", lambda path, positions: _write_text(path, header, positions, block),
        polygons=rig.polygon_ids is not None, uvs=rig.uvs is not None, overwrite=overwrite,
    )
