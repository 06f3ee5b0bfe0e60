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
and ``q = Uᵀ p_r`` formed once; with Gram matrices of c, q and the held-out sums (formed once
per fold, O(K²·n_cols)) a grid point costs O(K²), with no Θ built and no pass over frames.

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


class _FoldPath:
    """The ridge path of one fold on the CV columns: Θ(λ) and its held-out SSE for any λ > 0.

    ``Θ(λ) = base + M z(λ)`` with ``z = (c + λ q)/(e + λ)`` (see the module doc; M (K+1, K)
    maps the eigen-coordinates to the rows, base holds the fixed rows and ``r0/g00``), so the
    held-out ``Σ|X − AΘ|² = a0 + 2⟨z, L⟩ + ⟨z, Q z⟩`` with ``L = Mᵀ(G_h base − B_h)`` and
    ``Q = Mᵀ G_h M`` formed once per fold."""

    def __init__(self, train: lsq.Normal, held: lsq.Normal, prior: np.ndarray, fixed: np.ndarray):
        free = ~np.asarray(fixed, bool)
        f = np.flatnonzero(free)
        G = train.AtA[np.ix_(f, f)]
        rhs = train.AtX[f].copy()
        if np.any(~free):
            rhs -= train.AtA[np.ix_(f, np.flatnonzero(~free))] @ prior[~free]
        g00, g = G[0, 0], G[1:, 0]
        S = G[1:, 1:] - np.outer(g, g) / g00
        self.e, U = np.linalg.eigh(S)
        self.c = U.T @ (rhs[1:] - np.outer(g / g00, rhs[0]))
        self.q = U.T @ prior[f[1:]]
        M = np.zeros((len(prior), len(f) - 1))
        M[f[1:]] = U
        M[0] = -(g @ U) / g00
        base = np.array(prior, dtype=np.float64, copy=True)
        base[f[1:]] = 0.0
        base[0] = rhs[0] / g00
        Gb = held.AtA @ base
        self.a0 = held.sq - 2.0 * float(np.einsum("ij,ij->", base, held.AtX)) + float(np.einsum("ij,ij->", base, Gb))
        L = M.T @ (Gb - held.AtX)
        self.Q = M.T @ held.AtA @ M
        self.M, self.base = M, base
        # with u = c + λq (rows u_i): ⟨z, Qz⟩ = Σ_ij w_i w_j Q_ij ⟨u_i, u_j⟩ and ⟨z, L⟩ =
        # Σ_i w_i ⟨u_i, L_i⟩, w = 1/(e + λ): the Gram matrices below make a grid point O(K²)
        c, q = self.c, self.q
        self.cc, self.cq, self.qq = c @ c.T, c @ q.T, q @ q.T
        self.lc, self.lq = np.einsum("ij,ij->i", c, L), np.einsum("ij,ij->i", q, L)

    def usable(self, lam: float) -> bool:
        """Whether ``S + λI`` is safely positive definite (else the caller uses a plain solve)."""
        e = self.e + lam
        return lam > 0 and e.min() > lsq.PINV_RTOL * max(e.max(), 1e-300)

    def z(self, lam: float) -> np.ndarray:
        return (self.c + lam * self.q) / (self.e + lam)[:, None]

    def theta(self, lam: float) -> np.ndarray:
        return self.base + self.M @ self.z(lam)

    def sse(self, lam: float) -> float:
        w = 1.0 / (self.e + lam)
        uu = self.cc + lam * (self.cq + self.cq.T) + lam * lam * self.qq
        quad = float(w @ (self.Q * uu) @ w)
        return max(self.a0 + 2.0 * float(w @ (self.lc + lam * self.lq)) + quad, 0.0)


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
    sub = [p.columns(cols) for p in parts]
    trains = [total.columns(cols) - p for p in sub]
    psub = pri[:, cols]
    scale = n_rows * len(cols) / 3

    def rmse(sse: float) -> float:
        return float(np.sqrt(sse / scale))

    def cv(lam, t=None):
        return rmse(sum(lsq.heldout_sse(lsq.solve(tr, lam, psub, fixed, t)[0], p)
                        for tr, p in zip(trains, sub)))

    table: list = []
    tie_table: list = []
    with lsq.one_blas_thread():  # many tiny products: threads would wait longer than compute
        if tie is None or tie_auto:
            # the ridge grid is searched without the tie: one eigendecomposition per fold, the
            # folds on the cores
            paths = (lsq.parallel_map(lambda tp: _FoldPath(tp[0], tp[1], psub, fixed), list(zip(trains, sub)))
                     if not fixed[0] else None)
            for lam in grid:
                lam = float(lam)
                if paths is not None and all(pa.usable(lam) for pa in paths):
                    sse = sum(pa.sse(lam) for pa in paths)
                    table.append((lam, rmse(sse)))
                else:
                    table.append((lam, cv(lam)))
        else:
            for lam in grid:
                table.append((float(lam), cv(lam, tsub_tie)))
        ridge = min(table, key=lambda t: t[1])[0]
        if tie is not None and tie_auto:
            for s in tie_grid:
                tie_table.append((float(s), cv(ridge, tsub_tie.with_strength(s))))
            tie = tie.with_strength(min(tie_table, key=lambda t: t[1])[0])
    return ridge, table, tie, tie_table
