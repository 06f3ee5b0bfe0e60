"""The report of ``blendrig analyze`` (paper 001 §7): the figures and the page of a
:class:`blendrig.analysis.rig_analysis.RigAnalysis` — mutual coherence (Fig. 11), sparsity of the
encodings (Fig. 14), the face norms with their outliers (§7.9) and the compression curves (§7.10)."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..analysis.coherence import Coherence, Encodings
from ..analysis.rig_analysis import RigAnalysis
from .page import write_page

__all__ = ["write_rig_report"]


def _coherence_png(coh: Coherence, path: Path) -> None:
    from .plots import figure, save_figure

    fig, ax = figure((6.4, 5.6))
    im = ax.imshow(np.abs(np.nan_to_num(coh.matrix)), vmin=0, vmax=1, cmap="viridis")
    K = len(coh.names)
    if K <= 60:
        ax.set_xticks(range(K))
        ax.set_yticks(range(K))
        ax.set_xticklabels(coh.names, rotation=90, fontsize=4)
        ax.set_yticklabels(coh.names, fontsize=4)
    fig.colorbar(im, ax=ax, label="|b_iᵀb_j| / (‖b_i‖‖b_j‖)")
    ax.set_title(f"mutual coherence (max {coh.max:.3f})", fontsize=10)
    save_figure(fig, path)


def _encodings_png(enc: Encodings, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plots import save_figure

    fig = Figure(figsize=(9, 5.5), dpi=110)
    FigureCanvasAgg(fig)
    for i, (X, title) in enumerate(((enc.weights, f"blendshape weights (Hoyer sparsity {enc.sparsity_blendshape:.2f})"),
                                    (enc.pca, f"PCA coefficients (Hoyer sparsity {enc.sparsity_pca:.2f})"))):
        ax = fig.add_subplot(2, 1, i + 1)
        A = np.abs(X)
        top = A.max() or 1.0
        ax.imshow((A / top).T, aspect="auto", cmap="gray_r", vmin=0, vmax=1, interpolation="nearest")
        ax.set_ylabel("coefficient")
        ax.set_title(title, fontsize=9)
    ax.set_xlabel("frame")
    save_figure(fig, path)


def _norms_png(a: RigAnalysis, path: Path) -> None:
    from .plots import plot_frame_curves

    marks = a.outliers[:200].tolist() if a.outliers is not None else []
    plot_frame_curves({"face norm cᵀΛ⁻¹c": a.norms, "χ² threshold (p=1e-3)": np.full(len(a.norms), a.norm_threshold)},
                      path, title="face norm of each frame (paper 001 §7.9)", ylabel="squared norm",
                      marks=marks)


def _curves_png(a: RigAnalysis, path: Path) -> None:
    from .plots import figure, save_figure

    fig, ax = figure((6.4, 4.0))
    for m, rows in a.curves.items():
        ax.plot([r["max_error"] for r in rows], [r["ratio"] for r in rows], marker="o", ms=3, label=m)
    ax.set_xscale("log")
    ax.set_xlabel(f"worst vertex error ({a.units or 'rig units'})")
    ax.set_ylabel("size ratio (dense float32 / compressed)")
    ax.axhline(3.0, color="0.7", lw=0.7, ls="--")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)


def write_rig_report(folder, a: RigAnalysis) -> Path:
    """Write ``folder/index.html`` and its PNGs for an analysis; returns the HTML path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    parts = []
    _coherence_png(a.coherence, folder / "coherence.png")
    c = a.coherence
    dup = ", ".join(f"{x}–{y}" for x, y in c.duplicates) or "none"
    pair = f" ({html.escape(c.pair[0])}, {html.escape(c.pair[1])})" if c.pair else ""
    parts.append(f"<h2>Mutual coherence (Fig. 11)</h2><p>max {c.max:.4f}{pair}; duplicate targets: "
                 f"{html.escape(dup)}; still targets: {html.escape(', '.join(c.still) or 'none')}</p>"
                 "<img src='coherence.png'>")
    if a.encodings is not None:
        _encodings_png(a.encodings, folder / "sparsity.png")
        e = a.encodings
        parts.append(f"<h2>Sparsity of the encodings (Fig. 14)</h2><p>mean Hoyer sparsity: blendshape "
                     f"{e.sparsity_blendshape:.3f}, PCA {e.sparsity_pca:.3f}; entries above 5% of the "
                     f"largest: blendshape {e.active_blendshape:.1%}, PCA {e.active_pca:.1%}; exact zeros: "
                     f"blendshape {e.zeros_blendshape:.1%}, PCA {e.zeros_pca:.1%}</p>"
                     "<img src='sparsity.png'>")
        _norms_png(a, folder / "norms.png")
        parts.append(f"<h2>Face norm and outliers (§7.9)</h2><p>{len(a.outliers)} of {len(a.norms)} frames "
                     f"above the χ² threshold {a.norm_threshold:.1f}. In high dimensions a typical face is "
                     "far from the mean (its squared norm is near the dimension), so the threshold is the "
                     "χ² quantile, not a distance from the mean.</p><img src='norms.png'>")
    if a.curves:
        _curves_png(a, folder / "compression.png")
        rows = "".join(f"<tr><td>{m}</td><td>{r['tolerance']:.4g}</td><td>{r['max_error']:.4g}</td>"
                       f"<td>{r['ratio']:.2f}</td></tr>" for m, rs in a.curves.items() for r in rs)
        parts.append("<h2>Compression (§7.10)</h2><img src='compression.png'><table><tr><th>method</th>"
                     f"<th>tolerance</th><th>worst error ({html.escape(a.units or 'rig units')})</th>"
                     f"<th>ratio</th></tr>{rows}</table>")
    return write_page(folder / "index.html", "blendrig analyze", parts, heading="Rig analysis")
