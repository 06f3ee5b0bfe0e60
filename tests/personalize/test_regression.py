"""Personalization by exact (ridge) linear regression on planted capture sessions."""

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.personalize import column_report, fit_lr, paper_rule, personalize
from blendrig.personalize.regression import RIDGE_GRID, capture_weights


def _session(make_rig, T=600, noise=0.002, seed=1, broken=()):
    rng = np.random.default_rng(seed)
    tpl = make_rig(nx=12, ny=10, K=6, seed=0)
    n = tpl.neutral + rng.normal(scale=0.05, size=tpl.neutral.shape)
    d = tpl.deltas * 1.3 + rng.normal(scale=0.02, size=tpl.deltas.shape)
    W = rng.random((T, tpl.K)) ** 2
    F = n + np.einsum("tk,kvc->tvc", W, d) + rng.normal(scale=noise, size=(T, tpl.V, 3))
    for j in broken:
        F[j] += rng.normal(scale=0.1, size=F[j].shape)
    return tpl, n, d, W, F.astype(np.float32)


def test_plain_lr_recovers_planted_rig(make_rig):
    tpl, n, d, W, F = _session(make_rig, noise=0.0)
    fit = fit_lr(tpl, F, W, ridge=0)
    assert np.allclose(fit.neutral, n, atol=1e-4)
    assert np.allclose(fit.deltas, d, atol=1e-4)


def test_matches_numpy_lstsq(make_rig):
    tpl, n, d, W, F = _session(make_rig, noise=0.01)
    fit = fit_lr(tpl, F, W, ridge=0)
    A = np.hstack([np.ones((len(W), 1)), W])
    X, *_ = np.linalg.lstsq(A, F.reshape(len(F), -1).astype(np.float64), rcond=None)
    assert np.allclose(fit.neutral.ravel(), X[0], atol=1e-6)
    assert np.allclose(fit.deltas.reshape(len(d), -1), X[1:], atol=1e-6)


def test_ridge_pulls_toward_template(make_rig):
    tpl, n, d, W, F = _session(make_rig, T=100)
    strong = fit_lr(tpl, F, W, ridge=1e7)
    assert np.allclose(strong.deltas, tpl.deltas, atol=1e-3)


def _heldout_rmse(tpl, F, W, ridge, folds=5):
    """The cross-validation error of a ridge, computed directly: 5 contiguous blocks of frames,
    each predicted by the ridge fit (row 0, the neutral, unpenalized; the deltas pulled toward
    the template's) to the other four, solved as an augmented least-squares problem."""
    T, K = W.shape
    X = F.reshape(T, -1).astype(np.float64) - tpl.neutral.reshape(1, -1)
    A = np.hstack([np.ones((T, 1)), W])
    prior = np.vstack([np.zeros((1, X.shape[1])), tpl.deltas.reshape(K, -1)])
    E = np.sqrt(ridge) * np.eye(K + 1)[1:]
    sse = 0.0
    for held in np.array_split(np.arange(T), folds):
        tr = np.setdiff1d(np.arange(T), held)
        theta = np.linalg.lstsq(np.vstack([A[tr], E]), np.vstack([X[tr], E @ prior]), rcond=None)[0]
        sse += np.sum((X[held] - A[held] @ theta) ** 2)
    return np.sqrt(sse / (T * tpl.V))


def test_auto_ridge_heldout_errors_match_a_direct_computation(make_rig):
    tpl, n, d, W, F = _session(make_rig, T=40, noise=0.1)
    fit = fit_lr(tpl, F, W, ridge="auto")
    assert [r for r, _ in fit.ridge_table] == list(RIDGE_GRID)
    direct = [_heldout_rmse(tpl, F, W, r) for r in RIDGE_GRID]
    np.testing.assert_allclose([e for _, e in fit.ridge_table], direct, rtol=1e-6)
    assert fit.ridge == RIDGE_GRID[int(np.argmin(direct))]


@pytest.mark.parametrize("noise, expect", [(0.05, 1.0), (0.1, 10.0)])
def test_auto_ridge_recovers_planted_deltas_better_than_extreme_ridges(make_rig, noise, expect):
    # 40 noisy frames of a person whose deltas differ from the template's: a weak ridge learns
    # the noise, a strong one keeps the template's deltas; the held-out choice lies between,
    # grows with the noise, and recovers the planted deltas best of the grid
    tpl, n, d, W, F = _session(make_rig, T=40, noise=noise)
    fit = fit_lr(tpl, F, W, ridge="auto")
    err = {r: float(np.sqrt(np.mean((fit_lr(tpl, F, W, ridge=r).deltas - d) ** 2))) for r in RIDGE_GRID}
    chosen = float(np.sqrt(np.mean((fit.deltas - d) ** 2)))
    assert fit.ridge == expect
    assert chosen == pytest.approx(min(err.values()), rel=1e-9)
    assert chosen < 0.85 * min(err[RIDGE_GRID[0]], err[RIDGE_GRID[-1]])


