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
``units`` (absent when unknown), ``metadata`` (JSON).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..animation.curves import Animation
from ..errors import BlendrigError, FormatError
from ..rig import Combination, Inbetween, Part, Rig
from .atomic import atomic_path

__all__ = ["read_rig", "write_rig", "read_animation", "write_animation", "npz_kind"]

FORMAT_VERSION = 1
_HOLDS = {
    "rig": "a rig (neutral, deltas, names, faces)",
    "animation": "an animation (times, weights, names)",
    "sequence": "a frame sequence (frames (T,V,3))",
}
_USE = {"rig": "blendrig.load / read_rig", "animation": "blendrig.load_weights / read_animation", "sequence": "blendrig.io.sequence.load_sequence"}


def load_npz(path) -> dict[str, np.ndarray]:
    """All arrays of an .npz (never unpickling); a FormatError when it is not a readable npz."""
    p = Path(path)
    if not p.is_file():
        raise FormatError(p, "no such file")
    try:
        with np.load(p, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise FormatError(p, "is a single .npy array, not an .npz archive")
            return {k: z[k] for k in z.files}
    except FormatError:
        raise
    except ValueError as exc:
        if "pickle" in str(exc).lower():
            raise FormatError(p, "holds Python objects (pickled arrays); blendrig never unpickles files") from None
        raise FormatError(p, f"not a readable .npz file ({exc})") from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise FormatError(p, f"not a readable .npz file ({type(exc).__name__}: {exc})") from None


def save_npz(path, arrays: dict, *, compressed: bool = True) -> Path:
    """Write ``arrays`` to ``path`` atomically (the temporary file is passed as a file object
    so numpy does not append a second ``.npz``)."""
    p = Path(path)
    with atomic_path(p) as tmp, open(tmp, "wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **arrays)
    return p


def npz_kind(data: dict) -> str | None:
    """"rig", "animation", "sequence" or None, from the ``kind`` key or else the keys present."""
    if "kind" in data:
        return str(data["kind"])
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
        version = int(data.get("format_version", FORMAT_VERSION))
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
    try:
        arr = np.asarray(arr, dtype=dtype) if dtype is not None else arr
    except (TypeError, ValueError):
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
    p = Path(path)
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
    meta = _scalar_str(p, d, "metadata")
    try:
        metadata = json.loads(meta) if meta else {}
    except json.JSONDecodeError as exc:
        raise FormatError(p, f"metadata is not valid JSON ({exc})") from None
    try:
        return Rig(
            neutral, deltas, names, faces,
            uvs=_get(p, d, "uvs", (M, 3, 2), optional=True), parts=parts,
            limits=_get(p, d, "limits", (K, 2), optional=True),
            muted=_get(p, d, "muted", (K,), bool, optional=True), masks=masks,
            inbetweens=inb, combinations=comb,
            default_weights=_get(p, d, "default_weights", (K,), optional=True),
            units=units if units is not None else _scalar_str(p, d, "units"),
            polygon_ids=_get(p, d, "polygon_ids", (M,), np.int64, optional=True),
            metadata=metadata,
        )
    except FormatError:
        raise
    except BlendrigError as exc:
        raise FormatError(p, f"inconsistent rig: {exc}") from None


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
    return save_npz(path, a, compressed=compressed)


# ---------------------------------------------------------------------- animations
def read_animation(path) -> Animation:
    """Read an animation .npz: ``times (T,)``, ``weights (T,K)``, ``names (K,)``,
    ``interpolation``, optional ``in_tangents``/``out_tangents (T,K)`` and channels
    (``channel_names (C,)``, ``channel_values (C,T)``)."""
    p = Path(path)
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
    return save_npz(path, a, compressed=compressed)
