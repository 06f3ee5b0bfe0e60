"""File formats. :func:`load` and :func:`save` dispatch on the path's suffix.

| suffix | rig | weights (Animation) | frames (Sequence) |
|---|---|---|---|
| ``.glb`` / ``.gltf`` | morph targets | "weights" animation channels | the animation evaluated |
| OBJ folder / ``.obj`` | neutral + target OBJs (one ``.obj`` file: a rig without targets) | — | a folder of OBJs |
| PLY folder / ``.ply`` | neutral + target PLYs (one ``.ply`` file: a rig without targets) | — | — |
| ``.npz`` | rig .npz | animation .npz | sequence .npz |
| ``.csv`` | — | plain or Live Link Face CSV | — |
"""

from __future__ import annotations

from pathlib import Path

from ..errors import BlendrigError

__all__ = ["load", "save", "load_weights", "save_weights"]


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".glb", ".gltf"):
        return "gltf"
    if suffix == ".npz":
        return "npz"
    if suffix == ".csv":
        return "csv"
    if suffix == ".obj" or (path.is_dir() and any(path.glob("*.obj"))):
        return "obj"
    if suffix == ".ply" or (path.is_dir() and any(path.glob("*.ply"))):
        return "ply"
    if suffix == "" and not path.exists():
        return "dir"
    raise BlendrigError(f"{path}: unknown format {suffix or '(folder)'!r}; expected .glb, .gltf, .npz, .obj, .ply, or a folder of OBJ/PLY files")


def load(path, **options):
    """Read a rig from a glb/gltf file, an OBJ or PLY folder (or its neutral file), or a rig .npz."""
    p = Path(path)
    if not p.exists():
        raise BlendrigError(f"{p}: no such file or folder")
    kind = _kind(p)
    if kind == "gltf":
        from .gltf import read_gltf

        return read_gltf(p, **options)
    if kind == "npz":
        from .npz import read_rig

        return read_rig(p, **options)
    if kind == "obj":
        from .obj import read_obj_rig

        return read_obj_rig(p, **options)
    if kind == "ply":
        from .ply import read_ply_rig

        return read_ply_rig(p, **options)
    raise BlendrigError(f"{p}: cannot read a rig from a {kind} file")


def save(rig, path, **options) -> Path:
    """Write ``rig`` to a glb/gltf file, a rig .npz, or an OBJ/PLY folder (a path without suffix
    or ending in ``/`` is an OBJ folder). Atomic: a failed write leaves an existing file intact.

    ``face.obj`` / ``face.ply`` name one mesh file, which holds one mesh: a rig without targets
    is written there; a rig with targets is a BlendrigError that asks for a folder path (such
    as ``face/``, which gets ``neutral.obj`` and one OBJ per target). A path that is already a
    folder is written as a folder whatever its name.
    """
    p = Path(path)
    kind = "obj" if (p.suffix == "" or p.is_dir()) else _kind(p)
    if kind == "gltf":
        from .gltf_write import write_gltf

        write_gltf(rig, p, **options)
    elif kind == "npz":
        from .npz import write_rig

        write_rig(rig, p, **options)
    elif kind in ("obj", "dir"):
        from .obj import write_obj_rig

        write_obj_rig(rig, p, **options)
    elif kind == "ply":
        from .ply import write_ply_rig

        write_ply_rig(rig, p, **options)
    else:
        raise BlendrigError(f"{p}: cannot write a rig as {kind}; use .glb, .gltf, .npz or a folder")
    return p


def load_weights(path, **options):
    """Read weight curves (an :class:`~blendrig.animation.Animation`) from CSV, .npz or glb."""
    p = Path(path)
    if not p.exists():
        raise BlendrigError(f"{p}: no such file")
    kind = _kind(p)
    if kind == "csv":
        from .csv import read_weights_csv

        return read_weights_csv(p, **options)
    if kind == "npz":
        from .npz import read_animation

        return read_animation(p, **options)
    if kind == "gltf":
        from .gltf import read_animation

        return read_animation(p, **options)
    raise BlendrigError(f"{p}: cannot read weights from a {kind} file; use .csv, .npz or .glb")


def save_weights(animation, path, **options) -> Path:
    """Write weight curves as a plain CSV (``time,<names>``) or an animation .npz."""
    p = Path(path)
    kind = _kind(p) if p.suffix else "none"
    if kind == "csv":
        from .csv import write_weights_csv

        write_weights_csv(animation, p, **options)
    elif kind == "npz":
        from .npz import write_animation

        write_animation(animation, p, **options)
    else:
        raise BlendrigError(f"{p}: cannot write weights as {p.suffix or 'no suffix'}; use .csv or .npz")
    return p
