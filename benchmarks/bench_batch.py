"""`blendrig batch solve` on Dask, and the chunked LR (issue 17).

1. Throughput: the same takes (the ICT rig, 26,719 vertices, on pieces of the Live Link take
   with noise; a planted rig when the shared data is missing) solved in this process one after
   the other (the baseline: what a loop over `blendrig solve` costs without process starts),
   then by ``run_batch`` on a LocalCluster of 1 and of 2 worker processes (each warmed up by one
   take first: the cluster's start is reported apart). Ratio 2 workers / 1 worker printed.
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


def _batch(manifest: Path, workers: int, state: Path) -> dict:
    import distributed

    from blendrig.batch.runner import run_batch

    t0 = time.perf_counter()
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.CRITICAL,
                                       env={"NUMBA_NUM_THREADS": "1"})
    client = distributed.Client(cluster, set_as_default=False)
    start = time.perf_counter() - t0
    try:
        # warm-up: every worker imports blendrig and compiles its kernels on one take
        warm = run_batch(manifest, "solve", client=client, state=state / "warm")
        for p in warm.done:
            Path(p).unlink()
        t0 = time.perf_counter()
        res = run_batch(manifest, "solve", client=client, state=state / "timed")
        seconds = time.perf_counter() - t0
    finally:
        client.close()
        cluster.close()
    assert not res.failed, res.failed
    return {"workers": workers, "cluster_start_s": start, "seconds": seconds,
            "takes": len(res.done), "per_take_s": seconds / len(res.done)}


def throughput(n: int = 16, frames: int = 120) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rig, source = _library(d, n, frames)
        first, per = _serial(d / "takes.csv")
        for p in (d / "out").iterdir():
            p.unlink()
        one = _batch(d / "takes.csv", 1, d / "s1")
        for p in (d / "out").iterdir():
            p.unlink()
        two = _batch(d / "takes.csv", 2, d / "s2")
    return {"source": source, "V": rig.V, "K": rig.K, "takes": n, "frames_per_take": frames,
            "serial_first_take_s": first, "serial_per_take_s": per, "one_worker": one, "two_workers": two,
            "scaling_2_over_1": one["seconds"] / two["seconds"]}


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
        for p in (d / "out").iterdir():
            p.unlink()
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
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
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
    one, two = tp["one_worker"], tp["two_workers"]
    print(f"throughput ({tp['source']}, {tp['takes']} takes x {tp['frames_per_take']} frames): serial "
          f"{tp['serial_per_take_s']:.2f} s/take, 1 worker {one['per_take_s']:.2f} s/take, 2 workers "
          f"{two['per_take_s']:.2f} s/take; scaling 2/1 = {tp['scaling_2_over_1']:.2f}x (goal >= 1.7x)")
    per1 = one["per_take_s"]
    lib = {"takes": 1000, "this_machine_s": 1000 * two["per_take_s"],
           "per_machine_s_per_take_one_worker": per1,
           "cluster_of_N_s": {str(N): 1000 * per1 / (2 * N * min(1.0, tp["scaling_2_over_1"] / 2)) for N in (1, 4, 16, 64)}}
    print(f"1,000 takes of {tp['frames_per_take']} frames: {lib['this_machine_s'] / 60:.1f} min here (2 workers); "
          + ", ".join(f"N={N}: {s / 60:.1f} min" for N, s in lib["cluster_of_N_s"].items()))
    out = C.write_json("batch", {"machine": C.machine_info(), "started": started,
                                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "chunked_lr": lr,
                                 "overhead": ov, "throughput": tp, "library_1000": lib})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
