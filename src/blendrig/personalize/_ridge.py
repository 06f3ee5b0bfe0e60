"""Choosing the ridge (and the left/right tie) on held-out blocks of frames (private).

The coordinates of Θ are independent least-squares problems sharing AᵀA and the ridge, so the
held-out error per coordinate is estimated on a fixed random subset of them (``CV_COLUMNS``),
and each fold's error follows from its normal sums alone (:func:`.lsq.heldout_sse`), with no
pass over the frames.

Every ridge on the grid is solved from ONE eigendecomposition per fold. The neutral (row 0) is
not regularized, so it is eliminated first: with ``G = [[g00, gᵀ], [g, G_r]]`` and right side
``[r0; r_r]``, the targets solve ``(S + λI) x_r = r_r − g r0/g00 + λ p_r`` with the Schur
complement ``S = G_r − g gᵀ/g00``, and ``x0 = (r0 − gᵀ x_r)/g00``. In S's eigenbasis
``S = U diag(e) Uᵀ`` that system is diagonal: ``x_r = U (c + λ q)/(e + λ)`` with ``c = Uᵀ(…)``
and ``q = Uᵀ p_r`` formed once; with Gram matrices of c, q and the held-out sums a grid point
costs O(K²), with no Θ built and no pass over frames. Those Gram matrices of every fold come
from one symmetric product of the stacked per-fold sums and the prior (:class:`_FoldPaths`).

:class:`FoldSums` holds the per-block sums of a session (one pass over the capture), from which
any set of excluded frames is removed by subtracting those frames' own sums.
"""

from __future__ import annotations

import numpy as np

from . import lsq

# Coordinates used to choose the ridge strength.
CV_COLUMNS = 2000


def cv_columns(n: int) -> np.ndarray:
    """A fixed random subset of at most CV_COLUMNS of the n coordinates (all when fewer)."""
    if n <= CV_COLUMNS:
        return np.arange(n)
    return np.sort(np.random.default_rng(0).choice(n, CV_COLUMNS, replace=False))


