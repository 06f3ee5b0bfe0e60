"""What an in-place glTF edit keeps of its source: the creases of authored normals, and the
resources a moved file would lose (external images and buffers).
"""

from __future__ import annotations

import base64
import mimetypes
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from ...errors import FormatError
from ...geometry import vertex_normals
from .seams import weld, welded_normal_deltas

__all__ = ["authored_normal_deltas", "embed_external"]


def authored_normal_deltas(positions: np.ndarray, normals: np.ndarray, deltas: np.ndarray,
                           faces: np.ndarray, *, chunk: int = 32) -> np.ndarray:
    """NORMAL deltas (n, V, 3) of the shapes ``positions + deltas`` on a mesh with authored normals.

    Copies of a vertex (same position, same deltas) are welded only where their authored normals
    agree too: copies split at a uv seam are smoothed across it, copies split at a hard edge keep
    their own sides. The delta is the change of the area-weighted normal of the welded mesh
    (normal of b0 + d minus normal of b0), to be added to the authored normal.

    Parameters
    ----------
    positions : (V, 3)        the primitive's POSITION
    normals : (V, 3)          its authored NORMAL
    deltas : (n, V, 3)        POSITION deltas of the shapes
    faces : (M, 3)            triangles
    """
    first, inverse = weld(positions, deltas, normals)
    wf = inverse[faces]
    p0 = positions[first]
    n0 = vertex_normals(p0, wf)
    return welded_normal_deltas(p0, deltas, first, wf, n0, chunk=chunk)[:, inverse]


def embed_external(doc: dict, builder, src: Path) -> list[str]:
    """Embed images and buffers that a .gltf names by relative uri, so the edited file is whole
    wherever it is written: an image becomes a bufferView of buffer 0, a buffer other than 0 a
    data URI. Returns the uris embedded."""
    done = []
    for i, img in enumerate(doc.get("images", []) or []):
        uri = img.get("uri") if isinstance(img, dict) else None
        if not isinstance(uri, str) or uri.startswith("data:"):
            continue
        try:
            raw = (src.parent / unquote(uri)).read_bytes()
        except OSError as exc:
            raise FormatError(src, f"images[{i}].uri {uri!r} cannot be read: {exc.strerror}") from None
        mime = img.get("mimeType") or mimetypes.guess_type(uri)[0] or "application/octet-stream"
        del img["uri"]
        img["bufferView"] = builder.view(np.frombuffer(raw, np.uint8))
        img["mimeType"] = mime
        done.append(uri)
    for i, buf in enumerate(doc.get("buffers", []) or []):
        uri = buf.get("uri") if isinstance(buf, dict) else None
        if i == 0 or not isinstance(uri, str) or uri.startswith("data:"):
            continue
        try:
            raw = (src.parent / unquote(uri)).read_bytes()
        except OSError as exc:
            raise FormatError(src, f"buffers[{i}].uri {uri!r} cannot be read: {exc.strerror}") from None
        buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(raw).decode("ascii")
        done.append(uri)
    return done
