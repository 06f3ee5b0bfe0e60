"""`blendrig batch solve` on Dask, and the chunked LR (issue 17).

1. Throughput: the same takes (the ICT rig, 26,719 vertices, on pieces of the Live Link take
   with noise; a planted rig when the shared data is missing) solved in this process one after
   the other (the baseline: what a loop over `blendrig solve` costs without process starts),
   then by ``run_batch`` on its LocalCluster of 1 and of 2 worker processes (each warmed up by
   two takes per worker first: the cluster's start is reported apart). Ratio 2 workers / 1
   worker printed, beside the same for the previous batch path run back to back (a task per
   take through `blendrig solve`'s own function, which reads the rig every take, on a
   LocalCluster with Dask's default worker environment).
   And the ceiling this machine puts on it: the same takes solved on one thread in one process
   alone, then in two processes at once (per-take seconds; 2 × alone / together). The
   configurations alternate for 3 rounds (the machine is shared); the best round of each counts.
2. Dask's overhead per take: tiny takes (one frame of a small rig) in this process against a
   1-worker batch; (batch − serial) / takes.
3. Chunked LR against in-memory ``fit_lr``: the largest difference of Θ, and the peak of new
   allocations (tracemalloc: numpy's buffers; a memory map's pages are the page cache's) while
   fitting a memory-mapped capture 4× the chunk size, against one chunk (float64 bytes).
4. A 1,000-take library from the measured per-take cost: on this machine, and on N such.

Writes bench-results/batch.json.
"""

from __future__ import annotations

import gc
import logging
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import _common as C  # noqa: E402

import blendrig  # noqa: E402


def _library(d: Path, n: int, frames: int):
    from blendrig.animation import map_to_rig
    from blendrig.evaluate import evaluate
    from blendrig.io.sequence import Sequence, save_sequence

    ict = C.SHARED / "ict-facekit" / "generic_neutral_mesh.obj"
    if ict.exists():
        rig = blendrig.load(ict, units="cm")
        W = map_to_rig(blendrig.load_weights(C.SHARED / "livelinkface" / "alex_rom_3.csv"), rig).weights
        source = "ICT rig, Live Link take"
    else:
        sys.path.insert(0, str(C.ROOT / "tests"))
        from conftest import make_grid_rig

        rig = make_grid_rig(nx=120, ny=100, K=50)
        W = np.random.default_rng(0).uniform(0, 1, (4000, rig.K))
        source = "planted grid rig (shared data missing)"
    blendrig.save(rig, d / "face.npz")
    rng = np.random.default_rng(1)
    rows = ["rig,frames,output"]
    for i in range(n):
        s = i * (len(W) - frames) // n
        F = evaluate(rig, W[s:s + frames], dtype=np.float32) + rng.normal(scale=0.01, size=(frames, rig.V, 3)).astype(np.float32)
        save_sequence(Sequence(F, times=np.arange(frames) / 60), d / f"t{i}.npz")
        rows.append(f"face.npz,t{i}.npz,out/t{i}.csv")
    (d / "out").mkdir(exist_ok=True)
    (d / "takes.csv").write_text("\n".join(rows) + "\n")
    return rig, source


def _serial(manifest: Path) -> tuple[float, float]:
    """(first take, the rest per take) in this process."""
    from blendrig.batch.jobs import prepare, run_take
    from blendrig.batch.manifest import read_manifest

    takes = prepare(read_manifest(manifest, "solve"))
    t0 = time.perf_counter()
    assert run_take(takes[0])["status"] == "done"
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for t in takes[1:]:
        assert run_take(t)["status"] == "done"
    return first, (time.perf_counter() - t0) / (len(takes) - 1)


def _warm_manifest(manifest: Path, n: int) -> Path:
    lines = manifest.read_text().splitlines()
    warm = manifest.with_name("warm.csv")
    warm.write_text("\n".join(lines[:1 + n]) + "\n")
    return warm


def _clean(d: Path) -> None:
    for p in d.iterdir():
        p.unlink()


