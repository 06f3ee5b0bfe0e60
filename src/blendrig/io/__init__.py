"""File formats. :func:`load` and :func:`save` dispatch on the path's suffix.

| suffix | rig | weights (Animation) | frames (Sequence) |
|---|---|---|---|
| ``.glb`` / ``.gltf`` | morph targets | "weights" animation channels | the animation evaluated |
| ``.vrm`` (VRM 1.0 / 0.x) | morph targets + a target per expression (:mod:`.vrm_read`) | — | — |
| OBJ folder / ``.obj`` | neutral + target OBJs (one ``.obj`` file: a rig without targets) | — | a folder of OBJs |
| PLY folder / ``.ply`` | neutral + target PLYs (one ``.ply`` file: a rig without targets) | — | — |
| ``.npz`` | rig .npz | animation .npz | sequence .npz |
| ``.csv`` | — | plain or Live Link Face CSV | — |
| ``.usd`` / ``.usda`` / ``.usdc`` / ``.usdz`` | UsdSkel blend shapes (the ``[usd]`` extra) | SkelAnimation blendShapeWeights | — |

VRM (a glTF avatar with its own expression table) will come as a glTF flavour: it reads as a
``.glb`` today, without its VRM extension's expressions.

>>> import blendrig
>>> rig = blendrig.load("face.glb")                          # doctest: +SKIP
>>> blendrig.save(rig, "face.usdc")                          # doctest: +SKIP
>>> take = blendrig.load_weights("take.csv")                 # doctest: +SKIP
>>> blendrig.save_weights(take, "take.npz")                  # doctest: +SKIP

A take written with its rig (the curves baked into the rig's own glb, or a USD scene) is
:func:`blendrig.io.take.write_take` / :func:`~blendrig.io.take.write_curves`; a capture
session (frames and coefficients) is :func:`blendrig.io.session.load_session`.
"""

from __future__ import annotations

import contextvars
import inspect
import os
import stat
from pathlib import Path

from ..errors import BlendrigError, FormatError

__all__ = ["load", "save", "load_weights", "save_weights"]

#: USD suffixes (blendrig.io.usd; kept here so dispatching never imports usd-core).
USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


def _as_path(value, name: str) -> Path:
    """``value`` as a Path, or a BlendrigError naming the argument ``name``."""
    if isinstance(value, (str, os.PathLike)) and not isinstance(value, bytes):
        p = Path(value)
        if str(value).strip():
            return p
    raise BlendrigError(f"{name} must be a file or folder path (str or os.PathLike); got "
                        f"{type(value).__name__} {value!r:.60}")


def check_readable(p: Path) -> None:
    """A FormatError unless ``p`` is a regular file or a folder: missing, a broken symbolic
    link, or a FIFO (which would block a read forever) or device."""
    if not p.exists():
        if p.is_symlink():
            raise FormatError(p, f"a broken symbolic link (it points to {os.readlink(p)}, which does not exist)")
        raise FormatError(p, "no such file or folder")
    if not (p.is_file() or p.is_dir()):
        mode = p.stat().st_mode
        kind = "named pipe (FIFO)" if stat.S_ISFIFO(mode) else "device or socket"
        raise FormatError(p, f"is a {kind}, not a regular file or folder")


def check_file(p: Path, what: str) -> None:
    """:func:`check_readable`, and a FormatError for a folder where a ``what`` file is read."""
    check_readable(p)
    if p.is_dir():
        raise FormatError(p, f"is a folder, not {what} file")


def _check_options(func, options: dict, what: str) -> None:
    """One behaviour for every reader and writer: an option the function does not take is a
    BlendrigError naming it and the allowed ones (never the function's own TypeError)."""
    params = list(inspect.signature(func).parameters.values())
    if any(q.kind is q.VAR_KEYWORD for q in params):
        return  # the function checks its own options (read_gltf)
    allowed = [q.name for q in params[1:] if q.kind in (q.KEYWORD_ONLY, q.POSITIONAL_OR_KEYWORD)]
    if what.startswith("writing"):
        allowed = allowed[1:] if allowed and allowed[0] in ("path", "folder") else allowed
    bad = sorted(set(options) - set(allowed))
    if bad:
        raise BlendrigError(f"unknown option(s) {', '.join(map(repr, bad))} for {what}; allowed: "
                            f"{', '.join(allowed) or '(none)'}")


