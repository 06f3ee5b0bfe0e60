"""The report of ``blendrig discover``: component heat maps of SPLOCS, PCA and ICA and the
table of their reconstruction error and locality."""

from __future__ import annotations

import html
from pathlib import Path

from ..discover.compare import compare, component_sheet
from .page import picture, section, table, write_page

__all__ = ["write_discover_report"]


def write_discover_report(folder, frames, faces, result, *, units: str | None = None, n: int = 12):
    """Write ``folder/index.html`` with ``{method}.png`` heat maps; returns (path, rows) where
    rows are :func:`blendrig.discover.compare.compare`'s without the bases."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = compare(frames, faces, result)
    u = html.escape(units or "units")
    imgs = []
    for r in rows:
        png = folder / f"{r['method']}.png"
        component_sheet(r["basis"], faces, png, n=n)
        imgs.append(section(r["method"], picture(png.name), level=3))
    plain = [{k: v for k, v in r.items() if k != "basis"} for r in rows]
    numbers = table(plain, [("method", "method", "s"), ("components", "K", "d"), ("rmse", "RMSE", ".4g"),
                            ("locality_mean", "locality (mean)", ".3f"), ("locality_min", "locality (min)", ".3f")])
    intro = (f"<p>Locality: the share of a component's energy within d_max = {result.d_max:.3g} {u} (geodesic) "
             f"of its largest displacement. RMSE over all frames and vertices, in {u}.</p>")
    out = write_page(folder / "index.html", "blendrig discover", [intro, numbers] + imgs,
                     heading="Discovered components (SPLOCS) against PCA and ICA")
    return out, plain