def test_broken_frames_excluded_and_lr_beats_template(make_rig):
    broken = [100, 101, 400]
    tpl, n, d, W, F = _session(make_rig, broken=broken)
    res = personalize(tpl, F, W)
    assert set(broken) <= set(res.excluded.tolist())
    ok = np.setdiff1d(np.arange(len(W)), broken)
    assert np.all(res.mse_lr[ok] < res.mse_template[ok])
    assert np.allclose(res.rig.neutral, n, atol=0.01)


def test_recurring_shape_frames_are_kept(make_rig):
    tpl, n, d, W, F = _session(make_rig, T=800, noise=0.001)
    F = F.astype(np.float64)
    rng = np.random.default_rng(5)
    shape = np.zeros((tpl.V, 3))
    shape[:, 2] = 0.3 * np.exp(-np.sum(tpl.neutral[:, :2] ** 2, axis=1) / 0.1)
    wp = W[:, 0] * W[:, 1]
    F += wp[:, None, None] * shape
    broken = [250, 550]
    for j in broken:
        F[j] += rng.normal(scale=0.1, size=F[j].shape)
    res = personalize(tpl, F, W)
    assert set(res.excluded.tolist()) == set(broken)
    assert len(res.broken.kept) > 0


def test_paper_rule():
    idx = paper_rule(700)
    assert set(idx.tolist()) == set(range(0, 6)) | set(range(295, 306)) | set(range(595, 606))


def test_column_report_finds_duplicates_collinear_unused():
    rng = np.random.default_rng(0)
    a = rng.random(200)
    W = np.stack([a, a, a + 1e-4 * rng.random(200), rng.random(200), np.zeros(200)], axis=1)
    rep = column_report(W, ["x_L", "x_R", "y", "z", "never"])
    assert ("x_L", "x_R") in rep.duplicates
    assert any({p[0], p[1]} == {"x_L", "y"} for p in rep.collinear)
    assert rep.unused == ("never",)


def test_unused_target_keeps_template_delta(make_rig):
    tpl, n, d, W, F = _session(make_rig)
    W[:, 2] = 0
    res = personalize(tpl, F, W, ridge=0, exclude="none")
    assert tpl.names[2] in res.fit.fixed
    assert np.array_equal(res.rig.deltas[2], tpl.deltas[2])


def test_bad_inputs(make_rig):
    tpl, n, d, W, F = _session(make_rig, T=60)
    with pytest.raises(BlendrigError, match="topology differs"):
        personalize(tpl, F[:, :-1], W)
    with pytest.raises(BlendrigError, match=r"shape \(T, 6\)"):
        personalize(tpl, F, W[:, :5])
    with pytest.raises(BlendrigError, match="unknown names"):
        personalize(tpl, F, W, names=["t0", "t1", "t2", "t3", "t4", "nonsense"])
    with pytest.raises(BlendrigError, match="regularization is required"):
        personalize(tpl, F[:4], W[:4], ridge=0, exclude="none")
    with pytest.raises(BlendrigError, match="topology differs"):
        personalize(tpl, F, W, faces=tpl.faces[:, ::-1][:-1])
    res = personalize(tpl, F[:4], W[:4], ridge=5.0, exclude="none")  # regularized: fine
    assert res.rig.K == tpl.K


def test_capture_weights_by_name_drops_known_channels(make_rig):
    tpl = make_rig(K=3)
    tpl = tpl.renamed({"t0": "browInnerUp_L", "t1": "browInnerUp_R", "t2": "jawOpen"})
    W = np.array([[0.5, 0.2, 0.9]])
    out = capture_weights(tpl, W, ["BrowInnerUp", "JawOpen", "TongueOut"])
    assert np.allclose(out, [[0.5, 0.5, 0.2]])


def test_caller_frames_untouched(make_rig):
    tpl, n, d, W, F = _session(make_rig, T=80)
    F64 = F.astype(np.float64)
    keep = F64.copy()
    personalize(tpl, F64, W)
    assert np.array_equal(F64, keep)