def _call(func, first, path, options: dict, what: str):
    _check_options(func, options, what)
    return func(first, path, **options) if path is not None else func(first, **options)


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if path.is_dir() and suffix in (".npz", ".csv", ".glb", ".gltf") + USD_SUFFIXES and not any(path.glob("*.obj")) \
            and not any(path.glob("*.ply")):
        raise FormatError(path, f"is a folder, not a {suffix} file")
    if suffix in (".glb", ".gltf"):
        return "gltf"
    if suffix == ".vrm":
        return "vrm"
    if suffix == ".npz":
        return "npz"
    if suffix == ".csv":
        return "csv"
    if suffix in USD_SUFFIXES:
        return "usd"
    if suffix == ".obj" or (path.is_dir() and any(path.glob("*.obj"))):
        return "obj"
    if suffix == ".ply" or (path.is_dir() and any(path.glob("*.ply"))):
        return "ply"
    if suffix == "" and not path.exists():
        return "dir"
    raise BlendrigError(f"{path}: unknown format {suffix or '(folder)'!r}; expected .glb, .gltf, .vrm, .npz, .obj, .ply, .usd/.usda/.usdc/.usdz, or a folder of OBJ/PLY files")


#: A reader that :func:`load` hands every call to while set (in this thread's context only):
#: ``reader(path, options) -> Rig``. blendrig.batch sets it while a take runs, so a worker reads
#: a rig once for all its takes (:func:`blendrig.batch.worker.kept_rigs`); the reader reads
#: through :func:`read_rig`.
RIG_READER: contextvars.ContextVar = contextvars.ContextVar("blendrig_rig_reader", default=None)


def load(path, **options):
    """Read a rig, by the path's suffix.

    Parameters
    ----------
    path : str or Path
        * ``.glb`` / ``.gltf``: the meshes carrying morph targets (glTF node transforms applied:
          positions in model space, metres). Options: ``mesh`` (a mesh name or list of names;
          default every mesh with the most-targeted mesh's targets), ``apply_transforms``
          (default True).
        * ``.npz``: a rig .npz (ARCHITECTURE's schema). Option: ``units`` ("m", "cm", "mm"; when
          the file does not say).
        * an OBJ or PLY folder, or its neutral ``.obj`` / ``.ply``: the neutral (the file whose
          name holds "neutral") and the target meshes beside it, or in an ``expressions/``,
          ``targets/``, ``shapes/`` or ``blendshapes/`` subfolder. Options: ``neutral`` (the
          neutral's file name when no name says it), ``targets`` (the folder of targets),
          ``units``.
        * ``.usd`` / ``.usda`` / ``.usdc`` / ``.usdz``: UsdSkel blend shapes (the ``[usd]``
          extra). Option: ``mesh`` (prim names).
    **options
        As listed per format; an unknown one is a BlendrigError naming the allowed ones.

    Returns
    -------
    Rig

    Raises
    ------
    FormatError
        A truncated, corrupted or mislabelled file (the message names the file and the field).

    Examples
    --------
    >>> rig = load("avatar.glb", mesh="Wolf3D_Head")            # doctest: +SKIP
    >>> rig = load("ict/generic_neutral_mesh.obj", units="cm")  # doctest: +SKIP
    """
    reader = RIG_READER.get()
    if reader is not None:
        return reader(path, options)
    return read_rig(path, **options)


def read_rig(path, **options):
    """:func:`load` itself, whatever reader is set."""
    p = _as_path(path, "path")
    check_readable(p)
    kind = _kind(p)
    if kind == "gltf":
        from .gltf.read import read_gltf

        return _call(read_gltf, p, None, options, "reading glTF")
    if kind == "vrm":
        from .gltf.vrm_read import read_vrm

        return _call(read_vrm, p, None, options, "reading VRM")
    if kind == "npz":
        from .npz import read_rig

        return _call(read_rig, p, None, options, "reading a rig .npz")
    if kind == "obj":
        from .obj import read_obj_rig

        return _call(read_obj_rig, p, None, options, "reading an OBJ rig")
    if kind == "ply":
        from .ply import read_ply_rig

        return _call(read_ply_rig, p, None, options, "reading a PLY rig")
    if kind == "usd":
        from .usd import read_usd

        return _call(read_usd, p, None, options, "reading USD")
    raise BlendrigError(f"{p}: cannot read a rig from a {kind} file")


