"""Input validation shared by the public functions (private)."""

from __future__ import annotations

from typing import Sequence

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