def test_localized_ridge_holds_deltas_outside_support(make_rig):
    tpl, n, d, W, F = _session(make_rig)
    deltas = np.array(tpl.deltas)
    deltas[0, :20] = 0.0  # target 0 does not move the first 20 vertices in the template
    tpl = tpl.replace(deltas=deltas)
    local = np.abs(fit_lr(tpl, F, W, ridge=1.0, localize=0.02).deltas[0, :20]).max()
    plain = np.abs(fit_lr(tpl, F, W, ridge=1.0).deltas[0, :20]).max()
    assert local < 0.05 * plain



def _pair_session(make_rig, T=300, seed=3):
    """A template whose pair blink_L/_R are mirror images; the person's pair is scaled 1.5x
    (still mirror images, so its asymmetry is the template's); the session drives the two
    halves almost alike (w_L − w_R tiny, as Live Link's left/right channels) and is noisy."""
    from blendrig.edit import symmetry_map

    rng = np.random.default_rng(seed)
    base = make_rig(nx=12, ny=10, K=3, seed=0)
    left = base.neutral[:, 0] < -1e-9
    dL = base.deltas[0] * left[:, None]
    mirror = symmetry_map(base.neutral).mirror
    dR = dL[mirror] * np.array([-1.0, 1.0, 1.0])
    tpl = base.replace(deltas=np.stack([dL, dR, base.deltas[2]]), names=("blink_L", "blink_R", "jaw"))
    person = np.stack([1.5 * dL, 1.5 * dR, 1.2 * base.deltas[2]])
    w = rng.random(T)
    W = np.stack([w, w + rng.normal(scale=0.005, size=T), rng.random(T)], axis=1)
    F = tpl.neutral + np.einsum("tk,kvc->tvc", W, person) + rng.normal(scale=0.02, size=(T, tpl.V, 3))
    return tpl, person, W, F, mirror


def test_left_right_tie_pulls_the_pair_asymmetry_toward_the_template(make_rig):
    tpl, person, W, F, mirror = _pair_session(make_rig)
    flip = np.array([-1.0, 1.0, 1.0])
    asym = lambda d: d[0] - d[1][mirror] * flip  # noqa: E731  (d_L − M d_R)
    tied = fit_lr(tpl, F, W, ridge=1.0, tie=1e4)
    plain = fit_lr(tpl, F, W, ridge=1.0, tie=None)
    # the person's asymmetry is the template's (zero); the data barely see w_L − w_R, so the
    # plain ridge learns noise into it and the tie does not
    e_plain = float(np.abs(asym(plain.deltas) - asym(person)).max())
    e_tied = float(np.abs(asym(tied.deltas) - asym(person)).max())
    assert e_tied < 0.1 * e_plain
    # what the data pin down (the pair's sum) is learned either way
    s = lambda d: d[0] + d[1]  # noqa: E731
    assert np.abs(s(tied.deltas) - s(person)).max() < 2 * np.abs(s(plain.deltas) - s(person)).max()
    # the held-out choice of the tie finds it too (not the argmin of its own table: the
    # planted asymmetry)
    auto = fit_lr(tpl, F, W, ridge="auto")
    assert auto.tie > 0
    assert float(np.abs(asym(auto.deltas) - asym(person)).max()) < 0.1 * e_plain
    assert fit_lr(tpl, F, W, ridge=0).tie == 0.0  # the paper's plain LR has no tie


def test_tie_bad_value(make_rig):
    tpl, person, W, F, _ = _pair_session(make_rig, T=40)
    with pytest.raises(BlendrigError, match="tie must be"):
        fit_lr(tpl, F, W, ridge=1.0, tie="sometimes")
    with pytest.raises(BlendrigError, match="tie must be"):
        fit_lr(tpl, F, W, ridge=1.0, tie=-1.0)


@pytest.mark.parametrize("ridge", ["auto", 0.5])
def test_fit_from_precomputed_sums_needs_no_frames(make_rig, ridge):
    """Given the per-block normal sums, the fit never touches the frames: frames=None gives the
    same rig, ridge and table as the fit from the frames."""
    from blendrig.personalize import _ridge, lsq

    tpl, n, d, W, F = _session(make_rig, T=300, noise=0.01)
    train = np.arange(10, 300)
    nb = _ridge.fold_count(len(train)) if ridge == "auto" else 1
    groups = _ridge.fold_groups(train, nb, len(W))
    sums = lsq.accumulate(F, lsq.design(W), np.asarray(tpl.neutral, float), groups, nb)
    ref = fit_lr(tpl, F, W, ridge=ridge, train=train)
    fit = fit_lr(tpl, None, W, ridge=ridge, train=train, normals=sums)
    assert fit.ridge == ref.ridge
    np.testing.assert_allclose(fit.theta, ref.theta, rtol=0, atol=1e-12)
    assert [r for r, _ in fit.ridge_table] == [r for r, _ in ref.ridge_table]


