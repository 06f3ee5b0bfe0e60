"""The linear least-squares machinery shared by every weight solver.

For observed vertex coordinates x = f − b0 (the delta form, paper 001 eq. 2) and the stacked
target deltas D (3L, n), the weighted data term is ``Σ_v c_v |D_v w − x_v|²``. Its normal
equations ``G w = h`` with ``G = DᵀCD`` and ``h = DᵀCx`` are what every solver here works on:
G (n×n) is built once per rig / vertex subset / confidence vector and cached in ``rig.cache``
together with its inverse (per L2 weight), so a frame costs one projection ``Dᵀ C x`` (a BLAS
matrix product over all frames at once) and an n×n solve. This is the pseudo-inverse weight
update of paper 000 §3.2.3 (eq. 12), computed without ever forming the pseudo-inverse.

Frames are processed in cache-sized chunks so a long take never needs a second copy of itself,
and the neutral is subtracted before the product so float32 frames keep their precision. float32
frames are projected in float32 (the product at the frames' own width, half the bytes and
twice the rate of float64) over blocks of ``F32_BLOCK`` coordinates whose partial sums are
added in float64: short float32 sums keep the box QP's optimum at the float64 one (objective
within ~1e-10 relative on a real take). Finiteness comes from the projections themselves (NaN
or inf in a frame reaches its row of h), so no pass checks the frames. A long take runs in one
part per core, each projected, solved and measured on its own thread.

A face rig's targets are local (an eyelid target moves the eyelid): most of D is exact zeros.
When it pays, the coordinates are cut into segments of whole blocks, each with the targets that
move in it (:func:`_segments`), and both products run segment by segment over those targets
only; coordinates no target moves take no part in them. Skipping exact zeros adds nothing to
any sum (only BLAS's float32 round-off falls differently), at a third of the work on a real
ARKit-channel rig. NaN or inf in a coordinate no target moves cannot reach h: ``project`` checks those
coordinates, ``stream`` finds them in its measuring pass, which reads every coordinate.

Only numpy runs here, and the measuring pass's one compiled loop (``_boxqp.measure``: the
differences, squares, sums and largest distance of a chunk in one pass without the GIL; numpy's
passes where the extension was not built): importing the solver and the first solve load no
JIT and compile nothing.
"""

from __future__ import annotations

import hashlib
import warnings

import numpy as np

from ..errors import BlendrigError
from ..evaluate import basis, expanded_names
from ..rig import Rig
from ._pivoting import _boxqp
from .result import SolveWarning

__all__ = ["LinearSystem", "linear_system", "solve_unconstrained", "check_nan", "penalty"]

# Bytes of frame data handled per chunk: each chunk is read, projected and later measured while
# it sits in cache (small enough for a core's share of the last-level cache).
CHUNK_BYTES = 2 << 20
# A float32 system's products run over blocks of this many coordinates: each block's partial
# sums are float32 (short sums, so a few units of float32 round-off), the blocks are added in
# float64. On a real take this keeps the box QP's optimum within ~1e-10 (relative objective) of
# the float64 one at the cost of one float32 product.
F32_BLOCK = 64
# On frames of at least LARGE_FRAME coordinates (a 26k-vertex face) a chunk holds at least
# MIN_FRAMES frames: every chunk reads all of the deltas (tens of MB there) once per product.
MIN_FRAMES = 64
LARGE_FRAME = 1 << 14
# Takes of at least this many frames run in parts, one per core, each part projected, solved and
# measured on its own thread (numpy and BLAS release the GIL; BLAS stays on one thread each).
PARALLEL_MIN_FRAMES = 512
# Sparse products (see _segments): used when they cost at most this share of the dense ones, in
# units of one block of coordinates times one target, with SEGMENT_COST such units charged per
# segment for its numpy calls.
SPARSE_MAX = 0.8
SEGMENT_COST = 100
# Above this share of nonzero (block, target) pairs no cut pays: the search is not run.
SPARSE_DENSITY = 0.6
# A sparse system's chunks are larger: its products read a part of each frame, and each chunk
# pays every segment's numpy calls.
SPARSE_CHUNK_BYTES = 4 << 20
# Chunks of fewer frames take the dense products: a segment's numpy calls cost more than the
# zeros they skip (one frame of facecap: 0.69 ms sparse, 0.54 ms dense).
SPARSE_MIN_FRAMES = 32
# A segment spans at most this many blocks (bounds the search's work on a 26k-vertex face).
SEGMENT_BLOCKS = 96
# G counts as rank-deficient when its smallest eigenvalue is below this fraction of the largest.
RANK_RTOL = 1e-12
# The ridge then added, as a fraction of the largest eigenvalue.
RIDGE = 1e-10


