"""Compressing a rig's targets (paper 001 §7.10): sparse storage, PCA truncation and a
low-rank block scheme, each under a worst-vertex-error tolerance in the rig's units.

Sizes are counted as a game would store them: float32 values, int32 indices. The baseline is
the dense delta matrix, K × V × 3 float32. The error of a method is the largest distance
between a target's delta and its compressed version over every target and vertex (each target
at weight 1); a weighted mix of targets errs by at most the weighted sum of those.

* ``sparse`` — per target, the vertices that move more than the tolerance (CSR: one int32
  index and three float32 values per kept vertex); exact within the tolerance by construction.
* ``pca`` — the delta matrix D (K, 3V) truncated to rank r by its SVD, ``D ≈ W S`` with W (K, r)
  and S (r, 3V); r the smallest rank whose worst vertex error is within the tolerance. The
  paper finds ~3:1 at most without visible loss: targets are already a compressed basis.
* ``blocks`` — vertices ordered by a spatial k-d split into blocks of at most ``block`` vertices;
  each block's (K, 3b) slice of D is stored as its own truncated SVD (rank chosen per block,
  0 for a still block). The low-rank blocks of [SILN11] without the hierarchy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig
from ..validate import check_choice

__all__ = ["METHODS", "Compressed", "compress", "compression_curve", "face_size", "parse_tolerance"]

METHODS = ("sparse", "pca", "blocks")
F32, I32 = 4, 4


def face_size(rig: Rig) -> float:
    """The diagonal of the neutral's bounding box (the "size of the face", rig units)."""
    return float(np.linalg.norm(np.ptp(rig.neutral, axis=0))) if rig.V else 0.0


