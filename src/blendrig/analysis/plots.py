"""Matplotlib figures for the reports (headless, written as PNG through an atomic write)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

__all__ = ["plot_frame_curves"]


def plot_frame_curves(curves: Mapping[str, np.ndarray], path, *, title: str = "",
                      ylabel: str = "MSE", marks: Sequence[int] = (), log: bool = True,
                      scale: float = 1.0) -> Path:
    """Per-frame curves (each (T,), NaN = not shown) on one axis, like paper 000 Figs. 12 and 15.

    ``marks`` are frames drawn as faint vertical lines (e.g. the excluded frames); ``scale``
    multiplies every value (the paper plots MSE · 10^8).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.atomic import atomic_path

    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=110)
    for m in marks:
        ax.axvline(m, color="0.85", lw=0.6, zorder=0)
    for label, y in curves.items():
        y = np.asarray(y, np.float64) * scale
        ax.plot(np.arange(len(y)), y, lw=0.8, label=label)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("frame")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    p = Path(path)
    with atomic_path(p) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return p
