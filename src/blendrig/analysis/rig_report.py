"""The report of ``blendrig analyze``: what a rig's parameterization is like (paper 001 §7) —
mutual coherence (Fig. 11), sparsity of blendshape vs PCA encodings of an animation (Fig. 14),
the face norm of each frame with its outliers (§7.9), and compression curves (§7.10)."""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..rig import Rig
from .coherence import Coherence, Encodings, encodings, mutual_coherence
from .compress import METHODS, compression_curve, face_size

__all__ = ["RigAnalysis", "analyze_rig", "write_rig_report", "CURVE_FRACTIONS"]

#: Tolerances of the compression curves, as fractions of the face size.
CURVE_FRACTIONS = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


@dataclass(frozen=True, eq=False)
class RigAnalysis:
    """What :func:`analyze_rig` measured (None where it needs an animation that was not given)."""

    coherence: Coherence
    encodings: Encodings | None
    norms: np.ndarray | None
    outliers: np.ndarray | None
    norm_threshold: float | None
    curves: dict = field(default_factory=dict)
    units: str | None = None


def analyze_rig(rig: Rig, weights=None, *, curves: bool = True) -> RigAnalysis:
    """Coherence of ``rig``; with ``weights`` (T, K) also the encodings and the frame norms;
    with ``curves`` the compression curves of every method at :data:`CURVE_FRACTIONS`."""
    from .pca import WeightsPCA, rig_pca
    from .probability import chi2_isf

    coh = mutual_coherence(rig)
    enc = norms = out = thr = None
    if weights is not None:
        enc = encodings(rig, weights)
        W = np.asarray(weights, np.float64)
        model = rig_pca(rig, W)
        # the norm cᵀΛ⁻¹c of each frame under the PCA of the animation itself (§7.9; the frames
        # lie in the model's span, so this is probability.expression_norm without faces): the
        # frames the rest of the take makes improbable stand out against χ² with r dof
        C = WeightsPCA(rig, model).to_coefficients(W)
        eps = 1e-3 * float(model.variances[0]) if model.r else 1.0
        norms = (C * C / (model.variances + eps)).sum(axis=1)
        thr = float(chi2_isf(1e-3, model.r))
        out = np.flatnonzero(norms > thr)
    cur = {}
    if curves and rig.K:
        size = face_size(rig)
        tols = [f * size for f in CURVE_FRACTIONS]
        cur = {m: compression_curve(rig, m, tols) for m in METHODS}
    return RigAnalysis(coh, enc, norms, out, thr, cur, rig.units)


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
    text = ("<!doctype html><html><head><meta charset='utf-8'><title>blendrig analyze</title><style>"
            "body{font-family:sans-serif;max-width:60em;margin:2em auto}img{max-width:100%}td,th{padding:2px 8px}"
            "</style></head><body><h1>Rig analysis</h1>" + "".join(parts) + "</body></html>")
    out = folder / "index.html"
    with atomic_path(out) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return out
