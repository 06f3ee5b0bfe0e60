"""Input validation shared by the public functions (private), and the memory limit."""

from __future__ import annotations

import contextlib
import os
from typing import Iterator, Sequence

import numpy as np

from .errors import BlendrigError, ShapeError


def as_array(
    value,
    name: str,
    shape: Sequence[int | None | str],
    *,
    dtype=np.float64,
    finite: bool = True,
    copy: bool = False,
) -> np.ndarray:
    """Convert ``value`` to an array of ``shape`` (None = any size, or a label like "K").

    Labels that repeat must agree. Raises ShapeError naming ``name``, the expected and actual
    shape. Never returns the caller's array when ``copy`` is True.
    """
    try:
        arr = np.array(value, dtype=dtype, copy=True) if copy else np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a numeric array; got {type(value).__name__} ({exc})") from None
    want = tuple("?" if s is None else s for s in shape)
    if arr.ndim != len(shape):
        raise ShapeError(f"{name} must have shape {_fmt(want)}; got {arr.shape}")
    labels: dict[str, int] = {}
    for i, (s, n) in enumerate(zip(shape, arr.shape)):
        if isinstance(s, int) and s != n:
            raise ShapeError(f"{name} must have shape {_fmt(want)}; got {arr.shape}")
        if isinstance(s, str):
            if s in labels and labels[s] != n:
                raise ShapeError(f"{name} must have shape {_fmt(want)} (both {s}); got {arr.shape}")
            labels[s] = n
    if finite and arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ShapeError(f"{name} contains {bad} NaN or inf values; all values must be finite")
    return arr


def _fmt(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def check_choice(value, name: str, allowed: Sequence) -> None:
    if value not in allowed:
        raise BlendrigError(f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}")


def readonly(arr: np.ndarray) -> np.ndarray:
    """A read-only view (the caller's array is never made read-only itself)."""
    view = arr.view()
    view.flags.writeable = False
    return view


def vertex_ids(value, name: str, V: int, *, min_count: int = 1, unique: bool = False,
               what: str = "the rig") -> np.ndarray:
    """Validate an (L,) array of vertex ids into 0..V-1 (integers, or floats holding integers).

    The message names the argument, the offending positions and ids, and the valid range.
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be an (L,) array of integer vertex ids; got "
                         f"{type(value).__name__} ({exc})") from None
    integral = arr.dtype.kind in "iu" or (
        arr.dtype.kind == "f" and bool(np.all(np.isfinite(arr))) and bool(np.all(arr == np.round(arr))))
    if arr.ndim != 1 or arr.size < min_count or not (integral or arr.size == 0):
        need = ("a non-empty (L,) array of" if min_count == 1 else
                f"an (L,) array of at least {min_count}" if min_count > 1 else "an (L,) array of")
        raise ShapeError(f"{name} must be {need} integer vertex ids; got shape {arr.shape} of "
                         f"{arr.dtype}")
    # range check before the cast: a float id of 1e300 must be reported as 1e300, not as what
    # it wraps to in int64
    bad = np.flatnonzero((arr < 0) | (arr >= V))
    if bad.size:
        shown = [f"{v:g}" if arr.dtype.kind == "f" else str(v) for v in arr[bad][:8].tolist()]
        raise BlendrigError(
            f"{name}: entries {', '.join(map(str, bad[:8]))} hold vertex ids "
            f"{', '.join(shown)}, outside 0..{V - 1} ({what} has {V} vertices)")
    ids = arr.astype(np.int64)
    if unique and len(np.unique(ids)) != len(ids):
        raise BlendrigError(f"{name} must not repeat a vertex id")
    return ids


def nonnegative(value, name: str) -> float:
    """A finite float >= 0, or a BlendrigError naming ``name`` and the value."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise BlendrigError(f"{name} must be a number >= 0; got {value!r}") from None
    if not np.isfinite(v) or v < 0:
        raise BlendrigError(f"{name} must be a finite number >= 0; got {value!r}")
    return v


def progress_callback(progress, name: str = "progress"):
    """Validate a progress callback: None (silent) or a callable.

    The one protocol of blendrig's long-running functions: ``progress(done, total)`` after each
    step (``done`` counts up to ``total``, both ints), and ``progress(done, total, message=...)``
    when the step has something to say (say, which base expression was chosen). Write callbacks
    as ``def progress(done, total, message=None)``. Calling it never changes a result.
    """
    if progress is not None and not callable(progress):
        raise BlendrigError(f"{name} must be a callable progress(done, total, message=None) or None; "
                            f"got {type(progress).__name__}")
    return progress


def json_values(value, what: str = "value", *, nonfinite: str = "error"):
    """``value`` in plain JSON types: mappings (keys as str), lists and tuples, numpy arrays and
    scalars, paths (as str), None, bool, int, float and str. The one converter of blendrig's
    JSON (rig files' metadata, the CLI's ``--json`` line).

    ``nonfinite``: "error" raises on NaN / inf (glTF JSON and rig files cannot hold them),
    "null" writes them as null (a command's summary where a figure does not exist). Anything
    else raises a BlendrigError naming ``what`` and the type.
    """
    import math
    from pathlib import PurePath
    from typing import Mapping

    check_choice(nonfinite, "nonfinite", ("error", "null"))

    def conv(v):
        if isinstance(v, Mapping):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, np.ndarray):
            return conv(v.tolist())
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, PurePath):
            return str(v)
        if isinstance(v, float) and not math.isfinite(v):
            if nonfinite == "null":
                return None
            raise BlendrigError(f"{what} must not contain NaN or infinite numbers (JSON cannot hold them)")
        if v is None or isinstance(v, (bool, int, float, str)):
            return v
        raise BlendrigError(f"{what} must be JSON-serializable; got a {type(v).__name__} ({v!r:.60})")

    return conv(value)


