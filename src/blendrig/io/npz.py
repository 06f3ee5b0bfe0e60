"""The native .npz files: rigs, animations (weight curves) and frame sequences.

Every file carries ``kind`` ("rig", "animation" or "sequence") and ``format_version``; a reader
given a file of another kind says what the file holds. Files are always read with
``allow_pickle=False``: strings are stored as fixed-width unicode arrays, metadata as a JSON
string, so no file can run code on load.

Rig .npz keys (ARCHITECTURE.md "File schemas"): ``neutral (V,3)``, ``deltas (K,V,3)``,
``names (K,)``, ``faces (M,3)``, optional ``uvs (M,3,2)`` and ``polygon_ids (M,)``,
``part_names (P,)`` + ``part_ranges (P,4)`` (vertex start/stop, face start/stop),
``limits (K,2)``, ``muted (K,)``, ``default_weights (K,)``, in-betweens
(``inbetween_targets (B,)``, ``inbetween_weights (B,)``, ``inbetween_deltas (B,V,3)``),
combinations (``combination_members (C,n)`` padded with "", ``combination_methods (C,)``,
``combination_deltas (C,V,3)``), masks (``masks (K,V)`` + ``masks_present (K,)``),
``units`` (absent when unknown), ``metadata`` (JSON), a hybrid rig's skin
(``skin_weights (V,J)`` + ``skin_joints``: JSON, the joints' :meth:`blendrig.skinning.Joint.as_dict`).

Combinations' own in-betweens (001 §3.3): ``combination_inbetween_index (J,)`` (the combination),
``combination_inbetween_weights (J,)`` (its driving value s) and ``combination_inbetween_deltas
(J,V,3)``. Pose-space correctives (001 §6.3): ``corrective_names (R,)``, ``corrective_drivers
(R,n)`` padded with "", ``corrective_kernels (R,)``, ``corrective_widths (R,)``,
``corrective_polynomial (R,)`` (-1: the kernel's default, 0, 1), ``corrective_pose_counts (R,)``
and, over all their poses in order, ``corrective_poses (P,n)`` (padded with 0) and
``corrective_deltas (P,V,3)``.
"""

from __future__ import annotations

import json
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..animation.curves import Animation
from ..errors import BlendrigError, FormatError, unparsable
from . import _as_path
from ..rig import UNITS, Combination, Inbetween, Part, PoseCorrective, Rig
from ..atomic import atomic_path

__all__ = ["read_rig", "write_rig", "read_animation", "write_animation", "npz_kind"]

FORMAT_VERSION = 1
_HOLDS = {
    "rig": "a rig (neutral, deltas, names, faces)",
    "animation": "an animation (times, weights, names)",
    "sequence": "a frame sequence (frames (T,V,3))",
}
_USE = {"rig": "blendrig.load / read_rig", "animation": "blendrig.load_weights / read_animation", "sequence": "blendrig.io.sequence.load_sequence"}


#: Members stored uncompressed and at least this large are read straight from the file by
#: ``load_npz(..., direct=True)`` (a take's frames, written by ``np.savez``): zipfile's checked
#: stream reads a 100 MB member at a third of the disk's speed.
DIRECT_BYTES = 1 << 20
# What reading a broken archive or member can raise (zlib.error: a corrupted deflate stream;
# BadZipFile: a bad CRC, a truncated directory; NotImplementedError: an unknown compression;
# RuntimeError: an encrypted member).
_BROKEN = (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError, TypeError,
           NotImplementedError, RuntimeError, OverflowError, UnicodeDecodeError, struct.error)


