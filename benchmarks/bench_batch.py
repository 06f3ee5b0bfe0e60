"""`blendrig batch solve` on Dask, and the chunked LR (issue 17).

1. Throughput, for two sizes of take cut from the Live Link take (with noise) on the ICT rig
   (26,719 vertices; a planted rig when the shared data is missing): 16 takes of 120 frames,
   and takes large enough that a take's fixed costs (reading, writing, Dask's task) are small
   beside its frames: 6 takes of 480 frames (takes as uncompressed .npz, distinct frames of the
   take for every take). Each size is solved by ``run_batch`` on a
   LocalCluster of 1 and of 2 worker processes, every timed batch on a cluster of its own
   started for it and warmed up first (imports, kernels, the kept rig: one short take per
   worker, pinned) with no other cluster alive: an idle warm cluster still takes CPU (its
   nannies' memory monitors, heartbeats), which a timed batch beside it would pay. Six short
   takes also run in this process one after the other (what a loop over `blendrig solve` costs
   without process starts). Ratio 1 worker / 2 workers printed beside this machine's ceiling
   in the same run: the same takes solved on one thread in one process alone, then in two
   processes at once (per-take seconds; 2 × alone / together). The configurations alternate
   for 2 rounds (the machine is shared); the best round of each counts, medians beside.
   During each timed batch the CPU of the client's process (client, scheduler, nannies) and of
   the workers is recorded, per second of batch.
2. Dask's cost beside the takes: the CPU an idle 2-worker cluster takes per second, with the
   batch's settings and with Dask's 100 ms memory monitor (the previous setting), back to back;
   and the long takes on 2 workers with the previous setting too (old vs new, same rounds).
3. Dask's overhead per take: tiny takes (one frame of a small rig) in this process against a
   1-worker batch; (batch − serial) / takes.
4. Chunked LR against in-memory ``fit_lr``: the largest difference of Θ, and the peak of new
   allocations (tracemalloc: numpy's buffers; a memory map's pages are the page cache's) while
   fitting a memory-mapped capture 4× the chunk size, against one chunk (float64 bytes).
5. A 1,000-take library from the measured per-take cost: on this machine, and on N such.

Writes bench-results/batch.json.
"""

from __future__ import annotations

import gc
import os
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import _common as C  # noqa: E402

import blendrig  # noqa: E402
import blendrig.cli  # noqa: E402,F401  (registers the command line's grammar the batch reads takes with)

#: take sets: name -> (takes, frames per take)
SETS = {"short": (16, 120), "long": (6, 480)}
ROUNDS = 2
#: the batch's memory-monitor interval before this benchmark's change (Dask's default)
PREVIOUS = {"distributed.worker.memory.monitor-interval": "100ms"}


def _library(d: Path, sets: dict) -> tuple:
    """The rig and one manifest per take set (``d / f"{name}.csv"``), cut from one take."""
    from blendrig.animation import map_to_rig
    from blendrig.evaluate import evaluate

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
    (d / "out").mkdir(exist_ok=True)
    for name, (n, frames) in sets.items():
        if frames > len(W):
            raise SystemExit(f"{name}: takes of {frames} frames; the take has {len(W)}")
        rows = ["rig,frames,output"]
        for i in range(n):
            s = i * (len(W) - frames) // max(1, n - 1)  # spread over the take (distinct frames)
            F = evaluate(rig, W[s:s + frames], dtype=np.float32)
            F += rng.normal(scale=0.01, size=F.shape).astype(np.float32)
            # uncompressed (a take as np.savez writes it, memory-mappable): zlib on noisy float32
            # frames made building the library 3 of the benchmark's 10 minutes
            np.savez(d / f"{name}{i}.npz", frames=F, times=np.arange(frames) / 60)
            rows.append(f"face.npz,{name}{i}.npz,out/{name}{i}.csv")
        (d / f"{name}.csv").write_text("\n".join(rows) + "\n")
    return rig, source


