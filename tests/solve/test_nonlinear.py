"""Projected Gauss–Newton for rigs with in-betweens and combination shapes."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import evaluate
from blendrig.evaluate import expand_weights
from blendrig.solve import solve_weights
from blendrig.solve.nonlinear import weights_jacobian


def _nonlinear_rig(make_rig, seed=0, muted=None):
    """Five targets; t0 with two in-betweens (a bulging path), t1*t2 product and t3*t4 min
    correctives as large as a target."""
    rig = make_rig(nx=8, ny=7, K=5, seed=seed)
    rng = np.random.default_rng(1000 + seed)  # not the rig's own stream: no duplicate shapes
    d = rig.deltas
    bulge = lambda s: rng.normal(scale=s, size=(rig.V, 3))  # noqa: E731
    rig = (rig.with_inbetween("t0", 0.3, 0.3 * d[0] + bulge(0.05))
              .with_inbetween("t0", 0.7, 0.7 * d[0] + bulge(0.05))
              .with_combination(("t1", "t2"), bulge(0.1))
              .with_combination(("t3", "t4"), bulge(0.1), method="min"))
    return rig.with_muted(muted) if muted else rig


def _numeric_jacobian(rig, w, eps=1e-7):
    K = rig.K
    cols = [(expand_weights(rig, w + eps * np.eye(K)[k]) - expand_weights(rig, w - eps * np.eye(K)[k]))
            / (2 * eps) for k in range(K)]
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("muted", [None, "t2"])
def test_jacobian_matches_finite_differences(make_rig, muted):
    rig = _nonlinear_rig(make_rig, muted=muted)
    # keep samples away from the kinks of the piecewise-linear schedule and of min()
    w = np.random.default_rng(1).uniform(-0.4, 1.4, size=(25, rig.K))
    for k in (0.0, 0.3, 0.7, 1.0):
        w[:, 0] = np.where(np.abs(w[:, 0] - k) < 1e-3, k + 0.01, w[:, 0])
    w[:, 4] = np.where(np.abs(w[:, 4] - w[:, 3]) < 1e-3, w[:, 3] + 0.01, w[:, 4])
    E = weights_jacobian(rig, w)
    assert E.shape == (25, rig.K + 4, rig.K)
    np.testing.assert_allclose(E, _numeric_jacobian(rig, w), atol=1e-6)
    np.testing.assert_allclose(weights_jacobian(rig, w[0]), E[0])


def test_recovers_planted_weights_where_linear_cannot(make_rig):
    rig = _nonlinear_rig(make_rig, seed=2)
    rng = np.random.default_rng(2)
    w = rng.uniform(0.05, 0.95, size=(40, rig.K))
    frames = evaluate(rig, w)
    res = solve_weights(rig, frames)
    assert res.method == "nonlinear" and res.converged.all()
    np.testing.assert_allclose(res.weights, w, atol=1e-8)
    assert res.rmse.max() < 1e-8 and res.iterations.max() < 20
    linear = solve_weights(rig.replace(inbetweens=(), combinations=()), frames)
    assert np.abs(linear.weights - w).max() > 0.05


def test_noisy_frames_lower_objective_than_the_planted_weights(make_rig):
    rig = _nonlinear_rig(make_rig, seed=3)
    rng = np.random.default_rng(3)
    w = rng.uniform(0.0, 1.0, size=(20, rig.K))
    frames = evaluate(rig, w) + rng.normal(scale=0.01, size=(20, rig.V, 3))
    res = solve_weights(rig, frames)
    planted = np.sum((evaluate(rig, w) - frames) ** 2, axis=(1, 2))
    assert np.all(res.objective <= planted * (1 + 1e-12))
    np.testing.assert_allclose(res.objective, np.sum((evaluate(rig, res.weights) - frames) ** 2, axis=(1, 2)),
                               rtol=1e-9)
    assert np.abs(res.weights - w).max() < 0.05
    assert np.all(res.weights >= 0) and np.all(res.weights <= 1)


def test_bounds_regularization_markers_and_nan(make_rig):
    rig = _nonlinear_rig(make_rig, seed=4)
    rng = np.random.default_rng(4)
    w = rng.uniform(-0.5, 1.5, size=(10, rig.K))  # beyond the limits: the bounds bind
    frames = evaluate(rig, w)
    frames[7, 3, 1] = np.nan
    res = solve_weights(rig, frames)
    assert list(res.skipped) == [7] and np.isnan(res.weights[7]).all()
    ok = np.delete(np.arange(10), 7)
    assert np.all(res.weights[ok] >= 0) and np.all(res.weights[ok] <= 1)
    assert np.any(res.weights[ok] == 0) and np.any(res.weights[ok] == 1)
    # a huge L2 weight pulls every frame to the target pose
    target = np.full(rig.K, 0.5)
    pulled = solve_weights(rig, frames, l2=1e8, l2_target=target)
    np.testing.assert_allclose(pulled.weights[ok], np.broadcast_to(target, (9, rig.K)), atol=1e-5)
    # markers with confidences still recover in-range weights exactly
    w_in = rng.uniform(0.1, 0.9, size=(6, rig.K))
    ids = np.arange(0, rig.V, 2)
    markers = evaluate(rig, w_in)[:, ids]
    res = solve_weights(rig, markers, vertex_ids=ids, confidences=rng.uniform(0.5, 2, ids.size))
    np.testing.assert_allclose(res.weights, w_in, atol=1e-8)


def test_muted_target_and_l1(make_rig):
    rig = _nonlinear_rig(make_rig, seed=5, muted="t1")
    w = np.random.default_rng(5).uniform(0.1, 0.9, size=(8, rig.K))
    frames = evaluate(rig, w)
    res = solve_weights(rig, frames)
    assert np.all(res.weights[:, 1] == 0)
    np.testing.assert_allclose(res.weights[:, [0, 2, 3, 4]], w[:, [0, 2, 3, 4]], atol=1e-8)
    sparse = solve_weights(rig, frames, l1=0.5)
    assert np.all(sparse.weights <= res.weights + 1e-9)
    assert np.count_nonzero(sparse.weights) <= np.count_nonzero(res.weights)


def test_failed_line_search_is_not_converged(make_rig, monkeypatch):
    """A frame whose line search finds no lower objective stops there, and says so."""
    import blendrig.solve.nonlinear as nonlinear

    rig = _nonlinear_rig(make_rig, seed=5)
    rng = np.random.default_rng(5)
    w = rng.uniform(0.05, 0.95, size=(30, rig.K))
    frames = evaluate(rig, w)
    full = solve_weights(rig, frames)
    assert full.converged.all()
    # a line search that may try no step at all fails wherever the start is not the optimum
    monkeypatch.setattr(nonlinear, "HALVINGS", 0)
    res = solve_weights(rig, frames)
    assert not res.converged.any()
    assert np.all(res.objective > full.objective + 1e-12)  # stopped short of the optimum
    assert np.all(res.iterations >= 1)
