"""Frames read a chunk at a time: captures larger than memory.

:func:`open_frames` gives a :class:`FrameSource` over

* a ``.npy`` array (T, V, 3): memory-mapped, nothing read until a chunk is asked for;
* a sequence ``.npz`` (``frames``; ``np.savez``): an uncompressed member is memory-mapped in
  place; a compressed one cannot be, so it is read whole once per process (and said so in
  :attr:`FrameSource.mapped`);
* a folder of per-frame files (``.npy`` (V, 3) or OBJ/PLY meshes, natural order): a chunk reads
  only its own files.

A source is a small picklable description (path, kind, shape): a Dask task receives it and reads
its own frames on the worker, so the capture never travels through the scheduler.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, FormatError, unparsable

__all__ = ["FrameSource", "open_frames", "read_npz_member"]

_FOLDER_SUFFIXES = (".npy", ".obj", ".ply")
# (path, mtime_ns) -> frames of a compressed .npz read whole in this process (the last one only)
_WHOLE: dict = {}


@dataclass(frozen=True)
class FrameSource:
    """Where a capture's frames are and their shape.

    Attributes
    ----------
    path : Path
    kind : "npy", "npz" or "folder"
    shape : (T, V, 3)
    dtype : numpy dtype str of the stored frames
    mapped : bool      True when chunks are read without reading the rest (memory-mapped or
                       per-file); False for a compressed .npz (read whole)
    files : tuple of str   the frame files of a folder, in order
    offset : int       byte offset of an uncompressed .npz member's data
    fortran : bool     the stored array's order
    """

    path: Path
    kind: str
    shape: tuple
    dtype: str
    mapped: bool
    files: tuple = ()
    offset: int = 0
    fortran: bool = False

    @property
    def T(self) -> int:
        return int(self.shape[0])

    @property
    def V(self) -> int:
        return int(self.shape[1])

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape)) * np.dtype(self.dtype).itemsize

    def read(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames ``start:stop`` as an (n, V, 3) array (a read-only memory map where possible:
        its pages are read as they are used)."""
        stop = self.T if stop is None else min(int(stop), self.T)
        start = max(0, int(start))
        if self.kind == "npy":
            return np.load(self.path, mmap_mode="r", allow_pickle=False)[start:stop]
        if self.kind == "npz":
            if self.mapped:
                arr = np.memmap(self.path, dtype=np.dtype(self.dtype), mode="r", offset=self.offset,
                                shape=self.shape, order="F" if self.fortran else "C")
                return arr[start:stop]
            return _whole(self)[start:stop]
        out = np.empty((stop - start, self.V, 3), np.dtype(self.dtype))
        for i, name in enumerate(self.files[start:stop]):
            out[i] = _read_frame(self.path / name, self.V)
        return out


def _whole(src: FrameSource) -> np.ndarray:
    key = (str(src.path), src.path.stat().st_mtime_ns)
    if key not in _WHOLE:
        _WHOLE.clear()
        _WHOLE[key] = read_npz_member(src.path, "frames")
    return _WHOLE[key]


def _read_frame(f: Path, V: int | None) -> np.ndarray:
    suffix = f.suffix.lower()
    if suffix == ".npy":
        try:
            a = np.load(f, allow_pickle=False)
        except (ValueError, OSError, EOFError, *unparsable()) as exc:
            raise FormatError(f, f"cannot read the frame ({type(exc).__name__}: {exc})") from None
    elif suffix == ".obj":
        from ..io.obj import read_obj

        a = read_obj(f)[0]
    else:
        from ..io.ply import read_ply

        a = read_ply(f)[0]
    if V is not None and a.shape != (V, 3):
        raise FormatError(f, f"frame has shape {a.shape}; the first frame has ({V}, 3)")
    return a


def _npy_header(fh):
    from ..io.npz import read_npy_header

    return read_npy_header(fh)