def _serial(manifest: Path, n: int | None = None) -> tuple[float, float]:
    """(first take, the rest per take) in this process (the first ``n`` takes)."""
    from blendrig.batch.jobs import prepare, run_take
    from blendrig.batch.manifest import read_manifest

    takes = prepare(read_manifest(manifest, "solve"))[:n]
    t0 = time.perf_counter()
    assert run_take(takes[0])["status"] == "done"
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for t in takes[1:]:
        assert run_take(t)["status"] == "done"
    return first, (time.perf_counter() - t0) / (len(takes) - 1)


def _clean(d: Path) -> None:
    for p in d.iterdir():
        p.unlink()


def _cpu(pid: int) -> float:
    import psutil

    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


def _timed_batch(manifest: Path, warm: Path, workers: int, state: Path, config: dict | None = None) -> dict:
    """One timed ``run_batch`` of ``manifest`` on a LocalCluster started for it (see the module
    docstring); ``warm``: a manifest whose first takes warm the workers up."""
    from collections import Counter

    from blendrig.batch.chunked import solve_take
    from blendrig.batch.jobs import prepare
    from blendrig.batch.manifest import read_manifest
    from blendrig.batch.runner import local_cluster, run_batch

    t0 = time.perf_counter()
    with local_cluster(workers, 1, config=config) as client:
        start = time.perf_counter() - t0
        addrs = sorted(client.scheduler_info()["workers"])
        takes = prepare(read_manifest(warm, "solve"))[:workers]
        outs = client.gather([client.submit(solve_take, t, pure=False, workers=[a], allow_other_workers=False)
                              for t, a in zip(takes, addrs)])
        assert all(o["status"] == "done" for o in outs), outs
        _clean(manifest.parent / "out")
        pids = list(client.run(os.getpid).values())
        me, them = _cpu(os.getpid()), [_cpu(p) for p in pids]
        t0 = time.perf_counter()
        res = run_batch(manifest, "solve", client=client, state=state)
        wall = time.perf_counter() - t0
        me, them = _cpu(os.getpid()) - me, [_cpu(p) - c for p, c in zip(pids, them)]
    assert not res.failed, res.failed
    _clean(manifest.parent / "out")
    return {"seconds": wall, "cluster_start_s": start, "client_cpu_ms_per_s": 1e3 * me / wall,
            "worker_cpu_ms_per_s": [1e3 * c / wall for c in them],
            "takes_per_worker": sorted(Counter(r["worker"] for r in res.rows).values())}


def _probe(warm: str, manifest: str, indices: list, barrier, queue) -> None:
    """Solve takes on one thread in this (spawned) process; the per-take seconds go on
    ``queue``. The first take of ``warm`` first, untimed (imports, kernels, the rig)."""
    from blendrig.batch.chunked import solve_take
    from blendrig.batch.jobs import prepare
    from blendrig.batch.manifest import read_manifest
    from blendrig.threads import serial

    takes = prepare(read_manifest(manifest, "solve"))
    with serial():
        assert solve_take(prepare(read_manifest(warm, "solve"))[0])["status"] == "done"
        barrier.wait()
        t0 = time.perf_counter()
        for i in indices:
            assert solve_take(takes[i])["status"] == "done"
    queue.put((time.perf_counter() - t0) / len(indices))


