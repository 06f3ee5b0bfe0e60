"""Chunked linear least squares over a capture session (private).

Every learner here fits faces of the form ``F_j ≈ B0 + Σ_k w_jk D_k`` to captured frames. With
the design row ``a_j = [1 | w_j]`` (K+1) and the unknowns ``Θ = [B0 − n0 ; D]`` (K+1, 3V) the
problem is linear least squares, whose normal equations need only ``AᵀA`` (K+1, K+1) and
``AᵀX`` (K+1, 3V), ``X_j = F_j − n0``. Both are sums over frames, so they are accumulated chunk by
chunk: a long float32 capture never gets a float64 copy of itself, only one chunk at a time
(``CHUNK_BYTES``). ``n0`` (a reference neutral, the template's) is subtracted first so the sums
work on small numbers and keep their precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numba import njit

from ..errors import BlendrigError
from ..threads import cores, one_blas_thread

# float64 bytes of frame data per chunk (the only float64 copy of the capture that exists).
CHUNK_BYTES = 32 << 20
# Frames per chunk of the normal sums at most (a cache-sized chunk; measured: 512 frames of
# 3,660 coordinates ran 15 % faster than 1,146).
SUM_FRAMES = 512
# Threads forming the normal sums at most (one per core; each runs one-thread BLAS).
SUM_THREADS = 2
# Eigenvalues of a singular AᵀA below this fraction of the largest count as zero (plain LR).
PINV_RTOL = 1e-11


def chunks(T: int, V: int, frames: int | None = None):
    """Slices of at most CHUNK_BYTES of float64 (T, V, 3) data (and at most ``frames`` frames)."""
    step = max(1, CHUNK_BYTES // (24 * max(V, 1)))
    if frames is not None:
        step = max(1, min(step, int(frames)))
    for s in range(0, T, step):
        yield slice(s, min(T, s + step))


def design(weights: np.ndarray) -> np.ndarray:
    """``A = [1 | W]`` (T, K+1) float64."""
    return np.hstack([np.ones((weights.shape[0], 1)), np.asarray(weights, np.float64)])


@dataclass
class Normal:
    """Normal-equation sums of a set of frames: AᵀA (n, n), AᵀX (n, 3V), Σ_j X_j² per
    coordinate (3V,) and the frame count."""

    AtA: np.ndarray
    AtX: np.ndarray
    sq_cols: np.ndarray
    count: int

    @property
    def sq(self) -> float:
        return float(self.sq_cols.sum())

    def __add__(self, other: "Normal") -> "Normal":
        return Normal(self.AtA + other.AtA, self.AtX + other.AtX, self.sq_cols + other.sq_cols,
                      self.count + other.count)

    def add_(self, other: "Normal") -> "Normal":
        """In place: ``self += other`` (no new (n, 3V) arrays)."""
        self.AtA += other.AtA
        self.AtX += other.AtX
        self.sq_cols += other.sq_cols
        self.count += other.count
        return self

    def __sub__(self, other: "Normal") -> "Normal":
        return Normal(self.AtA - other.AtA, self.AtX - other.AtX, self.sq_cols - other.sq_cols,
                      self.count - other.count)

    def columns(self, cols: np.ndarray) -> "Normal":
        """The same sums on a subset of the coordinates (the columns are independent problems)."""
        return Normal(self.AtA, self.AtX[:, cols], self.sq_cols[cols], self.count)


def _runs(groups: np.ndarray):
    """(start, stop, group) of the maximal runs of equal group id >= 0."""
    g = np.asarray(groups)
    if g.size == 0:
        return
    edges = np.flatnonzero(np.diff(g)) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [g.size]])
    for s, e in zip(starts, stops):
        if g[s] >= 0:
            yield int(s), int(e), int(g[s])


def accumulate(frames, A: np.ndarray, offset: np.ndarray, groups: np.ndarray, n_groups: int) -> list[Normal]:
    """Normal sums per group of frames in one pass over the capture.

    Frames are read in contiguous runs of one group (no gathered copies), at most
    CHUNK_BYTES of float64 at a time.

    Parameters
    ----------
    frames : (T, V, 3) array, any float dtype
    A : (T, n) design rows
    offset : (V, 3) reference subtracted from every frame
    groups : (T,) int, the group of each frame (-1: frame not used)
    """
    with one_blas_thread():
        out = _accumulate(frames, A, offset, groups, n_groups)
    if not all(np.isfinite(o.sq_cols).all() for o in out):
        _raise_nonfinite(frames, groups)
    return out


def _raise_nonfinite(frames, groups) -> None:
    """Name the frames holding NaN or inf (only on this error path: the sums found them free)."""
    T, V = frames.shape[0], frames.shape[1]
    flat = frames.reshape(T, -1)
    bad = []
    for sl in chunks(T, V):
        ok = np.isfinite(flat[sl]).all(axis=1)
        bad.extend((np.flatnonzero(~ok) + sl.start).tolist())
    bad = [j for j in bad if groups[j] >= 0] or bad
    from ..errors import ShapeError

    raise ShapeError(f"frames contain NaN or inf in {len(bad)} frame(s) (first: "
                     f"{', '.join(map(str, bad[:8]))}); every frame of a capture session must be "
                     "finite: drop those frames (and their weights' rows) first")


@njit(cache=True, nogil=True)
def _center_chunk(src, off, out, sq):  # pragma: no cover - numba
    """``out = src − off`` in float64 and ``sq += Σ_rows out²`` in one pass over the chunk."""
    n, m = src.shape
    for i in range(n):
        for j in range(m):
            x = np.float64(src[i, j]) - off[j]
            out[i, j] = x
            sq[j] += x * x


def _tasks(groups: np.ndarray, step: int, workers: int = 1) -> list[tuple[int, int, int]]:
    """(start, stop, group) chunks of at most ``step`` frames inside the runs of one group, of
    near-equal size so that ``workers`` threads get equal work (4,500 frames at step 512 on two
    threads: ten chunks of 450, not eight of 512 and one of 404)."""
    runs = list(_runs(groups))
    total = sum(e - s0 for s0, e, _ in runs)
    if total == 0:
        return []
    size = total / (workers * -(-total // (workers * step)))     # <= step
    out = []
    for s0, e, k in runs:
        cuts = np.linspace(s0, e, int(np.ceil((e - s0) / size - 1e-9)) + 1).round().astype(int)
        out.extend((int(a), int(b), k) for a, b in zip(cuts[:-1], cuts[1:]) if b > a)
    return out


def _deal(tasks: list, workers: int) -> list[list]:
    """The tasks (in frame order) cut into ``workers`` contiguous runs of near-equal frames: a
    fixed assignment for given tasks (the sums do not depend on the timing), and each thread
    touches few groups, so that only the groups shared at a cut need adding afterwards."""
    tasks = sorted(tasks)
    sizes = np.array([e - s for s, e, _ in tasks], float)
    ends = np.cumsum(sizes)
    cuts = [0]
    for w in range(1, workers):
        # the task boundary nearest to w/workers of the frames
        goal = ends[-1] * w / workers
        i = int(np.searchsorted(ends, goal))        # tasks [0, i] reach the goal
        near = i if i > 0 and goal - ends[i - 1] <= ends[min(i, len(ends) - 1)] - goal else i + 1
        cuts.append(min(len(tasks), max(cuts[-1], near)))
    cuts.append(len(tasks))
    return [tasks[a:b] for a, b in zip(cuts[:-1], cuts[1:])]


def _accumulate(frames, A, offset, groups, n_groups) -> list[Normal]:
    T, V = frames.shape[0], frames.shape[1]
    n = A.shape[1]
    off = np.ascontiguousarray(offset, np.float64).reshape(-1)
    flat = frames.reshape(T, -1)
    step = max(1, min(SUM_FRAMES, CHUNK_BYTES // (24 * max(V, 1))))
    tasks = _tasks(groups, step, _workers())
    workers = min(_workers(), len(tasks) // 2) if len(tasks) >= 4 else 1

    def run(mine) -> list[Normal]:
        # (on the worker's own thread: numpy's error state is per thread) a NaN frame is
        # reported by name after the sums, not as numpy's warning
        with np.errstate(invalid="ignore", over="ignore"):
            return _run(mine)

    def _run(mine) -> list:
        # sums only for the groups this thread meets (None for the others)
        out: list = [None] * n_groups
        # one float64 buffer reused for every chunk (a fresh chunk per step costs page faults)
        buf = np.empty((min(step, T), 3 * V))
        for s, e, k in mine:
            if out[k] is None:
                out[k] = Normal(np.zeros((n, n)), np.zeros((n, 3 * V)), np.zeros(3 * V), 0)
            o = out[k]
            Ak = A[s:e]
            o.AtA += Ak.T @ Ak
            o.count += e - s
            X = buf[:e - s]
            src = flat[s:e]
            if src.flags.c_contiguous and src.dtype in (np.float32, np.float64):
                # fused centring and Σ X² (flat[s:e] is a view of the caller's array)
                _center_chunk(src, off, X, o.sq_cols)
            else:
                np.subtract(src, off, out=X, dtype=np.float64)
                o.sq_cols += np.einsum("ij,ij->j", X, X)
            o.AtX += Ak.T @ X
        return out

    # the chunks dealt to one thread per core, equal frames each (numba and BLAS release the GIL),
    # each with its own buffer and sums, added in a fixed order: the result does not depend
    # on the timing
    results = [run(tasks)] if workers <= 1 else parallel_map(run, _deal(tasks, workers))
    out = []
    for k in range(n_groups):
        mine = [r[k] for r in results if r[k] is not None]
        if not mine:
            mine = [Normal(np.zeros((n, n)), np.zeros((n, 3 * V)), np.zeros(3 * V), 0)]
        for more in mine[1:]:
            mine[0].add_(more)
        out.append(mine[0])
    return out


_POOL: list = []


def parallel_map(fn, items: list) -> list:
    """``[fn(x) for x in items]`` on the shared pool of ``_workers()`` threads (in order).

    For work that releases the GIL (BLAS, numba ``nogil``) and runs one-thread BLAS inside.
    Called from one of the pool's own threads it runs serially (no nested waits)."""
    import threading

    if len(items) <= 1 or _workers() <= 1 or threading.current_thread().name.startswith("blendrig-sum"):
        return [fn(x) for x in items]
    if not _POOL:
        from concurrent.futures import ThreadPoolExecutor

        _POOL.append(ThreadPoolExecutor(_workers(), thread_name_prefix="blendrig-sum"))
    return list(_POOL[0].map(fn, items))