def read_npz_member(path, name: str):
    """One array of an .npz (None when it has no member ``name``); never unpickles."""
    from ..io.npz import load_npz

    p = Path(path)
    with zipfile.ZipFile(p) as zf:
        if f"{name}.npy" not in zf.namelist():
            return None
    return load_npz(p, direct=True).get(name) if name == "frames" else _small_member(p, name)


def _small_member(p: Path, name: str):
    with zipfile.ZipFile(p) as zf, zf.open(f"{name}.npy") as fh:
        shape, fortran, dtype = _npy_header(fh)
        if dtype.hasobject:
            raise FormatError(p, f"array {name!r} holds Python objects; blendrig never unpickles files")
        data = fh.read()
    arr = np.frombuffer(data, dtype=dtype, count=int(np.prod(shape)) if shape else 1)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def _check_shape(p: Path, shape, dtype) -> None:
    if len(shape) != 3 or shape[2] != 3 or shape[0] < 1 or shape[1] < 1:
        raise FormatError(p, f"frames must have shape (T, V, 3); got {tuple(shape)}")
    if np.dtype(dtype).kind != "f":
        raise FormatError(p, f"frames must be floats; got dtype {dtype}")


def open_frames(path) -> FrameSource:
    """A :class:`FrameSource` for a ``.npy``, a sequence ``.npz`` or a folder of frame files;
    reads only headers (a FormatError naming the file when it is not such a capture)."""
    p = Path(path)
    if p.is_dir():
        from ..io.sequence import natural_key

        files = sorted((f for f in p.iterdir() if f.suffix.lower() in _FOLDER_SUFFIXES and f.is_file()),
                       key=lambda f: natural_key(f.name))
        kinds = {f.suffix.lower() for f in files}
        if not files:
            raise FormatError(p, "no .npy, .obj or .ply frames in the folder")
        if len(kinds) > 1:
            raise FormatError(p, f"the folder mixes {', '.join(sorted(kinds))} frames; keep one format")
        first = _first_frame(files[0])
        return FrameSource(p, "folder", (len(files),) + first.shape, first.dtype.str, True,
                           tuple(f.name for f in files))
    suffix = p.suffix.lower()
    try:
        if suffix == ".npy":
            with open(p, "rb") as fh:
                shape, fortran, dtype = _npy_header(fh)
            _check_shape(p, shape, dtype)
            return FrameSource(p, "npy", tuple(shape), dtype.str, True, fortran=fortran)
        if suffix == ".npz":
            return _open_npz(p)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        if isinstance(exc, BlendrigError):
            raise
        raise FormatError(p, f"cannot read its frames ({type(exc).__name__}: {exc})") from None
    raise FormatError(p, f"frames are read in chunks from .npy, .npz or a folder of frames; got "
                         f"{suffix or 'no suffix'!r}")


def _first_frame(f: Path) -> np.ndarray:
    a = np.asarray(_read_frame(f, None))
    if a.ndim != 2 or a.shape[1] != 3 or np.asarray(a).dtype.kind != "f":
        raise FormatError(f, f"a frame must be a (V, 3) float array; got shape {a.shape}, dtype {a.dtype}")
    return a


def _open_npz(p: Path) -> FrameSource:
    with zipfile.ZipFile(p) as zf:
        try:
            info = zf.getinfo("frames.npy")
        except KeyError:
            raise FormatError(p, "missing array 'frames'") from None
        with zf.open(info) as fh:
            shape, fortran, dtype = _npy_header(fh)
            header = fh.tell() if hasattr(fh, "tell") else None
    _check_shape(p, shape, dtype)
    if info.compress_type != zipfile.ZIP_STORED or header is None:
        return FrameSource(p, "npz", tuple(shape), dtype.str, False, fortran=fortran)
    with open(p, "rb") as raw:
        raw.seek(info.header_offset)
        local = raw.read(30)
    if local[:4] != b"PK\x03\x04":
        raise FormatError(p, "member frames.npy: bad local header")
    start = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + int.from_bytes(local[28:30], "little")
    return FrameSource(p, "npz", tuple(shape), dtype.str, True, offset=start + header, fortran=fortran)
