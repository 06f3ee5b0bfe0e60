"""The exact box-constrained / L1 solver: against scipy's BVLS, exhaustive enumeration and KKT,
and on the ICT rig driven by the real Live Link take."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from blendrig import BlendrigError, evaluate
from blendrig.solve import kkt_violation, solve_box_qp, solve_weights


def _correlated_rig(make_rig, K=12, seed=0):
    """A grid rig whose targets overlap (correlated columns), so bounds interact."""
    rig = make_rig(nx=9, ny=8, K=K, seed=seed)
    rng = np.random.default_rng(seed)
    mix = np.eye(K) + 0.6 * rng.normal(size=(K, K)) / np.sqrt(K)
    deltas = np.einsum("kj,jvc->kvc", mix, rig.deltas)
    return rig.replace(deltas=deltas)


def _objective(D, b, w, c=None):
    r = D @ w - b
    return float(np.sum(r * r if c is None else c * r * r))


def test_equals_lsq_linear_per_frame_with_many_active_bounds(make_rig):
    K = 12
    rig = _correlated_rig(make_rig, K)
    limits = np.tile([0.0, 1.0], (K, 1))
    limits[:3] = [[-1.0, 0.5], [-0.2, 0.2], [0.3, 0.8]]  # general limits, not just [0, 1]
    rig = rig.replace(limits=limits)
    rng = np.random.default_rng(1)
    w = rng.uniform(-1.0, 2.0, size=(40, K))  # far outside the limits: many bounds active
    frames = evaluate(rig, w) + rng.normal(scale=0.02, size=(40, rig.V, 3))
    res = solve_weights(rig, frames)
    assert res.method == "bounded" and res.converged.all()
    D = rig.deltas.reshape(K, -1).T
    active = 0
    for t in range(40):
        b = frames[t].ravel() - rig.neutral.ravel()
        ref = lsq_linear(D, b, bounds=(limits[:, 0], limits[:, 1]), method="bvls", tol=1e-14)
        ours, theirs = _objective(D, b, res.weights[t]), _objective(D, b, ref.x)
        assert ours <= theirs * (1 + 1e-9)
        assert abs(ours - theirs) <= 1e-9 * theirs
        assert res.objective[t] == pytest.approx(ours, rel=1e-9)
        at_bound = np.isclose(res.weights[t], limits[:, 0]) | np.isclose(res.weights[t], limits[:, 1])
        active += at_bound.sum()
    assert active > 40 * K * 0.3  # the test really exercises the constraints
    assert np.all(res.weights >= limits[:, 0]) and np.all(res.weights <= limits[:, 1])


def test_bounded_with_l2_and_confidences_equals_lsq_linear(make_rig):
    K = 8
    rig = _correlated_rig(make_rig, K, seed=2)
    rng = np.random.default_rng(2)
    w = rng.uniform(-0.5, 1.5, size=(10, K))
    frames = evaluate(rig, w) + rng.normal(scale=0.05, size=(10, rig.V, 3))
    conf = rng.uniform(0.2, 2.0, size=rig.V)
    target = rng.uniform(0, 1, size=K)
    lam = 0.3
    res = solve_weights(rig, frames, l2=lam, l2_target=target, confidences=conf)
    D = rig.deltas.reshape(K, -1).T
    s = np.sqrt(np.repeat(conf, 3))
    A = np.vstack([D * s[:, None], np.sqrt(lam) * np.eye(K)])
    for t in range(10):
        b = np.concatenate([(frames[t].ravel() - rig.neutral.ravel()) * s, np.sqrt(lam) * target])
        ref = lsq_linear(A, b, bounds=(0, 1), method="bvls", tol=1e-14)
        ours, theirs = _objective(A, b, res.weights[t]), _objective(A, b, ref.x)
        assert abs(ours - theirs) <= 1e-9 * theirs
        assert res.objective[t] == pytest.approx(ours, rel=1e-9)


def _enumerate(G, g, lo, hi, lam):
    """Exact optimum by brute force: every variable at lo, at hi, at 0 or free on one sign."""
    K = len(g)
    best, best_w = np.inf, None
    for states in itertools.product(range(5), repeat=K):
        w = np.zeros(K)
        free, sign = [], np.zeros(K)
        feasible = True
        for k, s in enumerate(states):
            if s == 0:
                w[k] = lo[k]
            elif s == 1:
                w[k] = hi[k]
            elif s == 2:
                w[k] = 0.0
            else:
                free.append(k)
                sign[k] = 1.0 if s == 3 else -1.0
            if (s < 3 and not np.isfinite(w[k])) or (s == 2 and not lo[k] <= 0 <= hi[k]):
                feasible = False
        if not feasible:
            continue
        if free:
            F = np.array(free)
            fixed = np.setdiff1d(np.arange(K), F)
            rhs = g[F] - lam * sign[F] - G[np.ix_(F, fixed)] @ w[fixed]
            w[F] = np.linalg.solve(G[np.ix_(F, F)], rhs)
            if np.any(w[F] * sign[F] < -1e-12) or np.any(w < lo - 1e-12) or np.any(w > hi + 1e-12):
                continue
        q = 0.5 * w @ G @ w - g @ w + lam * np.abs(w).sum()
        if q < best:
            best, best_w = q, w.copy()
    return best, best_w


def test_l1_with_general_limits_equals_exhaustive_search():
    rng = np.random.default_rng(3)
    K = 5
    lo = np.array([-1.0, 0.2, -np.inf, -0.5, 0.3])
    hi = np.array([1.0, 0.9, np.inf, -0.1, 0.3])  # mixed, positive, unbounded, negative, fixed
    for trial in range(6):
        M = rng.normal(size=(20, K)) + 0.8 * rng.normal(size=(20, 1))
        G = M.T @ M
        g = rng.normal(scale=4.0, size=(1, K))
        lam = [0.0, 0.5, 2.0][trial % 3]
        w, it, ok = solve_box_qp(G, g, lo, hi, l1=lam)
        best, ref = _enumerate(G, g[0], lo, hi, lam)
        q = 0.5 * w[0] @ G @ w[0] - g[0] @ w[0] + lam * np.abs(w[0]).sum()
        assert ok[0]
        assert q == pytest.approx(best, rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(w[0], ref, atol=1e-8)
        assert kkt_violation(G, g, lo, hi, w, lam)[0] < 1e-9


def test_kkt_holds_on_a_large_batch_with_l1_and_mixed_limits():
    rng = np.random.default_rng(4)
    K, T = 40, 300
    M = rng.normal(size=(400, 10)) @ rng.normal(size=(10, K)) + 0.3 * rng.normal(size=(400, K))
    G = M.T @ M
    g = rng.normal(scale=30.0, size=(T, K))
    # smooth rows, as a take's frames are, so the previous frame is a real candidate start
    g = np.cumsum(g, axis=0) / np.sqrt(np.arange(1, T + 1))[:, None]
    lo = rng.uniform(-1.0, 0.2, size=K)
    hi = lo + rng.uniform(0.0, 1.5, size=K)
    scale = np.abs(g).max()
    for lam in (0.0, 5.0):
        w, it, ok = solve_box_qp(G, g, lo, hi, l1=lam)
        assert ok.all()
        assert kkt_violation(G, g, lo, hi, w, lam).max() < 1e-9 * scale
        assert np.all(w >= lo) and np.all(w <= hi)
        # warm starts (each frame may start from the previous frame's optimum) change the
        # path, never the optimum
        cold, it_cold, _ = solve_box_qp(G, g, lo, hi, l1=lam, method="active-set")
        warm, it_warm, ok_warm = solve_box_qp(G, g, lo, hi, l1=lam, warm=True)
        assert ok_warm.all()
        assert not np.array_equal(it_warm, it_cold)  # the warm path really differs
        np.testing.assert_allclose(warm, cold, atol=1e-8)
        np.testing.assert_allclose(warm, w, atol=1e-8)


@pytest.mark.parametrize("method", ["pivoting", "active-set"])
def test_both_methods_reach_the_enumerated_optimum_on_a_batch(method):
    """Every frame of a batch, by either method, equals the brute-force optimum (L1 only
    where pivoting takes it: ranges of one sign)."""
    rng = np.random.default_rng(11)
    K, T = 5, 3
    lo = np.array([0.0, 0.2, -np.inf, -0.5, 0.3])
    hi = np.array([1.0, 0.9, np.inf, -0.1, 0.3])
    M = rng.normal(size=(20, K)) + 0.8 * rng.normal(size=(20, 1))
    G = M.T @ M
    g = rng.normal(scale=4.0, size=(T, K))
    for lam in (0.0, 0.7):
        bounded_l1 = np.where(np.isfinite(lo) & np.isfinite(hi), 1.0, 0.0)  # no L1 on the free one
        lo_l, hi_l = (lo, hi) if lam == 0 else (np.where(bounded_l1 > 0, lo, 0.0), hi)
        w, it, ok = solve_box_qp(G, g, lo_l, hi_l, l1=lam, method=method)
        assert ok.all() and it.min() >= 1
        for t in range(T):
            best, ref = _enumerate(G, g[t], lo_l, hi_l, lam)
            np.testing.assert_allclose(w[t], ref, atol=1e-8)
        assert kkt_violation(G, g, lo_l, hi_l, w, lam).max() < 1e-10 * np.abs(g).max()


def test_pivoting_on_ill_conditioned_and_per_frame_hessians():
    rng = np.random.default_rng(12)
    K, T = 20, 60
    # condition number ~1e10: the held multipliers come through G⁻¹, refinement restores them
    Q, _ = np.linalg.qr(rng.normal(size=(K, K)))
    G = Q @ np.diag(np.logspace(0, 10, K)) @ Q.T
    G = 0.5 * (G + G.T)
    g = rng.normal(scale=1e3, size=(T, K))
    lo, hi = np.zeros(K), np.ones(K)
    w, _, ok = solve_box_qp(G, g, lo, hi, method="pivoting")
    ref, _, _ = solve_box_qp(G, g, lo, hi, method="active-set")
    assert ok.all()
    q = lambda x: 0.5 * np.einsum("ti,ij,tj->t", x, G, x) - np.einsum("ti,ti->t", g, x)  # noqa: E731
    assert np.all(q(w) <= q(ref) + 1e-9 * np.abs(q(ref)))
    # one Hessian per frame (the nonlinear solver's subproblems)
    Ms = rng.normal(size=(T, 30, K))
    Gs = np.einsum("tik,til->tkl", Ms, Ms)
    w, _, ok = solve_box_qp(Gs, g, lo, hi, method="pivoting")
    ref, _, _ = solve_box_qp(Gs, g, lo, hi, method="active-set")
    assert ok.all()
    np.testing.assert_allclose(w, ref, atol=1e-8)
    assert kkt_violation(Gs, g, lo, hi, w).max() < 1e-9 * np.abs(g).max()


def test_pivoting_step_cap_primal_finish_and_auto_fallback(monkeypatch):
    """Pivoting's steps: a frame that reaches max_iter reports converged False; frames that do
    not settle by pivoting finish by primal steps; under 'auto' the active-set kernel finishes
    what pivoting could not within its cap."""
    import blendrig.solve._pivoting as pivoting

    rng = np.random.default_rng(13)
    K, T = 12, 40
    M = rng.normal(size=(30, K)) + rng.normal(size=(30, 1))
    G = M.T @ M
    g = rng.normal(scale=20.0, size=(T, K))
    lo, hi = np.zeros(K), np.ones(K)
    exact, steps, ok = solve_box_qp(G, g, lo, hi, method="active-set")
    assert ok.all()
    w, steps, ok = solve_box_qp(G, g, lo, hi, method="pivoting")
    assert ok.all() and steps.max() >= 2
    np.testing.assert_allclose(w, exact, atol=1e-10)
    capped, steps1, ok1 = solve_box_qp(G, g, lo, hi, method="pivoting", max_iter=1)
    assert (steps1 == 1).all() and not ok1.all()
    np.testing.assert_allclose(capped[ok1], exact[ok1], atol=1e-10)
    # one pivoting step, then primal active-set steps: still the optimum
    monkeypatch.setattr(pivoting, "PIVOT_STEPS", 1)
    w, steps, ok = solve_box_qp(G, g, lo, hi, method="pivoting")
    assert ok.all() and steps.max() > 2
    np.testing.assert_allclose(w, exact, atol=1e-10)
    # 'auto' hands what pivoting left over to the active-set kernel
    solve = pivoting.solve_pivoting
    monkeypatch.setattr(pivoting, "solve_pivoting",
                        lambda G, g, lo, hi, st, cap, H=None: solve(G, g, lo, hi, st, 1, H=H))
    w, _, ok = solve_box_qp(G, g, lo, hi)
    assert ok.all()
    np.testing.assert_allclose(w, exact, atol=1e-8)


def test_method_choice_errors():
    G = np.eye(3)
    g = np.ones((20, 3))
    with pytest.raises(BlendrigError, match="method must be one of"):
        solve_box_qp(G, g, np.zeros(3), np.ones(3), method="bvls")
    with pytest.raises(BlendrigError, match="L1 term only where it is linear"):
        solve_box_qp(G, g, -np.ones(3), np.ones(3), l1=0.5, method="pivoting")
    with pytest.raises(BlendrigError, match="warm=True needs method='active-set'"):
        solve_box_qp(G, g, np.zeros(3), np.ones(3), warm=True, method="pivoting")
    with pytest.raises(BlendrigError, match="symmetric positive definite"):
        solve_box_qp(np.zeros((3, 3)), g, np.zeros(3), np.ones(3), method="pivoting")


def test_per_frame_hessians_equal_frame_by_frame():
    rng = np.random.default_rng(5)
    K, T = 6, 20
    Ms = rng.normal(size=(T, 15, K))
    Gs = np.einsum("tik,til->tkl", Ms, Ms)
    g = rng.normal(scale=3, size=(T, K))
    w, _, _ = solve_box_qp(Gs, g, np.zeros(K), np.ones((T, K)), l1=np.linspace(0, 1, T))
    for t in range(T):
        wt, _, _ = solve_box_qp(Gs[t], g[t:t + 1], np.zeros(K), np.ones(K), l1=np.linspace(0, 1, T)[t])
        np.testing.assert_allclose(w[t], wt[0], atol=1e-12)


def test_l1_gives_sparser_weights(make_rig):
    K = 12
    rig = _correlated_rig(make_rig, K, seed=6)
    rng = np.random.default_rng(6)
    w = np.where(rng.uniform(size=(30, K)) < 0.25, rng.uniform(0.3, 1.0, size=(30, K)), 0.0)
    frames = evaluate(rig, w) + rng.normal(scale=0.03, size=(30, rig.V, 3))
    nonzero = []
    for l1 in (0.0, 0.05, 0.3):
        res = solve_weights(rig, frames, l1=l1)
        nonzero.append(np.count_nonzero(res.weights > 1e-12))
        assert res.converged.all()
    assert nonzero[0] > nonzero[1] > nonzero[2]
    # the L1 solve still finds the planted active targets
    res = solve_weights(rig, frames, l1=0.05)
    assert np.all(res.weights[w > 0.3] > 0)
    # unbounded L1 (a lasso) works too, on both signs
    lasso = solve_weights(rig, frames, bounds=False, l1=0.3)
    assert np.count_nonzero(lasso.weights) < np.count_nonzero(solve_weights(rig, frames, bounds=False).weights)


def test_bounded_markers_and_nan(make_rig):
    rig = _correlated_rig(make_rig, 6, seed=7)
    w = np.random.default_rng(7).uniform(size=(5, 6))
    frames = evaluate(rig, w)
    ids = np.arange(0, rig.V, 3)
    markers = frames[:, ids].copy()
    markers[1, 0, 0] = np.nan
    res = solve_weights(rig, markers, vertex_ids=ids)
    assert list(res.skipped) == [1]
    np.testing.assert_allclose(res.weights[[0, 2, 3, 4]], w[[0, 2, 3, 4]], atol=1e-10)


def test_solve_box_qp_bad_input():
    G = np.eye(3)
    with pytest.raises(BlendrigError, match="lo <= hi"):
        solve_box_qp(G, np.zeros((1, 3)), [0, 1, 0], [1, 0, 1])
    with pytest.raises(BlendrigError, match=r"G must have shape \(K, K\) or \(T, K, K\)"):
        solve_box_qp(np.eye(2), np.zeros((1, 3)), 0 * np.ones(3), np.ones(3))
    with pytest.raises(BlendrigError, match="l1 must be finite and >= 0"):
        solve_box_qp(G, np.zeros((1, 3)), np.zeros(3), np.ones(3), l1=-1)


# ------------------------------------------------------------------ real data
def _livelink_on_ict(ict_rig, livelink_csv, frames: int):
    from blendrig import load_weights
    from blendrig.names import map_names

    anim = load_weights(livelink_csv)
    mapping = map_names(anim.names, ict_rig.names)  # browInnerUp feeds browInnerUp_L and _R
    step = max(1, anim.weights.shape[0] // frames)
    w = mapping.apply(anim.weights[::step][:frames])
    return np.clip(w, ict_rig.limits[:, 0], ict_rig.limits[:, 1])


@pytest.mark.slow
def test_ict_rig_driven_by_livelink_recovers_weights(ict_rig, livelink_csv):
    rig = ict_rig
    w = _livelink_on_ict(rig, livelink_csv, 200)
    rng = np.random.default_rng(8)
    sigma = 0.02  # cm: 0.2 mm of capture noise per coordinate
    frames = evaluate(rig, w, dtype=np.float32)
    frames += rng.normal(scale=sigma, size=frames.shape).astype(np.float32)
    res = solve_weights(rig, frames)
    assert res.method == "bounded" and res.converged.all() and res.skipped.size == 0
    err = np.abs(res.weights - w)
    assert err.max() < 0.05 and err.mean() < 0.005
    assert np.all(res.weights >= 0) and np.all(res.weights <= 1)
    # the fit error is the noise: sqrt(3) sigma per vertex
    assert np.median(res.rmse) == pytest.approx(np.sqrt(3) * sigma, rel=0.05)
    # the unconstrained solve is worse where the take sits on the limits
    free = solve_weights(rig, frames, bounds=False)
    assert np.abs(free.weights - w).mean() > err.mean()


@pytest.mark.slow
def test_ict_markers_equal_lsq_linear(ict_rig, livelink_csv):
    rig = ict_rig
    w = _livelink_on_ict(rig, livelink_csv, 12)
    ids = np.random.default_rng(9).choice(rig.V, size=600, replace=False)
    rng = np.random.default_rng(10)
    markers = evaluate(rig, w)[:, ids] + rng.normal(scale=0.05, size=(len(w), 600, 3))
    res = solve_weights(rig, markers, vertex_ids=ids)
    D = rig.deltas[:, ids].reshape(rig.K, -1).T
    for t in range(len(w)):
        b = markers[t].ravel() - rig.neutral[ids].ravel()
        ref = lsq_linear(D, b, bounds=(0, 1), method="bvls", tol=1e-14)
        ours, theirs = _objective(D, b, res.weights[t]), _objective(D, b, ref.x)
        assert abs(ours - theirs) <= 1e-9 * theirs


def test_import_and_a_long_bounded_solve_load_no_compiled_code():
    """`import blendrig.solve` loads neither numba nor scipy, and a bounded solve of a take
    (pivoting) does not either; a few-frame solve loads the active-set kernel on demand."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "import blendrig.solve\n"
        "heavy = lambda: sorted(m for m in ('numba', 'scipy') if m in sys.modules)\n"
        "print(heavy())\n"
        "from blendrig import Rig\n"
        "rng = np.random.default_rng(0)\n"
        "rig = Rig(rng.normal(size=(30, 3)), rng.normal(size=(6, 30, 3)), tuple('abcdef'), np.zeros((0, 3), int))\n"
        "w = rng.uniform(-0.3, 1.3, size=(200, 6))\n"
        "frames = rig.neutral + np.einsum('tk,kvc->tvc', w, rig.deltas)\n"
        "res = blendrig.solve.solve_weights(rig, frames)\n"
        "print(heavy(), res.converged.all())\n"
        "blendrig.solve.solve_weights(rig, frames[:2])\n"
        "print(heavy())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    lines = out.stdout.strip().splitlines()
    assert lines[:2] == ["[]", "[] True"], out.stdout
    assert "'numba'" in lines[2]  # (numba itself brings scipy along)
