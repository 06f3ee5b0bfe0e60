"""Frame sequences: meshes of one topology over time, (T,V,3).

Sources: a sequence .npz (``frames``; optional ``times``, ``weights``, ``names``), a folder of
OBJ or PLY frames in natural order (``frame2`` before ``frame10``), a single OBJ/PLY (one
frame), or a glb/gltf whose "weights" animation is evaluated through its rig at the key times.
"""

from __future__ import annotations

import re
from dataclasses import InitVar, dataclass
from pathlib import Path

import numpy as np

from ..validate import as_array, readonly
from ..errors import BlendrigError, FormatError, ShapeError
from . import _as_path

__all__ = ["Sequence", "load_sequence", "save_sequence", "natural_key"]


@dataclass(frozen=True, eq=False)
class Sequence:
    """Frames over time.

    Parameters
    ----------
    frames : (T, V, 3) array
        float32 frames stay float32 (a capture in float32 is half the memory); others become
        float64. NaN marks what the capture did not see (a missing marker, a dropped frame):
        it is kept through loading and saving, and the solvers skip such frames; inf is an
        error.
    times : (T,) array, optional
        Seconds, non-decreasing.
    weights : (T, K) array, optional
        The weights that made the frames (a capture session or an evaluated animation).
    names : tuple of K str, optional
        Target names of ``weights``; given exactly when ``weights`` is.
    """

    frames: np.ndarray
    times: np.ndarray | None = None
    weights: np.ndarray | None = None
    names: tuple[str, ...] | None = None
    #: False when the caller hands over an array nobody else holds (a loader's or an
    #: evaluation's output): no defensive copy of what may be gigabytes of frames.
    copy: InitVar[bool] = True

    def __post_init__(self, copy: bool = True) -> None:
        dtype = np.float32 if np.asarray(self.frames).dtype == np.float32 else np.float64
        frames = as_array(self.frames, "frames", (None, None, 3), dtype=dtype, copy=copy, finite=False)
        if np.isinf(frames).any():
            bad = np.flatnonzero(np.isinf(frames).any(axis=(1, 2)))
            raise ShapeError(f"frames contain inf in {bad.size} frame(s) (first: "
                             f"{', '.join(map(str, bad[:8]))}); mark what was not captured with NaN")
        T = frames.shape[0]
        if T == 0 or frames.shape[1] == 0:
            raise ShapeError(f"frames must have at least one frame and one vertex; got shape {frames.shape}")
        times = None
        if self.times is not None:
            times = as_array(self.times, "times", (T,), copy=True)
            if np.any(np.diff(times) < 0):
                i = int(np.flatnonzero(np.diff(times) < 0)[0]) + 1
                raise BlendrigError(f"times must be non-decreasing; times[{i}]={times[i]} < times[{i - 1}]={times[i - 1]}")
        if (self.weights is None) != (self.names is None):
            raise BlendrigError("weights and names go together: give both or neither")
        weights = names = None
        if self.weights is not None:
            names = tuple(str(n) for n in self.names)
            weights = as_array(self.weights, "weights", (T, len(names)), copy=True)
            if len(set(names)) != len(names):
                raise BlendrigError("names must be unique")
        s = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass setter
        s("frames", readonly(frames))
        s("times", None if times is None else readonly(times))
        s("weights", None if weights is None else readonly(weights))
        s("names", names)

    @property
    def T(self) -> int:
        return self.frames.shape[0]

    @property
    def V(self) -> int:
        return self.frames.shape[1]

    @property
    def missing(self) -> np.ndarray:
        """(T,) bool: frames holding NaN (a vertex or marker the capture did not see)."""
        return ~np.isfinite(self.frames).all(axis=(1, 2))


