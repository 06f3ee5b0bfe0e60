#!/usr/bin/env python
"""Issue 10's glitch matrix, case by case: 2 templates x 3 glitch kinds x 4 placements x 3
held-out fractions (72 cases; ``--covering`` runs the 15 that CI's test runs).

Per case: glitches planted and kept, the share of the real frames showing the missing shape that
were excluded, the first added target's |cos| with the planted shape, the LR RMSE against a run
with the glitches given by hand, and the seconds it took. Bars: kept 0, lost <= 1%, |cos| >= 0.95,
LR ratio <= 1.10. Writes bench-results/glitch_matrix.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, print_table, write_json  # noqa: E402

from blendrig.experiments.glitches import all_cases, covering_cases, run_case  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--covering", action="store_true", help="only the 15 cases CI runs")
    args = ap.parse_args(argv)
    rows = []
    cases = covering_cases() if args.covering else all_cases()
    for n, case in enumerate(cases, 1):
        t0 = time.perf_counter()
        s = run_case(*case)
        s["seconds"] = time.perf_counter() - t0
        s["kept"] = len(s["glitches_kept"])
        s["passes"] = (s["kept"] == 0 and s["active_lost_fraction"] <= 0.01 and s["cos"] >= 0.95
                       and s["lr_rmse_ratio"] <= 1.10)
        s.pop("excluded")
        rows.append(s)
        print(f"[{n}/{len(cases)}] {' '.join(map(str, case))}: "
              f"{'pass' if s['passes'] else 'FAIL'} ({s['seconds']:.1f} s)", flush=True)
    print_table(rows, [("template", "template", "s"), ("kind", "kind", "s"),
                       ("placement", "placement", "s"), ("heldout", "heldout", ".1f"),
                       ("glitches", "planted", "d"), ("kept", "kept", "d"),
                       ("active_lost_fraction", "lost", ".4f"), ("cos", "|cos|", ".4f"),
                       ("lr_rmse_ratio", "LR ratio", ".4f"), ("seconds", "s", ".1f")],
                title="\nglitch matrix")
    passed = sum(r["passes"] for r in rows)
    worst = {"cos": min(r["cos"] for r in rows),
             "lr_rmse_ratio": max(r["lr_rmse_ratio"] for r in rows),
             "active_lost_fraction": max(r["active_lost_fraction"] for r in rows)}
    print(f"\n{passed}/{len(rows)} cases pass; worst |cos| {worst['cos']:.4f}, worst LR ratio "
          f"{worst['lr_rmse_ratio']:.4f}, worst lost {worst['active_lost_fraction']:.4f}")
    path = write_json("glitch_matrix", {"machine": machine_info(), "cases": rows,
                                        "passed": passed, "worst": worst})
    print(f"wrote {path}")
    return 0 if passed == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
