"""The ridge search's shortcut (every fold's ridge path from one Gram matrix and one
eigendecomposition per fold) against solving every fold at every ridge."""

import numpy as np
import pytest

from blendrig import Rig
from blendrig.personalize import _ridge, lsq


def _session(T=600, V=120, K=8, seed=3):
    rng = np.random.default_rng(seed)
    neutral = rng.normal(size=(V, 3))
    deltas = rng.normal(scale=0.1, size=(K, V, 3))
    faces = np.stack([np.arange(V - 2), np.arange(1, V - 1), np.arange(2, V)], axis=1)
    tpl = Rig(neutral, deltas, tuple(f"t{k}" for k in range(K)), faces)
    W = rng.random((T, K)) ** 2
    truth = deltas * 1.2 + rng.normal(scale=0.02, size=deltas.shape)
    F = neutral + np.einsum("tk,kvc->tvc", W, truth) + rng.normal(scale=0.01, size=(T, V, 3))
    return tpl, W, F


@pytest.mark.parametrize("n_fixed", [0, 2])
def test_fold_paths_equal_a_solve_per_fold(n_fixed):
    tpl, W, F = _session()
    A = lsq.design(W)
    sums = _ridge.FoldSums(F, A, np.asarray(tpl.neutral, float), np.arange(len(W)))
    total = sums.parts[0]
    for part in sums.parts[1:]:
        total = total + part
    prior = np.vstack([np.zeros((1, F.shape[1] * 3)), tpl.deltas.reshape(tpl.K, -1)])
    fixed = np.zeros(tpl.K + 1, bool)
    fixed[1:1 + n_fixed] = True
    cols = _ridge.cv_columns(prior.shape[1])
    held = [p.columns(cols) for p in sums.parts]
    trains = [total.columns(cols) - p for p in held]
    grid = np.logspace(-3, 3, 7)
    paths = _ridge._FoldPaths(held, prior[:, cols], fixed)
    assert paths.usable(grid).all()
    fast = paths.sse(grid)                       # (folds, grid)
    sse = []
    for i, lam in enumerate(grid):
        slow = [lsq.heldout_sse(lsq.solve(tr, lam, prior[:, cols], fixed)[0], p) for tr, p in zip(trains, held)]
        # each fold on its own, not only their sum
        np.testing.assert_allclose(fast[:, i], slow, rtol=1e-9)
        sse.append(sum(slow))
    # the planted deltas are 1.2x the prior plus detail: a mid-range ridge must not win by
    # accident of the grid, the curve has to vary
    assert max(sse) > 1.05 * min(sse)
    ridge, table, _, _ = _ridge.choose(sums.parts, total, prior, fixed, np.logspace(-3, 3, 7), len(W))
    assert ridge == min(table, key=lambda t: t[1])[0]
    assert dict(table)[ridge] == pytest.approx(np.sqrt(min(sse) / (len(W) * len(cols) / 3)), rel=1e-9)
