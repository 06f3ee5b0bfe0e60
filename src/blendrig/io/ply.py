"""PLY meshes (ascii, binary little- and big-endian; written binary little-endian) and PLY
folder rigs (the OBJ folder rule with .ply files).

Our own small parser: only the ``vertex`` (x, y, z; optional u/v, s/t or texture_u/texture_v)
and ``face`` (vertex_indices / vertex_index list) elements are used; other elements and
properties are skipped. plyfile would add a dependency for no gain here: binary files of one
polygon size are read with one structured ``np.frombuffer`` view.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, FormatError
from . import _as_path
from ..rig import Rig
from ._text import check_finite, parse_numbers, token_counts

__all__ = ["read_ply", "write_ply", "read_ply_rig", "write_ply_rig"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}
_UV = (("u", "v"), ("s", "t"), ("texture_u", "texture_v"))


def _header(p: Path, data: bytes):
    if not data.startswith(b"ply"):
        raise FormatError(p, "not a PLY file (it must start with 'ply')")
    end = data.find(b"end_header")
    if end < 0:
        raise FormatError(p, "truncated PLY header (no end_header)")
    nl = data.find(b"\n", end)
    body = nl + 1 if nl >= 0 else len(data)
    fmt, elements = None, []
    for n, raw in enumerate(data[:end].split(b"\n")[1:], start=2):
        words = raw.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
                if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                    raise FormatError(p, f"header line {n}: unknown format {fmt!r}")
            elif words[0] == "element":
                count = int(words[2])
                if count < 0:
                    raise ValueError(count)
                elements.append((words[1], count, []))
            elif words[0] == "property":
                if not elements:
                    raise FormatError(p, f"header line {n}: property before any element")
                if words[1] == "list":
                    count_t, item_t = _TYPES[words[2]], _TYPES[words[3]]
                    if count_t[0] == "f" or (words[4] in ("vertex_indices", "vertex_index") and item_t[0] == "f"):
                        # a float index would be truncated to some vertex: never a valid face
                        raise FormatError(p, f"header line {n}: list {words[4]!r} has {'count' if count_t[0] == 'f' else 'index'} "
                                             f"type {words[2] if count_t[0] == 'f' else words[3]}; it must be an integer type")
                    elements[-1][2].append((words[4], count_t, item_t))
                else:
                    elements[-1][2].append((words[2], _TYPES[words[1]], None))
            else:
                raise FormatError(p, f"header line {n}: unknown keyword {words[0]!r}")
        except FormatError:
            raise
        except (IndexError, KeyError, ValueError):
            raise FormatError(p, f"header line {n}: cannot read {raw[:60].decode('ascii', 'replace')!r}") from None
    if fmt is None:
        raise FormatError(p, "the PLY header has no format line")
    return fmt, elements, body


def read_ply(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Read one PLY mesh.

    Returns
    -------
    positions : (V, 3) float64
    faces : (M, 3) int64
        Fan-split polygons (as :func:`blendrig.geometry.triangulate`).
    uvs : (M, 3, 2) float64 or None
        Per-corner texture coordinates from per-vertex u/v properties, when present.
    polygon_ids : (M,) int64
    """
    from . import check_file

    p = _as_path(path, "path")
    check_file(p, "a PLY")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise FormatError(p, f"cannot read the file ({exc.strerror or exc})") from None
    fmt, elements, body = _header(p, data)
    if fmt == "ascii":
        tables = _read_ascii(p, data[body:], elements)
    else:
        tables = _read_binary(p, data, body, elements, "<" if fmt == "binary_little_endian" else ">")
    if "vertex" not in tables:
        raise FormatError(p, "no vertex element")
    vert = tables["vertex"]
    missing = [k for k in "xyz" if k not in vert]
    if missing:
        raise FormatError(p, f"vertex element lacks properties {', '.join(missing)}")
    positions = np.stack([vert[k] for k in "xyz"], axis=1).astype(np.float64)
    check_finite(positions, p, "vertex")
    V = positions.shape[0]
    sizes, vidx = tables.get("face", {}).get("__list__", (np.zeros(0, np.int64), np.zeros(0, np.int64)))
    if sizes.size and sizes.min() < 3:
        raise FormatError(p, f"face {int(np.flatnonzero(sizes < 3)[0])} has fewer than 3 corners")
    if vidx.size and (vidx.min() < 0 or vidx.max() >= V):
        raise FormatError(p, f"face indices must be in 0..{V - 1}; got {vidx.min()}..{vidx.max()}")
    from .obj import _fan

    uv = next(((vert[a], vert[b]) for a, b in _UV if a in vert and b in vert), None)
    tex = None if uv is None else np.stack(uv, axis=1).astype(np.float64)
    faces, uvs, poly = _fan(sizes, vidx.astype(np.int64), None if tex is None else vidx.astype(np.int64), tex)
    return positions, faces, uvs, poly