def _processes(warm: Path, manifest: Path, n: int, per: int) -> list:
    """Per-take seconds of ``n`` one-thread processes solving ``per`` takes each at once."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=_probe, args=(str(warm), str(manifest), list(range(per * k, per * k + per)),
                                              barrier, queue)) for k in range(n)]
    for p in procs:
        p.start()
    out = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    _clean(manifest.parent / "out")
    return out


def _summary(runs: list, takes: int) -> dict:
    secs = [r["seconds"] for r in runs]
    best = min(range(len(secs)), key=secs.__getitem__)
    return {"takes": takes, "rounds_s": secs, "seconds": secs[best], "per_take_s": secs[best] / takes,
            "median_per_take_s": float(np.median(secs)) / takes, "runs": runs}


def throughput(rounds: int = ROUNDS) -> dict:
    """Every configuration of every take set, alternating for ``rounds`` rounds (the order of
    1 and 2 workers flips each round); the best round of each is reported (the machine is
    shared: the best is the least disturbed) with the medians beside."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        rig, source = _library(d, SETS)
        build_s = time.perf_counter() - t0
        warm = d / "short.csv"
        first, per = _serial(warm, 6)
        _clean(d / "out")
        runs: dict = {}
        for r in range(rounds):
            for name, (n, frames) in SETS.items():
                m = d / f"{name}.csv"
                k = min(4, n // 2, 2 if frames > 200 else 4)  # timed takes per probe process
                runs.setdefault((name, "alone"), []).append(_processes(warm, m, 1, k)[0])
                runs.setdefault((name, "pair"), []).append(float(np.mean(_processes(warm, m, 2, k))))
                configs = [(1, None), (2, None)] + ([(2, PREVIOUS)] if name == "long" else [])
                for w, cfg in (configs if r % 2 == 0 else configs[::-1]):
                    key = (name, w, "previous" if cfg else "batch")
                    runs.setdefault(key, []).append(_timed_batch(m, warm, w, d / f"s{name}{w}{r}{bool(cfg)}", cfg))
    out = {"source": source, "V": rig.V, "K": rig.K, "rounds": rounds, "library_build_s": build_s,
           "serial_first_take_s": first, "serial_per_take_s": per}
    for name, (n, frames) in SETS.items():
        one, two = _summary(runs[(name, 1, "batch")], n), _summary(runs[(name, 2, "batch")], n)
        alone, pair = runs[(name, "alone")], runs[(name, "pair")]
        entry = {"takes": n, "frames_per_take": frames, "one_worker": one, "two_workers": two,
                 "scaling_2_over_1": one["seconds"] / two["seconds"],
                 "median_scaling_2_over_1": one["median_per_take_s"] / two["median_per_take_s"],
                 "ceiling": {"alone_per_take_s": min(alone), "two_at_once_per_take_s": min(pair),
                             "alone_rounds": alone, "two_at_once_rounds": pair,
                             "ratio": 2 * min(alone) / min(pair)}}
        if (name, 2, "previous") in runs:
            prev = _summary(runs[(name, 2, "previous")], n)
            entry["two_workers_previous_settings"] = {**prev, "settings": PREVIOUS}
        out[name] = entry
    return out


def idle_cost(seconds: float = 6.0) -> dict:
    """CPU per second of an idle 2-worker cluster (client process; each worker), with the
    batch's settings and with the previous memory-monitor interval, back to back."""
    from blendrig.batch.runner import local_cluster

    out = {}
    for label, cfg in (("batch", None), ("previous", PREVIOUS)):
        with local_cluster(2, 1, config=cfg) as client:
            time.sleep(2.0)  # the workers' start settles
            pids = list(client.run(os.getpid).values())
            me, them = _cpu(os.getpid()), [_cpu(p) for p in pids]
            time.sleep(seconds)
            out[label] = {"client_ms_per_s": 1e3 * (_cpu(os.getpid()) - me) / seconds,
                          "worker_ms_per_s": [1e3 * (_cpu(p) - c) / seconds for p, c in zip(pids, them)]}
    out["seconds"] = seconds
    out["previous_settings"] = PREVIOUS
    return out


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
        one = _timed_batch(d / "takes.csv", d / "takes.csv", 1, d / "s")
    batch = one["seconds"] / n
    return {"takes": n, "serial_per_take_s": per, "batch_per_take_s": batch,
            "overhead_per_take_s": batch - per, "cluster_start_s": one["cluster_start_s"]}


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


def _print_set(name: str, e: dict) -> None:
    one, two, ce = e["one_worker"], e["two_workers"], e["ceiling"]
    print(f"  {name}: {e['takes']} takes x {e['frames_per_take']} frames: 1 worker {one['per_take_s']:.2f} s/take, "
          f"2 workers {two['per_take_s']:.2f} s/take: scaling {e['scaling_2_over_1']:.2f}x (goal >= 1.7x; medians "
          f"{one['median_per_take_s']:.2f} / {two['median_per_take_s']:.2f}: {e['median_scaling_2_over_1']:.2f}x); "
          f"ceiling: one-thread solves {ce['alone_per_take_s']:.2f} s/take alone, {ce['two_at_once_per_take_s']:.2f} "
          f"s/take two at once: {ce['ratio']:.2f}x; 2-worker batch / ceiling = "
          f"{e['scaling_2_over_1'] / ce['ratio']:.2f}")
    r = two["runs"][int(np.argmin(two["rounds_s"]))]
    print(f"    during the best 2-worker batch: client process {r['client_cpu_ms_per_s']:.0f} ms CPU/s, workers "
          + ", ".join(f"{c:.0f}" for c in r["worker_cpu_ms_per_s"]) + f" ms CPU/s; takes per worker {r['takes_per_worker']}")
    if "two_workers_previous_settings" in e:
        prev = e["two_workers_previous_settings"]
        rp = prev["runs"][int(np.argmin(prev["rounds_s"]))]
        print(f"    2 workers with the previous settings ({prev['settings']}), same rounds: {prev['per_take_s']:.2f} "
              f"s/take (median {prev['median_per_take_s']:.2f}; client process {rp['client_cpu_ms_per_s']:.0f} ms CPU/s); "
              f"now {two['per_take_s']:.2f} (median {two['median_per_take_s']:.2f})")


def main() -> None:
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    t_start = time.perf_counter()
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
    idle = idle_cost()
    b, p = idle["batch"], idle["previous"]
    print(f"idle 2-worker cluster, CPU per second: client process {b['client_ms_per_s']:.0f} ms, workers "
          + ", ".join(f"{c:.0f}" for c in b["worker_ms_per_s"]) + f" ms; with the previous settings {p['client_ms_per_s']:.0f} "
          "ms, " + ", ".join(f"{c:.0f}" for c in p["worker_ms_per_s"]) + " ms")
    tp = throughput()
    print(f"throughput ({tp['source']}; best of {tp['rounds']} alternating rounds, each batch on its own warm "
          f"cluster); in process {tp['serial_per_take_s']:.2f} s/take for the short takes (first take "
          f"{tp['serial_first_take_s']:.2f} s):")
    for name in SETS:
        _print_set(name, tp[name])
    lib = {"takes": 1000}
    for name in SETS:
        per2 = tp[name]["two_workers"]["per_take_s"]
        lib[name] = {"frames_per_take": tp[name]["frames_per_take"], "per_take_s_two_workers": per2,
                     "this_machine_s": 1000 * per2, "cluster_of_N_s": {str(N): 1000 * per2 / N for N in (1, 4, 16, 64)}}
        print(f"1,000 takes of {tp[name]['frames_per_take']} frames: {1000 * per2 / 60:.1f} min here (2 workers); "
              + ", ".join(f"N={N}: {s / 60:.1f} min" for N, s in lib[name]["cluster_of_N_s"].items())
              + f" (+ {ov['cluster_start_s']:.1f} s cluster start)")
    lib["assumes"] = "N such 2-core machines, 2 workers each, takes shared evenly, the per-take cost measured here"
    out = C.write_json("batch", {"machine": C.machine_info(), "started": started,
                                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                 "wall_s": time.perf_counter() - t_start, "chunked_lr": lr, "overhead": ov,
                                 "idle_cluster_cpu": idle, "throughput": tp, "library_1000": lib,
                                 "load_average_before": load_before, "load_average_after": os.getloadavg()})
    print(f"load average after: {os.getloadavg()[0]:.2f} (1 min); {time.perf_counter() - t_start:.0f} s in all")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
