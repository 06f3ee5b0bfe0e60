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

# Coordinates used to choose the ridge strength. Measured against all coordinates (the paper-size
# benchmark session; facecap and the ICT face with a planted person on the Live Link take): the
# held-out RMSE of every grid point stays within 1-3 % at 1,000 and 1,200 columns, and the ridge
# (and the tie) chosen are the same as with all of them or with 2,000; 1,200 leaves a margin. The
# search's one Gram matrix costs in proportion.
CV_COLUMNS = 1200


_CV_COLUMNS: dict = {}


def cv_columns(n: int) -> np.ndarray:
    """A fixed random subset of at most CV_COLUMNS of the n coordinates (all when fewer); the
    same (read-only) array for the same n."""
    key = (int(n), CV_COLUMNS)
    if key not in _CV_COLUMNS:
        cols = np.arange(n) if n <= CV_COLUMNS else np.sort(
            np.random.default_rng(0).choice(n, CV_COLUMNS, replace=False))
        cols.setflags(write=False)
        _CV_COLUMNS[key] = cols
    return _CV_COLUMNS[key]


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
        sq = np.array([(h.sq_cols if cols is None else h.sq_cols[cols]).sum() for h in held])
        idx = np.arange(prior.shape[1]) if cols is None else np.asarray(cols)

        def gram_of(part: np.ndarray) -> np.ndarray:
            # Z = [H_1; …; H_m; P] on some of the CV columns, and its Z Zᵀ (numpy forms a
            # product with its own transpose as one symmetric product)
            Z = np.empty(((m + 1) * n, len(part)))
            sel = idx[part]
            for g, h in enumerate(held):
                Z[g * n:(g + 1) * n] = h.AtX[:, sel]
            Z[m * n:] = prior[:, part]
            return Z @ Z.T

        # the columns split between the cores, each on one-thread BLAS (OpenBLAS's own threads
        # would spin after the call and slow the next pass over the frames), and the halves added
        with lsq.one_blas_thread():
            halves = np.array_split(np.arange(len(idx)), lsq._workers())
            gram = sum(lsq.parallel_map(gram_of, halves)).reshape(m + 1, n, m + 1, n)
            # small batched products and eigh: threads would only wait
            self._terms(gram, np.stack([h.AtA for h in held]), sq, fixed)

    def _terms(self, gram, Gh, sq, fixed) -> None:
        """Every fold's terms of the held-out SSE (the class doc), batched over the folds."""
        m, n = Gh.shape[0], Gh.shape[1]
        f_ = np.arange(m)
        hs = gram[:m].sum(axis=0)                      # (n, m+1, n): ⟨T_i, block_b j⟩, T = Σ_g H_g
        th = hs[:, :m].transpose(1, 0, 2)              # (m, n, n): ⟨T, H_f⟩
        tt = th.sum(axis=0)                            # ⟨T, T⟩
        hh = gram[f_, :, f_]                           # (m, n, n): ⟨H_f, H_f⟩
        hp = gram[:m, :, m]                            # (m, n, n): ⟨H_f, P⟩
        # the (3n, 3n) Gram matrix of [R; H; P] per fold, R = T − H_f its training sums
        R, H, P = 0, n, 2 * n                          # where each block's rows start
        gam = np.empty((m, 3 * n, 3 * n))
        gam[:, R:H, R:H] = tt - th - th.transpose(0, 2, 1) + hh
        gam[:, R:H, H:P] = th - hh
        gam[:, R:H, P:] = hs[:, m][None] - hp
        gam[:, H:P, H:P] = hh
        gam[:, H:P, P:] = hp
        gam[:, P:, P:] = gram[m, :, m]
        for a, b in ((H, R), (P, R), (P, H)):          # the lower blocks mirror the upper ones
            gam[:, a:a + n, b:b + n] = gam[:, b:b + n, a:a + n].transpose(0, 2, 1)
        G_t = Gh.sum(axis=0)[None] - Gh                # training AᵀA per fold
        free = ~np.asarray(fixed, bool)
        fi, fx = np.flatnonzero(free), np.flatnonzero(~free)
        G = G_t[:, fi][:, :, fi]
        # rhs = R[free] − G_t[free, fixed] P[fixed], as coefficients over the 3n rows
        c_rhs = np.zeros((m, len(fi), 3 * n))
        c_rhs[:, np.arange(len(fi)), R + fi] = 1.0
        c_rhs[:, :, P + fx] = -G_t[:, fi][:, :, fx]
        g00, g = G[:, 0, 0], G[:, 1:, 0]
        S = G[:, 1:, 1:] - g[:, :, None] * g[:, None, :] / g00[:, None, None]
        # the folds' eigendecompositions split between the cores (LAPACK releases the GIL)
        halves = [h for h in np.array_split(np.arange(m), min(lsq._workers(), m)) if h.size]
        parts = lsq.parallel_map(lambda h: np.linalg.eigh(S[h]), halves)
        e, U = np.concatenate([x[0] for x in parts]), np.concatenate([x[1] for x in parts])
        Ut = U.transpose(0, 2, 1)
        Cm = Ut @ (c_rhs[:, 1:] - (g / g00[:, None])[:, :, None] * c_rhs[:, :1])
        # q's coefficients are Uᵀ on the free prior rows and 0 elsewhere: its products with
        # the Gram matrix take only those rows (and columns)
        pf = P + fi[1:]
        M = np.zeros((m, n, len(fi) - 1))
        M[:, fi[1:]] = U
        M[:, 0] = -(g[:, None, :] @ U)[:, 0] / g00[:, None]
        c_base = np.zeros((m, n, 3 * n))
        c_base[:, fx, P + fx] = 1.0
        c_base[:, 0] = c_rhs[:, 0] / g00[:, None]
        c_held = np.zeros((n, 3 * n))
        c_held[np.arange(n), H + np.arange(n)] = 1.0
        Mt = M.transpose(0, 2, 1)
        Lm = Mt @ (Gh @ c_base - c_held)
        # the base is the neutral's row and the fixed rows: its products take only those rows
        d = np.concatenate([[0], fx])
        bg = c_base[:, d] @ gam                        # (m, d, 3n)
        bb = bg @ c_base[:, d].transpose(0, 2, 1)
        self.a0 = (sq - 2.0 * np.trace(bg[:, :, H + d], axis1=1, axis2=2)
                   + (Gh[:, d][:, :, d] * bb).sum(axis=(1, 2)))
        cg, qg = Cm @ gam, Ut @ gam[:, pf]
        cc, cq, qq = cg @ Cm.transpose(0, 2, 1), cg[:, :, pf] @ U, qg[:, :, pf] @ U
        Q = Mt @ Gh @ M
        self.e = e
        self.lc, self.lq = (cg * Lm).sum(axis=2), (qg * Lm).sum(axis=2)
        self.hc, self.hx, self.hq = Q * cc, Q * (cq + cq.transpose(0, 2, 1)), Q * qq

    def usable(self, grid: np.ndarray) -> np.ndarray:
        """(G,) bool: ``S + λI`` safely positive definite in every fold (else a plain solve)."""
        lam = np.asarray(grid, float)
        e = self.e[:, None, :] + lam[None, :, None]    # (m, G, K)
        ok = e.min(axis=2) > lsq.PINV_RTOL * np.maximum(e.max(axis=2), 1e-300)
        return (lam > 0) & ok.all(axis=0)

    def sse(self, grid: np.ndarray) -> np.ndarray:
        """(m, G) held-out SSE of each fold at each ridge of ``grid`` (all > 0)."""
        lam = np.asarray(grid, float)
        w = 1.0 / (self.e[:, None, :] + lam[None, :, None])          # (m, G, K)

        def form(h):  # Σ_ij w_i w_j h_ij per fold and ridge
            return ((w @ h) * w).sum(axis=2)

        quad = form(self.hc) + lam * form(self.hx) + lam ** 2 * form(self.hq)
        lin = (w * (self.lc[:, None, :] + lam[None, :, None] * self.lq[:, None, :])).sum(axis=2)
        return np.maximum(self.a0[:, None] + 2.0 * lin + quad, 0.0)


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