def _workers() -> int:
    """Threads for the normal sums: the cores this process may use (at most ``SUM_THREADS``)."""
    return min(SUM_THREADS, cores())


def solve(normal: Normal, ridge: float, prior: np.ndarray, fixed: np.ndarray | None = None,
          tie=None) -> tuple[np.ndarray, int]:
    """Θ minimizing ``Σ_j |X_j − a_j Θ|² + ridge Σ_{k≥1} |Θ_k − prior_k|²`` (+ the left/right
    tie of :mod:`blendrig.personalize._tie` when ``tie`` has a strength).

    Row 0 (the neutral) is never regularized. ``fixed`` (bool over rows) holds rows at ``prior``
    (targets the session never uses). With ``ridge == 0`` a rank-deficient system gets the
    minimum-norm solution (the pseudo-inverse: what plain LR converges to from zero).

    Returns (Θ (n, 3V), rank of the system).
    """
    if tie is not None and tie.strength > 0:
        return _solve_tied(normal, ridge, prior, fixed, tie)
    n = normal.AtA.shape[0]
    free = np.ones(n, bool) if fixed is None else ~np.asarray(fixed, bool)
    f = np.flatnonzero(free)
    every = len(f) == n
    # (n, 3V) arrays are a megabyte or more: rows are sliced, not gathered, when all are free
    rows = slice(None) if every else f
    G = normal.AtA[np.ix_(f, f)].copy()
    rhs = None
    if not every:
        rhs = normal.AtX[f] - normal.AtA[np.ix_(f, np.flatnonzero(~free))] @ prior[~free]
    if ridge > 0:
        reg = np.where(f == 0, 0.0, ridge)
        G[np.diag_indices_from(G)] += reg
        try:
            c = scipy.linalg.cho_factor(G, check_finite=False)
            # the (n, n) inverse once, then matrix products over the 3V columns: BLAS-3
            # products instead of triangular solves with thousands of right sides
            inv = scipy.linalg.cho_solve(c, np.eye(len(f)), check_finite=False)
            # Θ_f = inv·(rhs + reg·prior_f), without forming that sum
            sol = inv @ (normal.AtX if rhs is None else rhs)
            sol += (inv * reg) @ prior[rows]
            if every:
                return sol, n
            theta = np.array(prior, dtype=np.float64, copy=True)
            theta[f] = sol
            return theta, len(f)
        except np.linalg.LinAlgError:
            pass
        rhs = (normal.AtX[rows] if rhs is None else rhs) + reg[:, None] * prior[rows]
    elif rhs is None:
        rhs = normal.AtX
    theta = np.array(prior, dtype=np.float64, copy=True)
    evals, evecs = np.linalg.eigh(G)
    keep = evals > PINV_RTOL * max(evals.max(), 1e-300)
    inv = evecs[:, keep] / evals[keep]
    theta[f] = inv @ (evecs[:, keep].T @ rhs)
    return theta, int(keep.sum())