def _face_list(props):
    lists = [q for q in props if q[2] is not None]
    idx = [q for q in lists if q[0] in ("vertex_indices", "vertex_index")]
    return idx[0] if idx else None


def _read_binary(p, data, offset, elements, endian):
    out = {}
    for name, count, props in elements:
        if not any(q[2] is not None for q in props):
            dt = np.dtype([(q[0], endian + q[1]) for q in props])
            need = dt.itemsize * count
            if offset + need > len(data):
                raise FormatError(p, f"truncated: element {name!r} needs {need} bytes; {len(data) - offset} left")
            arr = np.frombuffer(data, dtype=dt, count=count, offset=offset)
            out[name] = {q[0]: arr[q[0]] for q in props}
            offset += need
            continue
        table, offset = _binary_lists(p, data, offset, count, props, endian)
        out[name] = table
    return out


def _binary_lists(p, data, offset, count, props, endian):
    """An element with list properties: a structured view when every list has the length of
    the first one, else a per-item walk."""
    target = _face_list(props)
    if count == 0:
        return {"__list__": (np.zeros(0, np.int64), np.zeros(0, np.int64))}, offset
    first = _walk(p, data, offset, 1, props, endian)[3]
    if len(props) == 1 and first:
        n = int(first[0])
        ct, it = props[0][1], props[0][2]
        dt = np.dtype([("n", endian + ct), ("i", endian + it, (n,))])
        if offset + dt.itemsize * count <= len(data):
            arr = np.frombuffer(data, dtype=dt, count=count, offset=offset)
            if (arr["n"] == n).all():
                sizes = np.full(count, n, dtype=np.int64)
                table = {"__list__": (sizes, arr["i"].reshape(-1).astype(np.int64))} if target else {}
                return table, offset + dt.itemsize * count
    lists, scalars, offset, _ = _walk(p, data, offset, count, props, endian)
    table = {k: np.asarray(v) for k, v in scalars.items()}
    if target is not None:
        seqs = lists[target[0]]
        sizes = np.fromiter((len(s) for s in seqs), dtype=np.int64, count=len(seqs))
        flat = np.concatenate([np.asarray(s, dtype=np.int64) for s in seqs]) if seqs else np.zeros(0, np.int64)
        table["__list__"] = (sizes, flat)
    return table, offset


def _walk(p, data, offset, count, props, endian):
    lists = {q[0]: [] for q in props if q[2] is not None}
    scalars = {q[0]: [] for q in props if q[2] is None}
    first_counts = []
    try:
        for _ in range(count):
            for name, t, it in props:
                if it is None:
                    (v,) = struct.unpack_from(endian + _STRUCT[t], data, offset)
                    offset += np.dtype(t).itemsize
                    scalars[name].append(v)
                    continue
                (n,) = struct.unpack_from(endian + _STRUCT[t], data, offset)
                offset += np.dtype(t).itemsize
                if n < 0:
                    raise FormatError(p, f"negative list length {n} in property {name!r}")
                vals = struct.unpack_from(f"{endian}{n}{_STRUCT[it]}", data, offset)
                offset += n * np.dtype(it).itemsize
                lists[name].append(vals)
                first_counts.append(n)
    except struct.error:
        raise FormatError(p, "truncated binary PLY data") from None
    return lists, scalars, offset, first_counts


def _read_ascii(p, body: bytes, elements):
    lines = body.split(b"\n")
    out, at = {}, 0
    for name, count, props in elements:
        chunk = [ln for ln in lines[at : at + count]]
        if len(chunk) < count:
            raise FormatError(p, f"truncated: element {name!r} needs {count} lines; {len(chunk)} left")
        at += count
        payload = b"\n" + b"\n".join(chunk)
        counts = token_counts(payload, count)
        vals = parse_numbers(payload, int(counts.sum()), np.float64, p, f"{name} element")
        if not any(q[2] is not None for q in props):
            if count and (counts != len(props)).any():
                bad = int(np.flatnonzero(counts != len(props))[0])
                raise FormatError(p, f"{name} {bad}: expected {len(props)} values; got {counts[bad]}")
            arr = vals.reshape(count, len(props))
            out[name] = {q[0]: arr[:, i] for i, q in enumerate(props)}
            continue
        if len(props) != 1 or _face_list(props) is None:
            out[name] = {}  # lists mixed with other properties: not needed, skipped
            continue
        if count and counts.min() < 1:
            bad = int(np.flatnonzero(counts < 1)[0])
            raise FormatError(p, f"{name} {bad}: an empty line where a list was expected (truncated?)")
        off = np.cumsum(counts) - counts
        sizes = vals[off] if count else np.zeros(0)
        if count and ((sizes != np.round(sizes)) | (sizes + 1 != counts)).any():
            bad = int(np.flatnonzero(sizes + 1 != counts)[0]) if (sizes + 1 != counts).any() else 0
            raise FormatError(p, f"{name} {bad}: the list length does not match its values")
        keep = np.ones(vals.shape[0], dtype=bool)
        keep[off] = False
        idx = vals[keep]
        if (idx != np.round(idx)).any():
            raise FormatError(p, f"{name} element: vertex indices must be integers")
        out[name] = {"__list__": (sizes.astype(np.int64), idx.astype(np.int64))}
    return out