class _Cluster:
    """A warm LocalCluster for timed batches: ``previous`` the old path (a task per take through
    the command's own function, Dask's default worker environment), else run_batch's own."""

    def __init__(self, manifest: Path, workers: int, previous: bool = False):
        import distributed

        from blendrig.batch.chunked import solve_take
        from blendrig.batch.jobs import prepare, run_take
        from blendrig.batch.manifest import read_manifest
        from blendrig.batch.runner import local_cluster

        self.workers, self.previous, self.manifest = workers, previous, manifest
        t0 = time.perf_counter()
        if previous:
            self.cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                    dashboard_address=None, silence_logs=logging.CRITICAL,
                                                    env={"NUMBA_NUM_THREADS": "1"})
            self.client = distributed.Client(self.cluster, set_as_default=False)
        else:
            import contextlib

            self.cluster = contextlib.ExitStack()  # closing it closes the client and the cluster
            self.client = self.cluster.enter_context(local_cluster(workers, 1))
        self.start_s = time.perf_counter() - t0
        # warm-up: each worker (pinned, so none starts cold in a timed run) imports blendrig,
        # compiles its kernels and, on the run_batch path, keeps the rig
        addrs = sorted(self.client.scheduler_info()["workers"])
        warm = prepare(read_manifest(_warm_manifest(manifest, 2 * workers), "solve"))
        outs = self.client.gather([self.client.submit(run_take if previous else solve_take, t, pure=False,
                                                      workers=[addrs[i % len(addrs)]], allow_other_workers=False)
                                   for i, t in enumerate(warm)])
        assert all(o["status"] == "done" for o in outs), outs
        _clean(manifest.parent / "out")
        self.runs: list = []

    def timed(self, state: Path) -> None:
        from collections import Counter

        from blendrig.batch.jobs import prepare, run_take
        from blendrig.batch.manifest import read_manifest
        from blendrig.batch.runner import run_batch

        t0 = time.perf_counter()
        if self.previous:
            futs = [self.client.submit(run_take, t, pure=False) for t in prepare(read_manifest(self.manifest, "solve"))]
            outs = self.client.gather(futs)
            assert all(o["status"] == "done" for o in outs), outs
            per_worker = sorted(Counter(o["worker"] for o in outs).values())
        else:
            res = run_batch(self.manifest, "solve", client=self.client, state=state)
            assert not res.failed, res.failed
            per_worker = sorted(Counter(r["worker"] for r in res.rows).values())
        self.runs.append((time.perf_counter() - t0, per_worker))
        _clean(self.manifest.parent / "out")

    def close(self) -> None:
        if self.previous:
            self.client.close()
        self.cluster.close()

    def summary(self) -> dict:
        n = len(self.manifest.read_text().splitlines()) - 1
        secs = [r[0] for r in self.runs]
        best = min(range(len(secs)), key=secs.__getitem__)
        return {"workers": self.workers, "path": "previous" if self.previous else "run_batch",
                "cluster_start_s": self.start_s, "takes": n, "rounds_s": secs, "seconds": secs[best],
                "per_take_s": secs[best] / n, "median_per_take_s": float(np.median(secs)) / n,
                "takes_per_worker": self.runs[best][1]}


def _batch(manifest: Path, workers: int, state: Path, previous: bool = False) -> dict:
    """One timed batch on a fresh warm LocalCluster (see :class:`_Cluster`)."""
    c = _Cluster(manifest, workers, previous)
    try:
        c.timed(state)
    finally:
        c.close()
    return c.summary()


def _probe(manifest: str, indices: list, barrier, queue) -> None:
    """Solve takes on one thread in this (spawned) process; the per-take seconds go on ``queue``."""
    from blendrig.batch.chunked import solve_take
    from blendrig.batch.jobs import prepare
    from blendrig.batch.manifest import read_manifest
    from blendrig.threads import serial

    takes = prepare(read_manifest(manifest, "solve"))
    with serial():
        assert solve_take(takes[indices[0]])["status"] == "done"  # imports, kernels, the rig
        barrier.wait()
        t0 = time.perf_counter()
        for i in indices[1:]:
            assert solve_take(takes[i])["status"] == "done"
    queue.put((time.perf_counter() - t0) / (len(indices) - 1))


def _processes(manifest: Path, n: int) -> list:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=_probe, args=(str(manifest), list(range(5 * k, 5 * k + 5)), barrier, queue))
             for k in range(n)]
    for p in procs:
        p.start()
    per = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    _clean(manifest.parent / "out")
    return per