def load_npz(path, *, direct: bool = False) -> dict[str, np.ndarray]:
    """All arrays of an .npz (never unpickling); a FormatError naming the file (and the member)
    when it is not a readable npz: not a zip archive, a single .npy renamed, a corrupted or
    truncated member, a bad CRC, a header that claims more data than the member holds.

    The arrays' total size is checked against :data:`blendrig.validate.MAX_MEMORY` before any is
    read. ``direct``: read large uncompressed members straight from the file (no CRC check).
    """
    from ..validate import check_memory

    p = _as_path(path, "path")
    if p.is_dir():
        raise FormatError(p, "is a folder, not a .npz file")
    if not p.is_file():
        from . import check_readable

        check_readable(p)
    try:
        zf = zipfile.ZipFile(p)
    except _BROKEN:
        try:
            with open(p, "rb") as fh:
                head = fh.read(6)
        except OSError as exc:
            raise FormatError(p, f"cannot read the file ({exc.strerror or exc})") from None
        if head == b"\x93NUMPY":
            raise FormatError(p, "is a single .npy array (renamed .npz?), not an .npz archive") from None
        raise FormatError(p, "not a readable .npz file (not a zip archive, or a truncated one)") from None
    out: dict[str, np.ndarray] = {}
    name = None
    try:
        with zf, open(p, "rb") as raw:
            members = [i for i in zf.infolist() if i.filename.endswith(".npy")]
            check_memory(sum(i.file_size for i in members), f"reading the arrays of {p}")
            for info in members:
                name = info.filename
                if direct and info.compress_type == zipfile.ZIP_STORED and info.file_size >= DIRECT_BYTES:
                    out[name[:-4]] = _read_stored(p, raw, info)
                else:
                    with zf.open(info) as fh:
                        out[name[:-4]] = _read_member(p, fh, info.file_size, name)
    except FormatError:
        raise
    except BlendrigError:
        raise
    except _BROKEN as exc:
        what = f" (member {name})" if name else ""
        raise FormatError(p, f"not a readable .npz file{what}: {type(exc).__name__}: {exc}") from None
    return out


def read_npy_header(fh):
    """(shape, fortran order, dtype) from an .npy stream's magic and header; a ValueError for
    any header numpy cannot parse."""
    version = np.lib.format.read_magic(fh)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    try:
        return read(fh)
    except unparsable() as exc:
        raise ValueError(f"the .npy header cannot be parsed ({type(exc).__name__}: {exc})") from None


def _read_member(p: Path, fh, size: int, name: str) -> np.ndarray:
    """One .npy member from the file object ``fh`` of ``size`` bytes, sized from its header
    before anything is allocated."""
    shape, fortran, dtype = read_npy_header(fh)
    if dtype.hasobject:
        raise FormatError(p, f"array {name[:-4]!r} holds Python objects (pickled); blendrig never unpickles files")
    count = int(np.prod(shape, dtype=object)) if shape else 1
    need = count * dtype.itemsize
    if need > size:  # size includes the header: a header claiming more is surely broken
        raise FormatError(p, f"array {name[:-4]!r}: its header says shape {shape} of {dtype} ({need} bytes), "
                             f"but the member holds {size} bytes; the file is truncated or corrupted")
    arr = np.empty(count, dtype=dtype)
    if need:
        got = fh.readinto(memoryview(arr).cast("B"))
        if got != need:
            raise FormatError(p, f"array {name[:-4]!r} is truncated ({got} of {need} bytes)")
    fh.read()  # to the end: zipfile checks the CRC there
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def _read_stored(p: Path, raw, info) -> np.ndarray:
    """An uncompressed member read from the file itself (past its local header)."""
    raw.seek(info.header_offset)
    local = raw.read(30)
    if len(local) < 30 or local[:4] != b"PK\x03\x04":
        raise FormatError(p, f"not a readable .npz file (member {info.filename}: bad local header)")
    skip = int.from_bytes(local[26:28], "little") + int.from_bytes(local[28:30], "little")
    raw.seek(info.header_offset + 30 + skip)
    return _read_member(p, raw, info.file_size, info.filename)


