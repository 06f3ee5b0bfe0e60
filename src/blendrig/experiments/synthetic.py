"""Synthetic rigs for the experiments and benchmarks, where a real one would be too big or is not
at hand (a real take still drives them)."""

from __future__ import annotations

import numpy as np

from ..names import ARKIT_NAMES
from ..rig import Rig

__all__ = ["arkit_face", "moved_scans"]


def arkit_face(V: int = 1220, seed: int = 0, drop=("tongueOut",)) -> Rig:
    """An ARKit-face-mesh-sized synthetic rig (1,220 vertices by default, in metres): a curved
    face patch, one target of smooth localized motion per ARKit channel (51: ``tongueOut``
    dropped by default), left/right pairs mirrored and overlapping their neighbours, so the
    columns correlate as in a real face rig."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(V)))
    u, v = np.meshgrid(np.linspace(-1, 1, side), np.linspace(-1.2, 1.2, side))
    u, v = u.ravel()[:V], v.ravel()[:V]
    neutral = np.stack([0.08 * u, 0.1 * v, 0.05 * (1 - 0.6 * u**2 - 0.3 * v**2)], axis=1)  # metres
    deltas = np.zeros((len(ARKIT_NAMES), V, 3))
    centres: dict[str, tuple[float, float, float]] = {}
    for k, name in enumerate(ARKIT_NAMES):
        base = name.replace("Left", "").replace("Right", "")
        if base not in centres:  # one region per base channel, shared by its two halves
            centres[base] = (rng.uniform(0.1, 0.7), rng.uniform(-0.9, 0.9), rng.uniform(0.2, 0.5))
        cu, cv, radius = centres[base]
        cu = -cu if name.endswith("Right") else cu if name.endswith("Left") else 0.0
        fall = np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * radius**2))
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        wobble = 1 + 0.3 * np.sin(3 * u + rng.uniform(0, 6)) * np.cos(2 * v)
        deltas[k] = 0.01 * fall[:, None] * wobble[:, None] * direction  # up to ~1 cm
    faces = []
    for j in range(side - 1):
        for i in range(side - 1):
            a = j * side + i
            if a + side + 1 < V:
                faces += [(a, a + 1, a + side + 1), (a, a + side + 1, a + side)]
    keep = [k for k, n in enumerate(ARKIT_NAMES) if n not in drop]
    return Rig(neutral, deltas[keep], tuple(ARKIT_NAMES[k] for k in keep), np.array(faces), units="m")


def moved_scans(neutral, scans, deg: float = 3.0, frac: float = 0.01, seed: int = 0) -> np.ndarray:
    """Each scan (S, V, 3) turned by up to ``deg`` degrees about each axis (about the neutral's
    centroid) and shifted by up to ``frac`` of the neutral's face size along each: the rigid
    motion real scans carry (paper 003's alignment check)."""
    from ..select.align import face_size
    from ..transform import rotation_from_vector
    from ..validate import as_array

    X = as_array(neutral, "neutral", shape=(None, 3))
    Y = as_array(scans, "scans", shape=(None, X.shape[0], 3))
    rng = np.random.default_rng(seed)
    size, c = face_size(X), X.mean(axis=0)
    out = []
    for y in Y:
        R = rotation_from_vector(rng.uniform(-1, 1, 3) * np.deg2rad(deg))
        out.append((y - c) @ R.T + c + rng.uniform(-1, 1, 3) * frac * size)
    return np.array(out)
