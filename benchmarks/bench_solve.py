"""Benchmark: box-constrained batch weight solve vs scipy's BVLS called frame by frame.

Rigs: (a) a synthetic ARKit-face-mesh-sized rig (1,220 vertices, 52 targets named after the
ARKit channels, smooth localized deltas on a curved face patch, left/right pairs mirrored and
overlapping neighbours, so the columns are correlated as in a real face rig); (b) the ICT-FaceKit
rig (26,719 vertices, 57 targets; skipped when ../shared/data is absent).

Frames: the real Live Link take (4,030 frames of ARKit weights; the first 4,000, names mapped
onto the rig, values slightly above 1 left as captured so the limits bind) evaluated on the rig,
plus Gaussian capture noise; random sparse weights when the take is absent.

Same objective on both sides: min |D w − (f − b0)|² subject to the rig's limits [0, 1].

* ours: ``solve_weights(rig, frames)`` on all 4,000 frames (projection Dᵀ(f − b0), the numba
  active-set QP per frame, per-frame RMSE / max error), steady state = median of repeated runs
  after a warm-up call; also the QP kernel alone (``solve_box_qp`` on the normal equations).
* numba compilation: the first call in a fresh process with an empty numba cache (cold compile),
  and the first call in this process (with the on-disk cache: a load), reported separately and
  excluded from the steady-state figure.
* scipy: ``scipy.optimize.lsq_linear(D, b, bounds=(0, 1), method="bvls")`` per frame, timed on
  an evenly spaced subset of frames (``--scipy-frames``) and extrapolated linearly to all frames
  (the frames are independent, so the per-frame cost is what scales).
* the two sides alternate in ``--rounds`` rounds (our whole batch, then scipy's share of the
  subset), so a busy machine slows both alike; the ratio is the median of the per-round ratios.
* wall time and CPU time (over all threads) for both: on a machine shared with other jobs the
  CPU-time ratio is the steadier one; the goal is judged on wall time.
* agreement: on that subset, our objective against scipy's (relative difference; ours is never
  worse beyond round-off).

Threads: BLAS single-threaded on both sides (``OPENBLAS_NUM_THREADS=1`` unless already set),
numba on every core; the JSON records both and the load average.

Usage: ``python benchmarks/bench_solve.py [--frames 4000] [--scipy-frames 200]
[--ict-scipy-frames 40] [--no-ict]``; prints a table and writes bench-results/solve.json.
"""

from __future__ import annotations

import os

# Both sides run single-threaded BLAS (set before numpy loads): on a shared 2-core machine
# OpenBLAS's own threads stall on descheduled partners (4-10x slower here on these skinny
# products), and per-frame BVLS gains nothing from them. numba uses every core for the frames.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

from blendrig import Rig, evaluate, load, load_weights  # noqa: E402
from blendrig.names import map_names  # noqa: E402
from blendrig.solve import solve_box_qp, solve_weights  # noqa: E402
from blendrig.solve.linear import linear_system  # noqa: E402

GOAL = 200.0
ARKIT = (
    "eyeBlinkLeft eyeLookDownLeft eyeLookInLeft eyeLookOutLeft eyeLookUpLeft eyeSquintLeft "
    "eyeWideLeft eyeBlinkRight eyeLookDownRight eyeLookInRight eyeLookOutRight eyeLookUpRight "
    "eyeSquintRight eyeWideRight jawForward jawLeft jawRight jawOpen mouthClose mouthFunnel "
    "mouthPucker mouthLeft mouthRight mouthSmileLeft mouthSmileRight mouthFrownLeft "
    "mouthFrownRight mouthDimpleLeft mouthDimpleRight mouthStretchLeft mouthStretchRight "
    "mouthRollLower mouthRollUpper mouthShrugLower mouthShrugUpper mouthPressLeft "
    "mouthPressRight mouthLowerDownLeft mouthLowerDownRight mouthUpperUpLeft mouthUpperUpRight "
    "browDownLeft browDownRight browInnerUp browOuterUpLeft browOuterUpRight cheekPuff "
    "cheekSquintLeft cheekSquintRight noseSneerLeft noseSneerRight tongueOut"
).split()
LIVELINK = C.SHARED / "livelinkface" / "alex_rom_3.csv"
ICT = C.SHARED / "ict-facekit" / "generic_neutral_mesh.obj"