def save_npz(path, arrays: dict, *, compressed: bool = True) -> Path:
    """Write ``arrays`` to ``path`` atomically (the temporary file is passed as a file object
    so numpy does not append a second ``.npz``)."""
    p = _as_path(path, "path")
    with atomic_path(p) as tmp, open(tmp, "wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **arrays)
    return p


def npz_kind(data: dict) -> str | None:
    """"rig", "animation", "sequence" or None, from the ``kind`` key or else the keys present."""
    if "kind" in data:
        k = np.asarray(data["kind"])
        return str(k) if k.ndim == 0 and k.dtype.kind in "US" else f"(kind of shape {k.shape} {k.dtype})"
    if "neutral" in data and "deltas" in data:
        return "rig"
    if "frames" in data:
        return "sequence"
    if "times" in data and "weights" in data:
        return "animation"
    return None


def expect_kind(path, data: dict, kind: str) -> None:
    got = npz_kind(data)
    if got == kind:
        version = data.get("format_version", FORMAT_VERSION)
        if not isinstance(version, int):
            v = np.asarray(version)
            if v.ndim != 0 or v.dtype.kind not in "iu":
                raise FormatError(path, f"format_version must be an integer scalar; got {v.shape} {v.dtype}")
            version = int(v)
        if version > FORMAT_VERSION:
            raise FormatError(path, f"format_version {version} is newer than this blendrig reads ({FORMAT_VERSION})")
        return
    holds = _HOLDS.get(got, f"arrays {', '.join(sorted(data)[:8]) or '(none)'}")
    hint = f"; read it with {_USE[got]}" if got in _USE else ""
    raise FormatError(path, f"holds {holds}; expected {_HOLDS[kind]}{hint}")


def _get(path, data: dict, key: str, shape=None, dtype=np.float64, optional: bool = False):
    if key not in data:
        if optional:
            return None
        raise FormatError(path, f"missing array {key!r}")
    arr = data[key]
    if dtype is not None and np.dtype(dtype).kind in "iu" and arr.dtype.kind not in "iub":
        # an index array stored as floats: only whole numbers convert (1.5 is no vertex)
        if arr.dtype.kind != "f" or (arr.size and not (np.isfinite(arr).all() and (arr == np.round(arr)).all()
                                                       and np.abs(arr).max() < 2**62)):
            raise FormatError(path, f"array {key!r} must hold integers; got {arr.dtype}"
                                    + (" with fractions or non-finite values" if arr.dtype.kind == "f" else ""))
    try:
        arr = np.asarray(arr, dtype=dtype) if dtype is not None else arr
    except (TypeError, ValueError, OverflowError):
        raise FormatError(path, f"array {key!r} has dtype {arr.dtype}; expected {np.dtype(dtype)}") from None
    if shape is not None and (arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape))):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise FormatError(path, f"array {key!r} must have shape {want}; got {arr.shape}")
    if arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
        raise FormatError(path, f"array {key!r} has {int(np.count_nonzero(~np.isfinite(arr)))} NaN or inf values")
    return arr


def _strings(path, data, key, n=None, optional=False) -> tuple[str, ...] | None:
    arr = _get(path, data, key, None, None, optional)
    if arr is None:
        return None
    if arr.dtype.kind not in "US" or arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        raise FormatError(path, f"array {key!r} must be ({'?' if n is None else n},) strings; got {arr.shape} {arr.dtype}")
    return tuple(str(s) for s in arr.tolist())


def _scalar_str(path, data, key) -> str | None:
    if key not in data:
        return None
    arr = data[key]
    if arr.dtype.kind not in "US" or arr.ndim != 0:
        raise FormatError(path, f"{key!r} must be a string scalar; got {arr.shape} {arr.dtype}")
    return str(arr)


def _str_array(items) -> np.ndarray:
    items = [str(s) for s in items]
    return np.array(items, dtype=f"<U{max([1] + [len(s) for s in items])}")


