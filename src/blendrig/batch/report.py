"""The batch report: every take's outcome as JSON and as an HTML page (failures first)."""

from __future__ import annotations

import html
import json
from pathlib import Path

__all__ = ["write_report"]


def write_report(state: Path, summary: dict, rows: list[dict]) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.html`` into ``state`` (atomically); returns both paths.

    ``summary`` holds the batch's facts (manifest, command, counts, seconds, workers); ``rows``
    one dict per take: take, where, output, status ("done", "skipped", "failed"), reason,
    seconds, worker, warnings."""
    from ..atomic import atomic_path
    from ..report.page import facts, write_page
    from ..validate import json_values

    state = Path(state)
    state.mkdir(parents=True, exist_ok=True)
    js, page = state / "report.json", state / "report.html"
    with atomic_path(js) as tmp:
        Path(tmp).write_text(json.dumps(json_values({**summary, "takes": rows}, "the batch's report", nonfinite="null"), indent=1) + "\n")
    order = {"failed": 0, "done": 1, "skipped": 2}
    body = []
    for r in sorted(rows, key=lambda r: (order.get(r["status"], 3), r.get("index", 0))):
        sec = r.get("seconds")
        body.append("<tr class='{0}'><td>{1}</td><td>{2}</td><td>{0}</td><td>{3}</td><td>{4}</td>"
                    "<td>{5}</td><td>{6}</td></tr>".format(
                        html.escape(r["status"]), html.escape(str(r.get("take", ""))),
                        html.escape(str(r.get("where", ""))), html.escape(str(r.get("output", ""))),
                        "" if sec is None else f"{sec:.2f}", html.escape(str(r.get("worker") or "")),
                        html.escape(r.get("reason") or "; ".join(r.get("warnings") or []))))
    table = ("<table><tr><th>take</th><th>manifest</th><th>status</th><th>output</th><th>seconds</th><th>worker</th>"
             "<th>reason / warnings</th></tr>\n" + "\n".join(body) + "\n</table>")
    write_page(page, f"blendrig batch {summary.get('command')}", [facts(summary), table],
               heading=f"blendrig batch {summary.get('command')}",
               style="td,th{font-size:13px}tr.failed td{background:#fdd}tr.skipped td{color:#777}")
    return js, page
