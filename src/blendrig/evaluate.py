"""Evaluate a rig: ``f = b0 + sum_k w_k d_k`` plus in-betweens and combination shapes.

Every extra shape is a linear term once its *derived weight* is known, so evaluation is

1. ``expand_weights``: slider weights (T,K) -> derived weights (T,K_all) over the base targets,
   the in-betweens and the combinations (in that order, the glTF morph-target order);
2. one matrix product ``[1 | W_all] @ [b0 ; D_all]`` with the neutral folded in (the stacked
   basis is built once per rig and dtype and cached on the rig).

Piecewise-linear in-betweens (Maya style, paper 001 §3.2): for a target with in-betweens at
weights x_1 < ... (and the full shape at 1), the knots are {0, x_i, 1} and the shape at slider
value w is the linear interpolation between the two knots around w (extrapolated linearly
beyond the first and last knot). That is a hat-function weight per knot shape, which is what a
plain glTF player needs to play the extra morph targets correctly.

Targets whose deltas are mostly exact zeros may be kept in sparse (CSR) form; the sparse part is
used for single frames and short batches, where reading fewer bytes wins over BLAS efficiency.
"""

from __future__ import annotations

import numpy as np

from ._validate import as_array
from .errors import BlendrigError, ShapeError
from .rig import Rig

__all__ = ["evaluate", "expand_weights", "expanded_names", "basis", "Evaluator"]

# A target is stored sparse when at most this fraction of its entries is non-zero.
SPARSE_DENSITY = 0.35
# Batches of at most this many frames use the sparse part (memory-bound regime).
SPARSE_MAX_FRAMES = 16


def expanded_names(rig: Rig) -> tuple[str, ...]:
    """Names of all linear terms: base targets, in-betweens (``t@0.50``), combinations (``a*b``)."""
    return rig.names + tuple(b.name for b in rig.inbetweens) + tuple(c.name for c in rig.combinations)


def _knot_table(rig: Rig):
    """Per target with in-betweens: (target index, knots (n,), term index of each knot shape)."""
    key = "knots"
    if key not in rig.cache:
        table = []
        by_target: dict[str, list[tuple[float, int]]] = {}
        for j, b in enumerate(rig.inbetweens):
            by_target.setdefault(b.target, []).append((b.weight, rig.K + j))
        for target, items in by_target.items():
            k = rig.index(target)
            items = sorted(items + [(1.0, k)])
            knots = np.array([0.0] + [w for w, _ in items])
            order = np.argsort(knots, kind="stable")
            knots = knots[order]
            terms = np.array([-1] + [t for _, t in items])[order]  # -1: the neutral knot (zero shape)
            table.append((k, knots, terms))
        rig.cache[key] = table
    return rig.cache[key]


def _prepare_weights(rig: Rig, weights) -> tuple[np.ndarray, bool]:
    w = as_array(weights, "weights", (None,) * np.ndim(weights))
    single = w.ndim == 1
    if w.ndim not in (1, 2) or w.shape[-1] != rig.K:
        raise ShapeError(f"weights must have shape (K,) or (T, K) with K={rig.K}; got {w.shape}")
    return (w[None] if single else w), single


def expand_weights(rig: Rig, weights) -> np.ndarray:
    """Derived weights (T, K_all) (or (K_all,)) for every linear term of the rig.

    Mute flags zero a target (and its in-betweens and combinations).
    """
    w, single = _prepare_weights(rig, weights)
    out = _expand(rig, w)
    return out[0] if single else out


def _expand(rig: Rig, w: np.ndarray) -> np.ndarray:
    T, K = w.shape
    if rig.muted.any():
        w = w * ~rig.muted
    n_all = K + len(rig.inbetweens) + len(rig.combinations)
    if n_all == K:
        return w
    out = np.zeros((T, n_all))
    out[:, :K] = w
    for k, knots, terms in _knot_table(rig):
        x = w[:, k]
        seg = np.clip(np.searchsorted(knots, x, side="right"), 1, len(knots) - 1)
        lo, hi = knots[seg - 1], knots[seg]
        t = (x - lo) / (hi - lo)
        out[:, k] = 0.0
        rows = np.arange(T)
        for side, coef in ((seg - 1, 1.0 - t), (seg, t)):
            term = terms[side]
            ok = term >= 0
            np.add.at(out, (rows[ok], term[ok]), coef[ok])
    base = K + len(rig.inbetweens)
    for j, c in enumerate(rig.combinations):
        idx = [rig.index(m) for m in c.members]
        out[:, base + j] = np.prod(w[:, idx], axis=1) if c.method == "product" else np.min(w[:, idx], axis=1)
    return out


def basis(rig: Rig, dtype=np.float64) -> np.ndarray:
    """The stacked basis (1 + K_all, 3V): row 0 the neutral, then every term's masked delta."""
    dtype = np.dtype(dtype)
    key = ("basis", dtype.str)
    if key not in rig.cache:
        rows = [rig.neutral.reshape(1, -1)]
        d = rig.deltas
        if any(m is not None for m in rig.masks):
            d = np.array(d)
            for i, m in enumerate(rig.masks):
                if m is not None:
                    d[i] *= m[:, None]
        rows.append(d.reshape(rig.K, -1))
        for b in rig.inbetweens:
            m = rig.masks[rig.index(b.target)]
            rows.append((b.delta if m is None else b.delta * m[:, None]).reshape(1, -1))
        for c in rig.combinations:
            rows.append(c.delta.reshape(1, -1))
        B = np.ascontiguousarray(np.concatenate(rows, axis=0), dtype=dtype)
        B.flags.writeable = False
        rig.cache[key] = B
    return rig.cache[key]


