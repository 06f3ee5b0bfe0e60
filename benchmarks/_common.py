"""Shared helpers of the benchmarks: machine facts and limits (matrix-product rate, memory
bandwidth), cold caches, median timings, a printed table and the JSON record under
bench-results/.

Every benchmark measures the machine in the same run as the code, so a ratio to a limit means
the same thing on a laptop and on a shared 2-core VM.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench-results"
SHARED = ROOT.parent / "shared" / "data"


# ---------------------------------------------------------------------------- timing
def median_time(fn: Callable[[], object], runs: int = 5, before: Callable[[], object] | None = None,
                warmup: int = 1) -> dict:
    """Median, min and all wall times (s) of ``fn()`` over ``runs`` calls; ``before()`` runs
    untimed ahead of each call (e.g. a cache flush)."""
    for _ in range(warmup):
        if before is not None:
            before()
        fn()
    times = []
    for _ in range(runs):
        if before is not None:
            before()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median": float(np.median(times)), "min": float(np.min(times)), "runs": times}


def last_level_cache_bytes() -> int:
    """Size of the largest CPU cache that Linux reports (0 when unknown)."""
    best = 0
    for p in Path("/sys/devices/system/cpu/cpu0/cache").glob("index*/size"):
        text = p.read_text().strip().upper()
        mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(text[-1:], 1)
        try:
            best = max(best, int(text.rstrip("KMG")) * mult)
        except ValueError:
            pass
    return best


class CacheFlusher:
    """Touch (read and write) a buffer at least twice the last-level cache, so the next run
    finds its data in main memory rather than in cache."""

    def __init__(self, min_bytes: int = 1 << 30):
        n = max(min_bytes, 2 * last_level_cache_bytes()) // 8
        self.buf = np.ones(n)

    def __call__(self) -> None:
        self.buf += 1.0


# ---------------------------------------------------------------------------- the machine
def machine_info() -> dict:
    """CPU, cores, numpy and its BLAS (library, kernel, threads) and the BLAS environment."""
    info = {
        "python": sys.version.split()[0], "numpy": np.__version__, "platform": platform.platform(),
        "cpu": _cpu_model(), "cores": os.cpu_count(), "llc_bytes": last_level_cache_bytes(),
        "env": {k: os.environ[k] for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS",
                                            "OMP_NUM_THREADS", "NUMBA_NUM_THREADS") if k in os.environ},
    }
    import threadpoolctl

    info["blas"] = [
        {k: d.get(k) for k in ("internal_api", "version", "architecture", "num_threads", "threading_layer")}
        for d in threadpoolctl.threadpool_info() if d.get("user_api") == "blas"
    ]
    return info


def cpu_times() -> dict | None:
    """The machine's CPU time so far (seconds, all cores) by kind from /proc/stat, or None
    where there is none: ``busy``, ``idle`` and ``steal`` (time the hypervisor gave another
    guest while this one wanted to run: on a shared VM a run with much of it is a noisy run)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except (OSError, IndexError):
        return None
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    v = [int(x) / tick for x in fields] + [0.0] * 8
    return {"busy": v[0] + v[1] + v[2] + v[5] + v[6], "idle": v[3] + v[4], "steal": v[7]}


def steal_since(before: dict | None) -> dict | None:
    """Steal between ``before`` (:func:`cpu_times`) and now: seconds and its share of all CPU
    time (busy + idle + steal) in that span."""
    after = cpu_times()
    if before is None or after is None:
        return None
    d = {k: after[k] - before[k] for k in after}
    total = sum(d.values())
    return {"steal_s": d["steal"], "steal_fraction": d["steal"] / total if total > 0 else 0.0}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def gemm_rate(dtype, shape: tuple[int, int, int] = (2048, 512, 8192), runs: int = 3) -> float:
    """GFLOP/s of a large (M,K)@(K,N) product written into a reused output: frames x targets
    times targets x coordinates, with an inner size large enough to be compute bound."""
    M, K, N = shape
    rng = np.random.default_rng(0)
    a = rng.random((M, K)).astype(dtype)
    b = rng.random((K, N)).astype(dtype)
    c = np.empty((M, N), dtype)
    t = median_time(lambda: np.matmul(a, b, out=c), runs=runs)["median"]
    return 2.0 * M * K * N / t / 1e9


