"""Benchmark: ``blendrig solve`` end to end vs a small script that runs scipy's BVLS on the same
file.

The case of bench_solve.py (the ARKit-sized 1,220-vertex, 51-target rig; the first 3,809 frames
of the real Live Link take evaluated on it plus capture noise) written as a user has it: the rig
as a blendrig .npz, the frames as a sequence .npz (``frames``, ``times``). Both sides run as
commands in fresh processes with the default environment (thread variables removed):

* ours: ``blendrig solve rig.npz frames.npz -o weights.csv`` — start-up, imports, reading both
  files, the bounded solve, the errors, writing the CSV. Wall time of the whole process.
* theirs: a script (numpy + scipy) that reads the same two files, runs
  ``lsq_linear(D, f − b0, bounds=(lo, hi), method="bvls")`` on an evenly spaced share of the
  frames and writes their weights as CSV; its total is extrapolated to all frames as
  ``process wall + per-frame time × (frames not solved)``. It runs twice per round: as a user
  runs it and with its BLAS on one thread (threadpoolctl inside the script), its best here;
  the ratio is against the faster.
* the sides alternate in ``--rounds`` rounds; medians. Goal: ours >= 100x (a first call).

Usage: ``python benchmarks/bench_solve_cli.py [--frames 3809] [--scipy-frames 60]
[--rounds 5]``; prints the figures and writes bench-results/solve_cli.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402
from bench_solve import arkit_sized_rig, prepare_children, take_weights  # noqa: E402

GOAL = 100.0

SCRIPT = r'''
import json, sys, time
t0 = time.perf_counter()
import numpy as np
from scipy.optimize import lsq_linear
rig_path, frames_path, out_path, ids, threads = sys.argv[1:6]
if threads == "1":
    from threadpoolctl import threadpool_limits
    threadpool_limits(1, "blas")
with np.load(rig_path) as r:
    D = np.ascontiguousarray(r["deltas"].reshape(r["deltas"].shape[0], -1).T)
    b0 = r["neutral"].ravel()
    lo, hi = r["limits"][:, 0], r["limits"][:, 1]
with np.load(frames_path) as f:
    frames, times = f["frames"], f["times"]
ids = json.loads(ids)
t1 = time.perf_counter()
W = [lsq_linear(D, frames[i].reshape(-1) - b0, bounds=(lo, hi), method="bvls").x for i in ids]
solve = time.perf_counter() - t1
with open(out_path, "w") as fh:
    fh.write("time," + ",".join(f"w{k}" for k in range(D.shape[1])) + "\n")
    for i, w in zip(ids, W):
        fh.write(repr(float(times[i])) + "," + ",".join(map(repr, w.tolist())) + "\n")
print(json.dumps({"per_frame_s": solve / max(1, len(ids)), "inside_s": time.perf_counter() - t0}))
'''


def _blendrig_command() -> list[str]:
    script = Path(sys.executable).with_name("blendrig")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from blendrig.cli import main; sys.exit(main())"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3809)
    ap.add_argument("--scipy-frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)

    import blendrig
    from blendrig import evaluate, load_weights

    env, machine = prepare_children()
    rig = arkit_sized_rig()
    T = args.frames
    w, source = take_weights(rig, T)
    frames = evaluate(rig, w) + np.random.default_rng(2).normal(scale=2e-4, size=(T, rig.V, 3))
    idx = np.linspace(0, T - 1, args.scipy_frames).astype(int)
    shares = [part.tolist() for part in np.array_split(idx, args.rounds)]
    ours, theirs = [], {"default": [], "1": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rig_path = blendrig.save(rig, tmp / "rig.npz")
        frames_path = tmp / "frames.npz"
        np.savez(frames_path, frames=frames, times=np.arange(T) / 60.0)
        out = tmp / "weights.csv"
        cmd = _blendrig_command() + ["solve", str(rig_path), str(frames_path), "-o", str(out), "--json"]
        print(f"[cli] V={rig.V} K={rig.K} T={T}; {source}\n  ours: {' '.join(cmd[-8:])}", flush=True)
        for r in range(args.rounds):
            t0 = time.perf_counter()
            run = subprocess.run(cmd, env=env, capture_output=True, text=True)
            ours.append(time.perf_counter() - t0)
            if run.returncode != 0:
                raise RuntimeError(f"blendrig solve failed: {run.stderr.strip()}")
            info = json.loads(run.stdout.strip().splitlines()[-1])
            for mode in theirs:
                t0 = time.perf_counter()
                done = subprocess.run([sys.executable, "-c", SCRIPT, str(rig_path), str(frames_path),
                                       str(tmp / "bvls.csv"), json.dumps(shares[r]), mode],
                                      env=env, capture_output=True, text=True, check=True)
                wall = time.perf_counter() - t0
                reply = json.loads(done.stdout.strip().splitlines()[-1])
                n = len(shares[r])
                theirs[mode].append({"wall_s": wall, "per_frame_s": reply["per_frame_s"],
                                     "total_s": wall + reply["per_frame_s"] * (T - n)})
        ours_w = load_weights(out).select(rig.names).weights
        theirs_w = np.genfromtxt(tmp / "bvls.csv", delimiter=",", skip_header=1)[:, 1:]
    D = rig.deltas.reshape(rig.K, -1).T
    b0 = rig.neutral.ravel()
    last = shares[-1]
    rel = [(np.sum((D @ ours_w[i] - (frames[i].ravel() - b0)) ** 2)
            - np.sum((D @ x - (frames[i].ravel() - b0)) ** 2)) / np.sum((D @ x - (frames[i].ravel() - b0)) ** 2)
           for i, x in zip(last, theirs_w)]
    totals = {m: np.array([v["total_s"] for v in theirs[m]]) for m in theirs}
    best = min(totals, key=lambda m: float(np.median(totals[m])))
    ours = np.array(ours)
    row = {
        "V": rig.V, "K": rig.K, "T": T, "weights_source": source, "rounds": args.rounds,
        "ours_cli_wall_s": float(np.median(ours)), "ours_cli_runs_s": ours,
        "ours_cli_inside_s": info["seconds"],
        "bvls_script_total_s_default_threads": float(np.median(totals["default"])),
        "bvls_script_total_s_one_thread": float(np.median(totals["1"])),
        "bvls_per_frame_ms_default_threads": float(np.median([v["per_frame_s"] for v in theirs["default"]])) * 1e3,
        "bvls_per_frame_ms_one_thread": float(np.median([v["per_frame_s"] for v in theirs["1"]])) * 1e3,
        "bvls_frames_timed": int(len(idx)), "bvls_blas_threads": "one" if best == "1" else "default",
        "ratio": float(np.median(totals[best] / ours)),
        "objective_rel_diff_ours_minus_scipy_max": float(np.max(rel)),
    }
    print(f"blendrig solve end to end {row['ours_cli_wall_s']:.3f} s (inside the command "
          f"{row['ours_cli_inside_s']:.3f} s); bvls script {row['bvls_script_total_s_one_thread']:.1f} s "
          f"(one BLAS thread) / {row['bvls_script_total_s_default_threads']:.1f} s (default), "
          f"extrapolated from {len(idx)} frames: {row['ratio']:.0f}x the faster "
          f"({'meets' if row['ratio'] >= GOAL else 'misses'} the {GOAL:.0f}x goal); "
          f"ours - scipy objective <= {row['objective_rel_diff_ours_minus_scipy_max']:.1e} relative")
    path = C.write_json("solve_cli", {"benchmark": "solve_cli", "goal_ratio": GOAL,
                                      "goal_met": row["ratio"] >= GOAL, "machine": machine,
                                      "load_average_end": os.getloadavg(), "row": row})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
