"""Base-colour textures of a glTF rig's parts, for the page to draw them as ``render`` does.

:func:`blendrig.load` keeps a glb's texture coordinates per face corner (``Rig.uvs``, v up) but
not its materials. The page draws an indexed mesh, with one coordinate per vertex: a glTF
vertex has one already (the file splits vertices at seams), so the corners of a vertex agree
and give it. Each part's material is found by the primitive it came from (a part is named
after its mesh, ``mesh/<i>`` for one primitive of several, as
:func:`blendrig.io.gltf.scene.load_scene` names its primitives), with the decoded image of its
``baseColorTexture`` (Pillow; KTX2 images are not decodable and leave the part its colour).
The page gets each used image as a PNG and multiplies it by the material's base colour factor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..rig import Rig
from .props import GLTF_SUFFIXES, or_note, png_bytes, read_scene

__all__ = ["PartTextures", "part_textures", "textures_or_note"]
#: The corners of one vertex must give it the same coordinate within this (else: no texture).
UV_AGREE = 1e-6


@dataclass
class PartTextures:
    """Per vertex its texture coordinate (V, 2) float32 (v up: three.js's flipY), per part the
    index of its image (-1: none) and its base colour factor (RGB), and the images (RGBA)."""

    uv: np.ndarray
    texture: list
    color: list
    images: list
    cache: dict = field(default_factory=dict)

    def describe(self) -> list:
        """Per part ``{"texture": k or -1, "color": [r, g, b]}`` for the page."""
        return [{"texture": int(k), "color": [float(c) for c in col]} for k, col in zip(self.texture, self.color)]

    def png(self, k: int) -> bytes:
        """Image ``k`` as PNG bytes (encoded once)."""
        return png_bytes(self.images, k, self.cache)


def vertex_uvs(rig: Rig) -> np.ndarray | None:
    """(V, 2) one texture coordinate per vertex from the rig's corners, or None when it has
    none or a vertex's corners disagree (a welded seam: no per-vertex coordinate draws it)."""
    if rig.uvs is None:
        return None
    corners = np.asarray(rig.uvs, np.float64).reshape(-1, 2)
    ids = np.asarray(rig.faces).reshape(-1)
    uv = np.zeros((rig.V, 2))
    uv[ids] = corners
    if corners.size and float(np.abs(uv[ids] - corners).max()) > UV_AGREE:
        return None
    return uv.astype(np.float32)


def part_textures(path, rig: Rig) -> PartTextures | None:
    """The textures of ``rig``'s parts from the glTF file ``path`` it was read from; None when
    the file is no glTF, the rig has no per-vertex texture coordinates or no part has a
    decodable base-colour texture.

    Raises BlendrigError when the file does not read.
    """
    path = Path(path)
    if path.suffix.lower() not in GLTF_SUFFIXES:
        return None
    uv = vertex_uvs(rig)
    if uv is None:
        return None
    scene = read_scene(path)
    by_name: dict = {}
    for pr in scene.primitives:
        by_name.setdefault(pr.name, pr)
    used: dict = {}
    texture, color = [], []
    for part in rig.parts:
        pr = by_name.get(part.name)
        k, col = -1, [1.0, 1.0, 1.0]
        if pr is not None and 0 <= pr.material < len(scene.materials) \
                and len(pr.faces) == part.face_stop - part.face_start:
            mat = scene.materials[pr.material]
            col = [float(c) for c in mat.color[:3]]
            src = mat.texture
            if 0 <= src < len(scene.images) and scene.images[src] is not None:
                k = used.setdefault(src, len(used))
        texture.append(k)
        color.append(col)
    if not used:
        return None
    images = [np.ascontiguousarray(scene.images[src], dtype=np.uint8) for src in sorted(used, key=used.get)]
    return PartTextures(uv, texture, color, images)


def textures_or_note(path, rig: Rig, label: str, errors: list) -> PartTextures | None:
    """:func:`part_textures` through :func:`.props.or_note`: the rig drawn in its parts'
    colours when they do not read."""
    return or_note(part_textures, path, rig, label, errors, "its textures")