def _numba_kernels():
    from numba import njit, prange

    @njit(parallel=True, fastmath=True, cache=False)  # fastmath: a vectorized sum stays memory bound
    def read(a):  # pragma: no cover - compiled
        n = a.size
        chunks = 64
        parts = np.zeros(chunks)
        step = (n + chunks - 1) // chunks
        for c in prange(chunks):
            s = a[0] - a[0]  # the array's dtype, so the sum vectorizes
            for i in range(c * step, min(n, (c + 1) * step)):
                s += a[i]
            parts[c] = s
        return parts.sum()

    @njit(parallel=True, cache=False)
    def write(a, value):  # pragma: no cover - compiled
        for i in prange(a.size):
            a[i] = value

    return read, write


def bandwidth(nbytes: int | None = None, runs: int = 3) -> dict:
    """Main-memory bandwidth in GB/s: ``read`` (sum of an array), ``write`` (fill an already
    touched array, as a reused output is) and ``copy`` (bytes read + written), each the best of
    numpy's single-threaded loop and a numba loop over all cores."""
    n = (nbytes or max(1 << 30, 2 * last_level_cache_bytes())) // 8 // 2
    a = np.ones(n)
    b = np.zeros(n)
    res = {}
    read, write = _kernels()
    read(a[:1000]), write(b[:1000], 0.0)
    gb = a.nbytes / 1e9
    res["read"] = gb / min(median_time(lambda: a.sum(), runs)["median"], median_time(lambda: read(a), runs)["median"])
    res["write"] = gb / min(median_time(lambda: b.fill(2.0), runs)["median"], median_time(lambda: write(b, 3.0), runs)["median"])
    res["copy"] = 2 * gb / median_time(lambda: np.copyto(b, a), runs)["median"]
    return res


# ---------------------------------------------------------------------------- reporting
def print_table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str]], title: str = "") -> None:
    """Print ``rows`` with ``columns`` given as (key, header, format)."""
    cells = [[h for _, h, _ in columns]]
    for r in rows:
        cells.append([("" if r.get(k) is None else format(r[k], f)) for k, _, f in columns])
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    if title:
        print(title)
    for j, row in enumerate(cells):
        print("  ".join(c.rjust(w) if j else c.ljust(w) for c, w in zip(row, widths)))
        if j == 0:
            print("  ".join("-" * w for w in widths))


def write_json(name: str, record: dict) -> Path:
    """Write ``record`` to bench-results/<name>.json (atomically) and return the path."""
    from blendrig.atomic import atomic_path

    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(record, indent=2, default=_jsonable) + "\n")
    return path


def _jsonable(x):
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


# ---------------------------------------------------------------------------- limits beside a run
class GemmProbe:
    """One (M,K)@(K,N) product of a similar shape, timed on demand (GFLOP/s), so a benchmark
    can measure the arithmetic rate right beside each of its runs."""

    def __init__(self, dtype, shape: tuple[int, int, int] = (1024, 512, 8192)):
        M, K, N = shape
        rng = np.random.default_rng(0)
        self.a = rng.random((M, K)).astype(dtype)
        self.b = rng.random((K, N)).astype(dtype)
        self.c = np.empty((M, N), dtype)
        self.flops = 2.0 * M * K * N
        np.matmul(self.a, self.b, out=self.c)

    def rate(self) -> float:
        t0 = time.perf_counter()
        np.matmul(self.a, self.b, out=self.c)
        return self.flops / (time.perf_counter() - t0) / 1e9


_KERNELS = None


def _kernels():
    global _KERNELS
    if _KERNELS is None:
        _KERNELS = _numba_kernels()
    return _KERNELS


def time_write(buf: np.ndarray) -> float:
    """Seconds to write every byte of ``buf`` once: the faster of an all-core numba fill and
    numpy's fill (on a shared machine a parallel loop may wait for a descheduled thread). The
    buffer is reused, so no page faults: the output-write limit of a batch."""
    _, write = _kernels()
    flat = buf.reshape(-1)
    write(flat[:16], 0.0)
    t0 = time.perf_counter()
    write(flat, 0.0)
    t1 = time.perf_counter()
    flat.fill(0.0)
    return min(t1 - t0, time.perf_counter() - t1)


def time_read(arr: np.ndarray, before: Callable[[], object] | None = None) -> float:
    """Seconds to read every byte of ``arr`` once, each time after ``before()`` (a cache
    flush): the faster of an all-core numba sum and numpy's sum."""
    read, _ = _kernels()
    flat = np.ascontiguousarray(arr).reshape(-1)
    read(flat[:16])
    best = np.inf
    for fn in (read, np.sum):
        if before is not None:
            before()
        t0 = time.perf_counter()
        fn(flat)
        best = min(best, time.perf_counter() - t0)
    return best