# ---------------------------------------------------------------------- rigs
def read_rig(path, *, units: str | None = None) -> Rig:
    """Read a rig .npz (``units`` overrides the stored units)."""
    p = _as_path(path, "path")
    d = load_npz(p)
    expect_kind(p, d, "rig")
    neutral = _get(p, d, "neutral", (None, 3))
    V = neutral.shape[0]
    names = _strings(p, d, "names")
    K = len(names)
    deltas = _get(p, d, "deltas", (K, V, 3))
    faces = _get(p, d, "faces", (None, 3), np.int64)
    M = faces.shape[0]
    parts = ()
    pn = _strings(p, d, "part_names", optional=True)
    if pn is not None:
        pr = _get(p, d, "part_ranges", (len(pn), 4), np.int64)
        parts = tuple(Part(n, *map(int, r)) for n, r in zip(pn, pr))
    masks = None
    if "masks" in d:
        table = _get(p, d, "masks", (K, V))
        present = _get(p, d, "masks_present", (K,), bool)
        masks = tuple(m if f else None for m, f in zip(table, present))
    B = d["inbetween_targets"].shape[0] if "inbetween_targets" in d else 0
    inb = ()
    if B:
        bt = _strings(p, d, "inbetween_targets", B)
        bw = _get(p, d, "inbetween_weights", (B,))
        bd = _get(p, d, "inbetween_deltas", (B, V, 3))
        inb = tuple(Inbetween(t, float(w), x) for t, w, x in zip(bt, bw, bd))
    C = d["combination_methods"].shape[0] if "combination_methods" in d else 0
    comb = ()
    if C:
        cm = _get(p, d, "combination_members", (C, None), None)
        if cm.dtype.kind not in "US":
            raise FormatError(p, f"array 'combination_members' must hold strings; got {cm.dtype}")
        meth = _strings(p, d, "combination_methods", C)
        cd = _get(p, d, "combination_deltas", (C, V, 3))
        comb = tuple(Combination(tuple(str(s) for s in row if str(s)), x, m) for row, m, x in zip(cm.tolist(), meth, cd))
    comb, correctives = _read_correctives(p, d, V, comb)
    meta = _scalar_str(p, d, "metadata")
    try:
        metadata = json.loads(meta) if meta else {}
    except (json.JSONDecodeError, RecursionError) as exc:
        raise FormatError(p, f"metadata is not valid JSON ({exc})") from None
    if not isinstance(metadata, dict):
        raise FormatError(p, f"metadata must be a JSON object; got a JSON {type(metadata).__name__}")
    rv = metadata.get("rigid_vertices")
    if rv is not None:  # indices into the vertices: checked here, not where a writer uses them
        nv = int(neutral.shape[0])
        if not isinstance(rv, list) or not all(type(v) is int and 0 <= v < nv for v in rv):
            bad = next((v for v in rv if not (type(v) is int and 0 <= v < nv)), rv) if isinstance(rv, list) else rv
            raise FormatError(p, f"metadata rigid_vertices must be vertex indices 0..{nv - 1}; got {str(bad)[:40]}")
    stored_units = _scalar_str(p, d, "units")
    check_units(units, "units")
    if units is None and stored_units is not None and stored_units not in UNITS:
        raise FormatError(p, f"units {stored_units!r} unknown; expected one of {', '.join(UNITS)}")
    try:
        return Rig(
            neutral, deltas, names, faces,
            uvs=_get(p, d, "uvs", (M, 3, 2), optional=True), parts=parts,
            limits=_get(p, d, "limits", (K, 2), optional=True),
            muted=_get(p, d, "muted", (K,), bool, optional=True), masks=masks,
            inbetweens=inb, combinations=comb, correctives=correctives,
            default_weights=_get(p, d, "default_weights", (K,), optional=True),
            units=units if units is not None else stored_units,
            polygon_ids=_get(p, d, "polygon_ids", (M,), np.int64, optional=True),
            metadata=metadata, skin=_read_skin(p, d, V),
        )
    except FormatError:
        raise
    except (BlendrigError, TypeError, ValueError, KeyError) as exc:
        raise FormatError(p, f"inconsistent rig: {exc}") from None


def _read_skin(p: Path, d: dict, V: int):
    """The rig's skin from ``skin_joints`` (JSON) and ``skin_weights (V, J)``, or None."""
    raw = _scalar_str(p, d, "skin_joints")
    if raw is None:
        return None
    from ..skinning import Skin

    try:
        joints = json.loads(raw)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise FormatError(p, f"skin_joints is not valid JSON ({exc})") from None
    if not isinstance(joints, list) or not joints:
        raise FormatError(p, "skin_joints must be a non-empty JSON list of joints")
    return Skin(tuple(joints), _get(p, d, "skin_weights", (V, len(joints))))


def check_units(units, name: str = "units") -> None:
    """None or one of the units blendrig knows (:data:`blendrig.rig.UNITS`)."""
    if units is not None and units not in UNITS:
        raise BlendrigError(f"{name} must be None or one of {', '.join(map(repr, UNITS))}; got {units!r}")


def check_fits_float32(rig: Rig, what: str) -> None:
    """A BlendrigError when a position or delta of ``rig`` is beyond float32's range (it would
    be written as inf, which no reader accepts)."""
    limit = float(np.finfo(np.float32).max)
    for label, arr in (("neutral", rig.neutral), ("deltas", rig.deltas),
                       *((f"in-between {b.name}", b.delta) for b in rig.inbetweens),
                       *((f"combination {c.name}", c.delta) for c in rig.combinations),
                       *((f"combination {c.name}@{w:g}", x) for c in rig.combinations for w, x in c.inbetweens),
                       *((f"corrective {c.name}", c.deltas) for c in rig.correctives)):
        if arr.size and np.abs(arr).max() > limit:
            raise BlendrigError(f"{what} {label} holds {np.abs(arr).max():.3g}, beyond float32's range "
                                f"(±{limit:.3g}); write it in float64")


