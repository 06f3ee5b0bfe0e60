"""Benchmark of blendrig.evaluate against the machine's limits and a naive per-target loop.

Rigs: (a) ICT-FaceKit (26,719 vertices, 57 targets; skipped when ../shared/data is absent) and
(b) a synthetic rig of 946 localized targets x 10,000 vertices (the Gollum size of paper 001).

For each rig and dtype (float64, float32):

* batch: 4,500 frames into a reused ``out``; its limit is
  max(arithmetic 2*T*(K+1)*3V / gemm rate, writing the output once T*3V*itemsize / write GB/s),
  both measured in the same repetition (a gemm of a similar shape; a fill of the output buffer
  with all cores); goal: within 1.5x.
* single frame, cold caches (a buffer twice the last-level cache is touched before each run);
  its limit is reading the dense basis (K+1)*3V*itemsize once (timed: a cold all-core sum of
  the basis itself, in the same repetition); goal: within 2x. The ratios reported are medians
  of the per-repetition ratios.
* the naive loop ``for k: out += w_k * d_k`` (timed on a slice of the batch and scaled
  linearly, since it is linear in T), and the ratio of its time to ours.

Usage: ``python benchmarks/bench_evaluate.py [--quick]`` (``make bench`` runs it); prints a
table and writes bench-results/evaluate.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

from blendrig import Rig, evaluate, load  # noqa: E402
from blendrig.evaluate import Evaluator, basis  # noqa: E402

T_BATCH = 4500
BATCH_GOAL, SINGLE_GOAL = 1.5, 2.0


def synthetic_rig(K: int = 946, V: int = 10_000, seed: int = 0) -> Rig:
    """A Gollum-sized rig: a bumpy sphere whose targets each move a smooth random patch
    (5-40% of the vertices, exact zeros elsewhere, like sculpted targets)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(V, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    centres = rng.normal(size=(K, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    share = rng.uniform(0.05, 0.40, size=K)
    radius = np.sqrt(4 * share)  # a spherical cap of chord radius r covers r^2/4 of the sphere
    deltas = np.zeros((K, V, 3))
    for k in range(K):
        dist = np.linalg.norm(p - centres[k], axis=1)
        fall = np.clip(1 - dist / radius[k], 0, None) ** 2
        deltas[k] = fall[:, None] * rng.normal(scale=0.05, size=3)
    faces = np.zeros((0, 3), np.int64)
    return Rig(p, deltas, tuple(f"s{k}" for k in range(K)), faces)


def naive(rig: Rig, W: np.ndarray, dtype) -> np.ndarray:
    """The loop people write first: start from the neutral, add w_k * d_k target by target."""
    D = rig.deltas.astype(dtype, copy=False)
    out = np.empty((W.shape[0], rig.V, 3), dtype)
    out[:] = rig.neutral.astype(dtype)
    for k in range(rig.K):
        out += W[:, k, None, None].astype(dtype) * D[k]
    return out


def bench_rig(name: str, rig: Rig, flush, quick: bool) -> list[dict]:
    """Time batch and single-frame evaluation of ``rig``; every repetition measures its own
    limits right beside it (a gemm of a similar shape, writing the output buffer, reading the
    basis cold), so the ratios hold even on a machine shared with other jobs."""
    rows = []
    rng = np.random.default_rng(1)
    W = rng.uniform(0, 1, size=(T_BATCH, rig.K))
    K1, V3 = 1 + rig.K, 3 * rig.V
    flops = 2.0 * T_BATCH * K1 * V3
    reps = 2 if quick else 3
    for dtype in (np.float64, np.float32):
        dt = np.dtype(dtype)
        ev = rig.cache.setdefault(("evaluator", dt.str), Evaluator(rig, dt))
        B = basis(rig, dt)
        # ---- batch into a reused (already touched) output, limits measured in the same rep
        out = np.zeros((T_BATCH, rig.V, 3), dt)
        evaluate(rig, W, out=out)
        gemm = C.GemmProbe(dt)
        b_t, b_lim, b_ar, b_wr = [], [], [], []
        for _ in range(reps):
            arith = flops / (gemm.rate() * 1e9)
            write = C.time_write(out)
            t0 = time.perf_counter()
            evaluate(rig, W, out=out)
            b_t.append(time.perf_counter() - t0)
            b_ar.append(arith), b_wr.append(write), b_lim.append(max(arith, write))
        fresh = C.median_time(lambda: evaluate(rig, W, dtype=dt), runs=1, warmup=0)
        # ---- the naive loop on a slice, scaled to the batch (it is linear in T)
        Tn = max(10, int(T_BATCH * min(1.0, 2e8 / (rig.K * T_BATCH * V3))))
        ref = naive(rig, W[:Tn], dt)
        np.testing.assert_allclose(out[:Tn], ref, rtol=0, atol=1e-3 if dt == np.float32 else 1e-9)
        del ref
        naive_b = C.median_time(lambda: naive(rig, W[:Tn], dt), runs=1 if quick else 3, warmup=0)["median"] * T_BATCH / Tn
        del out
        # ---- single frames with cold caches against a cold read of the basis
        w = W[17]
        o1 = np.empty((rig.V, 3), dt)
        dense_ev = Evaluator(rig, dt, sparse=False)
        evaluate(rig, w, out=o1), dense_ev(w, out=o1)
        s_t, s_d, s_lim = [], [], []
        for _ in range(4 * reps):
            s_lim.append(C.time_read(B, before=flush))
            flush()
            t0 = time.perf_counter()
            evaluate(rig, w, out=o1)
            s_t.append(time.perf_counter() - t0)
            flush()
            t0 = time.perf_counter()
            dense_ev(w, out=o1)
            s_d.append(time.perf_counter() - t0)
        warm = C.median_time(lambda: evaluate(rig, w, out=o1), runs=3 * reps)
        naive_s = C.median_time(lambda: naive(rig, w[None], dt), runs=reps, before=flush)["median"]
        med = lambda v: float(np.median(v))  # noqa: E731
        ratio_b = med(np.divide(b_t, b_lim))
        ratio_s = med(np.divide(s_t, s_lim))
        loadavg = os.getloadavg()[0]
        rows.append({
            "rig": name, "dtype": dt.name, "load_average_1min": loadavg, "V": rig.V, "K": rig.K, "sparse_terms": int(ev.sparse_terms.size),
            "batch_s": med(b_t), "batch_min_s": min(b_t), "batch_runs_s": b_t, "batch_fresh_out_s": fresh["median"],
            "batch_arith_s": med(b_ar), "batch_write_s": med(b_wr), "batch_limit_s": med(b_lim),
            "batch_vs_limit": ratio_b, "batch_vs_limit_best": min(b_t) / min(b_lim), "batch_gflops": flops / med(b_t) / 1e9,
            "gemm_gflops": flops / med(b_ar) / 1e9, "write_gbs": T_BATCH * V3 * dt.itemsize / med(b_wr) / 1e9,
            "naive_batch_s": naive_b, "naive_batch_frames_timed": Tn, "naive_over_ours_batch": naive_b / med(b_t),
            "single_ms": med(s_t) * 1e3, "single_min_ms": min(s_t) * 1e3, "single_dense_ms": med(s_d) * 1e3,
            "single_warm_ms": warm["median"] * 1e3, "single_limit_ms": med(s_lim) * 1e3,
            "read_gbs": B.nbytes / med(s_lim) / 1e9, "single_vs_limit": ratio_s,
            "single_vs_limit_best": min(s_t) / min(s_lim),
            "single_dense_vs_limit": med(np.divide(s_d, s_lim)),
            "basis_mb": B.nbytes / 1e6, "naive_single_ms": naive_s * 1e3,
            "naive_over_ours_single": naive_s / med(s_t),
        })
        print(f"  {name} {dt.name}: batch {med(b_t):.3f} s (limit {med(b_lim):.3f}, x{ratio_b:.2f}), "
              f"single {med(s_t) * 1e3:.2f} ms (limit {med(s_lim) * 1e3:.2f}, x{ratio_s:.2f}); "
              f"load average {loadavg:.1f}", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer runs (a smoke test, noisier numbers)")
    ap.add_argument("--skip-synthetic", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    machine = C.machine_info()
    machine["bandwidth_gbs"] = C.bandwidth()
    machine["gemm_gflops"] = {np.dtype(d).name: C.gemm_rate(d) for d in (np.float64, np.float32)}
    print(f"machine: {machine['cpu']}, {machine['cores']} cores, BLAS {machine['blas']}, env {machine['env']}")
    print("  bandwidth GB/s " + ", ".join(f"{k} {v:.1f}" for k, v in machine["bandwidth_gbs"].items())
          + "; gemm GFLOP/s " + ", ".join(f"{k} {v:.0f}" for k, v in machine["gemm_gflops"].items()))
    flush = C.CacheFlusher()
    rows = []
    ict = C.SHARED / "ict-facekit" / "generic_neutral_mesh.obj"
    if ict.exists():
        rows += bench_rig("ICT", load(ict), flush, args.quick)
    else:
        print(f"  ICT rig skipped: {ict} not found")
    if not args.skip_synthetic:
        rows += bench_rig("synthetic-946", synthetic_rig(), flush, args.quick)
    for r in rows:
        r["batch_goal_met"] = bool(r["batch_vs_limit"] <= BATCH_GOAL)
        r["single_goal_met"] = bool(r["single_vs_limit"] <= SINGLE_GOAL)
    C.print_table(rows, [
        ("rig", "rig", "s"), ("dtype", "dtype", "s"), ("K", "K", "d"), ("V", "V", "d"),
        ("batch_s", "batch s", ".3f"), ("batch_limit_s", "limit s", ".3f"), ("batch_vs_limit", "x limit", ".2f"),
        ("batch_vs_limit_best", "best x", ".2f"), ("batch_gflops", "GFLOP/s", ".0f"), ("naive_over_ours_batch", "naive/ours", ".1f"),
        ("single_ms", "1 frame ms", ".2f"), ("single_limit_ms", "limit ms", ".2f"), ("single_vs_limit", "x limit", ".2f"),
        ("single_vs_limit_best", "best x", ".2f"), ("single_dense_vs_limit", "dense x", ".2f"),
        ("single_warm_ms", "warm ms", ".2f"), ("naive_over_ours_single", "naive/ours", ".1f"),
        ("load_average_1min", "load", ".1f"),
    ], title=f"\nevaluate: {T_BATCH}-frame batch (reused out) and one cold frame; goals batch <= {BATCH_GOAL}x, "
              f"single <= {SINGLE_GOAL}x (x limit: median of per-run ratios; best x: fastest run / fastest limit)")
    path = C.write_json("evaluate", {"benchmark": "evaluate", "T": T_BATCH, "goals": {"batch": BATCH_GOAL, "single": SINGLE_GOAL},
                                     "machine": machine, "results": rows, "seconds": time.perf_counter() - t0})
    print(f"\nwrote {path.relative_to(C.ROOT)} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
