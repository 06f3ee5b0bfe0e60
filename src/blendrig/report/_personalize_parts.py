"""The rendered sections of the personalization report (private to :mod:`blendrig.report`):
the added targets, the worst frames, the retargeting pictures, Table 2's verdict and the
autoencoder's loss curve."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

# Worst frames rendered side by side.
RENDER_FRAMES = 3


def frame_label(times, T: int):
    """``when(j)`` -> "frame j (12.34 s)" with the capture's times, else "frame j"."""
    t = None if times is None else np.asarray(times, np.float64)
    if t is not None and t.shape != (T,):
        t = None

    def when(j: int) -> str:
        j = int(j)
        return f"frame {j}" if t is None else f"frame {j} ({t[j] - t[0]:.2f} s)"

    return when


def _faces_at(rig, weights, idx) -> np.ndarray:
    from ..evaluate import evaluate

    return evaluate(rig, np.asarray(weights)[idx])


def verdict(rows: list, units: str) -> str:
    """One sentence: which generation has the lower error, where, and by how much."""
    gens = [r for r in rows if r.get("method") != "template"]
    if len(gens) < 2:
        return ""
    key = "rmse_heldout" if all(r.get("rmse_heldout") is not None for r in gens) else "rmse"
    where = "the held-out frames (neither generation was fitted on them)" if key == "rmse_heldout" \
        else "the training frames (no frames were held out)"
    best, other = sorted(gens, key=lambda r: r[key])[:2]
    cut = 100 * (1 - best[key] / other[key]) if other[key] > 0 else 0.0
    return (f"<p>On {where}, <b>{html.escape(best['method'])}</b> has the lower error: RMSE "
            f"{best[key]:.4g} against {other[key]:.4g} {html.escape(units)} for "
            f"{html.escape(other['method'])}, {cut:.0f}% lower.</p>")