def write_rig(rig: Rig, path, *, compressed: bool = True, dtype=None) -> Path:
    """Write ``rig`` as a rig .npz (atomically).

    ``dtype=np.float32`` stores positions and deltas in single precision (half the size; used
    for the small embedded sample); reading always gives float64.
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    fdt = np.dtype(np.float64 if dtype is None else dtype)
    if fdt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise BlendrigError(f"dtype must be float32 or float64; got {fdt}")
    if fdt == np.float32:
        check_fits_float32(rig, "rig")
    a = {
        "kind": np.array("rig"), "format_version": np.array(FORMAT_VERSION),
        "neutral": rig.neutral.astype(fdt), "deltas": rig.deltas.astype(fdt), "names": _str_array(rig.names),
        "faces": rig.faces.astype(np.int32 if rig.V < 2**31 else np.int64),
        "limits": rig.limits, "muted": rig.muted, "default_weights": rig.default_weights,
        "part_names": _str_array(p.name for p in rig.parts),
        "part_ranges": np.array([[p.vertex_start, p.vertex_stop, p.face_start, p.face_stop] for p in rig.parts], dtype=np.int64),
        "metadata": np.array(json.dumps(rig.metadata_document())),
    }
    if rig.uvs is not None:
        a["uvs"] = rig.uvs.astype(fdt)
    if rig.polygon_ids is not None:
        a["polygon_ids"] = rig.polygon_ids
    if rig.units is not None:
        a["units"] = np.array(str(rig.units))
    if any(m is not None for m in rig.masks):
        a["masks"] = np.stack([np.ones(rig.V) if m is None else m for m in rig.masks]).astype(fdt)
        a["masks_present"] = np.array([m is not None for m in rig.masks])
    if rig.skin is not None:
        a["skin_joints"] = np.array(json.dumps([j.as_dict() for j in rig.skin.joints]))
        a["skin_weights"] = rig.skin.weights
    if rig.inbetweens:
        a["inbetween_targets"] = _str_array(b.target for b in rig.inbetweens)
        a["inbetween_weights"] = np.array([b.weight for b in rig.inbetweens])
        a["inbetween_deltas"] = np.stack([b.delta for b in rig.inbetweens]).astype(fdt)
    if rig.combinations:
        n = max(len(c.members) for c in rig.combinations)
        a["combination_members"] = np.array(
            [list(c.members) + [""] * (n - len(c.members)) for c in rig.combinations],
            dtype=f"<U{max(len(m) for c in rig.combinations for m in c.members)}",
        )
        a["combination_methods"] = _str_array(c.method for c in rig.combinations)
        a["combination_deltas"] = np.stack([c.delta for c in rig.combinations]).astype(fdt)
    _write_correctives(rig, a, fdt)
    return save_npz(path, a, compressed=compressed)


def _write_correctives(rig: Rig, a: dict, fdt) -> None:
    """The combinations' in-betweens and the pose correctives into ``a`` (see the module doc)."""
    cib = [(j, w, d) for j, c in enumerate(rig.combinations) for w, d in c.inbetweens]
    if cib:
        a["combination_inbetween_index"] = np.array([j for j, _, _ in cib], dtype=np.int64)
        a["combination_inbetween_weights"] = np.array([w for _, w, _ in cib])
        a["combination_inbetween_deltas"] = np.stack([d for _, _, d in cib]).astype(fdt)
    pcs = rig.correctives
    if not pcs:
        return
    n = max(len(c.drivers) for c in pcs)
    a["corrective_names"] = _str_array(c.name for c in pcs)
    a["corrective_drivers"] = np.array([list(c.drivers) + [""] * (n - len(c.drivers)) for c in pcs],
                                       dtype=f"<U{max(len(m) for c in pcs for m in c.drivers)}")
    a["corrective_kernels"] = _str_array(c.kernel for c in pcs)
    a["corrective_widths"] = np.array([c.width for c in pcs])
    a["corrective_polynomial"] = np.array([-1 if c.polynomial is None else int(c.polynomial) for c in pcs],
                                          dtype=np.int64)
    a["corrective_pose_counts"] = np.array([len(c.poses) for c in pcs], dtype=np.int64)
    a["corrective_poses"] = np.vstack([np.pad(c.poses, ((0, 0), (0, n - len(c.drivers)))) for c in pcs])
    a["corrective_deltas"] = np.concatenate([c.deltas for c in pcs]).astype(fdt)


