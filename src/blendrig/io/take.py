"""A solved take written out with its rig and its source, and the small files beside a take.

``blendrig solve``, ``blendrig solve-landmarks`` and ``blendrig batch solve`` write their
curves through :func:`write_take`, so a take written by a batch is the file the command writes.
:func:`read_vertex_ids` reads the vertex-id lists a solve takes (markers, rigid vertices);
:func:`write_per_frame` the per-frame error table; :func:`take_times` the times a take gets when
its frames carry none.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, unparsable

__all__ = ["write_take", "TakeWriteResult", "write_per_frame", "read_vertex_ids", "rigid_ids_beside", "take_times", "load_rig", "curves_for_rig", "write_curves", "evaluate_frames", "is_take_file",
           "WRITE_SUFFIXES", "RIG_OUTPUTS", "RIGID_KEYS", "MARKER_KEYS", "DEFAULT_FPS"]

#: Suffixes a take can be written as.
WRITE_SUFFIXES = (".csv", ".npz", ".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz")
#: The outputs that hold the rig itself (the take baked onto it), not only its weights.
RIG_OUTPUTS = (".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz")
#: Keys of a JSON object that hold rigid-vertex ids (ICT-FaceKit ships vertex_indices.json).
RIGID_KEYS = ("rigid_vertices", "idx_to_rigid_verts")
#: Keys of a JSON object that hold marker vertex ids.
MARKER_KEYS = ("markers", "vertex_ids", "vertices", "idx_to_landmark_verts")
#: The frame rate of a take whose frames carry no times.
DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class TakeWriteResult:
    """What :func:`write_take` wrote.

    Attributes
    ----------
    kind : str             what was written ("weights CSV", "animated glb", ...)
    notes : tuple of str   one line per thing the format could not keep (for the caller to say)
    motion : dict or None  (:func:`write_curves` to a glTF source) what the head and eye
                           channels drive (:func:`blendrig.io.gltf.motion.motion_notes`)
    source_kept : bool or None   (:func:`write_curves` to glTF) the source file was edited in place
    """

    kind: str
    notes: tuple = ()
    motion: dict | None = None
    source_kept: bool | None = None


def take_times(T: int, times=None, fps: float | None = None) -> np.ndarray:
    """``times`` when they are T increasing seconds, else ``arange(T) / fps`` (default 30)."""
    if times is not None and len(times) == T and (T < 2 or np.all(np.diff(times) > 0)):
        return np.asarray(times, dtype=np.float64)
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise BlendrigError(f"fps must be a number > 0; got {fps!r}")
    return np.arange(T) / (fps or DEFAULT_FPS)


def write_take(rig, out, times, weights, channels=None, *, source=None, frames=None) -> TakeWriteResult:
    """Write solved curves (their finite rows only) by ``out``'s suffix, with extra ``channels``
    ((T,) arrays, e.g. the head pose) where the format holds them.

    Parameters
    ----------
    rig : Rig                  the rig the weights drive
    out : path                 .csv, .npz, .glb/.gltf or .usd/.usda/.usdc/.usdz
    times : (T,) array         seconds
    weights : (T, K) array     rows holding NaN (unsolved frames) are left out
    channels : dict of (T,) arrays, optional
    source : path, optional    the rig's own .glb/.gltf file: a glTF ``out`` is that file
                               edited in place (its materials, skins and other meshes stay, the
                               head pose drives its head node); a USD ``out`` gets its scene
    frames : path, optional    the input the weights were solved from (named when none solved)

    Returns
    -------
    TakeWriteResult
        What was written, and a line for each part of the take the format could not keep.

    Examples
    --------
    >>> write_take(rig, "take.csv", times, W, {"HeadYaw": yaw})  # doctest: +SKIP
    """
    from ..animation import Animation

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise BlendrigError(f"{out}: cannot write weights as {out.suffix or 'no suffix'!r}; use "
                            ".csv, .npz, .glb/.gltf or .usd/.usda/.usdc/.usdz")
    W = np.asarray(weights, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if W.ndim != 2 or W.shape[1] != rig.K or len(times) != len(W):
        raise BlendrigError(f"weights must have shape (T, K) with K={rig.K} and T={len(times)} from times; "
                            f"got {W.shape}")
    ok = np.isfinite(W).all(axis=1)
    if not ok.any():
        where = f"{frames}: " if frames is not None else ""  # the input whose frames all failed
        raise BlendrigError(f"{where}no frame could be solved; nothing to write")
    anim = Animation(times[ok], W[ok], rig.names,
                     channels={k: np.asarray(v)[ok] for k, v in (channels or {}).items()},
                     units=rig.units if channels else None)
    if suffix in (".glb", ".gltf"):
        if source is not None and Path(source).suffix.lower() in (".glb", ".gltf", ".vrm"):  # a .vrm is a glb
            from .gltf.edit import edit_gltf

            edit_gltf(source, out, animation=anim)
            return TakeWriteResult("animated glb (the rig's file, edited)")
        from .gltf.write import write_gltf

        notes = ()
        if anim.channels:
            notes = (f"note: {out.name}: the head pose ({', '.join(anim.channels)}) is not written: a glb "
                     "rebuilt from the rig has no head node (give a glb/gltf RIG, or write .csv/.npz)",)
        write_gltf(rig, out, animation=Animation(anim.times, anim.weights, anim.names))
        return TakeWriteResult("animated glb", notes)
    if suffix.startswith(".usd"):
        # the whole scene of a glb RIG with the take (its head node turned), else the rig with its
        # SkelAnimation (the head pose as blendrig:channel:* attributes, said in one line)
        from .usd.scene import write_take_usd

        return TakeWriteResult("animated USD stage", tuple(write_take_usd(out, rig, anim, source=source)))
    from . import save_weights

    save_weights(anim, out)
    return TakeWriteResult("weights CSV" if suffix == ".csv" else "animation .npz")


def write_per_frame(path, columns: dict) -> None:
    """A CSV of per-frame columns (name -> (T,) array), written atomically; non-finite cells are
    empty, ``frame`` and ``skipped`` are integers."""
    from ..atomic import atomic_path

    names = list(columns)
    if not names:
        raise BlendrigError("columns must name at least one column; got none")
    T = len(columns[names[0]])
    bad = [n for n in names if len(columns[n]) != T]
    if bad:
        raise BlendrigError(f"every column must have {T} rows (from {names[0]!r}); {bad[0]!r} has "
                            f"{len(columns[bad[0]])}")
    lines = [",".join(names)]
    for t in range(T):
        cells = []
        for n in names:
            v = columns[n][t]
            cells.append("" if isinstance(v, float) and not np.isfinite(v) else
                         (str(int(v)) if float(v).is_integer() and n in ("frame", "skipped")
                          else f"{float(v):.9g}"))
        lines.append(",".join(cells))
    with atomic_path(Path(path)) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")


def read_vertex_ids(path, what: str = "vertex", keys: tuple = ()) -> np.ndarray:
    """Vertex ids (int64) from a text file (one per line or separated by commas/spaces, #
    comments), a .npy array, or a .json list (or an object holding one list: one of ``keys``,
    e.g. ICT's vertex_indices.json). ``what`` names the list in messages ("marker", "rigid")."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            ids = np.load(path, allow_pickle=False)
            if not isinstance(ids, np.ndarray):
                ids.close()
                raise BlendrigError(f"{path}: an .npz archive, not one .npy array of {what} vertex ids")
        elif suffix == ".json":
            data = json.loads(path.read_text())
            if isinstance(data, dict):
                found = [k for k in keys if k in data]
                lists = [k for k, v in data.items() if isinstance(v, list)]
                if found:
                    data = data[found[0]]
                elif len(lists) == 1:
                    data = data[lists[0]]
                else:
                    raise BlendrigError(f"{path}: a JSON object must hold one of {', '.join(keys)} or a "
                                        f"single list of {what} vertex ids")
            ids = np.asarray(data)
        else:
            words = []
            for line in path.read_text().splitlines():
                words += line.split("#", 1)[0].replace(",", " ").split()
            ids = np.asarray([int(w) for w in words])
    except (ValueError, OSError, EOFError, TypeError, *unparsable()) as exc:
        if isinstance(exc, BlendrigError):
            raise
        raise BlendrigError(f"{path}: cannot read {what} vertex ids ({type(exc).__name__}: {exc})") from None
    try:
        ids = np.asarray(ids).reshape(-1)
    except ValueError as exc:  # a ragged JSON list
        raise BlendrigError(f"{path}: {what} vertex ids must be a flat list of integers ({exc})") from None
    if ids.size == 0 or (ids.dtype.kind not in "iu" and not (
            ids.dtype.kind == "f" and np.isfinite(ids).all() and np.all(ids == np.round(ids)))):
        raise BlendrigError(f"{path}: {what} vertex ids must be a non-empty list of integers")
    if ids.dtype.kind == "f" and np.abs(ids).max() >= 2**53:
        # no mesh has such an id; converting would wrap it into some other number
        big = ids[np.abs(ids) >= 2**53][0]
        raise BlendrigError(f"{path}: {what} vertex id {big:g} is not a vertex id (too large)")
    if ids.dtype.kind == "u" and ids.max() >= 2**63:
        raise BlendrigError(f"{path}: {what} vertex id {ids.max()} is not a vertex id (too large)")
    return ids.astype(np.int64)


def rigid_ids_beside(rig_path):
    """``(ids, label)`` from a ``vertex_indices.json`` beside a rig's file (or in its folder),
    as ICT-FaceKit ships it; None when there is none."""
    rig_path = Path(rig_path)
    base = rig_path if rig_path.is_dir() else rig_path.parent
    beside = base / "vertex_indices.json"
    if not beside.is_file():
        return None
    return read_vertex_ids(beside, "rigid", RIGID_KEYS), str(beside)



def load_rig(path, neutral: str | None = None):
    """:func:`blendrig.io.load` of ``path``, with ``neutral=`` (the neutral mesh of an OBJ/PLY
    folder whose file names do not say which it is) when given; a file that holds its own
    neutral (glb, gltf, npz, USD) refuses ``neutral``."""
    from ..errors import UsageError
    from . import load

    if neutral is None:
        return load(path)
    path = Path(path)
    if path.suffix.lower() in (".glb", ".gltf", ".npz", ".usd", ".usda", ".usdc", ".usdz"):
        raise UsageError(f"--neutral names the neutral mesh of an OBJ or PLY folder; {path} is a "
                         f"{path.suffix} file, which holds its own neutral")
    return load(path, neutral=neutral)


def curves_for_rig(path, rig, *, animation=None, **options):
    """:func:`blendrig.animation.map_to_rig` of the weights file ``path`` (or its already loaded
    ``animation``) onto ``rig``; an error names the file (a command may read several)."""
    from ..animation import map_to_rig
    from . import load_weights

    anim = load_weights(path) if animation is None else animation
    try:
        return map_to_rig(anim, rig, **options)
    except BlendrigError as exc:
        raise type(exc)(f"{getattr(path, 'name', path)}: {exc}") from None


GLTF = (".glb", ".gltf", ".vrm")  # a .vrm is a glb
USD = (".usd", ".usda", ".usdc", ".usdz")
#: Frames evaluated per step (large enough to keep the matrix product fast).
EVAL_CHUNK = 128


def evaluate_frames(rig, weights, *, dtype=np.float64, progress=None) -> np.ndarray:
    """Frames (T, V, 3) of ``rig`` under ``weights`` (T, K), evaluated in chunks (the memory
    checked first); ``progress(done, total, message=None)`` after each chunk."""
    from ..evaluate import evaluate
    from ..validate import check_memory, progress_callback

    report = progress_callback(progress)
    W = np.asarray(weights)
    T = W.shape[0]
    check_memory(T * rig.V * 3 * np.dtype(dtype).itemsize, f"evaluating {T} frames of {rig.V} vertices")
    frames = np.empty((T, rig.V, 3), dtype)
    for i in range(0, T, EVAL_CHUNK):
        evaluate(rig, W[i:i + EVAL_CHUNK], out=frames[i:i + EVAL_CHUNK])
        if report is not None:
            report(min(i + EVAL_CHUNK, T), T)
    return frames


def write_curves(rig, out, curves, *, source=None, rebuild: bool = False, bind=None, evaluate=None,
                 progress=None) -> TakeWriteResult:
    """Write weight curves mapped onto ``rig`` (:func:`blendrig.animation.map_to_rig`'s result:
    times, weights, channels, units) by ``out``'s suffix: the ``blendrig eval`` of a take.

    * .glb/.gltf: a glb/gltf ``source`` (the rig's own file) edited in place, every node, mesh,
      material and extension kept, head and eye channels on the nodes they bind to (``bind``:
      {part: node}, :func:`blendrig.io.gltf.motion.parse_bind`); with ``rebuild`` or another
      source, a new file of the rig's meshes (what it cannot hold is said in ``notes``);
    * .usd/.usda/.usdc/.usdz: a glb ``source``'s whole scene with the take, else the rig with it;
    * .npz or a folder: the evaluated frames (``evaluate(weights) -> frames``, default
      :func:`evaluate_frames`), as a frame sequence or one OBJ per frame.

    ``progress(done, total, message=None)``: the evaluation's progress (frame outputs).

    Examples
    --------
    >>> curves = map_to_rig(load_weights("take.csv"), rig)          # doctest: +SKIP
    >>> write_curves(rig, "take.glb", curves, source="avatar.glb")  # doctest: +SKIP
    """
    from ..animation import Animation
    from ..animation.rotations import group_of, motion_groups

    out = Path(out)
    suffix = out.suffix.lower()
    src = None if source is None else Path(source)
    bind = dict(bind or {})
    times, weights = curves.times, curves.weights
    notes: list = []
    moving = sorted(motion_groups(curves.channels))
    # channels of no head or eye part (a glb take's node channels, anything else it carries)
    moving += [n for n in curves.channels if group_of(n) is None]
    if suffix in GLTF:
        in_place = src is not None and src.suffix.lower() in GLTF and not rebuild
        if suffix == ".vrm" and not (in_place and src.suffix.lower() == ".vrm"):
            raise BlendrigError(f"{out.name}: a .vrm OUT is a copy of a .vrm RIG with the take (without --rebuild); "
                                "make a VRM avatar with 'blendrig convert RIG OUT.vrm'")
        motion = None
        if in_place:
            from .gltf.edit import edit_gltf
            from .gltf.motion import motion_notes
            from .gltf.vrm_read import fold_expressions

            names, file_weights = fold_expressions(rig, weights)  # a .vrm's expressions onto its morph targets
            anim = Animation(times, file_weights, names, channels=curves.channels, units=curves.units)
            edit = edit_gltf(src, out, animation=anim, bind=bind)
            motion = motion_notes(notes, edit.motion)
            if edit.embedded:
                notes.append(f"embedded {len(edit.embedded)} external file(s) of {src.name}: {', '.join(edit.embedded)}")
            kind = f"{src.name} with the take"
        else:
            from .gltf.write import write_gltf

            if bind:
                raise BlendrigError("--bind needs a glb/gltf RIG edited in place (a rebuilt file has no head or eye nodes)")
            if moving:
                how = ("edit a glb/gltf RIG without --rebuild to keep it" if src is not None and src.suffix.lower() in GLTF
                       else f"{src.name if src is not None else 'the rig'} is no glb/gltf: give one with head and eye "
                            "nodes to keep it")
                notes.append(f"{', '.join(moving)} motion not written: a rebuilt file holds only the rig's "
                             f"meshes (no head or eye nodes); {how}")
            if rig.units in ("cm", "mm"):
                notes.append(f"glTF is in metres: the rig's {rig.units} are scaled on write")
            write_gltf(rig, out, animation=Animation(times, weights, rig.names))
            kind = "animated glb"
        return TakeWriteResult(kind, tuple(notes), motion, in_place)
    if suffix in USD:
        from .usd.scene import write_take_usd

        anim = Animation(times, weights, rig.names, channels=curves.channels, units=curves.units)
        notes.extend(line.removeprefix("note: ") for line in write_take_usd(out, rig, anim, source=src, bind=bind))
        glb = src is not None and src.suffix.lower() in GLTF
        return TakeWriteResult("USD scene with the take" if glb else "USD rig with the take", tuple(notes))
    if suffix == ".npz" or suffix == "" or out.is_dir():
        if bind:
            raise BlendrigError("--bind drives glTF nodes; it needs a .glb/.gltf OUT")
        from .sequence import Sequence, save_sequence

        if moving:
            notes.append(f"{', '.join(moving)} motion not applied: frames hold the rig's vertices "
                         "(write a .glb/.gltf to keep it)")
        frames = (evaluate_frames(rig, weights, progress=progress) if evaluate is None
                  else evaluate(np.asarray(weights, np.float64)))
        seq = Sequence(frames, times=times, weights=weights, names=rig.names, copy=False)
        del frames  # the sequence holds the only reference (no second copy of the frames)
        save_sequence(seq, out, rig=rig)
        return TakeWriteResult("frame sequence" if suffix == ".npz" else "OBJ folder", tuple(notes))
    raise BlendrigError(f"{out}: cannot write frames as {out.suffix!r}; use .glb, .gltf, .usd/.usda/.usdc/.usdz, "
                        ".npz or a folder")


#: Suffixes that always hold a take (weight curves), never a rig.
TAKE_SUFFIXES = (".csv",)


def is_take_file(path) -> bool:
    """Whether ``path`` holds a take rather than a rig (a CSV, an animation .npz)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in TAKE_SUFFIXES:
        return True
    if suffix == ".npz" and path.is_file():
        from .npz import load_npz, npz_kind

        try:
            return npz_kind(load_npz(path)) == "animation"
        except Exception:  # noqa: BLE001 - the rig reader names what is wrong with the file
            return False
    return False
