"""The one page shell every HTML report of blendrig is written in: the head, the style sheet, the
heading and the sections, with helpers for tables, pictures and lists of facts, written atomically.

>>> from blendrig.report.page import page, section, table
>>> text = page("blendrig demo", [section("Numbers", table([{"a": 1.5}], [("a", "a", ".2f")]))],
...             heading="A demo")
>>> text.startswith("<!doctype html>") and "<h2>Numbers</h2>" in text
True
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Iterable, Sequence

from ..errors import BlendrigError

__all__ = ["STYLE", "page", "write_page", "section", "table", "picture", "facts"]

#: The one style sheet: readable width, bordered tables, pictures no wider than the page.
STYLE = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
         "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;padding:2px 8px}"
         "img{max-width:100%}figure{display:inline-block;margin:0.5em}")


def page(title: str, body: str | Iterable[str], *, heading: str | None = None, style: str = "") -> str:
    """A whole HTML page: ``title`` in the head (escaped), ``heading`` as its ``<h1>`` (escaped;
    none when None), then ``body`` (HTML, or HTML sections joined by new lines); ``style`` is
    added to :data:`STYLE` (a report's own rules, e.g. row colours)."""
    if not isinstance(title, str) or not title:
        raise BlendrigError(f"title must be a non-empty string; got {title!r}")
    parts = [body] if isinstance(body, str) else list(body)
    if not all(isinstance(p, str) for p in parts):
        raise BlendrigError("body must be an HTML string or a sequence of HTML strings")
    h1 = "" if heading is None else f"<h1>{html.escape(heading)}</h1>\n"
    return (f'<!doctype html>\n<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>\n'
            f"<style>{STYLE}{style}</style></head><body>\n{h1}" + "\n".join(parts) + "\n</body></html>\n")


def write_page(path, title: str, body: str | Iterable[str], *, heading: str | None = None,
               style: str = "") -> Path:
    """:func:`page` written to ``path`` (UTF-8, atomically: temp file and rename); returns the path."""
    from ..atomic import atomic_path

    text = page(title, body, heading=heading, style=style)
    p = Path(path)
    with atomic_path(p) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return p


def section(title: str, *content: str, level: int = 2) -> str:
    """A heading (escaped) and its content (HTML)."""
    if level not in (2, 3, 4):
        raise BlendrigError(f"level must be 2, 3 or 4; got {level!r}")
    return f"<h{level}>{html.escape(title)}</h{level}>" + "".join(content)


def table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str]]) -> str:
    """An HTML table: per column ``(key, header, format spec)``; a missing or None value is an
    empty cell; headers and values are escaped."""
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h, _ in columns)
    body = []
    for r in rows:
        cells = []
        for k, _, fmt in columns:
            v = r.get(k)
            cells.append(f"<td>{'' if v is None else html.escape(format(v, fmt))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def picture(src: str, caption: str | None = None) -> str:
    """An embedded picture (a file beside the page), with an escaped caption when given."""
    img = f'<img src="{html.escape(src, quote=True)}">'
    if caption is None:
        return img
    return f"<figure>{img}<figcaption>{html.escape(caption)}</figcaption></figure>"


def facts(items) -> str:
    """A list of ``name: value`` (a mapping or pairs), escaped."""
    pairs = items.items() if hasattr(items, "items") else items
    return "<ul>" + "".join(f"<li>{html.escape(str(k))}: {html.escape(str(v))}</li>" for k, v in pairs) + "</ul>"
