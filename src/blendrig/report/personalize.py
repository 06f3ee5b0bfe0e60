"""The HTML report of a personalization (paper 000's tables and figures for one session), on
the one page shell of :mod:`.page`."""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.metrics import table3_bound
from ..errors import BlendrigError
from .page import table as _table, write_page

__all__ = ["personalization_report", "session_report", "Retargeting"]


@dataclass(frozen=True, eq=False)
class Retargeting:
    """Another performer's coefficients shown on the personalized rig and on the template, side
    by side (paper 000 Figs. 18–20).

    Attributes
    ----------
    weights : (n, K) the source's coefficients on the template's targets, one row per picture
    labels : n str, a caption per row (e.g. "held-out frame 3500", "eyeBlink_L 1")
    source : (n, V, 3) the source's own faces when known (the planted experiment), else None:
             with it, both faces get heat maps of their distance to it; without, the heat maps
             show the two faces' distance to each other
    """

    weights: np.ndarray
    labels: tuple
    source: np.ndarray | None = None

    def check(self, template) -> None:
        """Fail early (before anything is written) when the shapes do not fit ``template``."""
        W = np.asarray(self.weights)
        if W.ndim != 2 or W.shape[1] != template.K:
            raise BlendrigError(f"retargeting weights must have shape (n, {template.K}); got {W.shape}")
        if len(self.labels) != len(W):
            raise BlendrigError(f"retargeting labels must have {len(W)} entries; got {len(self.labels)}")
        if self.source is not None and np.shape(self.source) != (len(W), template.V, 3):
            raise BlendrigError(f"retargeting source must have shape ({len(W)}, {template.V}, 3); "
                                f"got {np.shape(self.source)}")


def personalization_report(out_dir, *, template, frames, weights, personalization, augmentation,
                           table2, mse_generation=None, extra: dict | None = None,
                           render: bool = True, size: int = 220,
                           retargeting: Retargeting | None = None, times=None,
                           autoencoder=None) -> Path:
    """Write ``index.html`` and its PNGs into ``out_dir``; returns the HTML path.

    Parameters
    ----------
    template : Rig
    frames : (T, V, 3) the capture
    weights : (T, K) the device's coefficients on the template's targets
    personalization : :class:`blendrig.personalize.PersonalizationResult`
    augmentation : :class:`blendrig.personalize.AugmentationResult`
    table2 : list of {method, seconds, rmse[, rmse_heldout]}
    extra : more facts to list (name -> value)
    retargeting : another performer's coefficients to show on the personalized rig
        (``augmentation.rig``, its added targets set by their drivers) next to the template
    times : (T,) seconds, optional
        The capture's times: every frame the report names comes with its time.
    autoencoder : the fitted :class:`blendrig.personalize.Autoencoder`, optional
        Its loss curve is drawn.
    """
    from . import _personalize_parts as rp
    from .plots import plot_frame_curves

    if retargeting is not None:
        retargeting.check(template)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pers, aug = personalization, augmentation
    T = len(weights)
    when = rp.frame_label(times, T)
    mse_gen = pers.mse_lr if mse_generation is None else mse_generation
    excl = np.asarray(pers.excluded, np.int64)
    shown = lambda e: np.where(np.isin(np.arange(T), excl), np.nan, e)  # noqa: E731
    units = template.units or "model units"
    plot_frame_curves({"MSE(F_j, F_t) template": shown(pers.mse_template),
                       "MSE(F_j, F_l) LR": shown(mse_gen)}, out / "fig12_template_vs_lr.png",
                      title="Fig. 12: per-frame MSE, captured vs template and vs LR",
                      ylabel=f"MSE ({units}²)", marks=excl)
    plot_frame_curves({"before augmentation": shown(aug.mse_before),
                       f"after ({len(aug.added)} added)": shown(aug.mse_after)},
                      out / "fig15_augmentation.png",
                      title="Fig. 15: per-frame MSE before and after augmentation",
                      ylabel=f"MSE ({units}²)", marks=excl)
    parts = [f"<p>{T} frames, {template.V} vertices, "
             f"{template.K} template targets; MSE is the mean over vertices of the squared "
             f"distance, in {html.escape(units)}² (RMSE in {html.escape(units)}).</p>"]
    rows = [dict(r, stopped=_stopped(r)) for r in table2]
    if not any(r.get("method") == "template" for r in rows):  # the experiment brings its own
        rows.insert(0, {"method": "template", "seconds": 0.0,
                        "rmse": float(np.sqrt(np.nanmean(np.delete(pers.mse_template, excl))))})
    parts.append("<h2>Table 2: generation methods</h2>" + _table(
        rows,
        [("method", "method", "s"), ("seconds", "compute time (s)", ".3f"),
         ("epochs", "epochs trained", "d"), ("stopped", "stopped by", "s"),
         ("rmse", "RMSE, training frames", ".6g"), ("rmse_heldout", "RMSE, held-out frames", ".6g")])
        + rp.verdict(rows, units) + _table2_note(rows))
    if autoencoder is not None:
        parts.append(rp.loss_curve(out, autoencoder))
    parts.append(f"<p>ridge toward the template: {pers.fit.ridge:g} virtual frames "
                 + ("(chosen on held-out blocks: " + ", ".join(f"{a:g} → {b:.4g}" for a, b in pers.fit.ridge_table) + ")"
                    if pers.fit.ridge_table else "(fixed)") + "</p>")
    cols = pers.columns
    parts.append("<h2>Weight columns</h2><ul>"
                 f"<li>duplicate columns: {html.escape(', '.join(f'{a} = {b}' for a, b in cols.duplicates) or 'none')}</li>"
                 f"<li>near-collinear pairs (|r| &gt; 0.99): {len(cols.collinear)} "
                 f"{html.escape(', '.join(f'{a}~{b}' for a, b, _ in cols.collinear[:12]))}</li>"
                 f"<li>never used (template delta kept): {html.escape(', '.join(pers.fit.fixed) or 'none')}</li></ul>")
    parts.append('<h2>Fig. 12</h2><img src="fig12_template_vs_lr.png">')
    parts.append('<h2>Fig. 15</h2><img src="fig15_augmentation.png">')
    parts.append(f"<h2>Table 3: the ten largest MSEs per added target</h2><p>Table-3 error reduction "
                 f"(sum of the ten largest MSEs, after vs before): {100 * aug.reduction:.1f}% "
                 f"(stopped by {aug.stopped_by}).{_floor_note(aug, excl)}</p>")
    for s in aug.steps:
        rows = [{"b_frame": when(b["frame"]), "b_mse": b["mse"], "a_frame": when(a["frame"]), "a_mse": a["mse"]}
                for b, a in zip(s.top10_before, s.top10_after)]
        parts.append(f"<h3>{html.escape(s.name)} (from {when(s.frame)}; compute time "
                     f"{s.seconds:.2f} s)</h3>" + _table(
            rows, [("b_mse", "MSE before", ".6g"), ("b_frame", "frame", "s"),
                   ("a_mse", "MSE after", ".6g"), ("a_frame", "frame", "s")]))
    if render and aug.steps:
        parts.append(rp.added_targets(out, template, aug, when, size))
    br = pers.broken
    parts.append(f"<h2>Excluded frames ({len(excl)})</h2><p>"
                 f"{html.escape(', '.join(when(int(j)) for j in excl)) or 'none'}</p>")
    if br is not None and len(br.kept):
        parts.append(f"<p>High-error frames kept: they move smoothly with their neighbours (or, for "
                     f"frames that are not a take, their residual recurs) ({len(br.kept)}): "
                     f"{html.escape(', '.join(map(str, br.kept[:60])))}</p>")
    if extra:
        parts.append("<h2>Experiment</h2><ul>" + "".join(
            f"<li>{html.escape(str(k))}: {html.escape(str(v))}</li>" for k, v in extra.items()) + "</ul>")
    if render and aug.steps is not None:
        parts.append(rp.worst_frames(out, template, frames, weights, pers, aug, size, when))
    if render and retargeting is not None:
        parts.append(rp.retargeting(out, template, aug.rig, retargeting, size))
    # the tables' numbers right-aligned
    path = write_page(out / "index.html", "blendrig personalization", parts, heading="Personalization report",
                      style="td,th{text-align:right}")
    return path


