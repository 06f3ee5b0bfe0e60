"""Thread control for BLAS and numba: the one home of "how many threads does this run on".

blendrig's hot paths are many small or skinny products (K×K solves, (n, chunk)×(chunk, 3V)
normal sums, per-frame Levenberg–Marquardt steps). OpenBLAS splits such products across threads
badly, and after a threaded call its workers spin for a while, taking the cores from whatever
runs next (numba's frame-parallel loops, the next chunk). Measured on a shared 2-core machine:
an (n, chunk)×(chunk, 3V) product at 4,500 × 3,660 took 0.10 s threaded and 0.036 s on one
thread. So the library, not the user, chooses: these contexts put BLAS (and numba, where
asked) on one thread for the duration of a call and restore the caller's setting after it.

The thread-pool controller is built once: building one scans the loaded libraries (reads
/proc/self/maps), a millisecond or two per call.
"""

from __future__ import annotations

import contextlib
import os

__all__ = ["one_blas_thread", "serial", "cores", "blas_threads", "POLICY"]

_CONTROLLER: list = []


def _controller():
    if not _CONTROLLER:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]


# The BLAS threads each hot path runs with, by kind of work: None leaves the library's own
# setting. "solve": solve_weights on 3,809 frames of a 1,220-vertex, 51-target rig, on this
# shared 2-core machine, took 0.45 s with one BLAS thread and 0.96 s with OpenBLAS's own
# (medians of 3 alternating rounds in one process: its skinny (frames × 3V) · (3V × K) products
# split badly); benchmarks/bench_solve.py measures the result as users call it.
POLICY: dict[str, int | None] = {"solve": 1}


def blas_threads(kind: str, size: int = 0):
    """The context a hot path of ``kind`` runs its BLAS calls in (see ``POLICY``); the caller's
    setting is restored on exit. ``size`` (frames) is the work's size: a call too small to
    matter skips the switch (and the thread-pool scan of its first use)."""
    limit = POLICY.get(kind)
    if limit is None or size < 64:
        return contextlib.nullcontext()
    return _controller().limit(limits=limit, user_api="blas")


def one_blas_thread():
    """A context with BLAS on one thread (the caller's setting is restored on exit)."""
    return _controller().limit(limits=1, user_api="blas")


@contextlib.contextmanager
def serial():
    """One thread for numba and BLAS, for work done frame after frame on tiny problems (thread
    start-up and oversubscription would dominate)."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        with one_blas_thread():
            yield
    finally:
        numba.set_num_threads(before)


def cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform says)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
