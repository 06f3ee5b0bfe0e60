"""The report of ``blendrig discover``: component heat maps of SPLOCS, PCA and ICA and the
table of their reconstruction error and locality."""

from __future__ import annotations

import html
from pathlib import Path


from ..atomic import atomic_path
from .compare import compare, component_sheet

__all__ = ["write_discover_report"]


def write_discover_report(folder, frames, faces, result, *, units: str | None = None, n: int = 12):
    """Write ``folder/index.html`` with ``{method}.png`` heat maps; returns (path, rows) where
    rows are :func:`.compare.compare`'s without the bases."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = compare(frames, faces, result)
    u = html.escape(units or "units")
    imgs = []
    for r in rows:
        png = folder / f"{r['method']}.png"
        component_sheet(r["basis"], faces, png, n=n)
        imgs.append(f"<h3>{r['method']}</h3><img src='{png.name}'>")
    plain = [{k: v for k, v in r.items() if k != "basis"} for r in rows]
    table = "".join(f"<tr><td>{r['method']}</td><td>{r['components']}</td><td>{r['rmse']:.4g}</td>"
                    f"<td>{r['locality_mean']:.3f}</td><td>{r['locality_min']:.3f}</td></tr>" for r in plain)
    text = f"""<!doctype html><html><head><meta charset="utf-8"><title>blendrig discover</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}img{{max-width:100%}}td,th{{padding:2px 8px}}</style>
</head><body><h1>Discovered components (SPLOCS) against PCA and ICA</h1>
<p>Locality: the share of a component's energy within d_max = {result.d_max:.3g} {u} (geodesic) of its
largest displacement. RMSE over all frames and vertices, in {u}.</p>
<table><tr><th>method</th><th>K</th><th>RMSE</th><th>locality (mean)</th><th>locality (min)</th></tr>{table}</table>
{''.join(imgs)}</body></html>"""
    out = folder / "index.html"
    with atomic_path(out) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return out, plain
