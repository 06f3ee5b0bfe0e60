"""Benchmark: the bounded weight solve as users call it, vs scipy's BVLS called frame by frame.

The case (issue 9 §4): a real Live Link take (the first 3,809 frames of alex_rom_3.csv, names
mapped onto the rig, values slightly above 1 left as captured so the limits bind) evaluated on
an ARKit-face-mesh-sized synthetic rig (1,220 vertices; 51 targets named after the ARKit
channels, tongueOut left out; smooth localized deltas on a curved face patch, left/right pairs
mirrored and overlapping neighbours, so the columns are correlated as in a real face rig), plus
Gaussian capture noise. Random sparse weights when the take is absent. The same take drives
the three.js facecap head's real ARKit-channel rig (2,694 vertices, 51 targets with deltas; its
targets are local, so the solve takes its sparse products; ``--no-facecap`` leaves it out).
``--ict`` adds the ICT-FaceKit rig (26,719 vertices, 57 targets; float32 frames).

Same objective on both sides: min |D w − (f − b0)|² subject to the rig's limits.

Both sides run as users run them: each in a fresh Python process with the default environment
(the thread variables OPENBLAS_NUM_THREADS, OMP_NUM_THREADS, MKL_NUM_THREADS and
NUMBA_NUM_THREADS are removed from the children's environment, whatever the caller set; the
library picks its own BLAS threads):

* ours, first call: a fresh process times ``import numpy``, ``import blendrig`` +
  ``from blendrig.solve import solve_weights``, then the first ``solve_weights(rig, frames)``
  (loading the case is not timed). "first call" = import blendrig + first solve; repeated in
  ``--first-runs`` fresh processes, median.
* ours, steady state: one more fresh process keeps solving on request, one solve per round.
* scipy: ``scipy.optimize.lsq_linear(D, b, bounds=(lo, hi), method="bvls")`` per frame in a
  fresh process, timed on an evenly spaced subset of frames (``--scipy-frames``), a share per
  round, and extrapolated linearly to all frames (the frames are independent). Twice: as a
  user runs it (default environment: OpenBLAS's own threads) and at its best here (BLAS on one
  thread, set with threadpoolctl inside that process); the goals are judged against the
  faster of the two.
* the sides alternate round by round (``--rounds``), so a busy machine slows both alike; the
  ratios are medians. Wall time decides the goals; CPU time is reported beside it.
* agreement: on the subset, our objective against scipy's (ours is never worse beyond
  round-off).

* the limit (issue 32): the product no solve can avoid, ``(F − n₀) Bᵀ`` (frames × targets)
  formed by numpy in the frames' own dtype, and one read of the frames (``np.sum``), timed in
  the steady-state process on the very arrays it solves, round by round beside each solve.
  The product is timed twice, with numpy's own BLAS threads (the default environment) and on
  one BLAS thread (threadpoolctl, in-process); the limit is the faster of the two medians, so
  the ratio is never flattered by a badly threaded product. Within a round the solve runs
  first and the threaded product last, followed by a 0.3 s pause: OpenBLAS's workers spin for
  about 0.1 s after a threaded call and would take a core from whatever is timed next (the
  solve waits 0.3 s too before it is timed: bvls, default threads, has just run in its own
  process). Printed: our time over it, steady
  and first call (with and without numpy's own import), and the first call against the limit's
  own first call: a fresh process that imports numpy and forms the product once (loading the
  case untimed on both sides). Where the time goes: the solve's three
  stages (projection, box QP, measuring), each timed alone on one thread against the
  one-thread product in the same process.

Goals: first call >= 100x bvls, steady state >= 250x, and import + first call at most 0.25 s
beyond the steady state; steady state within 2x of the limit, first call (import blendrig +
first solve) within 3x of the limit's own first call (import numpy + first product: each side
with its import; against the steady limit numpy's import alone is several times it, so that
figure is printed beside it without a verdict).

The ARKit-size case poses the take as float32 frames (``--arkit-dtype float64`` for float64).

Usage: ``python benchmarks/bench_solve.py [--frames 3809] [--scipy-frames 120] [--rounds 5]
[--first-runs 5] [--arkit-dtype float32] [--no-facecap] [--ict]``; prints the figures and writes
bench-results/solve.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

GOAL_FIRST = 100.0
GOAL_STEADY = 250.0
GOAL_OVERHEAD_S = 0.25
GOAL_LIMIT_STEADY = 2.0
GOAL_LIMIT_FIRST = 3.0
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
LIVELINK = C.SHARED / "livelinkface" / "alex_rom_3.csv"
ICT = C.SHARED / "ict-facekit" / "generic_neutral_mesh.obj"
FACECAP = C.SHARED / "facecap" / "facecap.glb"


def arkit_sized_rig(V: int = 1220, seed: int = 0, drop=("tongueOut",)):
    """The ARKit-sized synthetic face (:func:`blendrig.experiments.synthetic.arkit_face`)."""
    from blendrig.experiments.synthetic import arkit_face

    return arkit_face(V, seed, drop)


def facecap_rig():
    """The three.js facecap head's real ARKit-channel targets (2,694 vertices; tongueOut, which
    has no deltas on this mesh, left out as in the synthetic case): local targets, so the solve
    takes its sparse products (blendrig.solve.linear._segments)."""
    import warnings

    from blendrig import Rig, load

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its KHR_texture_basisu textures: not needed here
        r = load(FACECAP)
    keep = [k for k, n in enumerate(r.names) if np.abs(r.deltas[k]).max() > 0]
    return Rig(r.neutral, r.deltas[keep], tuple(r.names[k] for k in keep), r.faces,
               limits=r.limits[keep], units=r.units)


def take_weights(rig, T: int, seed: int = 1) -> tuple[np.ndarray, str]:
    from blendrig import load_weights, map_to_rig

    if LIVELINK.exists():
        w = map_to_rig(load_weights(LIVELINK), rig).weights
        reps = int(np.ceil(T / len(w)))
        return np.tile(w, (reps, 1))[:T], f"Live Link take {LIVELINK.name} (first {T} frames)"
    rng = np.random.default_rng(seed)
    w = np.where(rng.uniform(size=(T, rig.K)) < 0.2, rng.uniform(0, 1.05, size=(T, rig.K)), 0.0)
    return w, "random sparse weights (Live Link take not found)"


def child_env() -> tuple[dict, dict]:
    """The default environment for a child: the caller's, without thread variables and with
    Python's bytecode cache on (PYTHONDONTWRITEBYTECODE, which this sandbox sets, would make
    every import compile its source again: no installed package runs like that). The package's
    bytecode is compiled once before any timing (:func:`compile_bytecode`)."""
    env = dict(os.environ)
    removed = {k: env.pop(k) for k in THREAD_VARS + ("PYTHONDONTWRITEBYTECODE",) if k in env}
    return env, removed


def prepare_children() -> tuple[dict, dict]:
    """The children's environment (:func:`child_env`) with the bytecode compiled, and the
    machine facts that record it."""
    env, removed = child_env()
    compile_bytecode()
    machine = C.machine_info()
    machine["thread_variables_removed_for_children"] = removed
    machine["load_average_start"] = os.getloadavg()
    return env, machine


def compile_bytecode() -> None:
    """Write blendrig's .pyc files, as ``pip install`` does for an installed package."""
    import compileall

    import blendrig

    compileall.compile_dir(str(Path(blendrig.__file__).parent), quiet=1)


