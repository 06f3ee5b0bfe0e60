"""Running a manifest on Dask: one task per take, resume, failures gathered, a report.

The takes run on a Dask ``LocalCluster`` of worker processes started for the batch (``workers``
processes of ``threads`` threads each) or on an existing scheduler (``scheduler=
"tcp://HOST:PORT"``; its workers must see the same paths). A worker that dies mid-take (killed,
out of memory) loses nothing: its tasks are run again on the others (Dask's own rescheduling)
and the outputs are written atomically, so no half-written file is left where an output belongs.
A take that fails (a corrupt input, a bad option value) fails alone: its reason goes into the
report and the others go on. Finished takes leave a resume record
(:mod:`blendrig.batch.records`), so a rerun runs only what is not done.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import BlendrigError, MissingDependencyError
from .chunked import DEFAULT_CHUNK_FRAMES, chunk_bounds, finish_solve, solve_part, solve_take
from .jobs import Take, failure, prepare, run_take
from .manifest import Manifest, read_manifest
from .records import is_finished, write_record
from .report import write_report

__all__ = ["BatchResult", "run_batch", "connect", "local_cluster", "CONNECT_TIMEOUT", "state_folder"]

#: Seconds to wait for an existing scheduler before giving up (a clear message, not a hang).
CONNECT_TIMEOUT = 5.0


@dataclass
class BatchResult:
    """What :func:`run_batch` did.

    Attributes
    ----------
    done, skipped : list of str   outputs written now / already finished (resume records)
    failed : list of dict         {take, where, output, reason} per failed take
    report, report_json : Path    the HTML and JSON reports
    seconds : float               wall time of the batch
    workers : int                 worker processes that ran it (0 when nothing had to run)
    rows : list of dict           every take's row of the report
    """

    done: list
    skipped: list
    failed: list
    report: Path
    report_json: Path
    seconds: float
    workers: int
    rows: list = field(default_factory=list)


def _distributed():
    try:
        import distributed
    except ImportError as exc:
        raise MissingDependencyError(
            f"blendrig batch needs Dask (the [batch] extra: pip install 'blendrig[batch]'); {exc}") from None
    return distributed


def state_folder(manifest: Manifest, state=None) -> Path:
    """Where the records and the report go: ``state``, else ``MANIFEST.batch`` beside it."""
    return Path(state) if state is not None else manifest.path.with_name(manifest.path.name + ".batch")


def connect(scheduler: str, timeout: float = CONNECT_TIMEOUT):
    """A ``distributed.Client`` of the scheduler at ``scheduler`` (tcp://HOST:PORT), or a
    BlendrigError within about ``timeout`` seconds saying it cannot be reached."""
    distributed = _distributed()
    if "://" not in scheduler:
        raise BlendrigError(f"--scheduler must be an address like tcp://HOST:PORT; got {scheduler!r}")
    # an unknown scheme is said at once: Dask's Client would fail only after its own close timed
    # out (10 s), then print a traceback from Client.__del__
    scheme = scheduler.split("://", 1)[0].lower()
    try:
        from distributed.comm.registry import backends

        known = sorted(backends)
    except ImportError:
        known = ["inproc", "tcp", "tls", "ucx", "ws", "wss"]
    if scheme not in known:
        raise BlendrigError(f"--scheduler must be an address like tcp://HOST:PORT (schemes: "
                            f"{', '.join(known)}); got {scheduler!r}")
    if scheme in ("tcp", "tls", "ws", "wss"):
        from urllib.parse import urlsplit

        try:
            parts = urlsplit(scheduler)
            ok = bool(parts.hostname) and parts.port is not None and not parts.path.strip("/")
        except ValueError:
            ok = False
        if not ok:
            raise BlendrigError(f"--scheduler must be an address like {scheme}://HOST:PORT (a host and "
                                f"a port number); got {scheduler!r}")
    try:
        return distributed.Client(scheduler, timeout=f"{float(timeout)}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise BlendrigError(f"cannot reach the Dask scheduler at {scheduler} within {timeout:g} s "
                            f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None


@contextlib.contextmanager
def local_cluster(workers: int, threads: int, memory_limit="auto", config: dict | None = None):
    """A client of a LocalCluster of ``workers`` processes of ``threads`` threads, set up for
    batch work (:func:`blendrig.batch.worker.worker_env` and :func:`~blendrig.batch.worker.
    cluster_config`, then ``config``: more Dask settings, e.g. to compare them; the config holds
    while the cluster lives, so a worker restarted after a crash gets it too); closed on exit."""
    import dask

    from .worker import cluster_config, worker_env

    distributed = _distributed()
    with dask.config.set({**cluster_config(), **(config or {})}):
        cluster = distributed.LocalCluster(
            n_workers=int(workers), threads_per_worker=int(threads), processes=True,
            dashboard_address=None, silence_logs=logging.CRITICAL, memory_limit=memory_limit,
            env=worker_env(threads))  # numba's pool and the allocator (see blendrig.batch.worker)
        try:
            client = distributed.Client(cluster, set_as_default=False)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()


def _submit(client, take: Take, chunk_frames: int):
    """The future of ``take``'s outcome (a long solve take: its chunks, then the finishing task)."""
    chunked = take.command == "solve" and take.frames is not None and (
        take.frames > chunk_frames or str(take.argv[1]).lower().endswith(".npy"))
    if not chunked:
        func = solve_take if take.command == "solve" else run_take
        return client.submit(func, take, pure=False, key=f"take-{take.index}-{time.time_ns()}")
    parts = [client.submit(solve_part, take, a, b, pure=False, key=f"chunk-{take.index}-{a}-{time.time_ns()}")
             for a, b in chunk_bounds(take.frames, chunk_frames)]
    return client.submit(finish_solve, take, *parts, pure=False, key=f"finish-{take.index}-{time.time_ns()}")


def _size(take: Take) -> int:
    """Bytes of a take's inputs: its work, roughly (takes of one rig differ by their frames)."""
    import os

    total = 0
    for p in take.inputs:
        try:
            total += os.stat(p).st_size
        except OSError:
            pass
    return total


def _row(take: Take, status: str, outcome: dict | None = None) -> dict:
    o = outcome or {}
    return {"index": take.index, "take": take.name, "where": take.where, "output": take.output,
            "status": status, "reason": o.get("reason"), "seconds": o.get("seconds"),
            "worker": o.get("worker"), "warnings": o.get("warnings") or [], "chunks": o.get("chunks")}


def _run(client, todo: list, folder: Path, rows: dict, chunk_frames: int, progress, count: int, total: int,
         workers: int) -> int:
    """Submit ``todo`` to ``client`` and gather the outcomes into ``rows`` (records written as
    takes finish); the number of workers that ran them."""
    from distributed import as_completed

    futures: dict = {}
    try:
        n_workers = len(client.scheduler_info().get("workers", {})) or int(workers)
        # the largest takes first: the batch does not end on one long take on one worker
        # while the others wait (Dask runs the tasks in the order they are submitted)
        todo.sort(key=lambda t: -_size(t))
        futures = {_submit(client, t, chunk_frames): t for t in todo}
        for fut in as_completed(list(futures), loop=client.loop):
            take = futures.pop(fut)
            try:
                outcome = fut.result()
            except Exception as exc:  # KilledWorker (every retry's worker died), cancelled...
                outcome = {"status": "failed", "reason": failure(exc)}
            # released at once: a result still held on a worker that dies later would be
            # recomputed by Dask, writing the take's outputs again after its record
            fut.release()
            message = None
            if outcome.get("status") == "done":
                write_record(folder, take, outcome)
                rows[take.index] = _row(take, "done", outcome)
            else:
                rows[take.index] = _row(take, "failed", outcome)
                message = f"{take.where}: failed: {outcome.get('reason')}"
            count += 1
            if progress is not None:
                progress(count, total, message)
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
    return n_workers


def run_batch(manifest, command: str | None = None, *, state=None, workers: int = 2, threads: int = 1,
              scheduler: str | None = None, client=None, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
              progress=None, connect_timeout: float = CONNECT_TIMEOUT, memory_limit="auto",
              backend: str = "numpy", device: str = "cpu", lr_only: bool = False,
              max_memory: int | None = None, command_line=None) -> BatchResult:
    """Run every take of ``manifest`` that is not finished (see the module docstring).

    Parameters
    ----------
    manifest : path or Manifest
        A CSV/JSON manifest (:mod:`blendrig.batch.manifest`); a path needs ``command``.
    state : path, optional
        Folder of the resume records and the report (default ``MANIFEST.batch``).
    workers, threads : int
        Worker processes of the LocalCluster and threads per worker.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing scheduler instead of a LocalCluster.
    client : distributed.Client, optional
        An existing client (kept open; for tests and notebooks).
    chunk_frames : int
        Solve takes longer than this many frames (in a ``.npz``/``.npy``) are split into
        chunks solved in parallel.
    progress : callable, optional
        ``progress(done, total, message=None)`` after each take (message: a failure's line).
    backend, device : str
        ``"torch"`` runs eval's and solve's arithmetic in PyTorch on ``device`` ("cpu", "cuda",
        "cuda:N", "auto"; see :mod:`blendrig.batch.modes`); default NumPy.
    lr_only : bool
        personalize takes fit the LR only, from captures read chunk by chunk (larger than memory).
    max_memory : int, optional
        Bytes a take may ask for at most (``--max-memory`` of the batch), for the takes that do
        not give their own ``--max-memory``; default each worker's (``$BLENDRIG_MAX_MEMORY``, else
        half the machine's memory).
    command_line : CommandLine, optional
        The grammar the takes' options are read with (:class:`blendrig.batch.take.CommandLine`);
        default the registered one: ``blendrig COMMAND``'s, once the command line has loaded.

    Returns
    -------
    BatchResult
    """
    from ..validate import progress_callback

    t0 = time.perf_counter()
    progress = progress_callback(progress)
    for name, v in (("workers", workers), ("threads", threads), ("chunk_frames", chunk_frames)):
        if int(v) != v or v < 1:
            raise BlendrigError(f"{name} must be an integer >= 1; got {v!r}")
    if not isinstance(manifest, Manifest):
        if command is None:
            raise BlendrigError("run_batch(path) needs command= (solve, eval, personalize or transfer)")
        manifest = read_manifest(manifest, command)
    from .modes import apply_modes

    if max_memory is not None and (isinstance(max_memory, bool) or not isinstance(max_memory, int) or max_memory < 1):
        raise BlendrigError(f"max_memory must be a number of bytes >= 1; got {max_memory!r}")
    takes = apply_modes(prepare(manifest, command_line), manifest.command, backend=backend, device=device,
                        lr_only=lr_only, local=client is None and scheduler is None)
    if max_memory is not None:
        from dataclasses import replace

        takes = [replace(t, extra={**t.extra, "max_memory": int(max_memory)}) for t in takes]
    folder = state_folder(manifest, state)
    rows: dict[int, dict] = {}
    todo = []
    for t in takes:
        if is_finished(folder, t):
            rows[t.index] = _row(t, "skipped")
        else:
            todo.append(t)
    total = len(takes)
    count = len(rows)
    n_workers = 0
    if progress is not None:
        progress(count, total)
    given = client is not None
    if todo:
        with contextlib.ExitStack() as stack:
            if client is None:
                if scheduler is not None:
                    client = connect(scheduler, connect_timeout)
                    stack.callback(client.close)
                else:
                    client = stack.enter_context(local_cluster(workers, threads, memory_limit))
            n_workers = _run(client, todo, folder, rows, int(chunk_frames), progress, count, total, workers)
    ordered = [rows[t.index] for t in takes]
    seconds = time.perf_counter() - t0
    failed = [{k: r[k] for k in ("take", "where", "output", "reason")} for r in ordered if r["status"] == "failed"]
    summary = {"manifest": str(manifest.path), "command": manifest.command, "takes": total,
               "done": sum(r["status"] == "done" for r in ordered),
               "skipped": sum(r["status"] == "skipped" for r in ordered), "failed": len(failed),
               "seconds": round(seconds, 3), "workers": n_workers,
               "scheduler": scheduler or ("existing client" if given else "LocalCluster")}
    js, page = write_report(folder, summary, ordered)
    return BatchResult([r["output"] for r in ordered if r["status"] == "done"],
                       [r["output"] for r in ordered if r["status"] == "skipped"], failed, page, js,
                       seconds, n_workers, ordered)
