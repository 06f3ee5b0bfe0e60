"""The glTF container: .glb (binary) and .gltf (JSON + buffers) read into one JSON document and
one binary blob, and written back.

Work on the JSON document as plain dicts so that everything blendrig does not touch
(materials, textures, skins, extensions, extras) survives a rewrite unchanged.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

from ..errors import FormatError
from .atomic import atomic_path

__all__ = ["read_container", "write_glb", "write_gltf_json", "GLB_MAGIC"]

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
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise FormatError(p, f"not a glb (no 'glTF' magic) and not glTF JSON: {exc}") from None
        bin_chunk = None
    if not isinstance(doc, dict):
        raise FormatError(p, "the glTF JSON must be an object")
    asset = doc.get("asset")
    if not isinstance(asset, dict) or not str(asset.get("version", "")).startswith("2"):
        raise FormatError(p, f"asset.version must be '2.x'; got {asset.get('version') if isinstance(asset, dict) else asset!r}")
    buffers = []
    for i, b in enumerate(doc.get("buffers", []) or []):
        if not isinstance(b, dict):
            raise FormatError(p, f"buffers[{i}] must be an object")
        uri = b.get("uri")
        if uri is None:
            if i != 0 or bin_chunk is None:
                raise FormatError(p, f"buffers[{i}] has no uri and there is no BIN chunk")
            data = bin_chunk
        elif isinstance(uri, str) and uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1])
            except (IndexError, ValueError) as exc:
                raise FormatError(p, f"buffers[{i}].uri is not a valid data URI: {exc}") from None
        else:
            try:
                data = (p.parent / str(uri)).read_bytes()
            except OSError as exc:
                raise FormatError(p, f"buffers[{i}].uri {uri!r} cannot be read: {exc.strerror}") from None
        length = b.get("byteLength")
        if not isinstance(length, int) or length < 0 or len(data) < length:
            raise FormatError(p, f"buffers[{i}].byteLength is {length!r} but the data holds {len(data)} bytes")
        buffers.append(bytes(data[:length]))
    return doc, buffers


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
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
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