def save(rig, path, *, source=None, **options) -> Path:
    """Write ``rig`` by the path's suffix; returns the path written.

    Atomic: a failed write leaves an existing file intact and no debris.

    * ``.glb`` / ``.gltf``: a new file of the rig's meshes. Options: ``animation`` (an
      Animation baked as a "weights" animation), ``sparse`` ("auto", True, False: sparse morph
      accessors), ``normals`` (default True), ``name``, ``key_tol`` (keys dropped within this
      weight error). With ``source``, see below (options ``mesh``, ``sparse``).
    * ``.npz``: a rig .npz. Options: ``compressed`` (default True), ``dtype`` (e.g. float32).
    * a folder (no suffix, a trailing ``/``, or an existing folder): ``neutral.obj`` and one OBJ
      per target; ``.ply``: PLY meshes the same way. Options: ``overwrite`` (default False),
      ``dtype`` (PLY).
    * ``.usd`` / ``.usda`` / ``.usdc`` / ``.usdz``: a UsdSkel stage (the ``[usd]`` extra).
      Options: ``animation``, ``sparse``, ``normals`` (default False), ``up_axis`` ("Y" or
      "Z"), ``fps``, ``key_tol``.

    A ``.vrm`` path is the rig as glTF (or, with ``source``, that file edited) made a VRM
    avatar by :func:`blendrig.io.gltf.vrm.write_vrm`.

    ``source``: the .glb/.gltf the rig was read from. A glTF ``path`` is then that file,
    edited (:func:`blendrig.io.gltf.edit.write_rig_onto`): everything the rig does not hold —
    materials, textures, skins, other meshes, animations, extensions — is kept.

    ``face.obj`` / ``face.ply`` name one mesh file, which holds one mesh: a rig without targets
    is written there; a rig with targets is a BlendrigError that asks for a folder path (such
    as ``face/``, which gets ``neutral.obj`` and one OBJ per target). A path that is already a
    folder is written as a folder whatever its name.

    Examples
    --------
    >>> save(rig, "face.glb")                                    # doctest: +SKIP
    >>> save(personal, "me.glb", source="template.glb")          # doctest: +SKIP
    >>> save(rig, "face.usda", up_axis="Z")                      # doctest: +SKIP
    """
    p = _as_path(path, "path")
    kind = "obj" if (p.suffix == "" or p.is_dir()) else _kind(p)
    if source is not None:
        source = _as_path(source, "source")
        if source.suffix.lower() not in (".glb", ".gltf"):
            raise BlendrigError(f"source must be the .glb/.gltf the rig came from; got {source}")
    if kind in ("obj", "dir", "ply", "usd"):
        _say_dropped(rig, p)
    if kind == "gltf" and source is not None:
        from .gltf.edit import write_rig_onto

        _check_options(write_rig_onto, options, "writing glTF onto its source")
        write_rig_onto(source, rig, p, **options)
    elif kind == "gltf":
        from .gltf.write import write_gltf

        _call(write_gltf, rig, p, options, "writing glTF")
    elif kind == "vrm":
        from .gltf.vrm import save_vrm

        _check_options(save_vrm, options, "writing VRM")
        save_vrm(rig, p, source=source, **options)
    elif kind == "npz":
        from .npz import write_rig

        _call(write_rig, rig, p, options, "writing a rig .npz")
    elif kind in ("obj", "dir", "ply", "usd") and getattr(rig, "skin", None) is not None:
        # a hybrid rig's driven joints (paper 001 §3.4) live in .npz and glTF only: say so
        import warnings

        joints = ", ".join(f"{j.name} (driven by {j.target})" for j in rig.skin.joints)
        warnings.warn(f"{p}: {'an OBJ/PLY folder' if kind != 'usd' else 'USD'} cannot keep the rig's skin; "
                      f"written without the joints {joints} (use .npz or .glb to keep them)", stacklevel=2)
        return save(rig.replace(skin=None), p, source=source, **options)
    elif kind in ("obj", "dir"):
        from .obj import write_obj_rig

        _call(write_obj_rig, rig, p, options, "writing an OBJ rig")
    elif kind == "ply":
        from .ply import write_ply_rig

        _call(write_ply_rig, rig, p, options, "writing a PLY rig")
    elif kind == "usd":
        from .usd import write_usd

        _call(write_usd, rig, p, options, "writing USD")
    else:
        raise BlendrigError(f"{p}: cannot write a rig as {kind}; use .glb, .gltf, .npz, .usd/.usda/.usdc/.usdz or a folder")
    return p


