"""Measures of fits and captures that reports and experiments share (they compute; the reports
in :mod:`blendrig.analysis` only render them).

MSE of a frame is the mean over vertices of the squared Euclidean distance (ARCHITECTURE.md).
"""

from __future__ import annotations

import numpy as np

__all__ = ["top_frames", "table3_error", "table3_bound", "table3_noise_bound"]


def top_frames(mse: np.ndarray, usable: np.ndarray, n: int = 10) -> list[dict]:
    """The ``n`` largest-MSE usable frames as [{frame, mse}], largest first (Table 3)."""
    idx = np.flatnonzero(usable)
    order = idx[np.argsort(-mse[idx], kind="stable")][:n]
    return [{"frame": int(j), "mse": float(mse[j])} for j in order]


def table3_error(mse: np.ndarray, usable: np.ndarray, n: int = 10) -> float:
    """Paper 000's Table-3 error: the sum of the ``n`` largest usable frame MSEs."""
    return float(sum(t["mse"] for t in top_frames(mse, usable, n)))


def table3_bound(aug, excluded) -> tuple[float, float] | None:
    """(median frame MSE after augmentation, the largest Table-3 reduction that median allows).

    Most frames end at the capture's noise, so the median after is the noise floor's estimate;
    ten frames at that floor are the best Table 3 can reach: ``1 − 10·median / (error before)``.
    """
    if aug.mse_after is None or aug.mse_before is None:
        return None
    keep = ~np.isin(np.arange(len(aug.mse_after)), np.asarray(excluded, np.int64))
    if not keep.any():
        return None
    before = sum(t["mse"] for t in top_frames(aug.mse_before, keep))
    med = float(np.median(aug.mse_after[keep]))
    n = min(10, int(keep.sum()))
    return med, (1.0 - n * med / before) if before > 0 else 0.0


def table3_noise_bound(aug, excluded) -> float | None:
    """The reduction bound of :func:`table3_bound` alone (None when there is nothing to bound)."""
    b = table3_bound(aug, excluded)
    return None if b is None else b[1]
