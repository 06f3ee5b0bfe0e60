"""One mesh read from a mesh file or a rig file: its positions, triangles and texture coordinates.

A command that needs a surface (a transfer's target, the topology of a frame folder) takes an
OBJ, a PLY or any rig file (whose neutral is the mesh); :func:`read_mesh` reads each of them.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["read_mesh"]


def read_mesh(path):
    """``(positions (V,3), faces (M,3), uvs (M,3,2) or None, rig or None)`` of an .obj or .ply
    mesh, or of a rig file's neutral (glb, gltf, npz, USD, an OBJ folder; the rig comes back too)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".obj" and not p.is_dir():
        from .obj import read_obj

        pos, faces, uvs, _ = read_obj(p)
        return pos, faces, uvs, None
    if suffix == ".ply" and not p.is_dir():
        from .ply import read_ply

        pos, faces, _, _ = read_ply(p)
        return pos, faces, None, None
    from . import load

    rig = load(p)
    return rig.neutral, rig.faces, rig.uvs, rig