def loss_curve(out: Path, ae) -> str:
    from .plots import figure, save_figure

    loss = np.asarray(getattr(ae, "loss_", []), np.float64)
    if loss.size == 0:
        return ""
    fig, ax = figure((6, 3))
    ax.plot(np.arange(1, loss.size + 1), loss, marker="o", ms=2, label="training loss (unit-free)")
    val = np.asarray(getattr(ae, "val_rmse_", []), np.float64)
    if val.size:
        ax.plot(np.arange(1, val.size + 1), val, marker="o", ms=2, label="RMSE, validation frames")
        best = int(getattr(ae, "best_epoch_", 0))
        if 0 < best <= val.size:
            ax.axvline(best, color="0.5", ls="--", lw=1, label=f"best epoch ({best})")
        ax.legend(fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.grid(alpha=0.3)
    save_figure(fig, out / "autoencoder_loss.png")
    what = "its error on validation blocks of the training frames" if val.size else "its loss"
    how = (f"it converged ({what} stopped falling; the best epoch's decoder is kept)"
           if getattr(ae, "converged_", False) else "it stopped at the epoch cap, still improving")
    return (f"<h3>Autoencoder training</h3><p>{loss.size} epochs, "
            f"{getattr(ae, 'seconds_per_epoch_', float('nan')):.3f} s each; {how}.</p>"
            '<img src="autoencoder_loss.png">')


def _driver_text(name: str, aug, rig) -> str:
    fit = getattr(aug, "drivers", None)
    r2 = None if fit is None else fit.scores.get(name)
    on = "" if fit is None else f" on {fit.scored_on}"
    d = rig.drivers.get(name)
    if d is None:
        score = "" if r2 is None else f" (its best driver's R² {r2:.3f}{on} is too low)"
        return (f"<p>No driver{html.escape(score)}: retargeting leaves {html.escape(name)} at 0; "
                "a solver or an animator sets it.</p>")
    terms = [f"{d.bias:+.3f}"] + [f"{c:+.3f}·{n}" for n, c in sorted(d.linear, key=lambda t: -abs(t[1]))[:6]]
    terms += [f"{c:+.3f}·{a}·{b}" for a, b, c in d.products]
    more = len(d.linear) - 6
    score = "unknown" if d.score is None else f"{d.score:.3f}"
    return (f"<p>Driver: {html.escape(name)} = {html.escape(' '.join(terms))}"
            f"{html.escape(f' (and {more} more linear terms)') if more > 0 else ''}; held-out R² "
            f"{html.escape(score)}{html.escape(on)}.</p>")


def added_targets(out: Path, template, aug, when, size: int) -> str:
    """Each added target on its own: the face at weight 1 beside the neutral, the displacement
    as a heat map, its driver and where it came from."""
    from ..render import render_comparison

    rig = aug.rig
    parts = ["<h2>Added targets</h2>"]
    for s in aug.steps:
        k = rig.index(s.name)
        face = rig.neutral + rig.deltas[k]
        disp = np.linalg.norm(rig.deltas[k], axis=1)
        name = f"added_{html.escape(s.name)}.png"
        render_comparison([rig.neutral, face], template.faces, ["neutral", f"{s.name} at 1"],
                          errors=[None, disp], units=template.units, error_label="displacement",
                          tile_size=(size, size), path=out / name)
        lo, hi = rig.limits[k]
        parts.append(f"<h3>{html.escape(s.name)}</h3><p>Built from {html.escape(when(s.frame))}; "
                     f"largest displacement {disp.max():.4g} {html.escape(template.units or '')}; "
                     f"slider limits [{lo:.3g}, {hi:.3g}].</p>" + _driver_text(s.name, aug, rig)
                     + f'<img src="{name}">')
    return "\n".join(parts)


def worst_frames(out, template, frames, weights, pers, aug, size, when) -> str:
    from ..render import render_comparison

    usable = np.ones(len(weights), bool)
    usable[pers.excluded] = False
    idx = np.flatnonzero(usable)
    worst = idx[np.argsort(-aug.mse_before[idx])][:RENDER_FRAMES]
    html_parts = ["<h2>Worst frames: captured, template, LR, LR + augmented</h2>"]
    for k in worst:
        cap = np.asarray(frames[k], np.float64)
        tpl = _faces_at(template, weights, [k])[0]
        lr = _faces_at(pers.rig, weights, [k])[0]
        au = _faces_at(aug.rig, aug.weights, [k])[0]
        errs = [None] + [np.linalg.norm(f - cap, axis=1) for f in (tpl, lr, au)]
        name = f"frame_{int(k)}.png"
        render_comparison([cap, tpl, lr, au], template.faces,
                          ["captured", "template", "LR", f"LR + {len(aug.added)} added"],
                          errors=errs, units=template.units, error_label="distance",
                          tile_size=(size, size), path=out / name)
        html_parts.append(f'<h3>{html.escape(when(k))}</h3><img src="{name}">')
    return "\n".join(html_parts)


def retargeting(out, template, rig, rt, size) -> str:
    from ..animation import Animation, map_to_rig
    from ..evaluate import evaluate
    from ..render import render_comparison

    W = np.asarray(rt.weights, np.float64)
    # the same coefficients on the personalized rig, its added targets set by their drivers
    ours = evaluate(rig, map_to_rig(Animation.from_frames(W, template.names), rig).weights)
    theirs = _faces_at(template, W, slice(None))
    src = None if rt.source is None else np.asarray(rt.source, np.float64)
    what = "source, personalized rig, template" if src is not None else "personalized rig, template"
    parts = [f"<h2>Retargeting (Figs. 18–20): {what}, same coefficients</h2>"]
    if src is None:
        parts.append("<p>The heat map on the personalized face: its distance to the template's face "
                     "for the same coefficients (what personalization changes).</p>")
    for i, label in enumerate(rt.labels):
        if src is not None:
            tiles = [src[i], ours[i], theirs[i]]
            titles = ["source", "personalized", "template"]
            errs = [None, np.linalg.norm(ours[i] - src[i], axis=1), np.linalg.norm(theirs[i] - src[i], axis=1)]
        else:
            tiles = [ours[i], theirs[i]]
            titles = ["personalized", "template"]
            errs = [np.linalg.norm(ours[i] - theirs[i], axis=1), None]
        name = f"retarget_{i}.png"
        render_comparison(tiles, template.faces, titles, errors=errs, units=template.units,
                          error_label="distance", tile_size=(size, size), path=out / name)
        parts.append(f'<h3>{html.escape(str(label))}</h3><img src="{name}">')
    return "\n".join(parts)
