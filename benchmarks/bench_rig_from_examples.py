"""Example-based facial rigging on ICT's own linear model (issue 31 part 1).

A person of ICT-FaceKit's linear model (a random identity from identity000-004, the generic
expression deltas: :mod:`blendrig.experiments.example_rigging`) on the face region (9,409
vertices, 53 listed expressions). The method gets the person's neutral and 5 of the 53 true
expressions with scan noise (0.05 mm per coordinate); the other 48 targets are compared with the
truth, against plain deformation transfer (the baseline, same run): per target the relative
error |D − truth| / |truth|, mean and worst, the ratio; LWP10's plain prior (``learn_map=False``)
beside ours. Also: the examples' reproduction (RMS against the noisy scans and the clean truth,
against the noise's RMS) and the seconds (first call in this process, then a second call).

    .venv/bin/python benchmarks/bench_rig_from_examples.py [--seeds 3]

Writes bench-results/rig_from_examples.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import SHARED, machine_info, print_table, write_json  # noqa: E402

import blendrig  # noqa: E402
from blendrig.experiments.example_rigging import planted_person, relative_errors  # noqa: E402
from blendrig.experiments.ict import face_region  # noqa: E402
from blendrig.io.obj import read_obj  # noqa: E402
from blendrig.transfer import rig_from_examples  # noqa: E402

GOAL_S = 30.0


def ict_face():
    ict = SHARED / "ict-facekit"
    names = json.loads((ict / "vertex_indices.json").read_text())["expressions"]
    rig = blendrig.load(ict / "generic_neutral_mesh.obj", units="cm")
    rig = rig.without_targets([n for n in rig.names if n not in names]).reordered(names)
    face = face_region(rig)
    ids = np.stack([read_obj(ict / "identities" / f"identity{i:03d}.obj")[0][:face.V] for i in range(5)])
    return face, ids


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    face, ids = ict_face()
    runs, per_target = [], []
    for seed in range(args.seeds):
        p = planted_person(face, ids, seed=seed)
        held = p.held_out
        row = {"seed": seed}
        for label, kw in (("ours", {}), ("lwp10_plain_prior", {"learn_map": False})):
            t0, c0 = time.perf_counter(), time.process_time()
            res = rig_from_examples(face, p.neutral, p.scans, **kw)
            row[f"{label}_s"] = time.perf_counter() - t0
            row[f"{label}_cpu_s"] = time.process_time() - c0  # all threads: less hit by a shared load
            err = relative_errors(res.rig.deltas, p.truth)[held]
            row[f"{label}_mean"], row[f"{label}_worst"] = float(err.mean()), float(err.max())
            if label == "ours":
                dt = relative_errors(res.transfer.deltas, p.truth)[held]
                row["transfer_mean"], row["transfer_worst"] = float(dt.mean()), float(dt.max())
                row["better_targets"] = int(np.sum(err < dt))
                clean = p.neutral + p.truth[p.known]
                rep = p.neutral + np.einsum("jk,kvc->jvc", res.weights, np.asarray(res.rig.deltas))
                row["examples_rmse_scan"] = float(np.sqrt(np.mean(res.example_rmse ** 2)))
                row["examples_rmse_clean"] = float(np.sqrt(np.mean(np.sum((rep - clean) ** 2, axis=2))))
                row["noise_rms"] = p.sigma * np.sqrt(3)
                row["examples_rmse_transfer"] = float(res.residuals[0])
                row["weight_on_own_target"] = res.weights[np.arange(len(p.known)), p.known].round(3).tolist()
                if seed == 0:
                    per_target = [{"target": face.names[k], "transfer": float(a), "ours": float(b)}
                                  for k, a, b in zip(held, dt, err)]
        row["ratio_mean"] = row["ours_mean"] / row["transfer_mean"]
        row["ratio_worst"] = row["ours_worst"] / row["transfer_worst"]
        runs.append(row)
        print(f"seed {seed}: done in {row['ours_s']:.1f} s (first call in process: seed 0)", flush=True)
    print_table(per_target, [("target", "target", "s"), ("transfer", "transfer rel. err", ".4f"),
                             ("ours", "ours rel. err", ".4f")],
                title="seed 0, the 48 held-out targets: relative error |D - truth| / |truth|")
    print_table(runs, [("seed", "seed", "d"), ("transfer_mean", "DT mean", ".4f"), ("ours_mean", "ours mean", ".4f"),
                       ("ratio_mean", "ratio", ".3f"), ("transfer_worst", "DT worst", ".4f"),
                       ("ours_worst", "ours worst", ".4f"), ("ratio_worst", "ratio", ".3f"),
                       ("lwp10_plain_prior_mean", "plain-prior mean", ".4f"), ("better_targets", "better /48", "d"),
                       ("examples_rmse_scan", "ex RMS vs scan", ".4f"), ("examples_rmse_clean", "vs clean", ".4f"),
                       ("noise_rms", "noise RMS", ".4f"), ("examples_rmse_transfer", "DT ex RMS", ".4f"),
                       ("ours_s", "seconds", ".1f"), ("ours_cpu_s", "CPU s", ".1f")],
                title="held-out targets against the truth (cm); examples' reproduction; seconds (goal < 30 s)")
    print(f"load average now (1, 5, 15 min): {os.getloadavg()} on {os.cpu_count()} cores")
    path = write_json("rig_from_examples", {"goal_s": GOAL_S, "loadavg": os.getloadavg(), "runs": runs, "per_target_seed0": per_target,
                                            "vertices": face.V, "targets": face.K, "machine": machine_info()})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
