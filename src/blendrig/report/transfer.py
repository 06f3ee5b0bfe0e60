"""Before/after contact sheets of transfers and retargets (``--report DIR`` of the CLI)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["transfer_sheet", "retarget_plot"]


def _pick(rig, n: int, prefer=("jawOpen", "eyeBlink_L", "mouthSmile_L")) -> list[str]:
    """The targets to show: the preferred ones the rig has, then those that move the most."""
    chosen = [p for p in prefer if p in rig.names]
    motion = np.linalg.norm(rig.deltas, axis=-1).max(axis=1)
    for k in np.argsort(-motion):
        if len(chosen) >= n:
            break
        if rig.names[k] not in chosen:
            chosen.append(rig.names[k])
    return chosen


def transfer_sheet(folder, source, rig, n: int = 6, *, tile: int = 200) -> Path:
    """``folder/transfer.png``: the neutral and ``n`` targets of the source (top row) and of the
    transferred rig (bottom row), each row framed by its own camera. Returns the folder."""
    from ..render import render_grid, save_png

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    names = _pick(source, n)
    rows = []
    for r in (source, rig):
        frames = [r.neutral] + [r.neutral + r.deltas[r.index(k)] for k in names]
        rows.append(render_grid(frames, r.faces, titles=["neutral"] + names, ncols=len(frames),
                                tile_size=(tile, tile)))
    width = max(im.shape[1] for im in rows)
    rows = [np.pad(im, ((0, 0), (0, width - im.shape[1]), (0, 0)), constant_values=255) for im in rows]
    save_png(np.concatenate(rows, axis=0), out / "transfer.png")
    if rig.V == source.V and np.array_equal(rig.faces, source.faces):
        # same topology: where the transferred deltas differ from the source's own (for ICT's
        # identities, against ICT's linear model "identity + generic delta")
        diffs = [np.linalg.norm(rig.deltas[rig.index(k)] - source.deltas[source.index(k)], axis=1) for k in names]
        frames = [rig.neutral + rig.deltas[rig.index(k)] for k in names]
        unit = f" ({rig.units})" if rig.units else ""
        titles = [f"{k}: max {d.max():.3g}" for k, d in zip(names, diffs)]
        render_grid(frames, rig.faces, titles=titles, ncols=len(frames), colors=diffs, vmin=0,
                    colorbar_label="|transferred - source delta|" + unit, tile_size=(tile, tile),
                    path=out / "difference.png")
    return out


def retarget_plot(folder, times, curves: dict, limits: dict, names, *, title: str = "") -> Path:
    """``folder/retarget.png``: per channel in ``names``, the source curve, the per-frame clipped
    one and the retargeted one, with the limit (the paper's Fig. 8)."""
    from .plots import figure, save_figure

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    names = list(names)
    fig, axes = figure((9, 2.2 * max(len(names), 1)))
    fig.clf()
    for i, name in enumerate(names):
        ax = fig.add_subplot(len(names), 1, i + 1)
        for label, values in curves.items():
            ax.plot(times, values[name], lw=0.8, label=label)
        if name in limits:
            ax.plot(times, limits[name], color="0.5", lw=0.6, ls="--", label="limit")
        ax.set_ylabel(name, fontsize=8)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right")
            if title:
                ax.set_title(title, fontsize=9)
    ax.set_xlabel("time (s)")
    return save_figure(fig, out / "retarget.png")
