"""A take with known truth: a rig driven by a performance, rendered to frames with a slow head
motion, so every driver's curves can be compared with the weights that made the pictures.

:func:`planted_take` renders the frames with blendrig's own renderer; :func:`correlations`
scores recovered curves per channel (Pearson correlation over the frames) for the channels the
issue names: jawOpen, the blinks, the smiles, browInnerUp and browDown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig

__all__ = ["PlantedTake", "planted_take", "correlations", "CHANNELS", "StillTracker"]

#: The channels scored, in ARKit names (matched to any rig by :func:`blendrig.names.map_names`).
CHANNELS = ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft", "mouthSmileRight",
            "browInnerUp", "browDownLeft", "browDownRight")


@dataclass(frozen=True, eq=False)
class PlantedTake:
    """Frames and their truth.

    Attributes
    ----------
    images : (T, H, W, 3) uint8     the rendered frames
    times : (T,) seconds
    weights : (T, K)                the rig's weights that made each frame
    angles : (T, 3)                 head yaw, pitch, roll (radians, Live Link's convention)
    camera : blendrig.render.Camera the camera of every frame
    """

    images: np.ndarray
    times: np.ndarray
    weights: np.ndarray
    angles: np.ndarray
    camera: object

    @property
    def intrinsics(self):
        """The pinhole camera of the frames in pixels (for the ``fit`` driver)."""
        h, w = self.images.shape[1:3]
        return self.camera.intrinsics(w, h)


def planted_take(rig: Rig, animation, *, fps: float = 4.0, seconds: float = 30.0, start: float = 0.0,
                 size: int = 224, yaw: float = 10.0, pitch: float = 5.0, periods=(8.0, 11.0),
                 roll: float = 0.0, roll_period: float = 13.0) -> PlantedTake:
    """Render ``rig`` driven by ``animation`` (an :class:`~blendrig.Animation`, mapped onto the
    rig by name) at ``fps`` for ``seconds`` from ``start``, the head turning slowly: yaw
    ``yaw·sin(2πt/periods[0])`` and pitch ``pitch·sin(2πt/periods[1])`` degrees about the
    neutral's centre (and roll ``roll·sin(2πt/roll_period)``); the angles are Live Link's
    (:mod:`blendrig.animation.rotations`)."""
    from ..animation import map_to_rig
    from ..animation.rotations import rotation_matrices
    from ..evaluate import evaluate
    from ..render import Camera, render_image

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if not (fps > 0 and seconds > 0 and start >= 0):
        raise BlendrigError(f"fps and seconds must be > 0 and start >= 0; got {fps}, {seconds}, {start}")
    curves = map_to_rig(animation, rig)
    t = start + np.arange(int(round(seconds * fps))) / fps
    if t[-1] > curves.times[-1]:
        raise BlendrigError(f"the animation lasts {curves.times[-1]:.3g} s; asked for up to {t[-1]:.3g} s")
    W = np.stack([np.interp(t, curves.times, curves.weights[:, k]) for k in range(rig.K)], axis=1)
    W = np.clip(W, rig.limits[:, 0], rig.limits[:, 1])
    tt = t - start
    angles = np.stack([np.radians(yaw) * np.sin(2 * np.pi * tt / periods[0]),
                       np.radians(pitch) * np.sin(2 * np.pi * tt / periods[1]),
                       np.radians(roll) * np.sin(2 * np.pi * tt / roll_period)], axis=1)
    R = rotation_matrices(angles[:, 0], angles[:, 1], angles[:, 2])
    c = np.asarray(rig.neutral).mean(axis=0)
    frames = np.einsum("tij,tvj->tvi", R, evaluate(rig, W) - c) + c
    camera = Camera.fit(frames[:: max(1, len(frames) // 20)], "front", margin=0.1)
    images = np.stack([render_image(f, rig.faces, camera=camera, size=(size, size)) for f in frames])
    return PlantedTake(images, tt, W, angles, camera)


def correlations(rig: Rig, truth, estimate, channels=CHANNELS) -> dict:
    """Pearson correlation per channel between the truth and the estimated weights ((T, K) in
    the rig's order); a channel that feeds two targets (browInnerUp → _L, _R) is their mean.
    A constant estimate scores 0. Returns {channel: r, ..., "mean": mean r}."""
    from ..names import map_names

    A = np.asarray(truth, np.float64)
    B = np.asarray(estimate, np.float64)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != rig.K:
        raise BlendrigError(f"truth and estimate must both have shape (T, {rig.K}); got {A.shape}, {B.shape}")
    M = map_names(channels, rig.names).matrix()  # (K, C)
    out = {}
    for j, name in enumerate(channels):
        cols = np.flatnonzero(M[:, j])
        if not cols.size:
            continue
        a, b = A[:, cols].mean(axis=1), B[:, cols].mean(axis=1)
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 3 or a[ok].std() == 0 or b[ok].std() == 0:
            out[name] = 0.0
            continue
        out[name] = float(np.corrcoef(a[ok], b[ok])[0, 1])
    out["mean"] = float(np.mean(list(out.values()))) if out else float("nan")
    return out


class StillTracker:
    """A face tracker for pipeline tests without a cascade: every frame's face is the one box
    ``(x, y, w, h)`` (default the 8 x 8 pixels at the corner); following points changes nothing."""

    several = 0

    def __init__(self, box=(0.0, 0.0, 8.0, 8.0)):
        b = np.asarray(box, dtype=np.float64)
        if b.shape != (4,) or not np.isfinite(b).all() or b[2] <= 0 or b[3] <= 0:
            raise BlendrigError(f"box must be (x, y, w, h) with w, h > 0; got {box!r:.60}")
        self._box = b

    def box(self, image) -> np.ndarray:
        return self._box.copy()

    def follow(self, points) -> None:
        pass