def throughput(n: int = 16, frames: int = 120, rounds: int = 3) -> dict:
    """The timed configurations alternate for ``rounds`` rounds, each on its own warm cluster;
    the best round of each is reported (the machine is shared: the best is the least disturbed)."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rig, source = _library(d, n, frames)
        first, per = _serial(d / "takes.csv")
        _clean(d / "out")
        alone, pair = [], []
        for _ in range(rounds):  # the machine's ceiling: one-thread solves alone and two at once
            alone += _processes(d / "takes.csv", 1)
            pair.append(float(np.mean(_processes(d / "takes.csv", 2))))
        ceil = {"alone_per_take_s": min(alone), "two_at_once_per_take_s": min(pair),
                "alone_rounds": alone, "two_at_once_rounds": pair, "ratio": 2 * min(alone) / min(pair)}
        clusters = {(prev, w): _Cluster(d / "takes.csv", w, prev) for prev in (True, False) for w in (1, 2)}
        try:
            for r in range(rounds):
                for (prev, w), c in clusters.items():
                    c.timed(d / f"s{w}{prev}{r}")
        finally:
            for c in clusters.values():
                c.close()
        runs = {k: c.summary() for k, c in clusters.items()}
    one, two = runs[(False, 1)], runs[(False, 2)]
    p1, p2 = runs[(True, 1)], runs[(True, 2)]
    return {"source": source, "V": rig.V, "K": rig.K, "takes": n, "frames_per_take": frames, "rounds": rounds,
            "serial_first_take_s": first, "serial_per_take_s": per, "one_worker": one, "two_workers": two,
            "scaling_2_over_1": one["seconds"] / two["seconds"], "previous_one_worker": p1,
            "previous_two_workers": p2, "previous_scaling_2_over_1": p1["seconds"] / p2["seconds"],
            "ceiling": ceil}


def overhead(n: int = 40) -> dict:
    sys.path.insert(0, str(C.ROOT / "tests"))
    from conftest import make_grid_rig

    from blendrig.io.sequence import Sequence, save_sequence

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rig = make_grid_rig(K=4)
        blendrig.save(rig, d / "face.npz")
        rows = ["rig,frames,output"]
        for i in range(n):
            save_sequence(Sequence(rig.neutral[None] + 0.01 * i), d / f"t{i}.npz")
            rows.append(f"face.npz,t{i}.npz,out/t{i}.csv")
        (d / "out").mkdir()
        (d / "takes.csv").write_text("\n".join(rows) + "\n")
        _, per = _serial(d / "takes.csv")
        _clean(d / "out")
        one = _batch(d / "takes.csv", 1, d / "s")
    return {"takes": n, "serial_per_take_s": per, "batch_per_take_s": one["per_take_s"],
            "overhead_per_take_s": one["per_take_s"] - per, "cluster_start_s": one["cluster_start_s"]}


def chunked_lr(V: int = 6000, K: int = 20, chunk: int = 400) -> dict:
    sys.path.insert(0, str(C.ROOT / "tests"))
    from conftest import make_grid_rig

    from blendrig.batch.lr import fit_lr_chunked
    from blendrig.evaluate import evaluate
    from blendrig.personalize import fit_lr

    rig = make_grid_rig(nx=100, ny=V // 100, K=K, seed=2)
    T = 4 * chunk
    rng = np.random.default_rng(0)
    W = rng.uniform(0, 1, (T, K))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cap.npy"
        out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(T, rig.V, 3))
        for s in range(0, T, chunk):
            out[s:s + chunk] = evaluate(rig, W[s:s + chunk]) + rng.normal(scale=1e-3, size=(min(chunk, T - s), rig.V, 3))
        out.flush()
        del out
        fit_lr_chunked(rig, path, W[:], ridge=1.0, chunk_frames=chunk)  # warm-up (numba, pools)
        gc.collect()
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        t0 = time.perf_counter()
        got = fit_lr_chunked(rig, path, W, ridge="auto", chunk_frames=chunk)
        chunked_s = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
        frames = np.load(path)  # in memory: the baseline holds the whole capture
        gc.collect()
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        t0 = time.perf_counter()
        ref = fit_lr(rig, frames, W, ridge="auto")
        memory_s = time.perf_counter() - t0
        peak_mem = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
    chunk_bytes = chunk * rig.V * 3 * 8
    sums = 5 * (K + 1) * 3 * rig.V * 8  # the per-block normal sums themselves
    return {"V": rig.V, "K": K, "T": T, "chunk_frames": chunk, "chunk_bytes_float64": chunk_bytes,
            "capture_bytes_float32": frames.nbytes, "max_abs_theta_diff": float(np.abs(got.theta - ref.theta).max()),
            "same_ridge": got.ridge == ref.ridge, "chunked_s": chunked_s, "in_memory_s": memory_s,
            "peak_growth_chunked_bytes": peak, "peak_growth_over_chunk": peak / chunk_bytes,
            "normal_sums_bytes": sums, "peak_growth_in_memory_fit_bytes": peak_mem,
            "capture_over_chunk": T / chunk}


def main() -> None:
    import os

    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    load_before = os.getloadavg()
    print(f"load average before: {load_before[0]:.2f} (1 min), {load_before[1]:.2f} (5 min)")
    lr = chunked_lr()
    print(f"chunked LR: max |dTheta| {lr['max_abs_theta_diff']:.2e} (goal 1e-10), same ridge {lr['same_ridge']}; "
          f"peak growth {lr['peak_growth_chunked_bytes'] / 2**20:.1f} MiB = {lr['peak_growth_over_chunk']:.2f}x one "
          f"chunk ({lr['chunk_bytes_float64'] / 2**20:.1f} MiB; goal < 1.5x) for a capture {lr['capture_over_chunk']:.0f}x "
          f"the chunk; {lr['chunked_s']:.2f} s chunked vs {lr['in_memory_s']:.2f} s in memory")
    ov = overhead()
    print(f"Dask overhead per take: {1e3 * ov['overhead_per_take_s']:.1f} ms (tiny takes: "
          f"{1e3 * ov['serial_per_take_s']:.1f} ms in process, {1e3 * ov['batch_per_take_s']:.1f} ms on 1 worker); "
          f"cluster start {ov['cluster_start_s']:.1f} s")
    tp = throughput()
    one, two, ce = tp["one_worker"], tp["two_workers"], tp["ceiling"]
    p1, p2 = tp["previous_one_worker"], tp["previous_two_workers"]
    print(f"throughput ({tp['source']}, {tp['takes']} takes x {tp['frames_per_take']} frames): in process "
          f"{tp['serial_per_take_s']:.2f} s/take (first take {tp['serial_first_take_s']:.2f} s); run_batch: 1 worker "
          f"{one['per_take_s']:.2f} s/take, 2 workers {two['per_take_s']:.2f} s/take; scaling 2/1 = "
          f"{tp['scaling_2_over_1']:.2f}x (goal >= 1.7x); takes per worker {two['takes_per_worker']}; best of "
          f"{tp['rounds']} alternating rounds (medians {one['median_per_take_s']:.2f}, {two['median_per_take_s']:.2f} "
          f"s/take: {one['median_per_take_s'] / two['median_per_take_s']:.2f}x)")
    print(f"  previous path, same run: 1 worker {p1['per_take_s']:.2f} s/take, 2 workers {p2['per_take_s']:.2f} "
          f"s/take (medians {p1['median_per_take_s']:.2f}, {p2['median_per_take_s']:.2f}); scaling "
          f"{tp['previous_scaling_2_over_1']:.2f}x; run_batch vs previous at 2 workers: "
          f"{p2['seconds'] / two['seconds']:.2f}x faster")
    print(f"  this machine's ceiling: one-thread solves {ce['alone_per_take_s']:.2f} s/take alone, "
          f"{ce['two_at_once_per_take_s']:.2f} s/take two at once: "
          f"{ce['ratio']:.2f}x for two processes")
    per2 = two["per_take_s"]
    lib = {"takes": 1000, "this_machine_s": 1000 * per2, "per_take_s_two_workers": per2,
           "cluster_of_N_s": {str(N): 1000 * per2 / N for N in (1, 4, 16, 64)},
           "assumes": "N such 2-core machines, 2 workers each, takes shared evenly, the per-take cost measured here"}
    print(f"1,000 takes of {tp['frames_per_take']} frames: {lib['this_machine_s'] / 60:.1f} min here (2 workers); "
          + ", ".join(f"N={N}: {s / 60:.1f} min" for N, s in lib["cluster_of_N_s"].items())
          + f" (+ {one['cluster_start_s']:.1f} s cluster start)")
    out = C.write_json("batch", {"machine": C.machine_info(), "started": started,
                                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "chunked_lr": lr,
                                 "overhead": ov, "throughput": tp, "library_1000": lib,
                                 "load_average_before": load_before, "load_average_after": os.getloadavg()})
    print(f"load average after: {os.getloadavg()[0]:.2f} (1 min)")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
