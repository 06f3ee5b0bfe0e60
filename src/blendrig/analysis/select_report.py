"""The HTML report of ``blendrig select``: error curves (local vs global) and heat maps."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path


def _curve_png(path: Path, results, attr: str, initial: str, ylabel: str) -> None:
    from .plots import figure, save_figure

    fig, ax = figure((6, 3.6))
    for res in results:
        y = np.concatenate([[getattr(res, initial)], getattr(res, attr)])
        ax.plot(np.arange(1, y.size + 1), y, marker="o", ms=3, label=f"{res.model} model")
    ax.set_xlabel("number of base expressions (neutral included)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)


def write_report(folder, result, other, Y, faces, units, n_maps: int, names) -> Path:
    """Write ``folder/index.html`` (+ PNGs) for a :class:`blendrig.select.Selection` ``result``
    (its ``final_model`` rebuilds the heat maps) next to ``other`` (the other model's run over
    as many bases, for the comparison curve); returns the HTML path.

    Y : (E, V, 3) the expressions; faces : (M, 3) or None (no heat maps); names : E str.
    """
    from .. import render
    from ..select.greedy import reconstruction_errors

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    u = units or "mesh units"
    _curve_png(folder / "errors.png", [result, other], "errors", "initial_error",
               "max Procrustes disparity (unselected)")
    _curve_png(folder / "errors_units.png", [result, other], "errors_units", "initial_error_units",
               f"max aligned RMS ({u})")
    maps = []
    if faces is not None and len(faces):
        free = np.setdiff1d(np.arange(len(Y)), result.order)
        if free.size:
            worst = free[np.argsort(result.final_errors[free])[::-1][:n_maps]]
            disp, rms, per_v, mesh = reconstruction_errors(result.final_model, Y[worst])
            vmax = float(per_v.max())
            for w in range(len(worst)):
                name = names[worst[w]]
                img = folder / f"heatmap_{len(maps)}.png"
                render.render_comparison([Y[worst[w]], mesh[w]], faces, titles=[f"{name} (target)", "reconstruction"],
                                         errors=[None, per_v[w]], units=units, vmax=vmax,
                                         error_label="distance", path=img)
                maps.append((img.name, name, float(disp[w]), float(rms[w])))
    rows = "".join(f"<tr><td>{k + 1}</td><td>{html.escape(n)}</td><td>{e:.4g}</td><td>{eu:.4g}</td>"
                   f"<td>{r:.3f}</td></tr>"
                   for k, (n, e, eu, r) in enumerate(zip(result.names, result.errors, result.errors_units,
                                                         result.rates)))
    imgs = "".join(f"<figure><img src='{f}'><figcaption>{html.escape(n)}: disparity {d:.3g}, "
                   f"aligned RMS {r:.3g} {html.escape(u)}</figcaption></figure>" for f, n, d, r in maps)
    text = f"""<!doctype html><html><head><meta charset="utf-8"><title>blendrig select</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}td,th{{padding:2px 8px}}
img{{max-width:100%}}</style></head><body>
<h1>Base-expression selection ({result.model} model)</h1>
<p>{len(result.order)} bases selected from {len(Y)} expressions; stopped by {result.stopped_by}.
Neutral alone: max disparity {result.initial_error:.4g}, max aligned RMS
{result.initial_error_units:.4g} {html.escape(u)}.</p>
<img src="errors.png"><img src="errors_units.png">
<table><tr><th>#</th><th>base</th><th>max disparity</th><th>max RMS ({html.escape(u)})</th>
<th>change rate</th></tr>{rows}</table>
<h2>Worst reconstructions of unselected expressions</h2>{imgs or '<p>none</p>'}
</body></html>"""
    out = folder / "index.html"
    with atomic_path(out) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return out