def natural_key(name: str) -> list:
    """Sort key putting ``frame2`` before ``frame10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def load_sequence(path, *, rig=None) -> Sequence:
    """Read frames from a sequence .npz, a folder of OBJ/PLY frames, one OBJ/PLY, or a glb/gltf.

    Parameters
    ----------
    path : path
    rig : Rig, optional
        Checks the vertex count; for a glb it is the rig the animation drives (default the
        file's own rig).
    """
    from . import check_readable

    p = _as_path(path, "path")
    check_readable(p)
    suffix = p.suffix.lower()
    if p.is_dir() and suffix in (".npz", ".glb", ".gltf", ".csv") and not any(
            q.suffix.lower() in (".obj", ".ply") for q in p.iterdir()):
        raise FormatError(p, f"is a folder, not a {suffix} file")
    if p.is_dir():
        seq = _load_folder(p)
    elif suffix == ".npz":
        seq = _load_npz(p)
    elif suffix in (".glb", ".gltf"):
        seq = _load_gltf(p, rig)
    elif suffix in (".obj", ".ply"):
        seq = Sequence(_mesh_reader(suffix)(p)[0][None], copy=False)
    else:
        raise FormatError(p, f"cannot read frames from {suffix or 'this file'}; use .npz, .glb/.gltf, .obj/.ply or a folder of OBJ/PLY frames")
    if rig is not None and seq.V != rig.V:
        raise ShapeError(f"frames in {p} have {seq.V} vertices; the rig has {rig.V}")
    return seq


def _mesh_reader(suffix: str):
    if suffix == ".obj":
        from .obj import read_obj

        return read_obj
    from .ply import read_ply

    return read_ply


def _read_npz(p: Path) -> dict:
    """:func:`blendrig.io.npz.load_npz`, reading large uncompressed members (a take's frames,
    written by ``np.savez``) straight from the file."""
    from .npz import load_npz

    return load_npz(p, direct=True)


def _load_npz(p: Path, d: dict | None = None) -> Sequence:
    """The sequence of ``p`` (``d``: its members, when already read)."""
    from .npz import _get, _strings, expect_kind

    d = _read_npz(p) if d is None else d
    expect_kind(p, d, "sequence")
    frames = _frames_array(p, d)
    T = frames.shape[0]
    names = _strings(p, d, "names", optional=True)
    weights = None if names is None else _get(p, d, "weights", (T, len(names)))
    try:
        return Sequence(frames, _get(p, d, "times", (T,), optional=True), weights, names, copy=False)
    except BlendrigError as exc:
        raise FormatError(p, f"inconsistent sequence: {exc}") from None


def _frames_array(p: Path, d: dict) -> np.ndarray:
    """The ``frames`` array of a sequence .npz: (T, V, 3) floats, NaN allowed (not captured),
    inf not; float32 stays float32."""
    if "frames" not in d:
        raise FormatError(p, "missing array 'frames'")
    frames = d["frames"]
    if frames.dtype.kind not in "fiu":
        raise FormatError(p, f"array 'frames' has dtype {frames.dtype}; expected floats")
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise FormatError(p, f"array 'frames' must have shape (?, ?, 3); got {frames.shape}")
    if frames.dtype.kind == "f" and np.isinf(frames).any():
        raise FormatError(p, f"array 'frames' has {int(np.count_nonzero(np.isinf(frames)))} inf values "
                             "(NaN marks what was not captured; inf is not a position)")
    return frames if frames.dtype.kind == "f" else frames.astype(np.float64)


def _load_folder(folder: Path) -> Sequence:
    from ._folder import mesh_files

    files = mesh_files(folder, (".obj", ".ply"))
    kinds = {f.suffix.lower() for f in files}
    if not files:
        raise FormatError(folder, "no .obj or .ply frames in the folder")
    if len(kinds) > 1:
        raise FormatError(folder, "the folder mixes .obj and .ply frames; keep one format per sequence")
    files.sort(key=lambda f: natural_key(f.name))
    frames = _read_frames(files, kinds.pop())
    extra = folder / "sequence.npz"
    if extra.is_file():
        from .npz import _get, _strings, load_npz

        d = load_npz(extra)
        T = frames.shape[0]
        names = _strings(extra, d, "names", optional=True)
        weights = None if names is None else _get(extra, d, "weights", (T, len(names)))
        return Sequence(frames, _get(extra, d, "times", (T,), optional=True), weights, names, copy=False)
    return Sequence(frames, copy=False)


def _read_frames(files: list[Path], suffix: str) -> np.ndarray:
    from ._folder import progress

    if suffix == ".obj":
        from .obj import _parse

        first = _parse(files[0], faces=False)
        out = np.empty((len(files),) + first.positions.shape)
        out[0] = first.positions
        for i, f in enumerate(progress(files[1:], "reading OBJ frames"), start=1):
            obj = _parse(f, faces=False)
            _check_frame(f, files[0], obj.positions.shape[0], out.shape[1])
            if obj.face_bytes != first.face_bytes:
                a, b = _parse(f), _parse(files[0])
                if not (np.array_equal(a.sizes, b.sizes) and np.array_equal(a.vidx, b.vidx)):
                    raise FormatError(f, f"frame faces differ from {files[0].name}'s: frames must share one topology")
            out[i] = obj.positions
        return out
    from .ply import read_ply

    pos0, faces0, _, _ = read_ply(files[0])
    out = np.empty((len(files),) + pos0.shape)
    out[0] = pos0
    for i, f in enumerate(progress(files[1:], "reading PLY frames"), start=1):
        pos, faces, _, _ = read_ply(f)
        _check_frame(f, files[0], pos.shape[0], out.shape[1])
        if not np.array_equal(faces, faces0):
            raise FormatError(f, f"frame faces differ from {files[0].name}'s: frames must share one topology")
        out[i] = pos
    return out


def _check_frame(f: Path, first: Path, n: int, want: int) -> None:
    if n != want:
        raise FormatError(f, f"frame has {n} vertices; {first.name} has {want}")


def _load_gltf(p: Path, rig) -> Sequence:
    from ..evaluate import evaluate
    from .gltf.read import read_animation, read_gltf

    rig = read_gltf(p) if rig is None else rig
    anim = read_animation(p)
    if not set(anim.names) & set(rig.names):
        raise FormatError(p, "the animation drives none of the rig's targets")
    weights = anim.select(rig.names).sample(anim.times)
    return Sequence(evaluate(rig, weights), anim.times, weights, rig.names, copy=False)


def save_sequence(seq: Sequence, path, *, rig=None, faces=None, overwrite: bool = False) -> Path:
    """Write a sequence as a .npz or as a folder of OBJ frames (atomically).

    Parameters
    ----------
    seq : Sequence
    path : path
        ``*.npz`` (keeps NaN), or a folder (no suffix) of ``frame_000000.obj``, ... ; times and
        weights, when present, go to ``sequence.npz`` beside the frames. OBJ frames cannot
        hold NaN: a sequence with missing vertices is refused there.
    rig : Rig, optional
        Faces, UVs and polygons of the OBJ frames.
    faces : (M, 3) int array, optional
        Faces when no rig is given; without either the OBJs hold vertices only.
    overwrite : bool
        Replace an existing folder that holds other files.
    """
    if not isinstance(seq, Sequence):
        raise BlendrigError(f"seq must be a Sequence; got {type(seq).__name__}")
    p = _as_path(path, "path")
    if p.suffix.lower() == ".npz":
        return _save_npz(seq, p)
    if seq.missing.any():
        first = np.flatnonzero(seq.missing)[:8]
        raise BlendrigError(f"frames {', '.join(map(str, first))} hold NaN (not captured), which an "
                            "OBJ frame cannot say; save the sequence as .npz")
    if p.suffix and not p.is_dir():
        raise BlendrigError(f"cannot write a sequence as {p.suffix}; use .npz or a folder")
    return _save_folder(seq, p, rig, faces, overwrite)


def _extras(seq: Sequence) -> dict:
    from .npz import _str_array

    a = {}
    if seq.times is not None:
        a["times"] = seq.times
    if seq.weights is not None:
        a["weights"] = seq.weights
        a["names"] = _str_array(seq.names)
    return a


def _save_npz(seq: Sequence, p: Path) -> Path:
    from .npz import FORMAT_VERSION, save_npz

    # uncompressed: float frames barely compress (the facecap head's 4,030 evaluated frames:
    # 237 MB against 250 MB) while zlib made the write 12x and the read 6x slower (16.0 s
    # against 1.3 s, 3.7 s against 0.65 s), and stored members are read straight from the file,
    # chunk by chunk (memory-mapped) when a batch asks for a part of a long take
    return save_npz(p, {"kind": np.array("sequence"), "format_version": np.array(FORMAT_VERSION),
                        "frames": seq.frames, **_extras(seq)}, compressed=False)


def _save_folder(seq: Sequence, p: Path, rig, faces, overwrite: bool) -> Path:
    from ._folder import progress
    from ..atomic import atomic_dir
    from .obj import _FaceBlock, _validate_mesh, _write_text

    if rig is not None:
        if rig.V != seq.V:
            raise ShapeError(f"the rig has {rig.V} vertices; the frames have {seq.V}")
        block = _FaceBlock(rig.faces, rig.uvs, rig.polygon_ids)
    else:
        f = np.zeros((0, 3), np.int64) if faces is None else faces
        block = _FaceBlock(_validate_mesh(seq.frames[0], f, None, None)[1])
    if p.is_dir() and any(p.iterdir()) and not overwrite and not all(
        q.suffix.lower() == ".obj" or q.name == "sequence.npz" for q in p.iterdir()
    ):
        raise BlendrigError(f"{p} holds files other than OBJ frames; writing would replace it. Choose a new folder or pass overwrite=True")
    width = max(6, len(str(seq.T - 1)))
    with atomic_dir(p) as tmp:
        for i in progress(range(seq.T), "writing OBJ frames"):
            _write_text(tmp / f"frame_{i:0{width}d}.obj", "# written by blendrig\n", seq.frames[i], block)
        extra = _extras(seq)
        if extra:
            with open(tmp / "sequence.npz", "wb") as fh:
                np.savez(fh, kind=np.array("sequence-extras"), **extra)
    return p