def _digest(arr) -> str | None:
    if arr is None:
        return None
    arr = np.ascontiguousarray(arr)
    return hashlib.sha1(arr.view(np.uint8)).hexdigest() + str(arr.dtype) + str(arr.shape)


class LinearSystem:
    """Normal equations of one rig over a set of terms, observed vertices and confidences.

    Parameters
    ----------
    rig : Rig
    terms : (n,) int array
        Rows of ``basis(rig)`` minus one: base targets are 0..K-1, then in-betweens and
        combinations in :func:`blendrig.evaluate.expanded_names` order.
    vertices : (L,) int array or None
        Observed vertices (None: all V).
    confidences : (L,) array or None
        Per observed vertex weight c_v >= 0.
    dtype : float32 or float64
        Precision of the per-frame products (G itself is always float64).

    Attributes
    ----------
    G : (n, n) array        DᵀCD, plus ``ridge`` on the diagonal
    ridge : float           0 unless the rig was rank-deficient on these vertices
    """

    def __init__(self, rig: Rig, terms: np.ndarray, vertices, confidences, dtype):
        self.rig = rig
        self.terms = np.asarray(terms, dtype=np.int64)
        self.vertices = vertices
        self.dtype = np.dtype(dtype)
        self.L = rig.V if vertices is None else len(vertices)
        B64 = basis(rig, np.float64)
        B = basis(rig, self.dtype)
        n = len(self.terms)
        contiguous = n > 0 and np.array_equal(self.terms, np.arange(self.terms[0], self.terms[0] + n))
        rows = slice(1 + self.terms[0], 1 + self.terms[0] + n) if contiguous else 1 + self.terms
        if vertices is None:
            self.Dt = B[rows]  # (n, 3L), a view when the terms are contiguous
            self.offset = B[0]
            Dt64 = B64[rows]
        else:
            coords = (np.asarray(vertices)[:, None] * 3 + np.arange(3)).ravel()
            self.Dt = np.ascontiguousarray(B[rows][:, coords])
            self.offset = np.ascontiguousarray(B[0, coords])
            Dt64 = B64[rows][:, coords]
        self.offset64 = np.asarray(self.offset, dtype=np.float64)
        self._Dt_offset = np.vstack([self.Dt, self.offset[None]])  # faces + neutral in one product
        self._zero = np.zeros_like(self.offset)
        self.cw = None if confidences is None else np.repeat(np.asarray(confidences, np.float64), 3)
        self._cv = np.ones(self.L) if confidences is None else np.asarray(confidences, np.float64)
        if self.cw is None:
            self.DCt = self.Dt
            G = Dt64 @ Dt64.T
        else:
            self.DCt = np.ascontiguousarray(self.Dt * self.cw.astype(self.dtype))
            G = (Dt64 * self.cw) @ Dt64.T
        G = 0.5 * (G + G.T)
        # Dᵀ C b0, so the products can run on raw float64 frames
        self.h0 = np.asarray(self.offset64 @ np.asarray(self.DCt, np.float64).T, dtype=np.float64)
        self.cv = self._cv.astype(self.dtype)
        if self.dtype == np.float32:
            # (nb, F32_BLOCK, n): the projection's blocks, zero-padded past 3L
            N = 3 * self.L
            nb = -(-N // F32_BLOCK)
            Db = np.zeros((nb * F32_BLOCK, n), np.float32)
            Db[:N] = self.DCt.T
            self._Db = Db.reshape(nb, F32_BLOCK, n)
            self.offset32 = self.offset64.astype(np.float32)
            self._Dc = _packed(self._Db)
        self._segs, self._covered, self._gaps = self._sparse(n)
        self.ridge, self.rank_note = self._check_rank(G)
        if self.ridge:
            G = G + self.ridge * np.eye(n)
        self.G = G
        self.G.flags.writeable = False
        self._inv: dict[float, np.ndarray] = {}

    def _sparse(self, n: int):
        """(segments, covered, gaps): the segments of the sparse products (None: dense), the
        coordinate ranges they cover and the ranges no target moves."""
        N = 3 * self.L
        found = _segments(self.Dt) if n and N else None
        if found is None:
            return None, [(0, N)], []
        segs = []
        for b0, b1, A in found:
            c0, c1 = b0 * F32_BLOCK, min(N, b1 * F32_BLOCK)
            full = len(A) == n
            cols = slice(None) if full else (slice(int(A[0]), int(A[-1]) + 1)
                                             if A[-1] - A[0] + 1 == len(A) else A)
            seg = {"c0": c0, "c1": c1, "nb": b1 - b0, "cols": cols,
                   "mcols": slice(None) if full else (slice(int(A[0]), n + 1) if A[-1] == n - 1
                                                      and isinstance(cols, slice) else np.append(A, n)),
                   "Dt": np.ascontiguousarray(self.Dt[A, c0:c1]),
                   "Dto": np.ascontiguousarray(self._Dt_offset[np.append(A, n), c0:c1])}
            if self.dtype == np.float32:
                seg["Db"] = np.ascontiguousarray(self._Db[b0:b1][:, :, A])
                seg["Dc"] = _packed(seg["Db"])
            else:
                seg["DCt"] = np.ascontiguousarray(self.DCt[A, c0:c1].T)
            segs.append(seg)
        covered, gaps, at = [], [], 0
        for seg in segs:
            if seg["c0"] > at:
                gaps.append((at, seg["c0"]))
            if covered and covered[-1][1] == seg["c0"]:
                covered[-1] = (covered[-1][0], seg["c1"])
            else:
                covered.append((seg["c0"], seg["c1"]))
            at = seg["c1"]
        if at < N:
            gaps.append((at, N))
        return segs, covered, gaps

    def warn_rank(self, l2: float = 0.0) -> None:
        """Say that the system was repaired, unless the caller's own ``l2`` already
        regularizes it at least as strongly as the repair's ridge."""
        if self.rank_note is not None and float(l2) < self.ridge:
            warnings.warn(self.rank_note, SolveWarning, stacklevel=4)

    def _check_rank(self, G: np.ndarray) -> tuple[float, str | None]:
        """(ridge, note): a small ridge and the note saying why when G is singular, else (0, None)."""
        n = G.shape[0]
        if n == 0:
            return 0.0, None
        eig = np.linalg.eigvalsh(G)
        top = float(eig[-1])
        if top > 0 and eig[0] > RANK_RTOL * top:
            return 0.0, None
        names = expanded_names(self.rig)
        label = [names[t] for t in self.terms]
        diag = np.diag(G)
        zero = [label[i] for i in np.flatnonzero(diag <= RANK_RTOL * max(top, 1e-300))]
        scale = np.sqrt(np.where(diag > 0, diag, 1.0))
        corr = G / scale[:, None] / scale[None, :]
        dup = [f"{label[i]}={label[j]}" for i, j in zip(*np.nonzero(np.triu(corr, 1) > 1 - 1e-9))]
        why = []
        if zero:
            why.append(f"targets with zero deltas on the observed vertices: {', '.join(zero[:8])}")
        if dup:
            why.append(f"duplicate targets: {', '.join(dup[:8])}")
        if 3 * self.L < n:
            why.append(f"only {3 * self.L} observed coordinates for {n} weights")
        if not why:
            why.append(f"condition number {top / max(eig[0], 1e-300):.3g}")
        ridge = RIDGE * top if top > 0 else 1.0
        return ridge, (f"the rig is rank-deficient ({'; '.join(why)}); adding a ridge of {ridge:.3g} "
                       f"to the normal equations (pass l2= to choose your own regularization)")

    # ------------------------------------------------------------------ per-frame products
    def _per_chunk(self) -> int:
        size = CHUNK_BYTES if self._segs is None else SPARSE_CHUNK_BYTES
        per = max(1, size // max(1, 3 * self.L * self.dtype.itemsize))
        return max(per, MIN_FRAMES) if 3 * self.L >= LARGE_FRAME else per

    def _chunks(self, frames, measure: bool = False, fused: bool = False):
        """Yield (start, stop, X (t, 3L) in self.dtype, raw, src), chunk after chunk.

        ``raw`` (frames of the system's dtype): X is the frames themselves (a view when it can
        be) and the neutral is folded into the products — ``Dᵀ(f − b0) = Dᵀf − Dᵀb0`` when
        projecting (float64 only: the float32 projection needs the small differences), the
        faces plus the neutral in one product when measuring (``measure``) — so nothing is
        copied. Otherwise X = f − b0 written into one scratch buffer reused by every chunk (X
        is only valid until the next chunk; a sparse system writes only the coordinates its
        targets move): float32 frames in a float64 system are widened exactly, a float32
        system rounds the difference once to float32. ``src`` is the chunk's frames (t, 3L).
        ``fused``: nothing is written, X is ``src`` (the compiled projection subtracts the
        neutral inside its products).
        """
        T = frames.shape[0]
        per = self._per_chunk()
        full = self.vertices is not None and frames.shape[1] != self.L
        N = 3 * self.L
        raw = fused or (frames.dtype == self.dtype and (measure or self.dtype == np.float64))
        buf = None
        if not raw:
            blocked = self.dtype == np.float32 and not measure
            width = self._Db.shape[0] * F32_BLOCK if blocked else N
            buf = np.zeros((min(per, T), width), self.dtype)  # the padding stays zero
            offset = self.offset32 if self.dtype == np.float32 else self.offset64
        for start in range(0, T, per):
            stop = min(T, start + per)
            block = frames[start:stop]
            if full:
                block = block[:, self.vertices]
            X = block.reshape(stop - start, N)
            if raw:
                yield start, stop, X, True, X
            else:
                out = buf[:stop - start, :N]
                ranges = self._covered if not measure and self._sparse_for(stop - start) else ((0, N),)
                for c0, c1 in ranges:
                    np.subtract(X[:, c0:c1], offset[c0:c1], out=out[:, c0:c1], casting="unsafe")
                yield start, stop, out, False, X

    def _project(self, X, raw, src=None):
        """(h (t, n), finite (t,)) of one chunk; ``src`` (the chunk's frames): also check the
        coordinates no target moves (a sparse system's products never read them)."""
        f32 = self.dtype == np.float32
        segs = self._segs if self._sparse_for(X.shape[0]) else None
        if segs is None:
            if f32:
                h = np.add.reduce(np.matmul(self._blocks(X, 0, self._Db.shape[0]), self._Db),
                                  axis=0, dtype=np.float64)
            else:
                h = X @ self.DCt.T
        else:
            h = np.zeros((X.shape[0], len(self.terms)))
            for seg in segs:
                if f32:
                    part = np.add.reduce(np.matmul(self._blocks(X, seg["c0"], seg["nb"]), seg["Db"]),
                                         axis=0, dtype=np.float64)
                else:
                    part = X[:, seg["c0"]:seg["c1"]] @ seg["DCt"]
                h[:, seg["cols"]] += part
        if raw and not f32:
            h -= self.h0
        # NaN/inf anywhere in a frame's observed coordinates reaches its row of h
        finite = np.isfinite(h).all(axis=1)
        if src is not None and segs is not None:
            for c0, c1 in self._gaps:  # a float64 sum: NaN/inf stays, float32 values never overflow
                finite &= np.isfinite(np.add.reduce(src[:, c0:c1], axis=1, dtype=np.float64))
        return h, finite

    def _project_fused(self, src, check_all: bool):
        """:meth:`_project` of one chunk of float32 frames ``src`` (t, 3L) by the compiled
        float32 block products, which subtract the neutral on the way."""
        t, N = src.shape
        src = np.ascontiguousarray(src)
        n = len(self.terms)
        segs = self._segs if self._sparse_for(t) else None
        h = np.zeros((t, n))
        if segs is None:
            Dc = self._Dc
            _boxqp.project(t, 0, N, N, src, self.offset32, Dc, Dc.shape[0], Dc.shape[2], n, h)
        for seg in segs or ():
            Dc, k = seg["Dc"], seg["Db"].shape[2]
            part = np.zeros((t, k))
            _boxqp.project(t, seg["c0"], seg["c1"] - seg["c0"], N, src, self.offset32, Dc,
                           Dc.shape[0], Dc.shape[2], k, part)
            h[:, seg["cols"]] += part
        finite = np.isfinite(h).all(axis=1)
        if check_all and segs is not None:
            for c0, c1 in self._gaps:
                finite &= np.isfinite(np.add.reduce(src[:, c0:c1], axis=1, dtype=np.float64))
        return h, finite

    def _sparse_for(self, t: int) -> bool:
        """Whether a chunk of t frames takes the sparse products."""
        return self._segs is not None and t >= SPARSE_MIN_FRAMES

    @staticmethod
    def _blocks(X, c0: int, nb: int):
        """(nb, t, F32_BLOCK) view of X's blocks from coordinate c0 (X's buffer is padded with
        zeros to whole blocks)."""
        return np.lib.stride_tricks.as_strided(
            X[:, c0:], (nb, X.shape[0], F32_BLOCK), (F32_BLOCK * X.itemsize, X.strides[0], X.itemsize))

    def project(self, frames, check_all: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``h = DᵀC(f − b0)`` per frame (T, n) and the mask of frames with NaN/inf (T,).

        ``check_all=False``: a sparse system does not check the coordinates no target moves
        (the caller measures every coordinate itself and finds them there)."""
        T = frames.shape[0]
        h = np.zeros((T, len(self.terms)))
        bad = np.zeros(T, bool)
        if (_boxqp is not None and _boxqp.BLOCK == F32_BLOCK and self.dtype == np.float32
                and frames.dtype == np.float32):
            # compiled: the differences from the neutral are taken inside the products
            for start, stop, _, _, src in self._chunks(frames, fused=True):
                hc, fin = self._project_fused(src, check_all)
                hc[~fin] = 0.0
                h[start:stop] = hc
                bad[start:stop] = ~fin
            return h, bad
        for start, stop, X, raw, src in self._chunks(frames):
            hc, fin = self._project(X, raw, src if check_all and self._gaps else None)
            hc[~fin] = 0.0
            h[start:stop] = hc
            bad[start:stop] = ~fin
        return h, bad

    def _scratch(self, T: int):
        """Buffers of one measuring pass: faces (t, 3L), squared distances (t, L), the faces'
        weights with a column of ones (t, n + 1) for a product that adds the neutral."""
        t = min(T, self._per_chunk())
        wx = np.ones((t, len(self.terms) + 1), self.dtype)
        return np.empty((t, 3 * self.L), self.dtype), np.empty((t, self.L), self.dtype), wx

    def _stats(self, X, raw, Wc, rows, scratch):
        """(rmse, max error, weighted squared error) (3, t) of chunk rows X[rows] against faces
        Wc (t, n), in the chunk's scratch buffers."""
        P, sq, wx = scratch
        t = len(rows)
        contiguous = rows[-1] - rows[0] + 1 == t
        Xr = X[rows[0]:rows[-1] + 1] if contiguous else X[rows]  # a view unless frames skip
        P = P[:t]
        n = len(self.terms)
        segs = self._segs if self._sparse_for(t) else None
        if raw:  # the neutral rides along in the product: one pass less over the chunk
            wx[:t, :n] = Wc
            if segs is None:
                np.matmul(wx[:t], self._Dt_offset, out=P)
            for seg in segs or ():
                np.matmul(wx[:t, seg["mcols"]], seg["Dto"], out=P[:, seg["c0"]:seg["c1"]])
        else:
            Wd = np.asarray(Wc, dtype=self.dtype)
            if segs is None:
                np.matmul(Wd, self.Dt, out=P)
            for seg in segs or ():
                np.matmul(Wd[:, seg["cols"]], seg["Dt"], out=P[:, seg["c0"]:seg["c1"]])
        if _boxqp is not None and Xr.flags.c_contiguous and Xr.dtype == P.dtype:
            # one compiled pass, without the GIL: differences, squares, sums and the largest
            for c0, c1 in self._gaps if segs is not None else ():
                P[:, c0:c1] = self.offset[c0:c1] if raw else 0.0
            out = np.empty((3, t))
            _boxqp.measure(t, self.L, Xr, P, None if self.cw is None else self._cv, out)
            np.sqrt(out[0] / self.L, out=out[0])
            np.sqrt(out[1], out=out[1])
            return out
        if segs is None:
            np.subtract(Xr, P, out=P)
        else:  # the products wrote the covered coordinates only
            for c0, c1 in self._covered:
                np.subtract(Xr[:, c0:c1], P[:, c0:c1], out=P[:, c0:c1])
            for c0, c1 in self._gaps:
                if raw:
                    np.subtract(Xr[:, c0:c1], self.offset[c0:c1], out=P[:, c0:c1])
                else:
                    P[:, c0:c1] = Xr[:, c0:c1]
        np.square(P, out=P)
        d2 = sq[:t]  # squared vertex distances (t, L)
        np.add(P[:, 0::3], P[:, 1::3], out=d2)
        d2 += P[:, 2::3]
        out = np.empty((3, t))
        out[2] = d2.sum(axis=1) if self.cw is None else d2 @ self.cv
        np.sqrt(out[2] / self.L if self.cw is None else d2.sum(axis=1) / self.L, out=out[0])
        np.sqrt(d2.max(axis=1), out=out[1])
        return out

    def residuals(self, frames, W: np.ndarray, skip: np.ndarray, progress=None, done: int = 0,
                  total: int | None = None):
        """Per frame (rmse, max vertex error, weighted squared error) of the faces ``W`` (T, n);
        ``progress(done + frames so far, total)`` after each chunk."""
        T = frames.shape[0]
        total = T if total is None else total
        out = np.full((3, T), np.nan)
        scratch = self._scratch(T)
        for start, stop, X, raw, _ in self._chunks(frames, measure=True):
            rows = np.flatnonzero(~skip[start:stop])
            if rows.size:
                out[:, start + rows] = self._stats(X, raw, W[start + rows], rows, scratch)
            if progress is not None:
                progress(done + stop, total)
        return out[0], out[1], out[2]

    def stream(self, frames, solve, on_bad, progress=None):
        """Project every frame, solve, then measure, chunk by chunk.

        A long take runs in parts (one per core, in threads; see ``PARALLEL_MIN_FRAMES``), the
        same parts with or without ``progress``: the result never depends on it.
        ``solve(h, frame_ids)`` maps the projections (t, n) of the finite frames of a part to
        their weights (t, n): one call per part, so a batched solver pays its per-call cost
        once or twice per take; ``on_bad()`` is called when a frame holds NaN/inf (it may
        raise); ``progress(done, T)`` after each chunk measured. Returns (W (T, n) with NaN rows
        for skipped frames, bad (T,), rmse, max error, weighted squared error).
        """
        T = frames.shape[0]
        W = np.full((T, len(self.terms)), np.nan)
        bad = np.zeros(T, bool)
        stats = np.full((3, T), np.nan)

        def part(a, b):
            sub = frames[a:b]
            h, bad[a:b] = self.project(sub, check_all=False)
            rows = np.flatnonzero(~bad[a:b])
            if rows.size == b - a:
                W[a:b] = solve(h, a + rows)
            elif rows.size:
                W[a + rows] = solve(h[rows], a + rows)
            stats[:, a:b] = self.residuals(sub, W[a:b], bad[a:b], progress, a, T)
            if self._gaps:  # NaN/inf where no target moves shows in the measure of every coordinate
                late = np.flatnonzero(~bad[a:b] & ~np.isfinite(stats[2, a:b]))
                if late.size:
                    bad[a + late] = True
                    W[a + late] = np.nan
                    stats[:, a + late] = np.nan

        edges = _parts(T)
        if progress is not None or len(edges) == 2:
            for a, b in zip(edges[:-1], edges[1:]):
                part(a, b)
        else:
            _in_threads(part, list(zip(edges[1:-1], edges[2:])), (edges[0], edges[1]))
        if bad.any():
            on_bad()
        return W, bad, stats[0], stats[1], stats[2]

    def inverse(self, l2: float) -> np.ndarray:
        """Cached ``(G + l2 I)⁻¹`` (symmetric, read-only)."""
        key = float(l2)
        if key not in self._inv:
            n = self.G.shape[0]
            H = np.linalg.inv(self.G + key * np.eye(n))
            H = 0.5 * (H + H.T)
            H.flags.writeable = False
            self._inv[key] = H
        return self._inv[key]


def linear_system(rig: Rig, terms, vertices=None, confidences=None, dtype=np.float64) -> LinearSystem:
    """The cached :class:`LinearSystem` of ``rig`` (one per terms / vertices / confidences / dtype)."""
    terms = np.asarray(terms, dtype=np.int64)
    key = ("solve.system", _digest(terms), _digest(vertices), _digest(confidences), np.dtype(dtype).str)
    if key not in rig.cache:
        rig.cache[key] = LinearSystem(rig, terms, vertices, confidences, dtype)
    return rig.cache[key]


def solve_unconstrained(system: LinearSystem, h: np.ndarray, l2: float = 0.0, target=None) -> np.ndarray:
    """Closed-form minimizers of ``Σ c|Dw − x|² + l2 |w − target|²`` for every row of ``h`` (T, n).

    ``w = (G + l2 I)⁻¹ (h + l2 target)``, by a solve (LU), which stays accurate where the rig is
    ill-conditioned.
    """
    rhs = h if not l2 or target is None else h + l2 * target
    if rhs.shape[0] == 0 or rhs.shape[1] == 0:
        return np.zeros_like(rhs)
    n = system.G.shape[0]
    return np.linalg.solve(system.G + float(l2) * np.eye(n), rhs.T).T


def check_nan(bad: np.ndarray, nan: str) -> np.ndarray:
    skipped = np.flatnonzero(bad)
    if skipped.size and nan == "error":
        raise BlendrigError(
            f"frames contain NaN or inf in {skipped.size} frame(s) (first: "
            f"{', '.join(map(str, skipped[:8]))}); pass nan='skip' to skip them")
    return skipped


def penalty(w, l2, target, l1) -> np.ndarray:
    """``l2 |w − target|² + l1 |w|₁`` per row of w (T, n)."""
    out = np.zeros(w.shape[0])
    if l2:
        out += l2 * np.sum((w if target is None else w - target) ** 2, axis=1)
    if l1:
        out += l1 * np.sum(np.abs(w), axis=1)
    return out


def _packed(Db: np.ndarray) -> np.ndarray:
    """(nb, F32_BLOCK, np) copy of the float32 blocks Db (nb, F32_BLOCK, n), zero columns up
    to np, the next multiple of 8: the layout of the compiled projection."""
    nb, b, n = Db.shape
    out = np.zeros((nb, b, -(-n // 8) * 8), np.float32)
    out[:, :, :n] = Db
    return out


def _in_threads(fn, others, mine) -> None:
    """``fn(*args)`` for each of ``others`` on a thread of its own and for ``mine`` on the
    calling thread; the first error raised by any of them is raised here after all have ended.
    (Plain threads, started per call: a thread costs ~0.1 ms, and a pool's module import
    (concurrent.futures) would cost a first call ~10 ms.)"""
    import threading

    errors: list[BaseException] = []

    def run(args):
        try:
            fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the calling thread
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(args,), name="blendrig-solve", daemon=True)
               for args in others]
    for th in threads:
        th.start()
    try:
        fn(*mine)
    finally:
        for th in threads:
            th.join()
    if errors:
        raise errors[0]


def _segments(Dt: np.ndarray):
    """The segments of a sparse system's products: [(first block, end block, targets (int64
    array, ascending))] over blocks of ``F32_BLOCK`` coordinates of Dt (n, 3L), or None when
    the dense products cost less.

    A block's targets are those with a nonzero delta in it; a segment (a run of blocks) works
    with the union of its blocks' targets, and costs its length times that union plus
    ``SEGMENT_COST``. Blocks no target moves need no segment. The cheapest cut into segments
    comes from a shortest-path recursion over the block edges (segments of at most
    ``SEGMENT_BLOCKS`` blocks).
    """
    n, N = Dt.shape
    nb = -(-N // F32_BLOCK)
    moves = np.zeros((n, nb * F32_BLOCK), bool)
    moves[:, :N] = Dt != 0
    act = moves.reshape(n, nb, F32_BLOCK).any(axis=2).T  # (nb, n)
    dense = nb * n + SEGMENT_COST
    if act.sum() > SPARSE_DENSITY * nb * n:
        return None
    best = np.full(nb + 1, np.inf)
    best[0] = 0.0
    start = np.zeros(nb + 1, np.int64)
    empty = ~act.any(axis=1)
    for j in range(1, nb + 1):
        lo = max(0, j - SEGMENT_BLOCKS)
        # union of blocks i..j-1 for every i in [lo, j), from the nearest one back
        sizes = np.logical_or.accumulate(act[lo:j][::-1], axis=0).sum(axis=1)[::-1]
        lengths = np.arange(j - lo, 0, -1)
        cost = best[lo:j] + lengths * sizes + SEGMENT_COST
        i = int(np.argmin(cost))
        best[j], start[j] = cost[i], lo + i
        if empty[j - 1] and best[j - 1] <= best[j]:
            best[j], start[j] = best[j - 1], -1  # block j-1 left out
    if best[nb] > SPARSE_MAX * dense:
        return None
    segs, j = [], nb
    while j > 0:
        if start[j] < 0:
            j -= 1
            continue
        i = int(start[j])
        segs.append((i, j, np.flatnonzero(act[i:j].any(axis=0))))
        j = i
    return segs[::-1]


def _parts(T: int) -> list[int]:
    """Edges of the parts a take of T frames runs in: one per core for a long take."""
    from ..threads import cores

    n = min(cores(), max(1, 2 * T // PARALLEL_MIN_FRAMES)) if T >= PARALLEL_MIN_FRAMES else 1
    return [T * i // n for i in range(n + 1)]
