"""The HTML report of ``blendrig select``: error curves (local vs global), the table of bases
per error level (:mod:`blendrig.select.levels`) and heat maps."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..select.levels import LEVELS, bases_table
from .page import picture, write_page

__all__ = ["write_report"]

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
    """Write ``folder/index.html`` (+ PNGs) for a :class:`blendrig.select.SelectionResult` ``result``
    (its ``final_model`` rebuilds the heat maps) next to ``other`` (the other model's run over
    as many bases, for the comparison curve); returns the HTML path.

    Y : (E, V, 3) the expressions as selection saw them (``result.aligned``: every scan carried
    onto the neutral); faces : (M, 3) or None (no heat maps); names : E str.

    The page shows both curves, the local-vs-global table of :func:`bases_table` (the bases
    each model needs to reach 1%, 0.5% and 0.3% of the face size, and where the paper's rule
    stops), the settings (the ``--paper`` preset's among them) and heat maps.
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
            pose = (result.settings or {}).get("pose", "face")
            disp, rms, per_v, mesh = reconstruction_errors(result.final_model, Y[worst], rigid=False,
                                                           pose=pose if result.model == "local" else "face")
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
    table = bases_table([result, other])
    head = "".join(f"<th>&le; {100 * lv:.1f}% of face size</th>" for lv in LEVELS)
    trows = "".join(
        f"<tr><td>{html.escape(r['model'])}{'' if r['pose'] == 'face' else ' (' + html.escape(r['pose']) + ' pose)'}</td>"
        + "".join(f"<td>{'&ndash;' if r['levels'][float(lv)] is None else r['levels'][float(lv)]}</td>" for lv in LEVELS)
        + f"<td>{'&ndash;' if r['rule_stop'] is None else r['rule_stop']}</td></tr>" for r in table)
    cfg = result.settings or {}
    settings = ", ".join(f"{k} = {html.escape(str(v))}" for k, v in cfg.items())
    imgs = "".join(picture(f, f"{n}: disparity {d:.3g}, aligned RMS {r:.3g} {u}") for f, n, d, r in maps)
    body = f"""<p>{len(result.order)} bases selected from {len(Y)} expressions; stopped by {result.stopped_by}.
Neutral alone: max disparity {result.initial_error:.4g}, max aligned RMS
{result.initial_error_units:.4g} {html.escape(u)}.</p>
<p>Face size (bounding-box diagonal of the neutral): {result.face_size:.4g} {html.escape(u)}.
Settings: {settings}{' (paper 003 as written: --paper)' if cfg.get('paper') else ''}.</p>
{picture("errors.png")}{picture("errors_units.png")}
<h2>Local vs global: bases to reach an error level</h2>
<p>Fewest bases (neutral not counted) whose max aligned RMS error over the unselected
expressions is at most the level; "rule" is where paper 003's stop (change rate &lt;
{cfg.get('rate', 0.1):g} and error &le; {100 * cfg.get('tol', 0.005):g}% of the face size) holds
first. &ndash;: not reached within the run ({len(result.order)} bases selected; the
{html.escape(other.model)} model's comparison run went to {len(other.order)}).</p>
<table><tr><th>model</th>{head}<th>rule</th></tr>{trows}</table>
<table><tr><th>#</th><th>base</th><th>max disparity</th><th>max RMS ({html.escape(u)})</th>
<th>change rate</th></tr>{rows}</table>
<h2>Worst reconstructions of unselected expressions</h2>{imgs or '<p>none</p>'}"""
    return write_page(folder / "index.html", "blendrig select", body,
                      heading=f"Base-expression selection ({result.model} model)")
