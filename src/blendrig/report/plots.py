"""Matplotlib figures for the reports: headless (Agg canvases, never pyplot), written as PNG
through an atomic write."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

__all__ = ["plot_frame_curves", "figure", "save_figure"]


def figure(size: tuple[float, float], dpi: int = 110):
    """A matplotlib ``Figure`` with one axis on its own Agg canvas: no pyplot, no backend
    switch, nothing global touched (a user's own plots and backend stay as they are)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def save_figure(fig, path) -> Path:
    """Write ``fig`` as PNG, atomically."""
    from ..atomic import atomic_path

    fig.tight_layout()
    p = Path(path)
    with atomic_path(p) as tmp:
        fig.savefig(tmp, format="png")
    return p


def plot_frame_curves(curves: Mapping[str, np.ndarray], path, *, title: str = "",
                      ylabel: str = "MSE", marks: Sequence[int] = (), log: bool = True,
                      scale: float = 1.0) -> Path:
    """Per-frame curves (each (T,), NaN = not shown) on one axis, like paper 000 Figs. 12 and 15.

    ``marks`` are frames drawn as faint vertical lines (e.g. the excluded frames); ``scale``
    multiplies every value (the paper plots MSE · 10^8).
    """
    fig, ax = figure((9, 3.2))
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
    return save_figure(fig, path)