def session_report(out_dir, session, *, template, frames, retargeting: Retargeting | None = None,
                   extra: dict | None = None, **options) -> Path:
    """:func:`personalization_report` of a :class:`blendrig.personalize.SessionResult` (what
    ``blendrig personalize --report`` writes); ``options`` go to it (render, size)."""
    return personalization_report(
        out_dir, template=template, frames=frames, weights=session.personalization.weights,
        personalization=session.personalization, augmentation=session.augmentation,
        table2=session.table2, mse_generation=session.mse_generation, extra=extra,
        retargeting=retargeting, autoencoder=session.autoencoder, **options)


def _stopped(row: dict):
    """How a trained generation's training ended (None for the exact ones)."""
    if row.get("epochs") is None:
        return None
    if row.get("converged"):
        return f"convergence (best epoch {row.get('best_epoch')})"
    return "the epoch cap (still improving)"


def _table2_note(rows) -> str:
    ae = next((r for r in rows if r.get("method") == "autoencoder" and r.get("epochs") is not None), None)
    if ae is None:
        return ""
    return (f"<p>The autoencoder trained {ae['epochs']} epochs in {ae['seconds']:.1f} s and "
            + ("converged: its error on validation blocks of the training frames stopped falling, "
               f"and the decoder of its best epoch ({ae.get('best_epoch')}) is the one scored."
               if ae.get("converged") else "stopped at its epoch cap while still improving: "
               "its row is not the converged autoencoder (raise the cap).")
            + " The linear regression is solved exactly (no epochs).</p>")


def _floor_note(aug, excluded) -> str:
    b = table3_bound(aug, excluded)
    if b is None:
        return ""
    return (f" The median frame's MSE after augmentation is {b[0]:.4g} (for most frames, the "
            f"capture's noise). The ten worst frames cannot get below the typical one, so with "
            f"this median the reduction can reach at most {100 * b[1]:.1f}%.")