def parse_tolerance(text, rig: Rig, name: str = "tolerance") -> float:
    """A tolerance in rig units: a number, or ``"0.5%"`` of :func:`face_size`. Must be > 0."""
    s = str(text).strip()
    try:
        v = float(s[:-1]) / 100.0 * face_size(rig) if s.endswith("%") else float(s)
    except ValueError:
        raise BlendrigError(f"{name} must be a number (rig units) or a percentage of the face "
                            f"size like 0.5%; got {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise BlendrigError(f"{name} must be > 0; got {text!r}")
    return v


@dataclass(frozen=True, eq=False)
class Compressed:
    """A compressed delta matrix.

    Attributes
    ----------
    method : str
    shape : (K, V)
    nbytes : int         the compressed size (float32 values, int32 indices)
    dense_nbytes : int   K·V·3·4
    max_error : float    worst vertex error over all targets (rig units)
    tolerance : float
    parts : dict         the method's arrays (see :meth:`deltas`)

    ``ratio`` is ``dense_nbytes / nbytes``.
    """

    method: str
    shape: tuple[int, int]
    nbytes: int
    dense_nbytes: int
    max_error: float
    tolerance: float
    parts: dict = field(repr=False)

    @property
    def ratio(self) -> float:
        return self.dense_nbytes / max(self.nbytes, 1)

    def deltas(self) -> np.ndarray:
        """(K, V, 3) the decompressed deltas."""
        K, V = self.shape
        p = self.parts
        if self.method == "sparse":
            out = np.zeros((K, V, 3))
            for k in range(K):
                a, b = p["offsets"][k], p["offsets"][k + 1]
                out[k, p["indices"][a:b]] = p["values"][a:b]
            return out
        if self.method == "pca":
            return (p["weights"] @ p["basis"]).reshape(K, V, 3)
        out = np.zeros((K, V, 3))
        for ids, w, s in zip(p["blocks"], p["weights"], p["bases"]):
            if w.shape[1]:
                out[:, ids] = (w @ s).reshape(K, len(ids), 3)
        return out

    def to_rig(self, rig: Rig) -> Rig:
        """``rig`` with its deltas replaced by the decompressed ones (a plain rig any viewer
        plays; masks are already applied, so they are dropped)."""
        return rig.replace(deltas=self.deltas(), masks=None)

    def arrays(self) -> dict:
        """The compressed form as flat float32/int32 arrays (what ``nbytes`` counts)."""
        p = self.parts
        if self.method == "sparse":
            return {"offsets": p["offsets"], "indices": p["indices"], "values": p["values"]}
        if self.method == "pca":
            return {"weights": p["weights"], "basis": p["basis"]}
        ranks = np.array([w.shape[1] for w in p["weights"]], np.int32)
        sizes = np.array([len(i) for i in p["blocks"]], np.int32)
        return {"order": np.concatenate(p["blocks"]).astype(np.int32), "sizes": sizes, "ranks": ranks,
                "weights": np.concatenate([w.ravel() for w in p["weights"]]).astype(np.float32),
                "bases": np.concatenate([s.ravel() for s in p["bases"]]).astype(np.float32)}


def _worst(D: np.ndarray, approx: np.ndarray) -> float:
    e = (D - approx).reshape(D.shape[0], -1, 3)
    return float(np.sqrt((e * e).sum(axis=2)).max()) if e.size else 0.0


def _deltas(rig: Rig) -> np.ndarray:
    """(K, V, 3) the masked deltas (a muted target keeps its shape: muting is a switch)."""
    from ..evaluate import basis

    return np.asarray(basis(rig)[1 : 1 + rig.K]).reshape(rig.K, rig.V, 3)


def _sparse(D: np.ndarray, tol: float) -> tuple[dict, int]:
    K, V, _ = D.shape
    mag = np.sqrt((D * D).sum(axis=2))
    offsets, idx, vals = [0], [], []
    for k in range(K):
        keep = np.flatnonzero(mag[k] > tol)
        idx.append(keep.astype(np.int32))
        vals.append(D[k, keep].astype(np.float32))
        offsets.append(offsets[-1] + keep.size)
    parts = {"offsets": np.array(offsets, np.int32), "indices": np.concatenate(idx),
             "values": np.concatenate(vals)}
    return parts, (K + 1) * I32 + offsets[-1] * (I32 + 3 * F32)


def _svd(A: np.ndarray):
    """(u·s (K, n), vt (n, 3V)) of the (K, 3V) matrix A through its K×K Gram matrix (K is the
    small side)."""
    lam, vec = np.linalg.eigh(A @ A.T)
    order = np.argsort(lam)[::-1]
    lam, vec = np.maximum(lam[order], 0.0), vec[:, order]
    s = np.sqrt(lam)
    keep = s > (s[0] * 1e-7 if s.size and s[0] > 0 else np.inf)  # below: rounding of the Gram product
    vt = (vec[:, keep].T @ A) / s[keep, None]
    return vec[:, keep] * s[keep], vt


def _lowrank(A: np.ndarray, tol: float, nverts: int, factors=None) -> tuple[np.ndarray, np.ndarray]:
    """(W (K, r), S (r, n)) the smallest rank whose worst vertex error is within ``tol``."""
    K = A.shape[0]
    if not np.any(A):
        return np.zeros((K, 0)), np.zeros((0, A.shape[1]))
    W, S = _svd(A) if factors is None else factors

    def err(r):
        R = A - W[:, :r] @ S[:r]
        return np.sqrt((R.reshape(K, nverts, 3) ** 2).sum(axis=2)).max()

    lo, hi = 0, W.shape[1]  # err(hi) is 0 up to rounding; find the smallest r with err <= tol
    if err(0) <= tol:
        return np.zeros((K, 0)), np.zeros((0, A.shape[1]))
    # bisection: err(hi) <= tol holds throughout, so the rank found always meets the
    # tolerance; it is the smallest one where the worst error falls with the rank (it nearly always does)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if err(mid) <= tol else (mid, hi)
    return W[:, :hi].astype(np.float32), S[:hi].astype(np.float32)


def _kd_blocks(points: np.ndarray, ids: np.ndarray, block: int) -> list[np.ndarray]:
    if len(ids) <= block:
        return [ids]
    p = points[ids]
    axis = int(np.argmax(np.ptp(p, axis=0)))
    order = ids[np.argsort(p[:, axis], kind="stable")]
    half = len(order) // 2
    return _kd_blocks(points, order[:half], block) + _kd_blocks(points, order[half:], block)


def compress(rig: Rig, method: str = "sparse", tolerance: float = 1e-3, *, rank: int | None = None,
             block: int = 256) -> Compressed:
    """Compress ``rig``'s target deltas with ``method`` under a worst-vertex-error ``tolerance``.

    Parameters
    ----------
    rig : Rig
        Its linear part (masked deltas; in-betweens and combinations are not compressed).
    method : "sparse", "pca" or "blocks"
    tolerance : float
        Worst vertex error allowed, rig units (> 0).
    rank : int, optional
        ``pca`` only: a fixed rank instead of the one the tolerance needs.
    block : int
        ``blocks`` only: the most vertices per block (>= 8).

    Returns
    -------
    Compressed
    """
    check_choice(method, "method", METHODS)
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    tol = float(tolerance) if isinstance(tolerance, (int, float, np.number)) else float("nan")
    if not (np.isfinite(tol) and tol > 0):
        raise BlendrigError(f"tolerance must be a positive number (rig units); got {tolerance!r}")
    if rig.K == 0:
        raise BlendrigError("the rig has no targets to compress")
    K, V = rig.K, rig.V
    D = _deltas(rig)
    dense = K * V * 3 * F32
    if method == "sparse":
        parts, nbytes = _sparse(D, tol)
    elif method == "pca":
        A = D.reshape(K, -1)
        key = ("compress_svd",)
        if key not in rig.cache:  # one factorization serves every tolerance of a curve
            rig.cache[key] = _svd(A)
        factors = rig.cache[key]
        if rank is None:
            W, S = _lowrank(A, tol, V, factors)
        else:
            if not (isinstance(rank, (int, np.integer)) and 1 <= rank <= K):
                raise BlendrigError(f"rank must be an integer in 1..{K}; got {rank!r}")
            W, S = factors[0][:, :rank].astype(np.float32), factors[1][:rank].astype(np.float32)
        parts = {"weights": W, "basis": S}
        nbytes = (W.size + S.size) * F32
    else:
        if not (isinstance(block, (int, np.integer)) and block >= 8):
            raise BlendrigError(f"block must be an integer >= 8; got {block!r}")
        from ..threads import one_blas_thread

        blocks = _kd_blocks(rig.neutral, np.arange(V), int(block))
        Ws, Ss = [], []
        # many tiny SVDs: threaded BLAS only adds start-up and spinning (see blendrig.threads)
        with one_blas_thread():
            for ids in blocks:
                W, S = _lowrank(D[:, ids].reshape(K, -1), tol, len(ids))
                Ws.append(W)
                Ss.append(S)
        parts = {"blocks": blocks, "weights": Ws, "bases": Ss}
        # per block: its size and rank (int32), the factors; plus the vertex order (int32 per vertex)
        nbytes = V * I32 + 2 * I32 * len(blocks) + sum((w.size + s.size) * F32 for w, s in zip(Ws, Ss))
    c = Compressed(method, (K, V), int(nbytes), int(dense), 0.0, tol, parts)
    object.__setattr__(c, "max_error", _worst(D, c.deltas()))
    return c


def compression_curve(rig: Rig, method: str, tolerances) -> list[dict]:
    """``[{tolerance, ratio, max_error, nbytes}]`` of :func:`compress` at each tolerance (the
    size-ratio against worst-error curve of §7.10)."""
    out = []
    for t in np.atleast_1d(np.asarray(tolerances, dtype=np.float64)):
        c = compress(rig, method, float(t))
        out.append({"tolerance": float(t), "ratio": c.ratio, "max_error": c.max_error, "nbytes": c.nbytes})
    return out