def _read_correctives(p, d, V: int, comb: tuple) -> tuple[tuple, tuple]:
    """(combinations with their in-betweens, pose correctives) from the arrays of a rig .npz."""
    if "combination_inbetween_index" in d:
        J = d["combination_inbetween_index"].shape[0]
        ji = _get(p, d, "combination_inbetween_index", (J,), np.int64)
        jw = _get(p, d, "combination_inbetween_weights", (J,))
        jd = _get(p, d, "combination_inbetween_deltas", (J, V, 3))
        if J and (ji.min() < 0 or ji.max() >= len(comb)):
            raise FormatError(p, f"combination_inbetween_index must index the {len(comb)} combinations; "
                                 f"got {ji.min()}..{ji.max()}")
        comb = tuple(Combination(c.members, c.delta, c.method,
                                 tuple((float(w), x) for i, w, x in zip(ji, jw, jd) if i == j))
                     for j, c in enumerate(comb))
    if "corrective_names" not in d:
        return comb, ()
    names = _strings(p, d, "corrective_names")
    R = len(names)
    drv = _get(p, d, "corrective_drivers", (R, None), None)
    if drv.dtype.kind not in "US":
        raise FormatError(p, f"array 'corrective_drivers' must hold strings; got {drv.dtype}")
    kernels = _strings(p, d, "corrective_kernels", R)
    widths = _get(p, d, "corrective_widths", (R,))
    poly = _get(p, d, "corrective_polynomial", (R,), np.int64)
    counts = _get(p, d, "corrective_pose_counts", (R,), np.int64)
    if (counts < 1).any():
        raise FormatError(p, "corrective_pose_counts must be >= 1")
    P = int(counts.sum())
    poses = _get(p, d, "corrective_poses", (P, drv.shape[1]))
    deltas = _get(p, d, "corrective_deltas", (P, V, 3))
    out, at = [], 0
    for r in range(R):
        dr = tuple(str(x) for x in drv[r].tolist() if str(x))
        n = int(counts[r])
        if poly[r] not in (-1, 0, 1):
            raise FormatError(p, f"corrective_polynomial must be -1, 0 or 1; got {poly[r]}")
        out.append(PoseCorrective(names[r], dr, poses[at:at + n, :len(dr)], deltas[at:at + n], kernels[r],
                                  float(widths[r]), None if poly[r] < 0 else bool(poly[r])))
        at += n
    return comb, tuple(out)


# ---------------------------------------------------------------------- animations
def read_animation(path) -> Animation:
    """Read an animation .npz: ``times (T,)``, ``weights (T,K)``, ``names (K,)``,
    ``interpolation``, optional ``in_tangents``/``out_tangents (T,K)`` and channels
    (``channel_names (C,)``, ``channel_values (C,T)``)."""
    p = _as_path(path, "path")
    d = load_npz(p)
    expect_kind(p, d, "animation")
    times = _get(p, d, "times", (None,))
    T = times.shape[0]
    names = _strings(p, d, "names")
    weights = _get(p, d, "weights", (T, len(names)))
    channels = {}
    cn = _strings(p, d, "channel_names", optional=True)
    if cn:
        cv = _get(p, d, "channel_values", (len(cn), T))
        channels = dict(zip(cn, cv))
    try:
        return Animation(
            times, weights, names, channels, _scalar_str(p, d, "interpolation") or "linear",
            _get(p, d, "in_tangents", (T, len(names)), optional=True),
            _get(p, d, "out_tangents", (T, len(names)), optional=True),
            units=_scalar_str(p, d, "units"),
        )
    except BlendrigError as exc:
        raise FormatError(p, f"inconsistent animation: {exc}") from None


def write_animation(animation: Animation, path, *, compressed: bool = True) -> Path:
    """Write an :class:`~blendrig.animation.Animation` as an animation .npz (atomically)."""
    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    a = {
        "kind": np.array("animation"), "format_version": np.array(FORMAT_VERSION),
        "times": animation.times, "weights": animation.weights, "names": _str_array(animation.names),
        "interpolation": np.array(animation.interpolation),
    }
    if animation.in_tangents is not None:
        a["in_tangents"] = animation.in_tangents
        a["out_tangents"] = animation.out_tangents
    if animation.channels:
        a["channel_names"] = _str_array(animation.channels)
        a["channel_values"] = np.stack(list(animation.channels.values()))
    if animation.units is not None:
        a["units"] = np.array(str(animation.units))
    return save_npz(path, a, compressed=compressed)