# ---------------------------------------------------------------------------- the children
OURS = r'''
import json, sys, time
t0 = time.perf_counter(); c0 = time.process_time()
import numpy as np
t_numpy = time.perf_counter() - t0
import blendrig
from blendrig.solve import solve_weights
t_import = time.perf_counter() - t0
c_import = time.process_time() - c0
d = np.load(sys.argv[1])
rig = blendrig.Rig(d["neutral"], d["deltas"], tuple(str(n) for n in d["names"]), d["faces"],
                   limits=d["limits"], units=str(d["units"]))
frames = d["frames"]
t1 = time.perf_counter(); c1 = time.process_time()
res = solve_weights(rig, frames)
t_first = time.perf_counter() - t1
c_first = time.process_time() - c1
loaded = sorted(m for m in ("numba", "scipy", "scipy.linalg", "threadpoolctl") if m in sys.modules)
print(json.dumps({"numpy_import_s": t_numpy, "import_s": t_import, "import_cpu_s": c_import,
                  "first_solve_s": t_first, "first_solve_cpu_s": c_first, "loaded": loaded}), flush=True)
if sys.argv[2] == "serve":
    SPIN = 0.3  # seconds: OpenBLAS's spinning workers are asleep again after this
    np.save(sys.argv[3], res.weights)
    from threadpoolctl import threadpool_limits
    # the limit: (F - n0) B^T in the frames' dtype by numpy, and one read of the frames
    F = frames.reshape(len(frames), -1)
    n0 = rig.neutral.reshape(-1).astype(frames.dtype)
    Bt = np.ascontiguousarray(rig.deltas.reshape(rig.K, -1).T.astype(frames.dtype))
    def timed(fn):
        t = time.perf_counter(); fn(); return time.perf_counter() - t
    def product():
        return (F - n0) @ Bt
    product(); F.sum()
    time.sleep(SPIN)
    def stages():
        # where the time goes: the solve's three stages one after the other on one thread
        # (one BLAS thread), each against the one-thread product, medians of 5
        from blendrig.solve.bounded import PIVOT_MIN_FRAMES, solve_prepared
        from blendrig.solve.linear import linear_system
        import numpy as np
        S = linear_system(rig, np.arange(rig.K), None, None, frames.dtype)
        lo = np.ascontiguousarray(rig.limits[:, 0][None], float)
        hi = np.ascontiguousarray(rig.limits[:, 1][None], float)
        H = S.inverse(0.0)
        h, bad = S.project(frames)
        method = "pivoting+" if len(frames) >= PIVOT_MIN_FRAMES else "active-set"
        qp = lambda: solve_prepared(S.G[None], np.ascontiguousarray(h), lo, hi, np.zeros(1), None, False, None, method, H=H)
        W = qp()[0]
        steps = {"project_s": lambda: S.project(frames), "box_qp_s": qp,
                 "measure_s": lambda: S.residuals(frames, W, bad), "product_one_thread_s": product}
        out = {k: [] for k in steps}
        with threadpool_limits(1, "blas"):
            for _ in range(5):
                for k, fn in steps.items():
                    out[k].append(timed(fn))
        return {k: float(np.median(v)) for k, v in out.items()}
    for line in sys.stdin:
        if line.strip() == "stages":
            print(json.dumps(stages()), flush=True)
            continue
        # the solve first, on a quiet machine: bvls (default threads) has just answered in
        # its own process, whose OpenBLAS workers spin for ~0.1 s after, so that is waited out;
        # then the read and the products, one-thread first: the threaded one is last and its
        # own spin is waited out too
        time.sleep(SPIN)
        t = time.perf_counter(); c = time.process_time()
        solve_weights(rig, frames)
        out = {"s": time.perf_counter() - t, "cpu_s": time.process_time() - c}
        out["read_s"] = timed(F.sum)
        with threadpool_limits(1, "blas"):
            c = time.process_time()
            out["product_one_thread_s"] = timed(product)
            out["product_one_thread_cpu_s"] = time.process_time() - c
        out["product_s"] = timed(product)
        time.sleep(SPIN)
        print(json.dumps(out), flush=True)
'''