class Evaluator:
    """Reusable evaluator of one rig in one dtype, with an optional sparse part.

    Parameters
    ----------
    rig : Rig
    dtype : float32 or float64
    sparse : "auto", True or False
        "auto" stores a term sparse when at most ``SPARSE_DENSITY`` of its entries exceed
        ``tol`` in magnitude and uses the sparse part for short batches.
    tol : float
        Entries with ``|value| <= tol`` are dropped from sparse terms. 0 (the default) drops only
        exact zeros and is lossless; a positive value trades accuracy for speed explicitly.
    """

    def __init__(self, rig: Rig, dtype=np.float64, *, sparse="auto", tol: float = 0.0):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        self.rig = rig
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise BlendrigError(f"dtype must be float32 or float64; got {self.dtype}")
        if sparse not in ("auto", True, False):
            raise BlendrigError(f"sparse must be 'auto', True or False; got {sparse!r}")
        if not tol >= 0:
            raise BlendrigError(f"tol must be >= 0; got {tol}")
        self.B = basis(rig, self.dtype)
        self._split = None
        if sparse is not False:
            self._split = self._build_sparse(sparse is True, float(tol))

    def _build_sparse(self, force: bool, tol: float):
        import scipy.sparse as sp

        terms = self.B[1:]
        keep = np.abs(terms) > tol
        density = keep.mean(axis=1) if terms.size else np.zeros(0)
        sparse_rows = np.flatnonzero(density <= (1.0 if force else SPARSE_DENSITY))
        if sparse_rows.size == 0:
            return None
        dense_rows = np.setdiff1d(np.arange(terms.shape[0]), sparse_rows)
        sub = np.where(keep[sparse_rows], terms[sparse_rows], 0)
        S = sp.csr_matrix(sub.astype(self.dtype))
        # Transposed (3V, n_sparse) CSR: y = S^T w walks rows of the output once.
        ST = sp.csr_matrix(S.T)
        Bd = np.ascontiguousarray(np.concatenate([self.B[:1], terms[dense_rows]]))
        return dense_rows, sparse_rows, Bd, ST

    def __call__(self, weights, out: np.ndarray | None = None) -> np.ndarray:
        """Frames (T,V,3) for weights (T,K), or (V,3) for (K,)."""
        rig = self.rig
        w, single = _prepare_weights(rig, weights)
        T = w.shape[0]
        W = _expand(rig, w)
        shape = (T, rig.V, 3)
        if out is None:
            out = np.empty(shape, self.dtype)
        else:
            want = shape[1:] if single else shape
            if not isinstance(out, np.ndarray) or out.shape != want or out.dtype != self.dtype or not out.flags.c_contiguous:
                got = f"{out.dtype} {out.shape}" if isinstance(out, np.ndarray) else type(out).__name__
                raise ShapeError(f"out must be a C-contiguous {self.dtype} array of shape {want}; got {got}")
            if not out.flags.writeable:
                raise ShapeError("out must be writeable")
        flat = out.reshape(T, 3 * rig.V)
        if self._split is not None and T <= SPARSE_MAX_FRAMES:
            dense_rows, sparse_rows, Bd, ST = self._split
            W1 = np.empty((T, 1 + dense_rows.size), self.dtype)
            W1[:, 0] = 1.0
            W1[:, 1:] = W[:, dense_rows]
            np.matmul(W1, Bd, out=flat)
            ws = W[:, sparse_rows].astype(self.dtype)
            for t in range(T):
                flat[t] += ST @ ws[t]
        else:
            W1 = np.empty((T, 1 + W.shape[1]), self.dtype)
            W1[:, 0] = 1.0
            W1[:, 1:] = W
            np.matmul(W1, self.B, out=flat)
        return out[0] if single and out.ndim == 3 else out


def evaluate(rig: Rig, weights, out: np.ndarray | None = None, *, dtype=None) -> np.ndarray:
    """Evaluate ``rig`` at ``weights``.

    Parameters
    ----------
    rig : Rig
    weights : (K,) or (T, K) array
        Slider values in the rig's target order.
    out : (V, 3) or (T, V, 3) array, optional
        Reused output (C-contiguous, float32 or float64); its dtype sets the precision.
    dtype : float32 or float64, optional
        Output precision when ``out`` is not given (default float64).

    Returns
    -------
    (V, 3) or (T, V, 3) array

    Examples
    --------
    >>> frames = evaluate(rig, np.zeros((10, rig.K)))   # doctest: +SKIP
    """
    if dtype is None:
        dtype = out.dtype if isinstance(out, np.ndarray) else np.float64
    key = ("evaluator", np.dtype(dtype).str)
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if key not in rig.cache:
        rig.cache[key] = Evaluator(rig, dtype)
    return rig.cache[key](weights, out=out)