# ---------------------------------------------------------------------------- memory limit
#: Environment variable that sets :data:`MAX_MEMORY` at import (``8G``, ``512M``, bytes).
MEMORY_ENV = "BLENDRIG_MAX_MEMORY"
_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 1 << 10, "kib": 1 << 10, "m": 1 << 20, "mb": 1 << 20,
          "mib": 1 << 20, "g": 1 << 30, "gb": 1 << 30, "gib": 1 << 30, "t": 1 << 40, "tb": 1 << 40,
          "tib": 1 << 40}


def parse_size(text, name: str = "size") -> int:
    """Bytes from ``"8G"``, ``"512M"``, ``"1.5GiB"``, ``"100000"`` (powers of 1024)."""
    import re

    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", str(text))
    unit = m.group(2).lower() if m else None
    if m is None or unit not in _UNITS:
        raise BlendrigError(f"{name} must be a size such as 8G, 512M or a number of bytes; got {text!r}")
    value = float(m.group(1)) * _UNITS[unit]
    if not np.isfinite(value) or value < 1:
        raise BlendrigError(f"{name} must be a positive size; got {text!r}")
    return int(value)


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


_ENV_ERROR: str | None = None  # a bad $BLENDRIG_MAX_MEMORY, said by check_memory


def _default_limit() -> int:
    global _ENV_ERROR
    text = os.environ.get(MEMORY_ENV, "").strip()
    if text:
        try:
            return parse_size(text, MEMORY_ENV)
        except BlendrigError as exc:
            _ENV_ERROR = str(exc)  # a bad value must not break `import blendrig`
    phys = _physical_memory()
    return phys // 2 if phys else 4 << 30


#: The most memory one request may imply (bytes): half the machine's physical memory by
#: default (4 GiB where it cannot be read), or ``$BLENDRIG_MAX_MEMORY``; the CLI's
#: ``--max-memory`` sets it for one command. Requests are sized before anything is allocated
#: (:func:`check_memory`), so a small input cannot ask for more (say, ``--fps 1e9``).
MAX_MEMORY: int = _default_limit()


def format_bytes(n: float) -> str:
    if not np.isfinite(n):
        return "an unbounded amount"
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} bytes"


def check_memory(nbytes: float, what: str) -> None:
    """Refuse a request that implies more than :data:`MAX_MEMORY` bytes, before allocating.

    ``what`` says what would be allocated ("resampling 1 s at 1e9 fps: 1,000,000,001 keys of
    52 curves"). The message names the limit and how to raise it.
    """
    if _ENV_ERROR is not None:
        raise BlendrigError(_ENV_ERROR)
    limit = MAX_MEMORY
    n = float(nbytes)
    if not (n <= limit):  # NaN and inf too
        raise BlendrigError(
            f"{what} would need {format_bytes(n)}, above blendrig's memory limit of "
            f"{format_bytes(limit)}; if that is intended and the machine has the memory, raise "
            f"the limit with {MEMORY_ENV}=SIZE (CLI: --max-memory SIZE)")


@contextlib.contextmanager
def memory_limit(nbytes: int) -> Iterator[int]:
    """Set :data:`MAX_MEMORY` to ``nbytes`` inside the block (the CLI's ``--max-memory``)."""
    global MAX_MEMORY
    old = MAX_MEMORY
    MAX_MEMORY = int(nbytes)
    try:
        yield MAX_MEMORY
    finally:
        MAX_MEMORY = old
