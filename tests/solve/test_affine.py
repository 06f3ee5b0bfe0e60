"""Convex weights (paper 001 §7.5): solve_weights(..., sum_to_one=True) against an exact KKT
enumeration written here and scipy's SLSQP, with and without the box, where both bind, and the
refusal of infeasible bounds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from blendrig import BlendrigError, evaluate
from blendrig.solve import solve_weights


def _system(rig, frame):
    D = rig.deltas.reshape(rig.K, -1).T
    return D, np.asarray(frame, np.float64).ravel() - rig.neutral.ravel()


def _objective(D, b, w):
    r = D @ w - b
    return float(r @ r)


def _kkt_reference(D, b, lo, hi):
    """The exact optimum of min |Dw − b|² s.t. lo ≤ w ≤ hi, Σw = 1, by enumerating every split
    (free / at lo / at hi) and solving the equality-constrained KKT system of the free
    variables; the best feasible candidate is the optimum (the problem is convex)."""
    K = D.shape[1]
    G, g = D.T @ D, D.T @ b
    best, best_w = np.inf, None
    for split in itertools.product((0, 1, 2), repeat=K):
        split = np.array(split)
        if np.any((split == 1) & ~np.isfinite(lo)) or np.any((split == 2) & ~np.isfinite(hi)):
            continue
        w = np.where(split == 1, lo, np.where(split == 2, hi, 0.0))
        F = np.flatnonzero(split == 0)
        rest = 1.0 - w[split != 0].sum()
        if F.size == 0:
            if abs(rest) > 1e-12:
                continue
        else:
            n = F.size
            A = np.zeros((n + 1, n + 1))
            A[:n, :n] = G[np.ix_(F, F)]
            A[:n, n] = A[n, :n] = 1.0
            rhs = np.append(g[F] - G[np.ix_(F, split != 0)] @ w[split != 0], rest)
            w[F] = np.linalg.solve(A, rhs)[:n]
        if np.any(w < lo - 1e-12) or np.any(w > hi + 1e-12):
            continue
        q = _objective(D, b, w)
        if q < best:
            best, best_w = q, w
    return best, best_w


def _slsqp(D, b, lo, hi):
    K = D.shape[1]
    G, g = D.T @ D, D.T @ b
    bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(c) else c) for a, c in zip(lo, hi)]
    res = minimize(lambda w: w @ G @ w - 2 * g @ w, np.full(K, 1.0 / K), jac=lambda w: 2 * (G @ w - g),
                   method="SLSQP", bounds=bounds, constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1,
                                                                 "jac": lambda w: np.ones(K)}],
                   options={"ftol": 1e-14, "maxiter": 500})
    return res.x


@pytest.mark.parametrize("bounded", [True, False])
def test_sum_to_one_is_the_exact_optimum_against_kkt_enumeration_and_slsqp(make_rig, bounded):
    K = 6
    rig = make_rig(nx=7, ny=6, K=K, seed=3)
    rng = np.random.default_rng(3)
    # convex weights planted, then pushed off the simplex (sums 0.6..1.6, some below 0 / above 1)
    w = rng.dirichlet(np.ones(K), size=24) * rng.uniform(0.6, 1.6, size=(24, 1))
    w[::3, 0] -= 0.3
    w[1::4, 1] += 0.5
    frames = evaluate(rig, w) + rng.normal(scale=0.01, size=(24, rig.V, 3))
    res = solve_weights(rig, frames, bounds=bounded, sum_to_one=True)
    assert res.converged.all()
    np.testing.assert_allclose(res.weights.sum(axis=1), 1.0, atol=1e-12)
    lo, hi = (rig.limits[:, 0], rig.limits[:, 1]) if bounded else (np.full(K, -np.inf), np.full(K, np.inf))
    assert np.all(res.weights >= lo - 1e-15) and np.all(res.weights <= hi + 1e-15)
    binds = 0
    for t in range(len(frames)):
        D, b = _system(rig, frames[t])
        best, ref = _kkt_reference(D, b, lo, hi)
        ours = _objective(D, b, res.weights[t])
        assert abs(ours - best) <= 1e-10 * best
        np.testing.assert_allclose(res.weights[t], ref, atol=1e-8)
        assert res.objective[t] == pytest.approx(ours, rel=1e-9)
        theirs = _objective(D, b, _slsqp(D, b, lo, hi))
        assert ours <= theirs * (1 + 1e-9)  # a generic QP never does better
        binds += int(np.any(res.weights[t] <= lo) or np.any(res.weights[t] >= hi))
    if bounded:
        assert binds >= 8  # the box and the equality both bind on many frames


def test_sum_to_one_without_bounds_is_the_closed_form_kkt_solve(make_rig):
    rig = make_rig(K=5, seed=4)
    rng = np.random.default_rng(4)
    frames = evaluate(rig, rng.uniform(-0.5, 1.5, size=(10, 5)))
    res = solve_weights(rig, frames, bounds=False, sum_to_one=True)
    D = rig.deltas.reshape(5, -1).T
    A = np.block([[2 * D.T @ D, np.ones((5, 1))], [np.ones((1, 5)), np.zeros((1, 1))]])
    for t in range(10):
        b = frames[t].ravel() - rig.neutral.ravel()
        ref = np.linalg.solve(A, np.append(2 * D.T @ b, 1.0))[:5]
        np.testing.assert_allclose(res.weights[t], ref, atol=1e-10)


def test_planted_convex_weights_are_recovered_and_the_long_take_path_agrees(make_rig):
    """A noiseless convex take is recovered exactly; a take long enough for the batched pivoting
    path in two parts gives the same weights as frame-by-frame solves."""
    K = 8
    rig = make_rig(nx=8, ny=7, K=K, seed=5)
    rng = np.random.default_rng(5)
    w = rng.dirichlet(np.full(K, 0.5), size=600)
    res = solve_weights(rig, evaluate(rig, w), sum_to_one=True)
    np.testing.assert_allclose(res.weights, w, atol=1e-9)
    noisy = evaluate(rig, w * rng.uniform(0.7, 1.4, size=(600, 1))) + rng.normal(scale=0.01, size=(600, rig.V, 3))
    long = solve_weights(rig, noisy, sum_to_one=True)
    few = np.concatenate([solve_weights(rig, noisy[s:s + 5], sum_to_one=True).weights for s in range(0, 40, 5)])
    np.testing.assert_allclose(long.weights[:40], few, atol=1e-9)
    np.testing.assert_allclose(long.weights.sum(axis=1), 1.0, atol=1e-12)


def test_sum_to_one_with_l2_float32_frames_and_a_muted_target(make_rig):
    K = 5
    rig = make_rig(K=K, seed=6)
    rig = rig.replace(muted=np.array([False, False, True, False, False]))
    rng = np.random.default_rng(6)
    frames = (evaluate(rig, rng.dirichlet(np.ones(K), size=30)) + 0.01).astype(np.float32)
    res = solve_weights(rig, frames, sum_to_one=True, l2=0.05)
    assert np.all(res.weights[:, 2] == 0.0)
    np.testing.assert_allclose(res.weights.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(res.weights >= 0)


def test_infeasible_bounds_and_unsupported_rigs_are_refused(make_rig):
    rig = make_rig(K=4, seed=7)
    frames = evaluate(rig, np.full(4, 0.25))
    high = np.tile([0.4, 1.0], (4, 1))  # minimums sum to 1.6
    with pytest.raises(BlendrigError, match=r"sum_to_one=True needs bounds whose minimums sum to at most 1; they sum to 1\.6"):
        solve_weights(rig, frames, bounds=high, sum_to_one=True)
    low = np.tile([0.0, 0.2], (4, 1))  # maximums sum to 0.8
    with pytest.raises(BlendrigError, match=r"maximums sum to at least 1; they sum to 0\.8"):
        solve_weights(rig, frames, bounds=low, sum_to_one=True)
    with pytest.raises(BlendrigError, match="sum_to_one must be True or False"):
        solve_weights(rig, frames, sum_to_one="yes")
    from blendrig.rig import Combination

    combo = rig.replace(combinations=(Combination(("t0", "t1"), np.full((rig.V, 3), 0.01)),))
    with pytest.raises(BlendrigError, match=r"sum_to_one=True needs a rig linear in its weights; this one has combination shapes t0\*t1"):
        solve_weights(combo, frames, sum_to_one=True)
    tight = np.tile([0.25, 1.0], (4, 1))  # minimums sum to exactly 1: the only point is lo
    np.testing.assert_allclose(solve_weights(rig, frames + 0.1, bounds=tight, sum_to_one=True).weights, 0.25)


def test_sum_to_one_with_l1(make_rig):
    """Inside [0, 1] with Σw = 1 the L1 term is the constant l1: the optimum does not move; across
    0 (no bounds) it still sums to one and beats the same solve without it on its own objective."""
    K = 5
    rig = make_rig(K=K, seed=9)
    rng = np.random.default_rng(9)
    frames = evaluate(rig, rng.uniform(-0.3, 1.0, size=(20, K))) + rng.normal(scale=0.01, size=(20, rig.V, 3))
    plain = solve_weights(rig, frames, sum_to_one=True)
    sparse = solve_weights(rig, frames, sum_to_one=True, l1=0.5)
    np.testing.assert_allclose(sparse.weights, plain.weights, atol=1e-9)
    free = solve_weights(rig, frames, sum_to_one=True, bounds=False, l1=0.5)
    np.testing.assert_allclose(free.weights.sum(axis=1), 1.0, atol=1e-10)
    ref = solve_weights(rig, frames, sum_to_one=True, bounds=False)
    D = rig.deltas.reshape(K, -1).T
    b = frames.reshape(20, -1) - rig.neutral.ravel()
    obj = lambda W: np.sum((W @ D.T - b) ** 2, axis=1) + 0.5 * np.abs(W).sum(axis=1)  # noqa: E731
    assert np.all(obj(free.weights) <= obj(ref.weights) + 1e-10)
    assert np.abs(free.weights).sum() < np.abs(ref.weights).sum()