def fold_count(n_train: int, folds: int = 5) -> int:
    """Cross-validation blocks for ``n_train`` training frames: ``folds``, at least 2 and at
    most one per 2 frames; 1 (no cross-validation) under 4 frames."""
    return max(2, min(int(folds), n_train // 2)) if n_train >= 4 else 1


def fold_groups(rows: np.ndarray, n: int, T: int) -> np.ndarray:
    """Group id per frame: ``n`` contiguous blocks of ``rows`` (neighbouring frames are alike,
    so random folds would leak), -1 elsewhere."""
    groups = np.full(T, -1)
    for g, blk in enumerate(np.array_split(rows, n)):
        groups[blk] = g
    return groups


class FoldSums:
    """Normal sums of the training frames per cross-validation block, formed in one pass; the
    sums without some frames are these minus those frames' own (a cheap pass over few frames)."""

    def __init__(self, frames, A, offset, train, folds: int = 5):
        self.frames, self.A, self.offset = frames, A, offset
        T = len(A)
        self.n = fold_count(len(train), folds)
        self.groups = fold_groups(train, self.n, T)
        self.parts = lsq.accumulate(frames, A, offset, self.groups, self.n)

    def without(self, frames_out) -> list:
        out = np.asarray(frames_out, np.int64)
        if out.size == 0:
            return self.parts
        g = np.full(len(self.groups), -1)
        g[out] = self.groups[out]
        minus = lsq.accumulate(self.frames, self.A, self.offset, g, self.n)
        return [p - m for p, m in zip(self.parts, minus)]


class _FoldPaths:
    """The ridge paths of every fold on the CV columns, from one Gram matrix of the sums.

    Fold f's ``Θ_f(λ) = base_f + M_f z_f(λ)`` with ``z = (c + λ q)/(e + λ)`` (module doc), and
    its held-out ``Σ|X − AΘ|² = a0 + 2⟨z, L⟩ + ⟨z, Q z⟩``. Every one of c, q, L and base is a
    fixed linear combination of the rows of three (n, cols) blocks: the training sums
    ``R = Σ_{g≠f} H_g``, the held-out sums ``H_f`` and the prior ``P``. So the Gram matrices of
    c, q and L that a grid point needs follow from the (3n, 3n) Gram matrix of those blocks,
    and every fold's blocks come from ONE Gram matrix of ``[H_1; …; H_m; P]`` (one symmetric
    product over the columns; the training blocks are sums of held-out ones). Cost: that one
    product, ``((m+1)n)²·cols/2``, against ~7 products of ``n²·cols`` per fold when each fold
    forms c, q and L itself; a grid point is then O(K²), all grid points at once."""

    def __init__(self, held: list, prior: np.ndarray, fixed: np.ndarray, cols: np.ndarray | None = None):
        """``held``: each fold's held-out sums (on all coordinates when ``cols`` picks the CV
        columns, else already on them); ``prior``: (n, len(cols)) on the CV columns."""
        m, n = len(held), prior.shape[0]
        Z = np.empty(((m + 1) * n, prior.shape[1]))
        sq = np.empty(m)
        for g, h in enumerate(held):
            if cols is None:
                Z[g * n:(g + 1) * n] = h.AtX
                sq[g] = h.sq_cols.sum()
            else:
                np.take(h.AtX, cols, axis=1, out=Z[g * n:(g + 1) * n])
                sq[g] = h.sq_cols[cols].sum()
        Z[m * n:] = prior
        gram = (Z @ Z.T).reshape(m + 1, n, m + 1, n)  # numpy forms Z Zᵀ as one symmetric product
        hs = gram[:m].sum(axis=0)                      # (n, m+1, n): Σ_g ⟨H_g, block b⟩
        tt = hs[:, :m].sum(axis=1)                     # ⟨T, T⟩, T = Σ_g H_g
        atA = sum(h.AtA for h in held)
        # one fold after the other on one-thread BLAS: (n, 3n) products and an eigh, where
        # threads would wait longer than they compute (measured: the folds on two threads of
        # the shared pool took longer than in turn, the small numpy calls holding the GIL)
        with lsq.one_blas_thread():
            self.folds = [self._fold(gram, hs, tt, f, m, n, atA - held[f].AtA, held[f].AtA, sq[f], fixed)
                          for f in range(m)]

    @staticmethod
    def _fold(gram, hs, tt, f, m, n, G_t, Gh, sq_h, fixed) -> dict:
        """One fold's terms of the held-out SSE (the class doc), from the Gram blocks."""
        # the (3n, 3n) Gram matrix of [R; H; P] for this fold, R = T − H_f
        hf, pf = gram[f, :, f], gram[f, :, m]
        rh = hs[:, f] - hf
        rp = hs[:, m] - pf
        rr = tt - hs[:, f] - hs[:, f].T + hf
        pp = gram[m, :, m]
        gam = np.block([[rr, rh, rp], [rh.T, hf, pf], [rp.T, pf.T, pp]])
        free = ~np.asarray(fixed, bool)
        fi = np.flatnonzero(free)
        fx = np.flatnonzero(~free)
        R, H, P = 0, n, 2 * n                          # where each block's rows start
        G = G_t[np.ix_(fi, fi)]
        # rhs = R[free] − G_t[free, fixed] P[fixed], as coefficients over the 3n rows
        c_rhs = np.zeros((len(fi), 3 * n))
        c_rhs[np.arange(len(fi)), R + fi] = 1.0
        c_rhs[:, P + fx] = -G_t[np.ix_(fi, fx)]
        g00, g = G[0, 0], G[1:, 0]
        S = G[1:, 1:] - np.outer(g, g) / g00
        e, U = np.linalg.eigh(S)
        Cm = U.T @ (c_rhs[1:] - np.outer(g / g00, c_rhs[0]))
        Qm = np.zeros_like(Cm)
        Qm[:, P + fi[1:]] = U.T
        M = np.zeros((n, len(fi) - 1))
        M[fi[1:]] = U
        M[0] = -(g @ U) / g00
        c_base = np.zeros((n, 3 * n))
        c_base[fx, P + fx] = 1.0
        c_base[0] = c_rhs[0] / g00
        c_held = np.zeros((n, 3 * n))
        c_held[np.arange(n), H + np.arange(n)] = 1.0
        Lm = M.T @ (Gh @ c_base - c_held)
        bg = c_base @ gam
        bb = bg @ c_base.T
        a0 = float(sq_h) - 2.0 * float(np.trace(bg[:, H:H + n])) + float(np.sum(Gh * bb))
        cg, qg = Cm @ gam, Qm @ gam
        cc, cq, qq = cg @ Cm.T, cg @ Qm.T, qg @ Qm.T
        Q = M.T @ Gh @ M
        return {"e": e, "a0": a0, "lc": np.einsum("ij,ij->i", cg, Lm), "lq": np.einsum("ij,ij->i", qg, Lm),
                "hc": Q * cc, "hx": Q * (cq + cq.T), "hq": Q * qq}

    def usable(self, grid: np.ndarray) -> np.ndarray:
        """(G,) bool: ``S + λI`` safely positive definite in every fold (else a plain solve)."""
        ok = np.asarray(grid, float) > 0
        for fd in self.folds:
            e = fd["e"][None, :] + np.asarray(grid, float)[:, None]
            ok &= e.min(axis=1) > lsq.PINV_RTOL * np.maximum(e.max(axis=1), 1e-300)
        return ok

    def sse(self, grid: np.ndarray) -> np.ndarray:
        """(m, G) held-out SSE of each fold at each ridge of ``grid`` (all > 0)."""
        lam = np.asarray(grid, float)
        out = np.empty((len(self.folds), lam.size))
        for i, fd in enumerate(self.folds):
            w = 1.0 / (fd["e"][None, :] + lam[:, None])
            quad = ((w @ fd["hc"]) * w).sum(1) + lam * ((w @ fd["hx"]) * w).sum(1) + lam ** 2 * ((w @ fd["hq"]) * w).sum(1)
            out[i] = np.maximum(fd["a0"] + 2.0 * (w @ fd["lc"] + lam * (w @ fd["lq"])) + quad, 0.0)
        return out


def choose(parts: list, total: lsq.Normal, pri: np.ndarray, fixed: np.ndarray, grid, n_rows: int, tie=None,
           tie_auto: bool = False, tie_grid=()) -> tuple[float, list, object, list]:
    """Cross-validate the ridge over ``grid`` (then the tie over ``tie_grid`` when ``tie_auto``).

    Parameters
    ----------
    parts : list of Normal, the normal sums of each held-out block (all coordinates)
    total : Normal, their sum
    pri : (K+1, C) the ridge prior; fixed : (K+1,) bool rows held at the prior
    n_rows : frames in all blocks together
    tie : ``._tie.Tie`` or None (a fixed strength unless ``tie_auto``)

    Returns (ridge, [(ridge, RMSE)], tie (with its chosen strength) or None, [(tie, RMSE)]).
    """
    cols = cv_columns(pri.shape[1])
    tsub_tie = None
    if tie is not None:
        cols = tie.closed_columns(cols)
        tsub_tie = tie.columns(cols)
    psub = pri[:, cols]
    held_: list = []
    trains_: list = []

    def trains() -> list:  # the per-fold sums on the CV columns, formed only where a fold is solved
        if not trains_:
            held_.extend(p.columns(cols) for p in parts)
            tc = total.columns(cols)
            trains_.extend(tc - p for p in held_)
        return trains_
    scale = n_rows * len(cols) / 3

    def rmse(sse: float) -> float:
        return float(np.sqrt(sse / scale))

    def cv(lam, t=None):
        return rmse(sum(lsq.heldout_sse(lsq.solve(tr, lam, psub, fixed, t)[0], p)
                        for tr, p in zip(trains(), held_)))

    table: list = []
    tie_table: list = []
    if tie is None or tie_auto:
        # the ridge grid is searched without the tie: every fold's path from one Gram matrix
        lams = np.asarray([float(x) for x in grid])
        paths = _FoldPaths(parts, psub, fixed, cols) if not fixed[0] and lams.size else None
        fast = paths.usable(lams) if paths is not None else np.zeros(lams.size, bool)
        sse = paths.sse(np.where(fast, lams, 1.0)).sum(axis=0) if fast.any() else None
    with lsq.one_blas_thread():  # many tiny products: threads would wait longer than compute
        if tie is None or tie_auto:
            for i, lam in enumerate(lams):
                table.append((float(lam), rmse(float(sse[i])) if fast[i] else cv(float(lam))))
        else:
            for lam in grid:
                table.append((float(lam), cv(lam, tsub_tie)))
        ridge = min(table, key=lambda t: t[1])[0]
        if tie is not None and tie_auto:
            for s in tie_grid:
                tie_table.append((float(s), cv(ridge, tsub_tie.with_strength(s))))
            tie = tie.with_strength(min(tie_table, key=lambda t: t[1])[0])
    return ridge, table, tie, tie_table