def _say_dropped(rig, p: Path) -> None:
    """One warning naming the combinations' in-betweens and pose correctives a file of ``p``'s
    kind cannot keep (only glb/gltf and .npz do; ``blendrig corrective bake`` turns correctives
    into combinations)."""
    lost = [c.inbetween_name(w) for c in getattr(rig, "combinations", ()) for w, _ in c.inbetweens]
    lost += [f"pose corrective {c.name}" for c in getattr(rig, "correctives", ())]
    if lost:
        import warnings

        warnings.warn(f"{p.name} cannot keep {', '.join(lost[:5])}" + (f" and {len(lost) - 5} more" if len(lost) > 5 else "")
                      + "; write .glb, .gltf or .npz to keep them (or bake correctives: blendrig corrective bake)",
                      stacklevel=3)


def load_weights(path, **options):
    """Read weight curves (an :class:`~blendrig.animation.Animation`: times, weights, names and
    the head and eye channels) by the path's suffix.

    * ``.csv``: a plain CSV (``time,<name>,...``) or a Live Link Face CSV (its timecodes and
      head/eye channels). Options: ``names_style`` (how to read the names), ``timecode_fps``.
    * ``.npz``: an animation .npz.
    * ``.glb`` / ``.gltf``: a "weights" animation (and node channels). Option: ``index`` (which
      animation; default the first with weights).
    * ``.usd*``: a SkelAnimation's blendShapeWeights. Options: ``prim``, ``fps``.

    >>> take = load_weights("alex_rom_3.csv")                    # doctest: +SKIP
    >>> take.weights.shape, list(take.channels)[:3]              # doctest: +SKIP
    """
    p = _as_path(path, "path")
    check_readable(p)
    kind = _kind(p)
    if kind == "csv":
        from .csv import read_weights_csv

        return _call(read_weights_csv, p, None, options, "reading a weights CSV")
    if kind == "npz":
        from .npz import read_animation

        return _call(read_animation, p, None, options, "reading an animation .npz")
    if kind == "gltf":
        from .gltf.read import read_animation

        return _call(read_animation, p, None, options, "reading a glTF animation")
    if kind == "usd":
        from .usd import read_usd_animation

        return _call(read_usd_animation, p, None, options, "reading a USD animation")
    raise BlendrigError(f"{p}: cannot read weights from a {kind} file; use .csv, .npz, .glb or .usd*")


def save_weights(animation, path, **options) -> Path:
    """Write weight curves by the path's suffix; returns the path. Atomic.

    * ``.csv``: options ``style`` ("plain": ``time,<names>``, or "livelink": Live Link Face's
      columns and timecodes) and ``timecode_fps`` (default 60). A CSV holds no units: channels
      in units are said in one warning line.
    * ``.npz``: an animation .npz (every channel, units kept). Option: ``compressed``.
    * ``.usd*``: a SkelAnimation. Option: ``fps``.

    >>> save_weights(take, "take.csv", style="livelink")         # doctest: +SKIP
    """
    p = _as_path(path, "path")
    kind = _kind(p) if p.suffix else "none"
    if kind == "csv":
        from .csv import write_weights_csv

        _call(write_weights_csv, animation, p, options, "writing a weights CSV")
    elif kind == "npz":
        from .npz import write_animation

        _call(write_animation, animation, p, options, "writing an animation .npz")
    elif kind == "usd":
        from .usd import write_usd_animation

        _call(write_usd_animation, animation, p, options, "writing a USD animation")
    else:
        raise BlendrigError(f"{p}: cannot write weights as {p.suffix or 'no suffix'}; use .csv, .npz or .usd*")
    return p
