"""Direct manipulation on the ICT rig (57 targets): one drag update vs the 2 ms goal.

A drag is simulated as the artist does it: pin P landmark vertices (P = 1..5), then move the
first pin along a smooth 2 cm path in 200 small steps while the others hold; every step is one
``Manipulator.drag`` call (form g, solve the 57×57 box-constrained least-surprise QP exactly).
Baseline, same objective: scipy.optimize.lsq_linear(method="bvls") on the stacked system
[D_P; √α I] w ≈ [y − b0_P; √α w0] per update. Also reported: the one-off cost of ``pin``.

    .venv/bin/python benchmarks/bench_manipulate.py [--steps 200]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from _common import SHARED, machine_info, print_table, write_json

GOAL_S = 2e-3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="drag updates per pin count")
    args = ap.parse_args(argv)

    from scipy.optimize import lsq_linear

    from blendrig import load
    from blendrig.solve.manipulate import Manipulator

    ict = SHARED / "ict-facekit"
    if not ict.exists():
        print(f"ICT-FaceKit not found at {ict}; skipping", file=sys.stderr)
        return 0
    rig = load(ict / "generic_neutral_mesh.obj")
    lm = np.array(json.loads((ict / "vertex_indices.json").read_text())["idx_to_landmark_verts"])
    order = [48, 54, 8, 33, 19]  # mouth corners, chin, nose tip, a brow (68-point scheme)
    lo, hi = rig.limits[:, 0], rig.limits[:, 1]
    rows = []
    for P in range(1, 6):
        ids = lm[order[:P]]
        m = Manipulator(rig)
        t0 = time.perf_counter()
        m.pin(ids)
        pin_s = time.perf_counter() - t0
        start = m.targets_.copy()
        path = np.linspace(0, 1, args.steps)[:, None] * np.array([0.6, 1.6, 1.0])  # cm
        m.drag(start)  # compile / warm
        ours, base, gap = [], [], []
        A = rig.deltas[:, ids].reshape(rig.K, -1).T
        M = np.vstack([A, np.sqrt(m.l2) * np.eye(rig.K)])
        w0 = m.weights0_.copy()
        for step in path:
            y = start.copy()
            y[0] += step
            t0 = time.perf_counter()
            w = m.drag(y)
            ours.append(time.perf_counter() - t0)
            b = np.concatenate([(y - rig.neutral[ids]).ravel(), np.sqrt(m.l2) * w0])
            t0 = time.perf_counter()
            ref = lsq_linear(M, b, bounds=(lo, hi), method="bvls", tol=1e-12).x
            base.append(time.perf_counter() - t0)
            f = lambda v: np.sum((M @ v - b) ** 2)  # noqa: E731
            gap.append((f(w) - f(ref)) / max(f(ref), 1e-300))
        med, bmed = float(np.median(ours)), float(np.median(base))
        rows.append({"pins": P, "drag_ms": 1e3 * med, "p95_ms": 1e3 * float(np.percentile(ours, 95)),
                     "bvls_ms": 1e3 * bmed, "speedup": bmed / med, "goal_ratio": GOAL_S / med,
                     "pin_ms": 1e3 * pin_s, "max_rel_objective_gap": float(np.max(gap))})
    print_table(rows, [("pins", "pins", "d"), ("drag_ms", "drag median ms", ".3f"),
                       ("p95_ms", "p95 ms", ".3f"), ("bvls_ms", "bvls ms", ".3f"),
                       ("speedup", "x bvls", ".1f"), ("goal_ratio", "2 ms / median", ".1f"),
                       ("pin_ms", "pin() ms", ".2f"), ("max_rel_objective_gap", "obj gap", ".1e")],
                title=f"direct manipulation, ICT rig (K={rig.K}, V={rig.V}), {args.steps} drag updates each")
    worst = max(r["drag_ms"] for r in rows)
    print(f"slowest median drag update {worst:.3f} ms = {GOAL_S * 1e3 / worst:.1f}x under the 2 ms goal")
    path = write_json("manipulate", {"goal_ms": GOAL_S * 1e3, "rows": rows, "targets": rig.K,
                                     "vertices": rig.V, "steps": args.steps,
                                     "machine": machine_info()})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
