"""The glTF container: .glb (binary) and .gltf (JSON + buffers) read into one JSON document and
one binary blob, and written back; and the data layer on top of it: bufferViews (including
EXT_meshopt_compression ones), accessors (all component types, normalized, strided, sparse) and
the check of required extensions.

Work on the JSON document as plain dicts so that everything blendrig does not touch
(materials, textures, skins, extensions, extras) survives a rewrite unchanged.
"""

from __future__ import annotations

import base64
import json
import struct
import warnings
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from ...errors import FormatError, UnsupportedError
from ...atomic import atomic_path

__all__ = ["read_container", "write_glb", "write_gltf_json", "GLB_MAGIC", "is_placeholder_buffer",
           "view_bytes", "read_accessor", "check_extensions", "COMPONENT_DTYPES", "TYPE_SHAPES"]

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942


def read_container(path) -> tuple[dict, list[bytes]]:
    """Return (document, buffers): buffers[i] holds the bytes of ``document["buffers"][i]``.

    For a .glb, buffer 0 without a uri is the BIN chunk. External and data-URI buffers of a
    .gltf are read relative to the file.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise FormatError(p, f"cannot read: {exc.strerror}") from None
    if raw[:4] == b"glTF":
        doc, bin_chunk = _parse_glb(p, raw)
    else:
        try:
            doc = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise FormatError(p, f"not a glb (no 'glTF' magic) and not glTF JSON: {exc}") from None
        bin_chunk = None
    if not isinstance(doc, dict):
        raise FormatError(p, "the glTF JSON must be an object")
    asset = doc.get("asset")
    if not isinstance(asset, dict) or not str(asset.get("version", "")).startswith("2"):
        raise FormatError(p, f"asset.version must be '2.x'; got {asset.get('version') if isinstance(asset, dict) else asset!r}")
    buffers = []
    raw_buffers = doc.get("buffers", []) or []
    if not isinstance(raw_buffers, list):
        raise FormatError(p, "buffers must be a list")
    for i, b in enumerate(raw_buffers):
        if not isinstance(b, dict):
            raise FormatError(p, f"buffers[{i}] must be an object")
        uri = b.get("uri")
        if is_placeholder_buffer(b) or (uri is None and (i != 0 or bin_chunk is None)):
            # An EXT_meshopt_compression fallback (or any uri-less buffer beside the BIN chunk)
            # holds no data: it is never read; views on it must be compressed (see view_bytes).
            buffers.append(b"")
            continue
        if uri is None:
            data = bin_chunk
        elif isinstance(uri, str) and uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1])
            except (IndexError, ValueError) as exc:
                raise FormatError(p, f"buffers[{i}].uri is not a valid data URI: {exc}") from None
        else:
            try:
                data = (p.parent / unquote(str(uri))).read_bytes()
            except (OSError, ValueError) as exc:
                raise FormatError(p, f"buffers[{i}].uri {uri!r} cannot be read: {getattr(exc, 'strerror', None) or exc}") from None
        length = b.get("byteLength")
        if not isinstance(length, int) or length < 0 or len(data) < length:
            raise FormatError(p, f"buffers[{i}].byteLength is {length!r} but the data holds {len(data)} bytes")
        buffers.append(bytes(data[:length]))
    from ...validate import check_memory

    # before any accessor is read: what they claim, as the readers hold it (float64), against the
    # memory limit; an accessor without a bufferView is zeros of any size the file says
    check_memory(READ_COPIES * claimed_bytes(doc), f"reading the accessors of {p.name} ({_zero_filled(doc)} "
                                                   "without a bufferView, read as zeros)")
    return doc, buffers


#: Copies of its accessors' float64 values a reader holds at its peak (the accessor, its float64
#: form, the transformed positions and deltas, the rig's arrays: 3.2 measured on a rig of
#: zero-filled targets), budgeted with :func:`claimed_bytes` before any accessor is read.
READ_COPIES = 4


def _accessor_parts(acc) -> tuple[int, int, int] | None:
    """(count, components, component bytes) of an accessor object, None where they are not
    plausible values (read_accessor says what is wrong)."""
    if not isinstance(acc, dict):
        return None
    count, ctype, atype = acc.get("count"), acc.get("componentType"), acc.get("type")
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        return None
    if not isinstance(ctype, int) or ctype not in COMPONENT_DTYPES or not isinstance(atype, str) \
            or atype not in TYPE_SHAPES:
        return None
    rows, cols = TYPE_SHAPES[atype]
    return count, rows * cols, np.dtype(COMPONENT_DTYPES[ctype]).itemsize


def _zero_filled(doc: dict) -> int:
    accs = doc.get("accessors")
    return sum(1 for a in accs if isinstance(a, dict) and a.get("bufferView") is None) \
        if isinstance(accs, list) else 0


def claimed_bytes(doc: dict) -> int:
    """The bytes a file's accessors claim as float64 (how the readers hold them): an accessor
    on a bufferView at most what its view holds, one without a bufferView (zeros, or sparse on
    zeros) its whole count. Budgeted against :data:`blendrig.validate.MAX_MEMORY` before any
    accessor is read, so that a 1 KB file cannot ask for gigabytes."""
    accs = doc.get("accessors")
    views = doc.get("bufferViews")
    if not isinstance(accs, list):
        return 0
    total = 0
    for acc in accs:
        parts = _accessor_parts(acc)
        if parts is None:
            continue
        count, comps, csize = parts
        n = count * comps
        bv = acc.get("bufferView")
        if bv is not None:
            view = views[bv] if (isinstance(views, list) and isinstance(bv, int) and not isinstance(bv, bool)
                                 and 0 <= bv < len(views) and isinstance(views[bv], dict)) else {}
            length = view.get("byteLength")
            if isinstance(length, int) and not isinstance(length, bool) and length >= 0:
                n = min(n, length // csize)
            else:
                n = 0  # read_accessor refuses it
        total += 8 * n
    return total


def is_placeholder_buffer(buffer: dict) -> bool:
    """True for a buffer marked ``EXT_meshopt_compression.fallback``: its data is never read."""
    ext = buffer.get("extensions")
    meshopt = ext.get("EXT_meshopt_compression") if isinstance(ext, dict) else None
    return isinstance(meshopt, dict) and meshopt.get("fallback") is True


def _parse_glb(p: Path, raw: bytes) -> tuple[dict, bytes | None]:
    if len(raw) < 20:
        raise FormatError(p, f"truncated glb: {len(raw)} bytes, the header and JSON chunk need at least 20")
    magic, version, length = struct.unpack_from("<III", raw, 0)
    if version != 2:
        raise FormatError(p, f"glb header version must be 2; got {version}")
    if length > len(raw):
        raise FormatError(p, f"truncated glb: header says {length} bytes, file has {len(raw)}")
    offset, doc, bin_chunk = 12, None, None
    while offset + 8 <= length:
        clen, ctype = struct.unpack_from("<II", raw, offset)
        start, stop = offset + 8, offset + 8 + clen
        if stop > length:
            raise FormatError(p, f"truncated glb: chunk at byte {offset} needs {clen} bytes, {length - start} remain")
        if ctype == CHUNK_JSON and doc is None:
            try:
                doc = json.loads(raw[start:stop].decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
                raise FormatError(p, f"the JSON chunk is not valid JSON: {exc}") from None
        elif ctype == CHUNK_BIN and bin_chunk is None:
            bin_chunk = raw[start:stop]
        offset = stop + (-clen % 4 if stop + (-clen % 4) <= length else 0)
    if doc is None:
        raise FormatError(p, "the glb has no JSON chunk")
    return doc, bin_chunk


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def write_glb(path, doc: dict, binary: bytes) -> None:
    """Write a .glb atomically: ``doc`` (its buffers[0] must have no uri) and the BIN chunk."""
    js = _pad(json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8"), b" ")
    chunks = struct.pack("<II", len(js), CHUNK_JSON) + js
    if binary:
        b = _pad(bytes(binary), b"\0")
        chunks += struct.pack("<II", len(b), CHUNK_BIN) + b
    data = struct.pack("<III", GLB_MAGIC, 2, 12 + len(chunks)) + chunks
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_gltf_json(path, doc: dict, binary: bytes) -> None:
    """Write a .gltf with its single buffer embedded as a data URI (one self-contained file)."""
    doc = dict(doc)
    if binary:
        buffers = [dict(b) for b in doc.get("buffers", [])]
        buffers[0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(binary)).decode("ascii")
        doc["buffers"] = buffers
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1, ensure_ascii=False), encoding="utf-8")


# --------------------------------------------------------------------------- accessors
COMPONENT_DTYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
TYPE_SHAPES = {"SCALAR": (1, 1), "VEC2": (2, 1), "VEC3": (3, 1), "VEC4": (4, 1),
               "MAT2": (2, 2), "MAT3": (3, 3), "MAT4": (4, 4)}  # (rows, columns)
# normalized integers -> float (glTF 2.0 §3.11 "Animations" / KHR_mesh_quantization)
_NORM_DIVISOR = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_ZERO_FILL_LIMIT = 1 << 26  # bytes an accessor without a bufferView may allocate beyond the file's size


def _item(doc: dict, key: str, index, path, what: str | None = None) -> dict:
    items = doc.get(key)
    if isinstance(index, bool) or not isinstance(index, int):
        raise FormatError(path, f"{what or key} index must be an integer; got {index!r}")
    if not isinstance(items, list) or not 0 <= index < len(items):
        n = len(items) if isinstance(items, list) else 0
        raise FormatError(path, f"{what or key} refers to {key}[{index}], but the file has {n} {key}")
    item = items[index]
    if not isinstance(item, dict):
        raise FormatError(path, f"{key}[{index}] must be an object")
    return item


def _int(obj: dict, key: str, where: str, path, default=None, low: int = 0) -> int:
    v = obj.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise FormatError(path, f"{where}.{key} must be an integer >= {low}; got {v!r}")
    return v


def view_bytes(doc: dict, buffers: list[bytes], index: int, *, path=None, cache: dict | None = None) -> np.ndarray:
    """The bytes of ``bufferViews[index]`` as a read-only (byteLength,) uint8 array.

    An ``EXT_meshopt_compression`` view is decoded from its compressed range (never from the
    fallback buffer); pass the same ``cache`` dict to every call on one file so each view is
    decoded once.
    """
    view = _item(doc, "bufferViews", index, path)
    key = ("view", index)
    if cache is not None and key in cache:
        return cache[key]
    where = f"bufferViews[{index}]"
    length = _int(view, "byteLength", where, path, low=1)
    ext = view.get("extensions")
    meshopt = ext.get("EXT_meshopt_compression") if isinstance(ext, dict) else None
    if meshopt is not None:
        out = _meshopt_view(doc, buffers, index, meshopt, length, path)
    else:
        b = _int(view, "buffer", where, path)
        if b >= len(buffers):
            raise FormatError(path, f"{where}.buffer is {b}, but the file has {len(buffers)} buffers")
        offset = _int(view, "byteOffset", where, path, default=0)
        data = buffers[b]
        if not data and length:
            raise FormatError(path, f"{where} lies in buffers[{b}], which holds no data (a placeholder for compressed views)")
        if offset + length > len(data):
            raise FormatError(path, f"{where} spans bytes {offset}..{offset + length} (byteOffset + byteLength), but buffers[{b}] holds {len(data)}")
        out = np.frombuffer(data, dtype=np.uint8, count=length, offset=offset)
    if cache is not None:
        cache[key] = out
    return out


def _meshopt_view(doc, buffers, index, ext, length, path) -> np.ndarray:
    from .meshopt import decode_view

    where = f"bufferViews[{index}].extensions.EXT_meshopt_compression"
    if not isinstance(ext, dict):
        raise FormatError(path, f"{where} must be an object")
    b = _int(ext, "buffer", where, path)
    if b >= len(buffers):
        raise FormatError(path, f"{where}.buffer is {b}, but the file has {len(buffers)} buffers")
    offset = _int(ext, "byteOffset", where, path, default=0)
    clen = _int(ext, "byteLength", where, path)
    stride = _int(ext, "byteStride", where, path, low=1)
    count = _int(ext, "count", where, path)
    if stride * count != length:
        raise FormatError(path, f"{where}: byteStride × count = {stride} × {count} must equal the view's byteLength {length}")
    data = buffers[b]
    if offset + clen > len(data):
        raise FormatError(path, f"{where} spans bytes {offset}..{offset + clen}, but buffers[{b}] holds {len(data)}")
    try:
        out = decode_view(data[offset:offset + clen], count, stride, ext.get("mode"), ext.get("filter", "NONE"))
    except FormatError as exc:
        raise FormatError(path, f"{where}: {exc}") from None
    out.flags.writeable = False
    return out


def read_accessor(doc: dict, buffers: list[bytes], index: int, *, path=None, cache: dict | None = None) -> np.ndarray:
    """Read ``accessors[index]`` into a new array.

    Handles every component type, ``normalized`` integers (KHR_mesh_quantization), byteStride,
    byteOffset, matrix column padding, sparse substitution (on a bufferView or on zeros) and
    EXT_meshopt_compression views.

    Parameters
    ----------
    doc, buffers
        What :func:`read_container` returns.
    index : int
    path : optional
        The file, named in error messages.
    cache : dict, optional
        Shared between calls on one file: decoded compressed views are kept there.

    Returns
    -------
    (count,), (count, n) or (count, n, n) array
        SCALAR, VECn or MATn (a matrix as rows × columns). Normalized integers are returned as
        float64 in [-1, 1] / [0, 1]; other data keeps its component type (int8 ... uint32, float32).
    """
    acc = _item(doc, "accessors", index, path)
    where = f"accessors[{index}]"
    ctype = acc.get("componentType")
    if not isinstance(ctype, int) or isinstance(ctype, bool) or ctype not in COMPONENT_DTYPES:
        raise FormatError(path, f"{where}.componentType must be one of {sorted(COMPONENT_DTYPES)}; got {ctype!r}")
    atype = acc.get("type")
    if not isinstance(atype, str) or atype not in TYPE_SHAPES:
        raise FormatError(path, f"{where}.type must be one of {', '.join(TYPE_SHAPES)}; got {atype!r}")
    count = _int(acc, "count", where, path)
    normalized = acc.get("normalized", False)
    if normalized not in (True, False) or (normalized and ctype not in _NORM_DIVISOR):
        raise FormatError(path, f"{where}.normalized must be false, or true for (u)int8/(u)int16 components; got {normalized!r} with componentType {ctype}")
    dt = np.dtype(COMPONENT_DTYPES[ctype])
    rows, cols = TYPE_SHAPES[atype]
    csize = dt.itemsize
    # matrix columns start on 4-byte boundaries (glTF 2.0 §3.6.2.4 "Data alignment")
    colstride = rows * csize if cols == 1 else -(-rows * csize // 4) * 4
    elem = colstride * cols
    picks = (np.arange(cols)[:, None] * colstride + np.arange(rows * csize)[None, :]).reshape(-1)
    bv = acc.get("bufferView")
    if bv is None:
        total = sum(len(b) for b in buffers)
        if count * elem > max(_ZERO_FILL_LIMIT, 16 * total):
            raise FormatError(path, f"{where}.count {count} is implausibly large for an accessor without a bufferView")
        arr = np.zeros((count, rows * cols), dt)
    else:
        data = view_bytes(doc, buffers, bv, path=path, cache=cache)
        view = doc["bufferViews"][bv]
        stride = view.get("byteStride", elem)
        if isinstance(stride, bool) or not isinstance(stride, int) or stride < elem:
            raise FormatError(path, f"bufferViews[{bv}].byteStride must be an integer >= the {elem}-byte element of {where}; got {stride!r}")
        offset = _int(acc, "byteOffset", where, path, default=0)
        need = offset + stride * (count - 1) + elem if count else 0
        if need > data.size:
            raise FormatError(path, f"{where} (byteOffset {offset}, count {count}, stride {stride}) needs {need} bytes of bufferViews[{bv}], which holds {data.size}")
        arr = _gather(data, offset, count, stride, elem, picks).view(dt).reshape(count, rows * cols)
    sparse = acc.get("sparse")
    if sparse is not None:
        arr = _apply_sparse(doc, buffers, sparse, arr, dt, elem, picks, where, path, cache)
    if normalized:
        arr = arr / _NORM_DIVISOR[ctype]
        if dt.kind == "i":
            np.maximum(arr, -1.0, out=arr)
    if cols > 1:
        return arr.reshape(count, cols, rows).transpose(0, 2, 1).copy()  # stored column-major
    return arr.reshape(count) if rows == 1 else arr.reshape(count, rows)


def _gather(data: np.ndarray, offset: int, count: int, stride: int, elem: int, picks: np.ndarray) -> np.ndarray:
    if count == 0:
        return np.zeros((0, picks.size), np.uint8)
    rows = np.lib.stride_tricks.as_strided(data[offset:], shape=(count, elem), strides=(stride, 1))
    return np.ascontiguousarray(rows[:, picks] if picks.size != elem else rows)


def _apply_sparse(doc, buffers, sparse, arr, dt, elem, picks, where, path, cache) -> np.ndarray:
    where = f"{where}.sparse"
    if not isinstance(sparse, dict):
        raise FormatError(path, f"{where} must be an object")
    n = _int(sparse, "count", where, path, low=1)
    idx, vals = sparse.get("indices"), sparse.get("values")
    if not isinstance(idx, dict) or not isinstance(vals, dict):
        raise FormatError(path, f"{where} needs 'indices' and 'values' objects")
    itype = idx.get("componentType")
    if not isinstance(itype, int) or isinstance(itype, bool) or itype not in (5121, 5123, 5125):
        raise FormatError(path, f"{where}.indices.componentType must be 5121, 5123 or 5125; got {itype!r}")
    idt = np.dtype(COMPONENT_DTYPES[itype])
    parts = []
    for label, obj, size, pk in (("indices", idx, idt.itemsize, np.arange(idt.itemsize)), ("values", vals, elem, picks)):
        bv = _int(obj, "bufferView", f"{where}.{label}", path)
        data = view_bytes(doc, buffers, bv, path=path, cache=cache)
        off = _int(obj, "byteOffset", f"{where}.{label}", path, default=0)
        if off + n * size > data.size:
            raise FormatError(path, f"{where}.{label} needs {off + n * size} bytes of bufferViews[{bv}], which holds {data.size}")
        parts.append(_gather(data, off, n, size, size, pk))
    ind = parts[0].view(idt).reshape(n).astype(np.int64)
    if ind.size and (ind.min() < 0 or ind.max() >= arr.shape[0]):
        raise FormatError(path, f"{where}.indices must lie in 0..{arr.shape[0] - 1}; got up to {int(ind.max())}")
    arr = np.array(arr)
    arr[ind] = parts[1].view(dt).reshape(n, -1)
    return arr


# --------------------------------------------------------------------------- extensions
SUPPORTED_EXTENSIONS = ("KHR_mesh_quantization", "EXT_meshopt_compression")
# Extensions that change only how a file looks (textures, materials, lights): blendrig reads no
# textures, so requiring one costs nothing but a warning.
_APPEARANCE_PREFIXES = ("KHR_texture_", "EXT_texture_", "MSFT_texture_", "KHR_materials_", "KHR_lights_")


def check_extensions(doc: dict, path=None) -> None:
    """Raise UnsupportedError for a required extension blendrig cannot honour; warn for
    required texture/material extensions (the geometry is read without them)."""
    required = doc.get("extensionsRequired", [])
    if not isinstance(required, list) or not all(isinstance(e, str) for e in required):
        raise FormatError(path, f"extensionsRequired must be a list of names; got {required!r}")
    used = doc.get("extensionsUsed", [])
    if not isinstance(used, list) or not all(isinstance(e, str) for e in used):
        raise FormatError(path, f"extensionsUsed must be a list of names; got {str(used)[:80]}")
    unsupported = [e for e in required if e not in SUPPORTED_EXTENSIONS and not e.startswith(_APPEARANCE_PREFIXES)]
    if unsupported:
        hint = " (decompress it first, e.g. with `gltf-transform copy`)" if "KHR_draco_mesh_compression" in unsupported else ""
        raise UnsupportedError(
            path, f"the file requires the glTF extension(s) {', '.join(unsupported)}, which blendrig does not "
            f"support (it reads {', '.join(SUPPORTED_EXTENSIONS)}){hint}")
    skipped = [e for e in required if e.startswith(_APPEARANCE_PREFIXES)]
    if skipped:
        warnings.warn(f"{path}: the file requires {', '.join(skipped)} for its textures or materials, which blendrig "
                      "does not decode; the geometry and animation are read without them", stacklevel=3)
