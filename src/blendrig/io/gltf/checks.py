"""Checks a glTF writer makes before writing anything: values a float32 accessor can hold."""

from __future__ import annotations

import numpy as np

from ...errors import BlendrigError
from ...rig import Rig

__all__ = ["check_float32", "FLOAT32_MAX"]

#: The largest magnitude a glTF (and glb) accessor can hold: float32.
FLOAT32_MAX = float(np.finfo(np.float32).max)


def check_float32(obj, fmt: str = "glTF") -> None:
    """Refuse a rig or animation holding a finite value beyond float32 (glTF's accessors), before
    anything is written: BlendrigError naming the array, the element and the limit."""
    from ...animation.curves import Animation

    if isinstance(obj, Rig):
        arrays = [("rig.neutral", obj.neutral), ("rig.deltas", obj.deltas), ("rig.uvs", obj.uvs),
                  ("rig.default_weights", obj.default_weights)]
        arrays += [(f"in-between {x.name!r}", x.delta) for x in obj.inbetweens]
        arrays += [(f"combination {c.name!r}", c.delta) for c in obj.combinations]
        arrays += [(f"mask of {n!r}", m) for n, m in zip(obj.names, obj.masks) if m is not None]
    elif isinstance(obj, Animation):
        arrays = [("animation times", obj.times), ("animation weights", obj.weights),
                  ("animation in_tangents", obj.in_tangents), ("animation out_tangents", obj.out_tangents)]
        arrays += [(f"animation channel {k!r}", v) for k, v in obj.channels.items()]
    else:
        return
    for what, a in arrays:
        if a is None:
            continue
        a = np.asarray(a, dtype=np.float64)
        big = np.isfinite(a) & (np.abs(a) > FLOAT32_MAX)
        if big.any():
            at = np.unravel_index(int(np.flatnonzero(big)[0]), a.shape)
            where = "[" + ", ".join(map(str, at)) + "]" if a.ndim else ""
            raise BlendrigError(
                f"{what}{where} is {a[at]:g}, beyond the largest float32 ({FLOAT32_MAX:.7g}) that {fmt} "
                "stores; scale the values down (e.g. other units) or fix the input")