def arkit_sized_rig(V: int = 1220, seed: int = 0) -> Rig:
    """A face-sized rig: a curved 2D patch, 52 targets of smooth localized motion."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(V)))
    u, v = np.meshgrid(np.linspace(-1, 1, side), np.linspace(-1.2, 1.2, side))
    u, v = u.ravel()[:V], v.ravel()[:V]
    neutral = np.stack([0.08 * u, 0.1 * v, 0.05 * (1 - 0.6 * u**2 - 0.3 * v**2)], axis=1)  # metres
    deltas = np.zeros((len(ARKIT), V, 3))
    centres: dict[str, tuple[float, float, float]] = {}
    for k, name in enumerate(ARKIT):
        base = name.replace("Left", "").replace("Right", "")
        if base not in centres:  # one region per base channel, shared by its two halves
            centres[base] = (rng.uniform(0.1, 0.7), rng.uniform(-0.9, 0.9), rng.uniform(0.2, 0.5))
        cu, cv, radius = centres[base]
        cu = -cu if name.endswith("Right") else cu if name.endswith("Left") else 0.0
        fall = np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * radius**2))
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        wobble = 1 + 0.3 * np.sin(3 * u + rng.uniform(0, 6)) * np.cos(2 * v)
        deltas[k] = 0.01 * fall[:, None] * wobble[:, None] * direction  # up to ~1 cm
    side_faces = []
    for j in range(side - 1):
        for i in range(side - 1):
            a = j * side + i
            if a + side + 1 < V:
                side_faces += [(a, a + 1, a + side + 1), (a, a + side + 1, a + side)]
    return Rig(neutral, deltas, tuple(ARKIT), np.array(side_faces), units="m")


def take_weights(rig: Rig, T: int, seed: int = 1) -> tuple[np.ndarray, str]:
    if LIVELINK.exists():
        anim = load_weights(LIVELINK)
        w = map_names(anim.names, rig.names).apply(anim.weights)
        reps = int(np.ceil(T / len(w)))
        return np.tile(w, (reps, 1))[:T], f"Live Link take {LIVELINK.name} (first {T} frames)"
    rng = np.random.default_rng(seed)
    w = np.where(rng.uniform(size=(T, rig.K)) < 0.2, rng.uniform(0, 1.05, size=(T, rig.K)), 0.0)
    return w, "random sparse weights (Live Link take not found)"


def cold_compile_seconds() -> float:
    """First solve_weights call (bounded: the QP kernel and the residual kernel) in a fresh
    interpreter with an empty numba cache: the compilation a new installation pays once."""
    code = (
        "import time, numpy as np\n"
        "from blendrig import Rig\n"
        "from blendrig.solve import solve_weights\n"
        "rig = Rig(np.zeros((4, 3)), np.random.default_rng(0).normal(size=(3, 4, 3)), ('a', 'b', 'c'), np.zeros((0, 3), int))\n"
        "t = time.perf_counter(); solve_weights(rig, np.ones((5, 4, 3))); print(time.perf_counter() - t)\n"
    )
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def bench_rig(label: str, rig: Rig, T: int, scipy_frames: int, noise: float, frames_dtype,
              rounds: int) -> dict:
    from scipy.optimize import lsq_linear

    w, source = take_weights(rig, T)
    rng = np.random.default_rng(2)
    frames = evaluate(rig, w, dtype=frames_dtype)
    frames += rng.normal(scale=noise, size=frames.shape).astype(frames_dtype)
    print(f"[{label}] V={rig.V} K={rig.K} T={T} frames {frames.dtype} ({frames.nbytes / 1e9:.2f} GB); {source}")

    t0 = time.perf_counter()
    res = solve_weights(rig, frames)  # builds and caches the normal equations (first use)
    first_s = time.perf_counter() - t0
    system = linear_system(rig, np.arange(rig.K))
    h, _ = system.project(frames)
    w0 = np.linalg.solve(system.G, h.T).T
    lo, hi = rig.limits[:, 0], rig.limits[:, 1]
    kernel = C.median_time(lambda: solve_box_qp(system.G, h, lo, hi, w0=w0), runs=5, warmup=1)
    project = C.median_time(lambda: system.project(frames), runs=3, warmup=0)

    # The two sides take turns, round by round, so both see the same machine load: each round
    # times our whole batch once and scipy on its share of the evenly spaced subset.
    idx = np.linspace(0, T - 1, scipy_frames).astype(int)
    D = np.ascontiguousarray(rig.deltas.reshape(rig.K, -1).T)
    b0 = rig.neutral.ravel()
    bs = [frames[t].reshape(-1).astype(np.float64) - b0 for t in idx]
    x_scipy = [None] * len(idx)
    ours_wall, ours_cpu, sp_wall, sp_cpu = [], [], [], []
    for part in np.array_split(np.arange(len(idx)), rounds):
        t0, c0 = time.perf_counter(), time.process_time()
        res = solve_weights(rig, frames)
        ours_wall.append(time.perf_counter() - t0)
        ours_cpu.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        for i in part:
            x_scipy[i] = lsq_linear(D, bs[i], bounds=(lo, hi), method="bvls").x
        sp_wall.append((time.perf_counter() - t0) / max(1, len(part)))
        sp_cpu.append((time.process_time() - c0) / max(1, len(part)))
    ours_wall, ours_cpu = np.array(ours_wall), np.array(ours_cpu)
    sp_wall, sp_cpu = np.array(sp_wall), np.array(sp_cpu)
    ours_obj = np.array([np.sum((D @ res.weights[t] - b) ** 2) for t, b in zip(idx, bs)])
    their_obj = np.array([np.sum((D @ x - b) ** 2) for x, b in zip(x_scipy, bs)])
    rel = (ours_obj - their_obj) / their_obj
    at_bounds = float(np.mean((res.weights <= lo) | (res.weights >= hi)))
    scipy_per_frame = float(np.mean(sp_wall))
    return {
        "rig": label, "V": rig.V, "K": rig.K, "T": T, "frames_dtype": str(frames.dtype),
        "weights_source": source, "noise": noise, "rounds": rounds,
        "ours_steady_s": float(np.median(ours_wall)), "ours_runs_s": ours_wall,
        "ours_per_frame_us": float(np.median(ours_wall)) / T * 1e6,
        "ours_cpu_s": float(np.median(ours_cpu)),
        "ours_first_call_s": first_s,
        "qp_kernel_s": kernel["median"], "qp_kernel_per_frame_us": kernel["median"] / T * 1e6,
        "projection_s": project["median"],
        "mean_active_set_iterations": float(res.iterations.mean()),
        "fraction_weights_at_bounds": at_bounds,
        "scipy_frames_timed": int(len(idx)), "scipy_per_frame_ms": scipy_per_frame * 1e3,
        "scipy_per_frame_ms_by_round": sp_wall * 1e3,
        "scipy_cpu_per_frame_ms": float(np.mean(sp_cpu)) * 1e3,
        "scipy_total_extrapolated_s": scipy_per_frame * T,
        "ratio": float(np.median(sp_wall * T / ours_wall)),
        "ratio_by_round": sp_wall * T / ours_wall,
        "ratio_kernel_only": scipy_per_frame * T / kernel["median"],
        "ratio_cpu_time": float(np.median(sp_cpu * T / ours_cpu)),
        "objective_rel_diff_max": float(np.max(np.abs(rel))),
        "objective_rel_diff_ours_minus_scipy_max": float(rel.max()),
        "mean_rmse": float(np.nanmean(res.rmse)), "units": rig.units,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--scipy-frames", type=int, default=200)
    ap.add_argument("--ict-scipy-frames", type=int, default=40, help="scipy is slow on 26,719 vertices")
    ap.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    ap.add_argument("--no-ict", action="store_true")
    args = ap.parse_args(argv)

    machine = C.machine_info()
    import numba

    machine["numba_threads"] = numba.get_num_threads()
    machine["blas_threads_env"] = os.environ.get("OPENBLAS_NUM_THREADS")
    machine["load_average_start"] = os.getloadavg()
    compile_cold = cold_compile_seconds()
    t0 = time.perf_counter()
    tiny = Rig(np.zeros((4, 3)), np.random.default_rng(0).normal(size=(3, 4, 3)), ("a", "b", "c"),
               np.zeros((0, 3), int))
    solve_weights(tiny, np.ones((5, 4, 3)))
    compile_cached = time.perf_counter() - t0
    print(f"numba first call: cold compile {compile_cold:.2f} s, from the on-disk cache {compile_cached:.3f} s "
          "(both excluded from the steady-state times)")

    rows = [bench_rig("arkit-size synthetic", arkit_sized_rig(), args.frames, args.scipy_frames,
                      noise=2e-4, frames_dtype=np.float64, rounds=args.rounds)]
    if not args.no_ict and ICT.exists():
        ict = load(ICT)
        # float32 frames keep 4,000 ICT frames at 1.3 GB; the solve converts per chunk
        rows.append(bench_rig("ICT-FaceKit", ict, args.frames, args.ict_scipy_frames,
                              noise=0.02, frames_dtype=np.float32, rounds=args.rounds))
    elif not args.no_ict:
        print(f"ICT rig not found at {ICT}; skipped")

    C.print_table(rows, [
        ("rig", "rig", "s"), ("V", "V", "d"), ("K", "K", "d"), ("T", "frames", "d"),
        ("ours_steady_s", "ours s", ".3f"), ("ours_per_frame_us", "ours us/frame", ".1f"),
        ("qp_kernel_per_frame_us", "QP us/frame", ".1f"),
        ("scipy_per_frame_ms", "bvls ms/frame", ".2f"), ("scipy_frames_timed", "bvls frames timed", "d"),
        ("scipy_total_extrapolated_s", "bvls s (extrap.)", ".1f"), ("ratio", "ratio", ".0f"),
        ("ratio_kernel_only", "ratio (QP only)", ".0f"), ("ratio_cpu_time", "ratio (CPU time)", ".0f"), ("objective_rel_diff_max", "max rel obj diff", ".1e"),
    ], title=f"\nbox-constrained solve vs scipy lsq_linear(method='bvls') per frame (goal: {GOAL:.0f}x)")
    for r in rows:
        verdict = "meets" if r["ratio"] >= GOAL else "misses"
        print(f"{r['rig']}: {r['ratio']:.0f}x faster in wall time ({verdict} the {GOAL:.0f}x goal), "
              f"{r['ratio_cpu_time']:.0f}x in CPU time; objectives agree to "
              f"{r['objective_rel_diff_max']:.1e} relative; ours - scipy <= {r['objective_rel_diff_ours_minus_scipy_max']:.1e}")
    path = C.write_json("solve", {
        "benchmark": "solve", "goal_ratio": GOAL, "machine": machine,
        "numba_compile_cold_s": compile_cold, "numba_first_call_cached_s": compile_cached,
        "scipy_timing": "lsq_linear(method='bvls') per frame on an evenly spaced subset, extrapolated linearly",
        "load_average_end": os.getloadavg(), "rows": rows,
    })
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
