"""Dragging with a learned prior (solve/prior.py, Manipulator(prior=...); paper 001 §5.5, §7.9)."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import evaluate
from blendrig.errors import BlendrigError
from blendrig.solve import Manipulator, WeightPrior, manipulate
from blendrig.solve.bounded import solve_box_qp


def _take(K, T, seed=0):
    """Planted correlated weights: a few latent 'expressions' drive groups of sliders."""
    rng = np.random.default_rng(seed)
    mix = np.abs(rng.normal(size=(3, K)))
    mix /= mix.max(axis=1, keepdims=True)
    z = rng.uniform(0, 1, (T, 3)) ** 2
    return np.clip(z @ mix * 0.5 + rng.normal(scale=0.01, size=(T, K)), 0, 1)


def test_prior_recovers_held_out_frames_better_than_least_change(make_rig):
    rig = make_rig(nx=8, ny=8, K=10, seed=3)
    W = _take(rig.K, 400)
    prior = WeightPrior.from_weights(W[:300], rig.names)
    test = W[300:]
    frames = evaluate(rig, test)
    rng = np.random.default_rng(5)
    for n in (1, 2, 3):
        errs = {"least": [], "prior": [], "pca": []}
        pca = WeightPrior.from_pca(rig, W[:300], 3)
        for w, f in zip(test, frames):
            ids = rng.choice(rig.V, n, replace=False)
            errs["least"].append(np.abs(manipulate(rig, ids, f[ids], np.zeros(rig.K)) - w).mean())
            errs["prior"].append(np.abs(manipulate(rig, ids, f[ids], np.zeros(rig.K), prior=prior) - w).mean())
            errs["pca"].append(np.abs(manipulate(rig, ids, f[ids], np.zeros(rig.K), prior=pca) - w).mean())
        least, ours, pca_err = (np.mean(errs[k]) for k in ("least", "prior", "pca"))
        assert ours < 0.8 * least, (n, ours, least)
        assert pca_err < 0.8 * least, (n, pca_err, least)


def test_prior_map_is_the_box_qp(make_rig):
    rig = make_rig(K=5, seed=1)
    W = _take(rig.K, 50, seed=2)
    prior = WeightPrior.from_weights(W)
    ids = [3, 7]
    y = evaluate(rig, W[0])[ids] + 0.01
    m = Manipulator(rig, prior=prior, l2=0.3)
    m.pin(ids)
    got = m.drag(y)
    # independent: the normal equations of |A w - r|^2 + l2 s (w - mu)' S^-1 (w - mu), boxed
    A = np.asarray(rig.deltas)[:, ids].reshape(rig.K, -1).T
    r = (y - rig.neutral[ids]).ravel()
    P = np.trace(prior.covariance) / rig.K * np.linalg.inv(prior.covariance)
    G = A.T @ A + 0.3 * P
    g = A.T @ r + 0.3 * P @ prior.mean
    want = solve_box_qp(G, g[None], np.zeros(rig.K), np.ones(rig.K))[0][0]
    np.testing.assert_allclose(got, want, atol=1e-8)
    # without bounds: the closed form
    m = Manipulator(rig, prior=prior, l2=0.3, bounds=False)
    m.pin(ids)
    np.testing.assert_allclose(m.drag(y), np.linalg.solve(G, g), atol=1e-8)


def test_prior_errors(make_rig):
    rig = make_rig(K=4)
    with pytest.raises(BlendrigError, match="at least 2 frames"):
        WeightPrior.from_weights(np.zeros((1, 4)))
    with pytest.raises(BlendrigError, match="prior is for 3 weights"):
        Manipulator(rig, prior=WeightPrior.from_weights(np.random.default_rng(0).random((5, 3))))
    with pytest.raises(BlendrigError, match="prior must be a WeightPrior"):
        Manipulator(rig, prior=np.zeros(4))
    with pytest.raises(BlendrigError, match="names differ"):
        Manipulator(rig, prior=WeightPrior.from_weights(np.random.default_rng(0).random((5, 4)), list("abcd")))
    with pytest.raises(BlendrigError, match="covariance"):
        WeightPrior(np.zeros(2), -np.eye(2))