def _inv(G: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive (semi)definite matrix (pseudo-inverse when singular)."""
    try:
        c = scipy.linalg.cho_factor(G, check_finite=False)
        return scipy.linalg.cho_solve(c, np.eye(len(G)), check_finite=False)
    except np.linalg.LinAlgError:
        evals, evecs = np.linalg.eigh(G)
        keep = evals > PINV_RTOL * max(evals.max(), 1e-300)
        return (evecs[:, keep] / evals[keep]) @ evecs[:, keep].T


def _solve_tied(normal: Normal, ridge: float, prior: np.ndarray, fixed, tie) -> tuple[np.ndarray, int]:
    """:func:`solve` with the left/right tie: the unknowns are the deviations from ``prior``."""
    from ._tie import apply_tied, tied_inverses

    n = normal.AtA.shape[0]
    free = np.ones(n, bool) if fixed is None else ~np.asarray(fixed, bool)
    f = np.flatnonzero(free)
    theta = np.array(prior, dtype=np.float64, copy=True)
    # right side of the deviation E = Θ − prior (fixed rows have E = 0)
    rhs = normal.AtX[f] - normal.AtA[f] @ prior
    H = normal.AtA[np.ix_(f, f)].copy()
    H[np.diag_indices_from(H)] += np.where(f == 0, 0.0, float(ridge))
    plus, minus = tied_inverses(H, tie, f)
    plus, minus = _inv(plus), _inv(minus)
    plain = _inv(H) if np.any(tie.partner < 0) else None
    theta[f] += apply_tied(plus, minus, plain, rhs, tie)
    return theta, len(f)


def solve_local(normal: Normal, ridge: float, prior: np.ndarray, extra: np.ndarray,
                fixed: np.ndarray | None = None, block: int = 256) -> np.ndarray:
    """Like :func:`solve` with an extra ridge per row and vertex, ``extra`` (n, V) >= 0: vertex
    v's three coordinates solve ``(AᵀA + diag(ridge + extra[:, v])) θ_v = …`` (row 0 never
    regularized). Batched small solves, ``block`` vertices at a time."""
    n = normal.AtA.shape[0]
    V = normal.AtX.shape[1] // 3
    free = np.ones(n, bool) if fixed is None else ~np.asarray(fixed, bool)
    f = np.flatnonzero(free)
    theta = np.array(prior, dtype=np.float64, copy=True)
    G = normal.AtA[np.ix_(f, f)]
    R = normal.AtX[f].copy()
    if fixed is not None and np.any(fixed):
        R -= normal.AtA[np.ix_(f, np.flatnonzero(~free))] @ prior[~free]
    base = np.where(f == 0, 0.0, float(ridge))
    P = prior[f]
    diag = np.arange(len(f))
    for v0 in range(0, V, block):
        v1 = min(V, v0 + block)
        b = v1 - v0
        lam = base[None, :] + extra[f][:, v0:v1].T                      # (b, nf)
        Gs = np.repeat(G[None], b, axis=0)
        Gs[:, diag, diag] += lam
        cols = slice(3 * v0, 3 * v1)
        rhs = (R[:, cols] + np.repeat(lam.T, 3, axis=1) * P[:, cols]).reshape(len(f), b, 3).transpose(1, 0, 2)
        sol = np.linalg.solve(Gs, rhs)                                  # (b, nf, 3)
        theta[np.ix_(f, np.arange(3 * v0, 3 * v1))] = sol.transpose(1, 0, 2).reshape(len(f), 3 * b)
    return theta


def heldout_sse(theta: np.ndarray, normal: Normal) -> float:
    """``Σ_j |X_j − a_j Θ|²`` over the frames of ``normal`` from its sums alone."""
    cross = float(np.einsum("ij,ij->", theta, normal.AtX))
    # Σ|X|² − 2⟨Θ, AᵀX⟩ + ⟨Θ, AᵀAΘ⟩
    quad = float(np.einsum("ij,ij->", theta, normal.AtA @ theta))
    return max(normal.sq - 2.0 * cross + quad, 0.0)


def frame_mse(frames, A: np.ndarray, theta: np.ndarray, offset: np.ndarray, rows=None) -> np.ndarray:
    """Per-frame MSE (mean over vertices of the squared distance) of ``a_j Θ + n0`` against
    frame j, chunk by chunk. ``rows`` limits the work to some frames (others get NaN)."""
    return frame_mses(frames, A, [theta], offset, rows)[0]


def frame_mses(frames, A: np.ndarray, thetas, offset: np.ndarray, rows=None) -> list[np.ndarray]:
    """:func:`frame_mse` of several models in one pass over the frames (each chunk is centred
    in float64 once). The chunks are shared out to one thread per core, each on one-thread
    BLAS (as the normal sums are): every chunk writes its own rows, so the result does not
    depend on the timing."""
    T, V = frames.shape[0], frames.shape[1]
    outs = [np.full(T, np.nan) for _ in thetas]
    off = np.asarray(offset, np.float64).reshape(-1)
    mask = np.ones(T, bool) if rows is None else np.zeros(T, bool)
    if rows is not None:
        mask[np.asarray(rows, np.int64)] = True
    flat = frames.reshape(T, -1)

    def work(sl) -> None:
        m = mask[sl]
        idx = sl if m.all() else np.arange(sl.start, sl.stop)[m]
        X = np.subtract(flat[idx], off, dtype=np.float64)
        for out, theta in zip(outs, thetas):
            R = A[idx] @ theta
            np.subtract(X, R, out=R)
            out[idx] = np.einsum("ij,ij->i", R, R) / V

    todo = [sl for sl in chunks(T, V, frames=SUM_FRAMES) if mask[sl].any()]
    with one_blas_thread():
        parallel_map(work, todo)
    return outs


def residuals(frames, A: np.ndarray, theta: np.ndarray, offset: np.ndarray, idx, dtype=np.float32) -> np.ndarray:
    """Residuals ``F_j − (a_j Θ + n0)`` of the frames ``idx``, (len(idx), 3V) in ``dtype``
    (chunks shared out to the cores as in :func:`frame_mses`)."""
    idx = np.asarray(idx, np.int64)
    V = frames.shape[1]
    off = np.asarray(offset, np.float64).reshape(-1)
    out = np.empty((len(idx), 3 * V), dtype)
    step = max(1, min(SUM_FRAMES, CHUNK_BYTES // (24 * V)))

    def work(s: int) -> None:
        sel = idx[s:s + step]
        R = np.asarray(frames[sel], np.float64).reshape(len(sel), -1) - off
        R -= A[sel] @ theta
        out[s:s + len(sel)] = R

    with one_blas_thread():
        parallel_map(work, list(range(0, len(idx), step)))
    return out


def project(frames, offset: np.ndarray, basis: np.ndarray, rows=None, dtype=None) -> np.ndarray:
    """``(F_j − n0) · basis_i`` for every frame: (T, n) with basis (n, 3V).

    A float32 capture is projected in float32 (the sums run over one frame's coordinates, whose
    rounding is far below capture noise), which halves the bytes read per frame; ``dtype``
    float64 forces float64 (where the projections feed a difference of large sums, as in
    :func:`mse_from_projections`)."""
    T, V = frames.shape[0], frames.shape[1]
    out = np.zeros((T, basis.shape[0]))
    dt = np.float32 if frames.dtype == np.float32 else np.float64
    if dtype is not None:
        dt = np.dtype(dtype).type
    off = np.asarray(offset, dt).reshape(-1)
    B = np.ascontiguousarray(np.asarray(basis, dt).T)
    flat = frames.reshape(T, -1)
    for sl in chunks(T, V):
        out[sl] = np.subtract(flat[sl], off, dtype=dt) @ B
    return out


def frame_sq(frames, offset: np.ndarray) -> np.ndarray:
    """``|F_j − n0|²`` per frame (T,), in float64, chunk by chunk."""
    T, V = frames.shape[0], frames.shape[1]
    off = np.asarray(offset, np.float64).reshape(-1)
    flat = frames.reshape(T, -1)
    out = np.empty(T)
    for sl in chunks(T, V):
        X = np.subtract(flat[sl], off, dtype=np.float64)
        out[sl] = np.einsum("ij,ij->i", X, X)
    return out


def mse_from_projections(sq: np.ndarray, P: np.ndarray, A: np.ndarray, theta: np.ndarray, V: int) -> np.ndarray:
    """:func:`frame_mse` without a pass over the frames: ``|x − aΘ|² = |x|² − 2 a·(Θx) +
    aᵀ(ΘΘᵀ)a`` from each frame's ``sq = |x|²`` (:func:`frame_sq`) and float64 projections
    ``P = xΘᵀ`` (T, n). In float64 the cancellation costs ~1e-14 of |x|², far below a capture's
    residual at its noise floor (~1e-8 of |x|² at noise 1e-4 of the face)."""
    M = theta @ theta.T
    quad = np.einsum("ti,ij,tj->t", A, M, A, optimize=True)
    return np.maximum(sq - 2.0 * np.einsum("ti,ti->t", A, P) + quad, 0.0) / V


def check_frames(frames, V: int) -> np.ndarray:
    """The capture as a (T, V, 3) float array (float32 stays float32; no copy when possible)."""
    arr = np.asarray(frames)
    if arr.dtype.kind not in "fiu":
        raise BlendrigError(f"frames must be a numeric array; got dtype {arr.dtype}")
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float64)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise BlendrigError(f"frames must have shape (T, V, 3); got {arr.shape}")
    if arr.shape[1] != V:
        raise BlendrigError(
            f"capture frames have {arr.shape[1]} vertices but the template has {V}: the capture's "
            "topology differs from the template's (carrying a template onto another topology is "
            "not supported here; remesh the capture or the template first)")
    return arr
