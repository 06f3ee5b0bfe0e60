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

__all__ = ["one_blas_thread", "serial", "cores"]

_CONTROLLER: list = []


def _controller():
    if not _CONTROLLER:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]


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
