"""The one page shell (blendrig.report.page) and that every HTML report is written in it."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.report.page import STYLE, facts, page, picture, section, table, write_page

SRC = Path(__file__).resolve().parents[2] / "src" / "blendrig"


def test_page_escapes_the_title_and_heading_and_keeps_the_body():
    text = page("a <b> & c", ["<p>one</p>", "<p>two</p>"], heading="x < y", style="td{color:red}")
    assert text.startswith("<!doctype html>")
    assert "<title>a &lt;b&gt; &amp; c</title>" in text
    assert "<h1>x &lt; y</h1>" in text
    assert "<p>one</p>\n<p>two</p>" in text
    assert STYLE + "td{color:red}" in text
    assert text.rstrip().endswith("</body></html>")
    assert "<h1>" not in page("t", "<p>b</p>")  # no heading asked: none drawn


def test_page_refuses_what_is_not_html_text():
    with pytest.raises(BlendrigError, match="title must be a non-empty string"):
        page("", "<p></p>")
    with pytest.raises(BlendrigError, match="body must be an HTML string"):
        page("t", ["<p></p>", 3])
    with pytest.raises(BlendrigError, match="level must be 2, 3 or 4; got 7"):
        section("s", level=7)


def test_table_formats_escapes_and_leaves_missing_cells_empty():
    html = table([{"a": 1.23456, "b": "<x>"}, {"a": None}], [("a", "A & B", ".2f"), ("b", "b", "s")])
    assert "<th>A &amp; B</th>" in html
    assert "<td>1.23</td><td>&lt;x&gt;</td>" in html
    assert "<tr><td></td><td></td></tr>" in html


def test_picture_and_facts_escape():
    assert picture('a"b.png') == '<img src="a&quot;b.png">'
    assert "<figcaption>1 &lt; 2</figcaption>" in picture("p.png", "1 < 2")
    assert facts({"k": "<v>"}) == "<ul><li>k: &lt;v&gt;</li></ul>"
    assert facts([("a", 1)]) == "<ul><li>a: 1</li></ul>"


def test_write_page_is_atomic_and_leaves_no_debris(tmp_path):
    out = tmp_path / "index.html"
    out.write_text("old")
    assert write_page(out, "t", "<p>é</p>") == out
    assert "<p>é</p>" in out.read_text(encoding="utf-8")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["index.html"]


def test_the_page_shell_is_built_in_one_place():
    """No module but report/page.py writes an HTML head of its own."""
    owners = sorted(str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
                    if re.search(r"<!doctype|<html", p.read_text(encoding="utf-8"), re.I))
    assert owners == ["report/page.py"]


def test_a_report_is_written_in_the_shell(tmp_path, make_rig):
    from blendrig.discover import splocs
    from blendrig.report.discover import write_discover_report

    rig = make_rig(K=3)
    W = np.random.default_rng(0).uniform(0, 1, (30, rig.K))
    frames = rig.neutral + np.einsum("tk,kvd->tvd", W, rig.deltas)
    res = splocs(frames, rig.faces, 2, iterations=3)
    path, rows = write_discover_report(tmp_path, frames, rig.faces, res, units="cm", n=2)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!doctype html>") and STYLE in text
    assert "<h1>Discovered components (SPLOCS) against PCA and ICA</h1>" in text
    assert [r["method"] for r in rows] == ["splocs", "pca", "ica"]
    for r in rows:
        assert f"<h3>{r['method']}</h3>" in text and (tmp_path / f"{r['method']}.png").is_file()
        assert f"<td>{r['method']}</td><td>{r['components']}</td><td>{r['rmse']:.4g}</td>" in text