def test_fit_from_sums_bad_inputs(make_rig):
    from blendrig.personalize import lsq

    tpl, n, d, W, F = _session(make_rig, T=100)
    with pytest.raises(BlendrigError, match="frames may be None only when normals"):
        fit_lr(tpl, None, W)
    sums = lsq.accumulate(F, lsq.design(W), np.asarray(tpl.neutral, float), np.zeros(100, int), 1)
    with pytest.raises(BlendrigError, match="normals must hold the sums of the 5 cross-validation blocks"):
        fit_lr(tpl, None, W, ridge="auto", normals=sums)
    with pytest.raises(BlendrigError, match=r"weights must have shape \(\?, 6\); got \(100, 5\)"):
        fit_lr(tpl, None, W[:, :5], ridge=1.0, normals=sums)
    with pytest.raises(BlendrigError, match=r"weights must have shape \(100, 6\)"):
        fit_lr(tpl, F, W[:, :5])
    with pytest.raises(BlendrigError, match=r"normals\[0\] must have AtA \(7, 7\).*got \(7, 7\), \(7, 300\)"):
        fit_lr(tpl, None, W, ridge=1.0, normals=[lsq.Normal(sums[0].AtA, sums[0].AtX[:, :300], sums[0].sq_cols, 100)])
    with pytest.raises(BlendrigError, match=r"normals\[0\] must be a normal sum"):
        fit_lr(tpl, None, W, ridge=1.0, normals=["x"])


@pytest.mark.parametrize("workers", [1, 2])
def test_accumulate_equals_direct_sums_per_group(monkeypatch, workers):
    """The chunked, threaded normal sums equal a direct computation per group, whatever the
    chunks and the deal between threads: groups in several runs, gaps of unused frames, a group
    met by both threads, one met by a single thread and an empty group."""
    from blendrig.personalize import lsq

    rng = np.random.default_rng(5)
    T, V, n = 230, 7, 4
    F = rng.normal(size=(T, V, 3)).astype(np.float32)
    A = rng.normal(size=(T, n))
    off = rng.normal(size=(V, 3))
    groups = np.full(T, -1)
    groups[0:40] = 0
    groups[45:120] = 1
    groups[120:150] = 0
    groups[160:230] = 2               # group 3 has no frames
    monkeypatch.setattr(lsq, "SUM_FRAMES", 16)
    monkeypatch.setattr(lsq, "_workers", lambda: workers)
    sums = lsq.accumulate(F, A, off, groups, 4)
    X = F.reshape(T, -1).astype(np.float64) - off.reshape(-1)
    for g, s in enumerate(sums):
        m = groups == g
        assert s.count == m.sum()
        np.testing.assert_allclose(s.AtA, A[m].T @ A[m], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s.AtX, A[m].T @ X[m], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s.sq_cols, (X[m] ** 2).sum(axis=0), rtol=1e-12, atol=1e-12)
    deal = lsq._deal(lsq._tasks(groups, 16, workers), workers)
    assert sorted(t for d in deal for t in d) == sorted(lsq._tasks(groups, 16, workers))
    frames = [sum(e - s for s, e, _ in d) for d in deal]
    assert max(frames) - min(frames) <= 16


@pytest.mark.parametrize("ridge", [0.0, 2.5])
def test_solve_with_and_without_fixed_rows_matches_a_direct_solve(ridge):
    """lsq.solve against the normal equations written out, with every row free and with fixed
    rows held at the prior (the neutral, row 0, never regularized)."""
    from blendrig.personalize import lsq

    rng = np.random.default_rng(9)
    T, n, C = 60, 6, 9
    A = np.hstack([np.ones((T, 1)), rng.random((T, n - 1))])
    X = rng.normal(size=(T, C))
    prior = rng.normal(size=(n, C))
    normal = lsq.Normal(A.T @ A, A.T @ X, (X ** 2).sum(axis=0), T)
    for fixed in (None, np.array([False, False, True, False, True, False])):
        theta, rank = lsq.solve(normal, ridge, prior, fixed)
        f = np.arange(n) if fixed is None else np.flatnonzero(~fixed)
        reg = np.diag(np.where(f == 0, 0.0, ridge))
        rest = np.setdiff1d(np.arange(n), f)
        rhs = A[:, f].T @ (X - A[:, rest] @ prior[rest]) + reg @ prior[f]
        want = prior.copy()
        want[f] = np.linalg.solve(A[:, f].T @ A[:, f] + reg, rhs)
        np.testing.assert_allclose(theta, want, rtol=1e-10, atol=1e-12)
        assert rank == len(f)
