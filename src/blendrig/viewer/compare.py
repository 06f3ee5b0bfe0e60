"""Compare rigs beside the main one: their sliders from the main rig's, and where they are drawn."""

from __future__ import annotations

import numpy as np

from ..rig import Rig

__all__ = ["linear_map", "display_fit", "FIT_RATIO"]

#: A compare rig with other vertices than the main rig's, or whose height differs from its by
#: more than this factor, is drawn scaled into the main rig's box and centred on it (the
#: three.js facecap head is 2 m tall as its file has it; the ICT face 30 cm).
FIT_RATIO = 2.0


def linear_map(source: Rig, rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """(matrix (K_src, K), bias (K,)): ``rig``'s slider weights from ``source``'s, the linear
    part of :func:`blendrig.map_to_rig` (names matched across conventions; a driver's product
    terms are left out), measured on the neutral and the unit poses."""
    from ..animation import Animation, map_to_rig

    poses = np.vstack([np.zeros(source.K), np.eye(source.K)])
    curves = map_to_rig(Animation(np.arange(source.K + 1, dtype=float), poses, source.names), rig)
    return curves.weights[1:] - curves.weights[0], curves.weights[0].copy()


def display_fit(main: Rig, other: Rig) -> dict | None:
    """How ``other`` is drawn beside ``main``: None (as it is: the same vertices at about the
    same size, so the two compare point by point), else ``{"scale": s, "offset": [x, y, z]}``
    that centres its neutral's bounding box on ``main``'s, as large as fits in its width and
    height."""
    lo, hi = main.neutral.min(axis=0), main.neutral.max(axis=0)
    lo2, hi2 = other.neutral.min(axis=0), other.neutral.max(axis=0)
    size, size2 = (hi - lo)[:2], (hi2 - lo2)[:2]
    if not (np.all(size > 0) and np.all(size2 > 0)):
        return None  # flat: nothing to measure it by
    ratio = float(size2[1] / size[1])
    if other.V == main.V and 1 / FIT_RATIO <= ratio <= FIT_RATIO:
        return None
    scale = float(np.min(size / size2))
    return {"scale": scale, "offset": ((lo + hi) / 2 - scale * (lo2 + hi2) / 2).tolist()}
