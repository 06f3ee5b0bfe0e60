"""Broken capture frames: detect them, and keep the frames that show a real, recurring shape.

A capture glitch (the tracker losing the face, a restart) gives a frame whose mesh is far from
every rig face: its residual after a fit is large. But a large residual can also be a shape the
rig lacks (paper 000 §3.2: "the lack of a blendshape"), which is exactly what augmentation has to
find. The two differ in one way that can be measured: a missing shape *recurs*. Its residual
points the same way (up to scale and sign) in many frames spread over the session, while the
residual of a glitch is its own. So a frame is called broken when

1. its MSE is an outlier: above ``median + z · 1.4826 · MAD`` of all frames' MSEs and above
   ``ratio × median``; and
2. fewer than ``min_support`` other high-error frames (above a threshold a third as strict), more than ``gap`` frames away (so a burst of
   one glitch does not vouch for itself), have a residual with ``|cos| ≥ cos_min`` to it.

The paper's own rule (its capture restarted every 300 frames: drop frames at multiples of
300 ± 5) is :func:`paper_rule`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import BlendrigError

__all__ = ["BrokenReport", "detect_broken", "paper_rule"]


@dataclass(frozen=True)
class BrokenReport:
    """What the detection saw.

    Attributes
    ----------
    broken : (n,) int          frames excluded as broken
    kept : (m,) int            high-error frames kept because their residual recurs
    support : dict             frame -> number of distant frames sharing its residual's direction
    threshold : float          the MSE above which a frame was a candidate
    """

    broken: np.ndarray
    kept: np.ndarray
    support: dict = field(default_factory=dict)
    threshold: float = float("nan")


def paper_rule(T: int, period: int = 300, window: int = 5) -> np.ndarray:
    """Frames within ``window`` of a multiple of ``period`` (paper 000 §4.2.2), frame 0 included."""
    if period < 1 or window < 0:
        raise BlendrigError(f"period must be >= 1 and window >= 0; got {period}, {window}")
    j = np.arange(T)
    r = j % period
    return np.flatnonzero(np.minimum(r, period - r) <= window)


def candidates(mse: np.ndarray, usable: np.ndarray, z: float, ratio: float) -> tuple[np.ndarray, float]:
    """Outlier frames by a robust threshold on the per-frame MSE."""
    e = mse[usable]
    med = float(np.median(e))
    mad = float(np.median(np.abs(e - med))) * 1.4826
    thr = max(med + z * mad, ratio * med)
    return np.flatnonzero(usable & (mse > thr)), thr


def detect_broken(
    mse: np.ndarray,
    residual_of,
    usable: np.ndarray | None = None,
    *,
    z: float = 10.0,
    ratio: float = 4.0,
    cos_min: float = 0.5,
    min_support: int = 3,
    gap: int = 10,
    pool: int = 400,
) -> BrokenReport:
    """Split the high-error frames into broken ones and ones whose residual recurs.

    Parameters
    ----------
    mse : (T,) per-frame MSE of a fit
    residual_of : callable
        ``residual_of(idx) -> (len(idx), 3V)`` residuals of those frames (the caller computes
        them chunk by chunk; only the ``pool`` worst frames are ever asked for).
    usable : (T,) bool, optional
        Frames that may be judged (default all).
    z, ratio : float
        The outlier threshold (see the module text).
    cos_min, min_support, gap : the recurrence test.
    pool : int
        How many of the worst frames are compared with each other.
    """
    mse = np.asarray(mse, np.float64)
    T = mse.shape[0]
    usable = np.ones(T, bool) if usable is None else np.asarray(usable, bool)
    usable = usable & np.isfinite(mse)
    cand, thr = candidates(mse, usable, z, ratio)
    if cand.size == 0:
        return BrokenReport(np.zeros(0, np.int64), np.zeros(0, np.int64), {}, thr)
    # the frames that may vouch for a candidate: high-error ones themselves (a recurring shape
    # leaves a clear residual wherever it is active; a low-error frame's residual is mostly the
    # fit's own error, which the candidates' noise has itself bent toward them)
    wide, _ = candidates(mse, usable, z / 3.0, max(ratio / 2.0, 1.0))
    wide = wide[np.argsort(-mse[wide], kind="stable")][:pool]
    worst = np.union1d(wide, cand[np.argsort(-mse[cand])][:pool])
    R = np.asarray(residual_of(worst), np.float32)
    norms = np.linalg.norm(R, axis=1)
    R /= np.maximum(norms, 1e-30)[:, None]
    cos = np.abs(R @ R.T)
    far = np.abs(worst[:, None] - worst[None, :]) > gap
    agree = (cos >= cos_min) & far
    pos = {int(f): i for i, f in enumerate(worst)}
    broken, kept, support = [], [], {}
    for f in cand:
        if int(f) not in pos:  # beyond the pool: too many candidates to compare; keep it
            kept.append(int(f))
            continue
        s = int(agree[pos[int(f)]].sum())
        support[int(f)] = s
        (kept if s >= min_support else broken).append(int(f))
    return BrokenReport(np.array(sorted(broken), np.int64), np.array(sorted(kept), np.int64), support, thr)