def write_ply(path, positions, faces, *, polygon_ids=None, dtype=np.float64) -> Path:
    """Write one binary little-endian PLY mesh (atomically).

    Parameters
    ----------
    positions : (V, 3) array
    faces : (M, 3) int array
    polygon_ids : (M,) int array, optional
        Fans of one polygon are written back as that polygon.
    dtype : float64 (default, exact round trip) or float32
    """
    from ..atomic import atomic_path
    from .obj import _validate_mesh

    pos, f, _, pid = _validate_mesh(positions, faces, None, polygon_ids)
    data = _ply_bytes(pos, f, pid, dtype)
    p = _as_path(path, "path")
    with atomic_path(p) as tmp:
        tmp.write_bytes(data)
    return p


def _face_bytes(faces, polygon_ids) -> tuple[int, bytes]:
    from .obj import _polygons

    tri, corner, sizes = _polygons(faces, None, polygon_ids)
    vidx = faces[tri, corner].astype("<i4")
    if sizes.size and sizes.max() > 255:
        raise BlendrigError(f"a polygon has {sizes.max()} corners; PLY's uchar count allows 255")
    step = 1 + 4 * sizes
    start = np.cumsum(step) - step
    buf = np.empty(int(step.sum()), dtype=np.uint8)
    buf[start] = sizes
    j = np.arange(vidx.shape[0]) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    pos = np.repeat(start, sizes) + 1 + 4 * j
    buf[pos[:, None] + np.arange(4)] = vidx.view(np.uint8).reshape(-1, 4)
    return sizes.shape[0], buf.tobytes()


def _ply_bytes(pos, faces, polygon_ids, dtype, face_cache=None) -> bytes:
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise BlendrigError(f"dtype must be float32 or float64; got {dt}")
    if dt == np.float32 and pos.size and np.abs(pos).max() > np.finfo(np.float32).max:
        raise BlendrigError(f"a position holds {np.abs(pos).max():.3g}, beyond float32's range; write it in float64")
    P, fbytes = face_cache if face_cache is not None else _face_bytes(faces, polygon_ids)
    kind = "double" if dt == np.float64 else "float"
    head = (
        "ply\nformat binary_little_endian 1.0\ncomment written by blendrig\n"
        f"element vertex {pos.shape[0]}\nproperty {kind} x\nproperty {kind} y\nproperty {kind} z\n"
        f"element face {P}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return head.encode("ascii") + np.ascontiguousarray(pos, dtype=dt.newbyteorder("<")).tobytes() + fbytes


def read_ply_rig(path, *, neutral=None, targets=None, units: str | None = None) -> Rig:
    """Read a rig from a PLY folder (or its neutral PLY); the rule of
    :func:`blendrig.io.obj.read_obj_rig` with .ply files. Targets must have the neutral's
    vertex count and faces."""
    from ._folder import count_mismatch, find_rig_files, read_sidecar_rig
    from .npz import check_units

    check_units(units)
    files = find_rig_files(path, ".ply", neutral=neutral, targets=targets)
    base, faces, uvs, poly = read_ply(files.neutral)

    def load_target(f: Path) -> np.ndarray:
        pos, tf, _, _ = read_ply(f)
        if pos.shape[0] != base.shape[0]:
            raise FormatError(f, count_mismatch(files, f, pos.shape[0], base.shape[0]))
        if tf.shape != faces.shape or not np.array_equal(tf, faces):
            raise FormatError(f, f"target faces differ from the neutral {files.neutral.name}'s ({tf.shape[0]} vs {faces.shape[0]} triangles): a target must have the same topology")
        return pos

    return read_sidecar_rig(files, base, faces, uvs, poly, load_target, units)


def write_ply_rig(rig: Rig, folder, *, overwrite: bool = False, dtype=np.float64) -> Path:
    """Write ``rig`` as a PLY folder (the layout of :func:`blendrig.io.obj.write_obj_rig`;
    UVs are not written).

    A path ending in ``.ply`` that is not an existing folder names one PLY file, which holds one
    mesh: a rig without targets is written as that mesh; a rig with targets raises a
    BlendrigError that asks for a folder path instead.
    """
    from ._folder import write_rig_folder
    from .obj import single_mesh_path

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    single = single_mesh_path(rig, folder, ".ply")
    if single is not None:
        return write_ply(single, rig.neutral, rig.faces, polygon_ids=rig.polygon_ids, dtype=dtype)
    cache = _face_bytes(rig.faces, rig.polygon_ids)

    def one(path: Path, positions) -> None:
        path.write_bytes(_ply_bytes(positions, rig.faces, rig.polygon_ids, dtype, cache))

    return write_rig_folder(rig, folder, ".ply", one, polygons=rig.polygon_ids is not None, uvs=False, overwrite=overwrite)
