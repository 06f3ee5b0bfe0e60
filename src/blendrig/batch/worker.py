"""What a worker process keeps between takes, and what it computes on.

A library's takes mostly share few rigs (one per performer), and loading one is a large part
of a short take: measured on the ICT face (26,719 vertices, 53 targets) with 120-frame takes,
1.65 s of CPU per take with the rig read for each take, 0.94 s with it kept (its file read and
decompressed, its evaluation basis and its normal equations built once per worker instead of
once per take). So a worker keeps the last :data:`RIGS_KEPT` rigs it loaded, keyed by file,
size and modification time (a rig rewritten between takes is read again); a Rig is immutable,
so takes share it safely, and its own cache (basis, normal equations) comes along. Every mode
keeps them: a solve take asks :func:`cached_rig`; an eval, personalize or transfer take runs
the command's own function inside :func:`kept_rigs`, under which this thread's rig reads
(``blendrig.io.load``, which the commands call) go through the same store.

The cluster gives the parallelism: one task per worker thread, each computing on one thread
(:func:`compute_threads`); the worker processes of a LocalCluster get an allocator that keeps
freed memory for the next take (:func:`spawn_env`), and Dask's own bookkeeping is made quiet
(:data:`CLUSTER_CONFIG`); :func:`cluster_config` is both.
"""

from __future__ import annotations

import contextlib
import threading
from collections import OrderedDict
from pathlib import Path

__all__ = ["cached_rig", "kept_rigs", "compute_threads", "worker_env", "spawn_env", "cluster_config",
           "CLUSTER_CONFIG", "RIGS_KEPT", "forget_rigs", "rig_reads"]

#: Rigs a worker process keeps (least recently used dropped first): the ICT face with the
#: solve's caches (its float64 and float32 bases, the normal equations) is about 150 MB, so a
#: few performers' rigs per worker stay well inside memory.
RIGS_KEPT = 3
_RIGS: OrderedDict = OrderedDict()
_LOCK = threading.RLock()  # a worker of several threads runs several takes at once
_READS = [0]  # rigs read from disk by the kept store (tests: a kept rig is not read again)


def _signature(p: Path) -> tuple:
    """What says a rig's files are unchanged: size and mtime of the file or of every file of
    its folder, and for an OBJ/PLY neutral of its target files too (a target rewritten in place
    changes no folder's mtime)."""
    from .files import _stat, rig_files

    return tuple(_stat(str(p))), repr(rig_files(str(p)))


def _kept(load, path, options: dict):
    """``load(path, **options)``, from the store when the same files were read with the same
    options before."""
    p = Path(path)
    key = (str(p.resolve()), _signature(p), repr(sorted(options.items())))
    with _LOCK:
        if key in _RIGS:
            _RIGS.move_to_end(key)
            return _RIGS[key]
        rig = load(path, **options)
        _READS[0] += 1
        _RIGS[key] = rig
        while len(_RIGS) > RIGS_KEPT:
            _RIGS.popitem(last=False)
        return rig


@contextlib.contextmanager
def kept_rigs():
    """Within: this thread's rig reads (``blendrig.io.load``, which the commands call) come
    from the worker's kept rigs (see the module docstring), through ``io.RIG_READER``."""
    from .. import io

    token = io.RIG_READER.set(lambda path, options: _kept(io.read_rig, path, options))
    try:
        yield
    finally:
        io.RIG_READER.reset(token)


def cached_rig(path, neutral: str | None = None):
    """:func:`blendrig.io.take.load_rig` ``(path, neutral)``, loaded once per worker process."""
    from ..io.take import load_rig

    with kept_rigs():
        return load_rig(Path(path), neutral)


def forget_rigs() -> None:
    """Drop the kept rigs (tests; a worker that must give its memory back)."""
    with _LOCK:
        _RIGS.clear()


def rig_reads() -> int:
    """Rigs the store has read from disk in this process."""
    return _READS[0]


@contextlib.contextmanager
def compute_threads():
    """numba's threads for the duration of a take: as many as the process's BLAS threads.

    Dask's nanny starts every worker process with OMP/OpenBLAS/MKL at one thread (a worker's
    tasks are its parallelism), but not numba, whose pool would otherwise take every core in
    each worker process. Outside a worker (BLAS left at the cores) nothing changes.
    """
    try:
        import numba

        from ..threads import _controller
    except ImportError:  # numba is a dependency; without threadpoolctl, leave the pools alone
        yield
        return
    blas = [lib.num_threads for lib in _controller().lib_controllers if lib.user_api == "blas"]
    before = numba.get_num_threads()
    limit = max(1, min([before] + blas))
    numba.set_num_threads(limit)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def worker_env(threads: int) -> dict:
    """Environment set in a LocalCluster's worker process as it starts (Dask's ``env=``): numba's
    pool follows the worker's threads (Dask already holds BLAS/OpenMP at one)."""
    return {"NUMBA_NUM_THREADS": str(int(threads))}


def spawn_env() -> dict:
    """Environment a worker process must be *spawned* with (Dask's ``distributed.nanny.
    pre-spawn-environ``; glibc reads it when the process starts, so ``env=`` is too late):
    an allocator that keeps freed memory for reuse.

    Dask sets MALLOC_TRIM_THRESHOLD_=64 KiB so that a worker gives memory back at once; setting
    it also turns off glibc's adaptive mmap threshold, so every array over 128 KiB is a fresh
    mmap whose pages the kernel faults in and zeroes on first touch, and a solve take
    allocates hundreds of MB of temporaries. Measured on 120-frame ICT takes in one process:
    kernel time 0.63 s per take with Dask's setting against 0.49 s with glibc's defaults; with
    the rig kept, 0.21-0.24 s with the defaults against 0.12-0.14 s with these (0.83-0.94 s of
    CPU per take in all). Page faulting is also what two processes contend on: two one-thread
    solve loops at once took 1.97 s per take each with glibc's defaults and 1.02 s with these
    (1.13 and 1.16 s alone). A worker keeps at most 1 GiB it freed.
    """
    return {"MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(1 << 30)}


#: Dask settings of the LocalCluster a batch starts. A batch has no dashboard, so Dask's
#: statistical profiler (a thread sampling every worker thread's stack 100 times a second,
#: taking the interpreter lock from the take it samples) and the 20 ms event-loop tick (a
#: watchdog for blocked loops) only take CPU from the takes. Measured on an idle 2-worker
#: cluster here (10 s): 48-55 ms of CPU per second in each worker and 56-74 ms in the client's
#: process with Dask's defaults, 10 ms and 26 ms with these: with both cores solving, that was
#: about 8% of the machine. The memory monitor (each nanny, in the client's process, and each
#: worker reading its process's memory from /proc) runs every 500 ms instead of Dask's 100 ms:
#: idle, 17-23 ms/s in the client's process and 8-10 ms/s per worker with 100 ms, 12-13 and
#: 5-6 with 500 ms (a take checks its own large allocations against ``--max-memory`` before
#: making them; the nanny still stops a worker past 95% of its memory within half a second).
CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "500ms",
}


def cluster_config() -> dict:
    """The Dask config a batch's LocalCluster is started under: :data:`CLUSTER_CONFIG` and
    :func:`spawn_env` added to Dask's own pre-spawn environment."""
    import dask

    pre = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    return {**CLUSTER_CONFIG, "distributed.nanny.pre-spawn-environ": {**pre, **spawn_env()}}