LIMIT_FIRST = r'''
import json, sys, time
t0 = time.perf_counter()
import numpy as np
t_numpy = time.perf_counter() - t0
d = np.load(sys.argv[1])
frames = d["frames"]
F = frames.reshape(len(frames), -1)
n0 = d["neutral"].reshape(-1).astype(frames.dtype)
Bt = np.ascontiguousarray(d["deltas"].reshape(len(d["names"]), -1).T.astype(frames.dtype))
t1 = time.perf_counter()
(F - n0) @ Bt
print(json.dumps({"numpy_import_s": t_numpy, "first_product_s": time.perf_counter() - t1}), flush=True)
'''

BVLS = r'''
import sys, time, json
import numpy as np
from scipy.optimize import lsq_linear
if sys.argv[3] == "1":  # bvls at its best here: its BLAS on one thread (set in-process, kept)
    from threadpoolctl import threadpool_limits
    threadpool_limits(1, "blas")
d = np.load(sys.argv[1])
D = np.ascontiguousarray(d["deltas"].reshape(len(d["names"]), -1).T)
b0 = d["neutral"].ravel()
lo, hi = d["limits"][:, 0], d["limits"][:, 1]
frames = d["frames"]
out = {}
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    ids = json.loads(line)
    t = time.perf_counter(); c = time.process_time()
    for i in ids:
        out[i] = lsq_linear(D, frames[i].reshape(-1).astype(np.float64) - b0, bounds=(lo, hi),
                            method="bvls").x
    n = max(1, len(ids))
    print(json.dumps({"per_frame_s": (time.perf_counter() - t) / n,
                      "per_frame_cpu_s": (time.process_time() - c) / n}), flush=True)
np.save(sys.argv[2], np.array([out[i] for i in sorted(out)]))
'''


