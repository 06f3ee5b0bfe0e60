"""The HTML report of ``blendrig select``: error curves (local vs global) and heat maps."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..atomic import atomic_path

# error levels of the local-vs-global table, as fractions of the face size (bounding-box
# diagonal): 1%, the default "small enough" (0.5%), 0.3%
LEVELS = (0.01, 0.005, 0.003)


def bases_table(results, levels=LEVELS) -> list[dict]:
    """Per :class:`blendrig.select.Selection` in ``results``: the fewest bases (neutral not
    counted) whose max aligned RMS error over the unselected is at most each level (a fraction
    of the face size; None: not within the run), where paper 003's rule stopped (the first k
    with change rate < ``rate`` and error <= ``tol``; None: never within the run), and the
    error there.

    Rows: ``{"model", "pose", "levels": {level: bases}, "rule_stop", "rule_error_relative",
    "errors_relative"}`` (curves from the neutral alone, index 0).
    """
    from ..select.greedy import DEFAULT_RATE, DEFAULT_TOL

    rows = []
    for res in results:
        rel = np.concatenate([[res.initial_error_units], res.errors_units]) / res.face_size
        hit = {float(lv): (int(np.flatnonzero(rel <= lv)[0]) if np.any(rel <= lv) else None)
               for lv in levels}
        cfg = res.settings or {}
        # a run by count only (rate 0) is read with the default rate: where the rule WOULD stop
        rate = cfg.get("rate") or DEFAULT_RATE
        tol = cfg.get("tol", DEFAULT_TOL)
        rule = None
        for k in range(1, rel.size):
            if res.rates[k - 1] < rate and rel[k] <= tol:
                rule = k
                break
        rows.append({"model": res.model, "pose": cfg.get("pose", "face"), "levels": hit,
                     "rule_stop": rule, "rule_error_relative": None if rule is None else float(rel[rule]),
                     "errors_relative": rel.tolist()})
    return rows


def format_bases_table(rows, levels=LEVELS, extra=()) -> str:
    """``bases_table`` as fixed-width text (the benchmark prints it); ``extra``: more columns as
    (row key, header) pairs."""
    def cell(v, w):
        return f"{'-' if v is None else v:>{w}}"

    head = (f"{'model':<16}" + "".join(f"{'<= %.1f%%' % (100 * lv):>10}" for lv in levels)
            + f"{'rule stop':>11}{'error':>9}" + "".join(f"{h:>{len(h) + 2}}" for _, h in extra))
    lines = [head]
    for r in rows:
        name = r["model"] + ("" if r["pose"] == "face" else f" ({r['pose']})")
        err = None if r["rule_error_relative"] is None else f"{100 * r['rule_error_relative']:.2f}%"
        lines.append(f"{name:<16}" + "".join(cell(r["levels"][float(lv)], 10) for lv in levels)
                     + cell(r["rule_stop"], 11) + cell(err, 9)
                     + "".join(cell(r.get(k), len(h) + 2) for k, h in extra))
    return "\n".join(lines)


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
            disp, rms, per_v, mesh = reconstruction_errors(result.final_model, Y[worst], align=False,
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
    imgs = "".join(f"<figure><img src='{f}'><figcaption>{html.escape(n)}: disparity {d:.3g}, "
                   f"aligned RMS {r:.3g} {html.escape(u)}</figcaption></figure>" for f, n, d, r in maps)
    text = f"""<!doctype html><html><head><meta charset="utf-8"><title>blendrig select</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}td,th{{padding:2px 8px}}
img{{max-width:100%}}</style></head><body>
<h1>Base-expression selection ({result.model} model)</h1>
<p>{len(result.order)} bases selected from {len(Y)} expressions; stopped by {result.stopped_by}.
Neutral alone: max disparity {result.initial_error:.4g}, max aligned RMS
{result.initial_error_units:.4g} {html.escape(u)}.</p>
<p>Face size (bounding-box diagonal of the neutral): {result.face_size:.4g} {html.escape(u)}.
Settings: {settings}{' (paper 003 as written: --paper)' if cfg.get('paper') else ''}.</p>
<img src="errors.png"><img src="errors_units.png">
<h2>Local vs global: bases to reach an error level</h2>
<p>Fewest bases (neutral not counted) whose max aligned RMS error over the unselected
expressions is at most the level; "rule" is where paper 003's stop (change rate &lt;
{cfg.get('rate', 0.1):g} and error &le; {100 * cfg.get('tol', 0.005):g}% of the face size) holds
first. &ndash;: not reached within the run ({len(result.order)} bases selected; the
{html.escape(other.model)} model's comparison run went to {len(other.order)}).</p>
<table><tr><th>model</th>{head}<th>rule</th></tr>{trows}</table>
<table><tr><th>#</th><th>base</th><th>max disparity</th><th>max RMS ({html.escape(u)})</th>
<th>change rate</th></tr>{rows}</table>
<h2>Worst reconstructions of unselected expressions</h2>{imgs or '<p>none</p>'}
</body></html>"""
    out = folder / "index.html"
    with atomic_path(out) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return out
