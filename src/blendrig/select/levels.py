"""How many bases each selection needs to reach an error level, and where paper 003's stopping
rule stops: the local-vs-global table of ``blendrig select --report`` (:mod:`blendrig.report.select`)
and of the selection benchmark."""

from __future__ import annotations

import numpy as np

__all__ = ["LEVELS", "bases_table", "format_bases_table"]

# error levels of the local-vs-global table, as fractions of the face size (bounding-box
# diagonal): 1%, the default "small enough" (0.5%), 0.3%
LEVELS = (0.01, 0.005, 0.003)


def bases_table(results, levels=LEVELS) -> list[dict]:
    """Per :class:`blendrig.select.SelectionResult` in ``results``: the fewest bases (neutral not
    counted) whose max aligned RMS error over the unselected is at most each level (a fraction
    of the face size; None: not within the run), where paper 003's rule stopped (the first k
    with change rate < ``rate`` and error <= ``tol``; None: never within the run), and the
    error there.

    Rows: ``{"model", "pose", "levels": {level: bases}, "rule_stop", "rule_error_relative",
    "errors_relative"}`` (curves from the neutral alone, index 0).
    """
    from .greedy import DEFAULT_RATE, DEFAULT_TOL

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