def _spawn(code: str, args: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *args], env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)


def _ask(proc: subprocess.Popen, line: str | None = None) -> dict:
    if line is not None:
        proc.stdin.write(line + "\n")
        proc.stdin.flush()
    reply = proc.stdout.readline()
    if not reply:
        raise RuntimeError(f"benchmark child exited with status {proc.wait()}")
    return json.loads(reply)


def _first_call(case: Path, env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", OURS, str(case), "once"], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _limit_first_call(case: Path, env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", LIMIT_FIRST, str(case)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_case(label: str, rig, T: int, scipy_frames: int, noise: float, frames_dtype,
               rounds: int, first_runs: int, env: dict, tmp: Path) -> dict:
    from blendrig import evaluate

    w, source = take_weights(rig, T)
    rng = np.random.default_rng(2)
    frames = evaluate(rig, w, dtype=frames_dtype)
    if noise is None:  # as much capture noise as the synthetic case has for its face's size
        noise = 1.2e-3 * float(np.ptp(rig.neutral, axis=0).max())
    frames += rng.normal(scale=noise, size=frames.shape).astype(frames_dtype)
    print(f"[{label}] V={rig.V} K={rig.K} T={T} frames {frames.dtype} "
          f"({frames.nbytes / 1e9:.2f} GB); {source}", flush=True)
    case = tmp / f"{label.split()[0]}.npz"
    np.savez(case, neutral=rig.neutral, deltas=rig.deltas, names=np.array(rig.names),
             faces=rig.faces, limits=rig.limits, units=np.array(rig.units or ""), frames=frames)
    idx = np.linspace(0, T - 1, scipy_frames).astype(int)
    shares = [part.tolist() for part in np.array_split(idx, rounds)]

    ours_w_path = tmp / "ours.npy"
    server = _spawn(OURS, [str(case), "serve", str(ours_w_path)], env)
    firsts = [_ask(server)]  # before the bvls processes start, which would compete with it
    limit_firsts = []  # the limit's own first call: import numpy + the first product, fresh
    # bvls as a user runs it (default environment) and at its best (BLAS on one thread)
    bvls = {mode: _spawn(BVLS, [str(case), str(tmp / f"theirs-{mode}.npy"), mode], env)
            for mode in ("default", "1")}
    try:
        for proc in bvls.values():
            _ask(proc)
        steady, steady_cpu = [], []
        limit = {"product_s": [], "product_one_thread_s": [], "product_one_thread_cpu_s": [], "read_s": []}
        per = {mode: ([], []) for mode in bvls}
        for r in range(rounds):
            if r < first_runs - 1:  # more fresh-process first calls, interleaved with the rest
                firsts.append(_first_call(case, env))
            if r < first_runs:
                limit_firsts.append(_limit_first_call(case, env))
            reply = _ask(server, "solve")
            steady.append(reply["s"])
            steady_cpu.append(reply["cpu_s"])
            for key in limit:
                limit[key].append(reply[key])
            for mode, proc in bvls.items():
                reply = _ask(proc, json.dumps(shares[r]))
                per[mode][0].append(reply["per_frame_s"])
                per[mode][1].append(reply["per_frame_cpu_s"])
        for _ in range(rounds, first_runs - 1):
            firsts.append(_first_call(case, env))
        for _ in range(rounds, first_runs):
            limit_firsts.append(_limit_first_call(case, env))
        stages = _ask(server, "stages")
    finally:
        for proc in (server, *bvls.values()):
            proc.stdin.close()
            proc.wait()
    ours_w = np.load(ours_w_path)
    theirs_w = np.load(tmp / "theirs-1.npy")

    steady, steady_cpu = np.array(steady), np.array(steady_cpu)
    # the goals are judged against the faster bvls
    pf = {mode: np.array(v[0]) for mode, v in per.items()}
    best_mode = min(pf, key=lambda m: float(np.median(pf[m])))
    per_frame, per_frame_cpu = pf[best_mode], np.array(per[best_mode][1])
    first = np.array([f["import_s"] + f["first_solve_s"] for f in firsts])
    first_cpu = np.array([f["import_cpu_s"] + f["first_solve_cpu_s"] for f in firsts])
    numpy_import = np.array([f["numpy_import_s"] for f in firsts])
    bvls_total = per_frame * T
    D = rig.deltas.reshape(rig.K, -1).T.astype(np.float64)
    b0 = rig.neutral.ravel()
    bs = [frames[t].reshape(-1).astype(np.float64) - b0 for t in idx]
    ours_obj = np.array([np.sum((D @ ours_w[t] - b) ** 2) for t, b in zip(idx, bs)])
    their_obj = np.array([np.sum((D @ x - b) ** 2) for x, b in zip(theirs_w, bs)])
    rel = (ours_obj - their_obj) / their_obj
    bvls_s = float(np.median(bvls_total))
    lim = {k: np.array(v) for k, v in limit.items()}
    product_s = min(float(np.median(lim["product_s"])), float(np.median(lim["product_one_thread_s"])))
    limit_s = max(product_s, float(np.median(lim["read_s"])))
    first_no_numpy = first - numpy_import
    limit_first = np.array([f["numpy_import_s"] + f["first_product_s"] for f in limit_firsts])
    return {
        "rig": label, "V": rig.V, "K": rig.K, "T": T, "frames_dtype": str(frames.dtype),
        "weights_source": source, "noise": noise, "rounds": rounds,
        "ours_first_call_s": float(np.median(first)), "ours_first_call_runs_s": first,
        "ours_first_call_cpu_s": float(np.median(first_cpu)),
        "ours_import_s": float(np.median([f["import_s"] for f in firsts])),
        "numpy_import_s": float(np.median(numpy_import)),
        "ours_first_solve_s": float(np.median([f["first_solve_s"] for f in firsts])),
        "modules_loaded_by_first_call": firsts[0]["loaded"],
        "ours_steady_s": float(np.median(steady)), "ours_steady_runs_s": steady,
        "ours_steady_cpu_s": float(np.median(steady_cpu)),
        "first_call_overhead_s": float(np.median(first) - np.median(steady)),
        "first_call_overhead_without_numpy_import_s":
            float(np.median(first - numpy_import) - np.median(steady)),
        "scipy_frames_timed": int(len(idx)), "scipy_per_frame_ms": float(np.median(per_frame)) * 1e3,
        "scipy_blas_threads": "one (set in-process)" if best_mode == "1" else "default",
        "scipy_per_frame_ms_default_threads": float(np.median(pf["default"])) * 1e3,
        "scipy_per_frame_ms_one_thread": float(np.median(pf["1"])) * 1e3,
        "scipy_per_frame_ms_by_round": per_frame * 1e3,
        "scipy_cpu_per_frame_ms": float(np.median(per_frame_cpu)) * 1e3,
        "scipy_total_extrapolated_s": bvls_s,
        "ratio_first_call": bvls_s / float(np.median(first)),
        "ratio_steady": float(np.median(bvls_total / steady)),
        "ratio_steady_by_round": bvls_total / steady,
        "ratio_steady_cpu_time": float(np.median(per_frame_cpu * T / steady_cpu)),
        "limit_s": limit_s, "limit_product_s": float(np.median(lim["product_s"])),
        "limit_product_one_thread_s": float(np.median(lim["product_one_thread_s"])),
        "limit_read_s": float(np.median(lim["read_s"])), "limit_runs": lim,
        "limit_ratio_steady": float(np.median(steady)) / limit_s,
        "limit_ratio_steady_by_round": steady / np.minimum(lim["product_s"], lim["product_one_thread_s"]),
        "limit_ratio_first_call": float(np.median(first)) / limit_s,
        "limit_ratio_first_call_without_numpy_import": float(np.median(first_no_numpy)) / limit_s,
        # first call against first call: a fresh process that imports numpy and forms the product
        "limit_first_call_s": float(np.median(limit_first)), "limit_first_call_runs_s": limit_first,
        "limit_first_product_s": float(np.median([f["first_product_s"] for f in limit_firsts])),
        "limit_ratio_first_call_to_first_product": float(np.median(first)) / float(np.median(limit_first)),
        # the work, robust to a busy machine: our CPU seconds over the one-thread product's
        "limit_product_one_thread_cpu_s": float(np.median(lim["product_one_thread_cpu_s"])),
        "cpu_ratio_to_one_thread_product": float(np.median(steady_cpu)) / float(np.median(lim["product_one_thread_cpu_s"])),
        "stages_one_thread_s": stages,
        "objective_rel_diff_max": float(np.max(np.abs(rel))),
        "objective_rel_diff_ours_minus_scipy_max": float(rel.max()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3809)
    ap.add_argument("--scipy-frames", type=int, default=120)
    ap.add_argument("--ict-scipy-frames", type=int, default=20, help="bvls is slow on 26,719 vertices")
    ap.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    ap.add_argument("--first-runs", type=int, default=5, help="fresh processes timing the first call")
    ap.add_argument("--arkit-dtype", choices=("float32", "float64"), default="float32",
                    help="dtype of the ARKit-size case's frames")
    ap.add_argument("--no-facecap", action="store_true", help="leave out the real facecap rig's case")
    ap.add_argument("--ict", action="store_true", help="also the ICT-FaceKit rig (1.2 GB of frames)")
    args = ap.parse_args(argv)

    env, machine = prepare_children()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        rows.append(bench_case("arkit-size synthetic", arkit_sized_rig(), args.frames,
                               args.scipy_frames, 2e-4, np.dtype(args.arkit_dtype), args.rounds, args.first_runs,
                               env, Path(tmp)))
        if not args.no_facecap:
            if FACECAP.exists():
                rows.append(bench_case("facecap (real ARKit-channel rig)", facecap_rig(), args.frames,
                                       args.scipy_frames, None, np.dtype(args.arkit_dtype), args.rounds,
                                       args.first_runs, env, Path(tmp)))
            else:
                print(f"facecap rig not found at {FACECAP}; skipped")
        if args.ict:
            if ICT.exists():
                from blendrig import load

                rows.append(bench_case("ICT-FaceKit", load(ICT), args.frames, args.ict_scipy_frames,
                                       0.02, np.float32, args.rounds, args.first_runs, env, Path(tmp)))
            else:
                print(f"ICT rig not found at {ICT}; skipped")

    C.print_table(rows, [
        ("rig", "rig", "s"), ("V", "V", "d"), ("K", "K", "d"), ("T", "frames", "d"),
        ("ours_first_call_s", "first call s", ".3f"), ("ours_steady_s", "steady s", ".3f"),
        ("first_call_overhead_s", "overhead s", ".3f"),
        ("scipy_per_frame_ms_default_threads", "bvls ms/frame (default)", ".2f"),
        ("scipy_per_frame_ms_one_thread", "bvls ms/frame (1 thread)", ".2f"),
        ("scipy_total_extrapolated_s", "bvls s (faster, extrap.)", ".1f"),
        ("ratio_first_call", "ratio first", ".0f"), ("ratio_steady", "ratio steady", ".0f"),
        ("ratio_steady_cpu_time", "ratio steady (CPU)", ".0f"), ("objective_rel_diff_max", "max rel obj diff", ".1e"),
        ("limit_s", "limit s", ".3f"), ("limit_ratio_steady", "steady/limit", ".2f"),
        ("limit_ratio_first_call", "first/limit", ".2f"),
        ("limit_ratio_first_call_to_first_product", "first/limit's first", ".2f"),
    ], title="\nbounded solve (fresh processes, default environment) vs scipy lsq_linear(method='bvls') per frame")
    goals = {}
    for r in rows:
        met = {"first_call": r["ratio_first_call"] >= GOAL_FIRST,
               "steady": r["ratio_steady"] >= GOAL_STEADY,
               "overhead": r["first_call_overhead_s"] <= GOAL_OVERHEAD_S,
               "limit_steady": r["limit_ratio_steady"] <= GOAL_LIMIT_STEADY,
               "limit_first_call_to_first_product": r["limit_ratio_first_call_to_first_product"] <= GOAL_LIMIT_FIRST}
        goals[r["rig"]] = met
        say = lambda ok: "meets" if ok else "misses"  # noqa: E731
        print(f"{r['rig']}: first call (import + first solve) {r['ours_first_call_s']:.3f} s = "
              f"{r['ratio_first_call']:.0f}x bvls ({say(met['first_call'])} {GOAL_FIRST:.0f}x); steady "
              f"{r['ours_steady_s']:.3f} s = {r['ratio_steady']:.0f}x ({say(met['steady'])} {GOAL_STEADY:.0f}x; "
              f"{r['ratio_steady_cpu_time']:.0f}x in CPU time); import + first call cost "
              f"{r['first_call_overhead_s']:.3f} s beyond the steady state ({say(met['overhead'])} "
              f"{GOAL_OVERHEAD_S} s; {r['numpy_import_s']:.3f} s of it importing numpy); first call "
              f"loaded {', '.join(r['modules_loaded_by_first_call']) or 'none'} of numba/scipy/threadpoolctl; "
              f"objectives agree to {r['objective_rel_diff_max']:.1e}")
        print(f"{r['rig']}: the limit, (F - n0) B^T in {r['frames_dtype']} by numpy "
              f"{r['limit_product_s'] * 1e3:.1f} ms with its own threads, "
              f"{r['limit_product_one_thread_s'] * 1e3:.1f} ms on one; one read of the frames "
              f"{r['limit_read_s'] * 1e3:.1f} ms; limit {r['limit_s'] * 1e3:.1f} ms. Steady "
              f"{r['ours_steady_s'] * 1e3:.1f} ms = {r['limit_ratio_steady']:.2f}x the limit "
              f"({say(met['limit_steady'])} {GOAL_LIMIT_STEADY:g}x); first call (import + first "
              f"solve) against the limit's own first call (a fresh process importing numpy, "
              f"{r['limit_first_call_s'] * 1e3:.1f} ms with its first product "
              f"{r['limit_first_product_s'] * 1e3:.1f} ms) "
              f"{r['limit_ratio_first_call_to_first_product']:.2f}x "
              f"({say(met['limit_first_call_to_first_product'])} {GOAL_LIMIT_FIRST:g}x); against the "
              f"steady limit {r['limit_ratio_first_call']:.2f}x, "
              f"{r['limit_ratio_first_call_without_numpy_import']:.2f}x without importing numpy "
              f"(numpy's import alone is {r['numpy_import_s'] / r['limit_s']:.1f}x the steady limit)")
        st = r["stages_one_thread_s"]
        p1 = st["product_one_thread_s"]
        print(f"{r['rig']}: where the time goes, each stage alone on one thread against the one-thread "
              f"product's {p1 * 1e3:.1f} ms: projection {st['project_s'] * 1e3:.1f} ms "
              f"({st['project_s'] / p1:.2f}x), box QP {st['box_qp_s'] * 1e3:.1f} ms ({st['box_qp_s'] / p1:.2f}x), "
              f"measuring (rmse, max error, objective) {st['measure_s'] * 1e3:.1f} ms "
              f"({st['measure_s'] / p1:.2f}x); the steady solve runs them in one part per core")
        print(f"{r['rig']}: CPU time (robust to other work on the machine): steady "
              f"{r['ours_steady_cpu_s'] * 1e3:.1f} ms = {r['cpu_ratio_to_one_thread_product']:.2f}x the "
              f"one-thread product's {r['limit_product_one_thread_cpu_s'] * 1e3:.1f} ms; load average "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    name = "solve" if args.arkit_dtype == "float32" else f"solve-{args.arkit_dtype}"
    path = C.write_json(name, {
        "benchmark": "solve", "goals": {"ratio_first_call": GOAL_FIRST, "ratio_steady": GOAL_STEADY,
                                        "first_call_overhead_s": GOAL_OVERHEAD_S,
                                        "limit_ratio_steady": GOAL_LIMIT_STEADY,
                                        "limit_ratio_first_call_to_first_product": GOAL_LIMIT_FIRST},
        "limit": "(F - n0) B^T by numpy in the frames' dtype (the faster of its own BLAS threads "
                 "and one), or one read of the frames if slower; same process, same arrays",
        "goals_met": goals, "machine": machine,
        "scipy_timing": "lsq_linear(method='bvls') per frame on an evenly spaced subset, extrapolated linearly",
        "load_average_end": os.getloadavg(), "rows": rows,
    })
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
