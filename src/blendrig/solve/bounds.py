"""Slider bounds as every weight solver takes them: the one parser of ``bounds=``."""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..rig import Rig
from ..validate import as_array

__all__ = ["resolve_bounds"]


def resolve_bounds(rig: Rig, bounds) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` (K,) float64 arrays for a solver's ``bounds`` argument.

    ``True``: the rig's slider limits; ``False`` or None: unbounded (-inf, inf); a (K, 2) array:
    (min, max) per target, -inf / inf allowed, NaN not. Muted targets get ``lo = hi = 0`` in
    every case: a muted slider contributes nothing, so every solver reports it at 0.
    """
    K = rig.K
    if bounds is True:
        lo, hi = np.array(rig.limits[:, 0], dtype=np.float64), np.array(rig.limits[:, 1], dtype=np.float64)
    elif bounds is False or bounds is None:
        lo, hi = np.full(K, -np.inf), np.full(K, np.inf)
    else:
        b = as_array(bounds, "bounds", (K, 2), finite=False)
        if np.isnan(b).any():
            raise ShapeError("bounds must not contain NaN (use -inf / inf for no bound)")
        lo, hi = np.array(b[:, 0]), np.array(b[:, 1])
    if np.any(lo > hi):
        bad = [rig.names[i] for i in np.flatnonzero(lo > hi)]
        raise BlendrigError(f"bounds must have min <= max; not so for {', '.join(bad[:8])}")
    muted = np.asarray(rig.muted, bool)
    lo[muted] = hi[muted] = 0.0
    return lo, hi
