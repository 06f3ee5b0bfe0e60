"""solve_weights: unconstrained and regularized least squares, markers, confidences, bad input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from blendrig import BlendrigError, ShapeError, evaluate
from blendrig.solve import SolveResult, SolveWarning, solve_weights
from blendrig.solve.linear import linear_system


def _design(rig):
    """(3V, K) delta matrix and the flattened neutral, the naive way."""
    return rig.deltas.reshape(rig.K, -1).T, rig.neutral.ravel()


def test_planted_weights_recovered_exactly(make_rig):
    rig = make_rig(K=6, seed=3)
    w = np.random.default_rng(0).normal(size=(30, 6))
    res = solve_weights(rig, evaluate(rig, w), bounds=False)
    assert isinstance(res, SolveResult) and res.method == "linear"
    np.testing.assert_allclose(res.weights, w, atol=1e-12)
    assert res.weights.shape == (30, 6) and res.rmse.shape == (30,) and res.iterations is None
    assert res.head_pose is None and res.skipped.size == 0
    assert np.all(res.rmse < 1e-12) and np.all(res.max_error >= res.rmse)
    assert res.names == rig.names


def test_matches_naive_lstsq_with_noise(make_rig):
    rig = make_rig(K=5, seed=4)
    rng = np.random.default_rng(1)
    frames = evaluate(rig, rng.normal(size=(12, 5))) + rng.normal(scale=0.01, size=(12, rig.V, 3))
    res = solve_weights(rig, frames, bounds=False)
    D, b0 = _design(rig)
    for t in range(12):
        ref = np.linalg.lstsq(D, frames[t].ravel() - b0, rcond=None)[0]
        np.testing.assert_allclose(res.weights[t], ref, atol=1e-10)
        r = (D @ ref + b0 - frames[t].ravel()).reshape(-1, 3)
        d = np.linalg.norm(r, axis=1)
        assert res.rmse[t] == pytest.approx(np.sqrt(np.mean(d**2)), rel=1e-9)
        assert res.max_error[t] == pytest.approx(d.max(), rel=1e-9)
        assert res.objective[t] == pytest.approx(np.sum(d**2), rel=1e-9)


def test_single_frame_drops_leading_axis(make_rig):
    rig = make_rig(K=4)
    w = np.array([0.1, 0.5, 0.3, 0.9])
    res = solve_weights(rig, evaluate(rig, w))
    assert res.weights.shape == (4,) and np.ndim(res.rmse) == 0
    np.testing.assert_allclose(res.weights, w, atol=1e-12)


def test_normal_equations_cached_per_rig(make_rig):
    rig = make_rig(K=4)
    frames = evaluate(rig, np.random.default_rng(0).uniform(-0.2, 1.2, (40, 4)))
    first = solve_weights(rig, frames, l2=0.1)  # bounded, 40 frames: pivoting on (G + l2 I)⁻¹
    system = linear_system(rig, np.arange(4))
    H = system.inverse(0.1)
    np.testing.assert_allclose(H @ (system.G + 0.1 * np.eye(4)), np.eye(4), atol=1e-12)
    again = solve_weights(rig, frames, l2=0.1)
    assert linear_system(rig, np.arange(4)) is system and system.inverse(0.1) is H
    np.testing.assert_array_equal(again.weights, first.weights)


def test_float32_close_to_float64(make_rig):
    rig = make_rig(K=5, seed=2)
    w = np.random.default_rng(2).uniform(size=(8, 5))
    frames = evaluate(rig, w).astype(np.float32)
    res = solve_weights(rig, frames, bounds=False, dtype=np.float32)
    np.testing.assert_allclose(res.weights, w, atol=1e-4)


def test_float32_frames_solve_in_float32_blocks_at_the_float64_optimum(make_rig, monkeypatch):
    """float32 frames (default dtype): float32 products summed block by block in float64 reach
    the float64 solve's optimum (objective to 1e-9), with markers in full frames, confidences,
    a NaN frame, a take in parts on two threads and chunks smaller than the take."""
    import blendrig.solve.linear as linear

    rig = make_rig(nx=9, ny=8, K=6, seed=21)  # 216 coordinates: the last block is padded
    rng = np.random.default_rng(21)
    T = 600
    w = rng.uniform(-0.2, 1.2, size=(T, 6))
    frames = (evaluate(rig, w) + rng.normal(scale=1e-3, size=(T, rig.V, 3))).astype(np.float32)
    frames[7, 4] = np.nan  # an observed vertex with the markers too
    ids = np.arange(0, rig.V, 2)
    conf = rng.uniform(0.5, 2.0, size=len(ids))
    monkeypatch.setattr(linear, "CHUNK_BYTES", 3 * rig.V * 4 * 50)  # 50 frames a chunk
    monkeypatch.setattr(linear, "PARALLEL_MIN_FRAMES", 256)         # the take in two parts
    for opts in ({}, {"vertex_ids": ids, "confidences": conf}):
        fast = solve_weights(rig, frames, **opts)
        exact = solve_weights(rig, frames, dtype=np.float64, **opts)
        assert list(fast.skipped) == [7] == list(exact.skipped)
        sel = ids if opts else np.arange(rig.V)
        c = np.repeat(conf if opts else np.ones(rig.V), 3)
        D = rig.deltas[:, sel].reshape(rig.K, -1).T
        ok = np.setdiff1d(np.arange(T), [7])
        b = frames[ok][:, sel].reshape(len(ok), -1).astype(np.float64) - rig.neutral[sel].ravel()
        obj = lambda W: np.einsum("tj,tj,j->t", W @ D.T - b, W @ D.T - b, c)  # noqa: E731
        ours, ref = obj(fast.weights[ok]), obj(exact.weights[ok])
        assert np.all(np.abs(ours - ref) <= 1e-9 * ref)
        np.testing.assert_allclose(exact.objective[ok], ref, rtol=1e-12)
        np.testing.assert_allclose(fast.objective[ok], ours, rtol=1e-5)  # measured in float32
        np.testing.assert_allclose(fast.rmse[ok], exact.rmse[ok], rtol=1e-4)


def test_l2_toward_zero_and_toward_target_match_augmented_lstsq(make_rig):
    rig = make_rig(K=5, seed=5)
    rng = np.random.default_rng(3)
    frames = evaluate(rig, rng.normal(size=(6, 5))) + rng.normal(scale=0.05, size=(6, rig.V, 3))
    D, b0 = _design(rig)
    target = rng.normal(size=(6, 5))
    lam = 0.7
    for tgt in (None, target):
        res = solve_weights(rig, frames, bounds=False, l2=lam, l2_target=tgt)
        for t in range(6):
            t0 = np.zeros(5) if tgt is None else tgt[t]
            A = np.vstack([D, np.sqrt(lam) * np.eye(5)])
            b = np.concatenate([frames[t].ravel() - b0, np.sqrt(lam) * t0])
            np.testing.assert_allclose(res.weights[t], np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-10)
    # a huge weight pins the solution to the target pose
    res = solve_weights(rig, frames, bounds=False, l2=1e9, l2_target=target[0])
    np.testing.assert_allclose(res.weights, np.broadcast_to(target[0], (6, 5)), atol=1e-6)


def test_markers_subset_recovers_weights(make_rig):
    rig = make_rig(nx=8, ny=7, K=6, seed=6)
    w = np.random.default_rng(4).uniform(size=(10, 6))
    frames = evaluate(rig, w)
    ids = np.array([3, 9, 14, 20, 27, 33, 41, 50])
    res = solve_weights(rig, frames[:, ids], vertex_ids=ids, bounds=False)
    np.testing.assert_allclose(res.weights, w, atol=1e-10)
    # full frames with vertex_ids= use only those vertices: corrupting the others changes nothing
    spoiled = frames.copy()
    spoiled[:, np.setdiff1d(np.arange(rig.V), ids)] += 5.0
    res2 = solve_weights(rig, spoiled, vertex_ids=ids, bounds=False)
    np.testing.assert_allclose(res2.weights, w, atol=1e-10)
    assert res2.rmse.max() < 1e-10  # errors are over the markers only


def test_confidences_weight_the_fit(make_rig):
    rig = make_rig(K=4, seed=7)
    w = np.random.default_rng(5).uniform(size=(5, 4))
    frames = evaluate(rig, w)
    bad = np.arange(0, rig.V, 4)
    spoiled = frames.copy()
    spoiled[:, bad] += np.random.default_rng(6).normal(scale=0.3, size=(5, bad.size, 3))
    conf = np.ones(rig.V)
    conf[bad] = 0.0
    np.testing.assert_allclose(solve_weights(rig, spoiled, confidences=conf, bounds=False).weights, w, atol=1e-10)
    assert np.abs(solve_weights(rig, spoiled, bounds=False).weights - w).max() > 1e-3
    # general confidences: the weighted least-squares solution
    c = np.random.default_rng(7).uniform(0.1, 3.0, size=rig.V)
    res = solve_weights(rig, spoiled, confidences=c, bounds=False)
    D, b0 = _design(rig)
    s = np.sqrt(np.repeat(c, 3))
    for t in range(5):
        ref = np.linalg.lstsq(D * s[:, None], (spoiled[t].ravel() - b0) * s, rcond=None)[0]
        np.testing.assert_allclose(res.weights[t], ref, atol=1e-10)
    # markers with per-marker confidences, given as (L,) or as (V,)
    ids = np.arange(0, rig.V, 2)
    r1 = solve_weights(rig, spoiled[:, ids], vertex_ids=ids, confidences=c[ids], bounds=False)
    r2 = solve_weights(rig, spoiled[:, ids], vertex_ids=ids, confidences=c, bounds=False)
    np.testing.assert_allclose(r1.weights, r2.weights, atol=1e-12)


def test_muted_target_gets_zero(make_rig):
    rig = make_rig(K=4, seed=8)
    w = np.array([[0.2, 0.4, 0.6, 0.8]])
    frames = evaluate(rig, w)  # t2 live here
    muted = rig.with_muted("t2")
    res = solve_weights(muted, evaluate(muted, w), bounds=False)
    assert res.weights[0, 2] == 0.0
    np.testing.assert_allclose(res.weights[0, [0, 1, 3]], w[0, [0, 1, 3]], atol=1e-12)
    assert solve_weights(muted, frames, bounds=False).rmse[0] > 1e-3


def test_nan_frames_skipped_or_error(make_rig):
    rig = make_rig(K=3)
    w = np.random.default_rng(8).uniform(size=(6, 3))
    frames = evaluate(rig, w)
    frames[2, 5, 0] = np.nan
    frames[4, 0, 2] = np.inf
    res = solve_weights(rig, frames)
    assert list(res.skipped) == [2, 4]
    assert np.isnan(res.weights[[2, 4]]).all() and np.isnan(res.rmse[[2, 4]]).all()
    ok = [0, 1, 3, 5]
    np.testing.assert_allclose(res.weights[ok], w[ok], atol=1e-12)
    assert np.isfinite(res.rmse[ok]).all()
    with pytest.raises(BlendrigError, match=r"NaN or inf in 2 frame\(s\).*nan='skip'"):
        solve_weights(rig, frames, nan="error")
    with pytest.raises(BlendrigError, match="nan must be one of"):
        solve_weights(rig, frames, nan="drop")


def test_rank_deficient_rig_warns_and_stays_finite(make_rig):
    rig = make_rig(K=3, seed=9)
    dup = rig.with_target("copy", rig.deltas[1]).with_target("zero", np.zeros((rig.V, 3)))
    w = np.array([[0.3, 0.6, 0.2, 0.0, 0.0]])
    frames = evaluate(dup, w)
    for bounds in (False, True):
        with pytest.warns(SolveWarning, match=r"rank-deficient.*zero deltas.*zero.*duplicate targets: t1=copy"):
            res = solve_weights(dup.replace(), frames, bounds=bounds)
        assert np.isfinite(res.weights).all()
        assert res.weights[0, 1] + res.weights[0, 3] == pytest.approx(0.6, abs=1e-6)
        assert res.weights[0, 4] == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(res.weights[0, [0, 2]], [0.3, 0.2], atol=1e-6)


def test_rank_repair_is_not_announced_when_the_callers_l2_regularizes(make_rig):
    import warnings

    from blendrig.solve import frame_errors

    rig = make_rig(K=3, seed=9).with_target("zero", np.zeros((30, 3)))
    frames = evaluate(rig, np.array([[0.3, 0.6, 0.2, 0.0]]))
    with pytest.warns(SolveWarning, match="rank-deficient"):
        solve_weights(rig.replace(), frames, l2=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SolveWarning)
        for bounds in (False, True):
            res = solve_weights(rig.replace(), frames, l2=1e-3, bounds=bounds)
            assert res.weights[0, 3] == pytest.approx(0.0, abs=1e-9)
        frame_errors(rig.replace(), frames, np.array([[0.3, 0.6, 0.2, 0.0]]))  # no solve: no note


def test_too_few_markers_warn(make_rig):
    rig = make_rig(K=6)
    with pytest.warns(SolveWarning, match="only 3 observed coordinates for 6 weights"):
        res = solve_weights(rig, rig.neutral[[4]][None], vertex_ids=[4])
    assert np.isfinite(res.weights).all()


def test_bad_input_messages(make_rig):
    rig = make_rig(K=3)  # 30 vertices
    good = np.zeros((2, rig.V, 3)) + rig.neutral
    with pytest.raises(ShapeError, match=r"frames must have shape \(T, 30, 3\) or \(30, 3\).*got \(2, 29, 3\)"):
        solve_weights(rig, good[:, :29])
    with pytest.raises(ShapeError, match=r"\(T, 2, 3\) \(the markers\) or \(T, 30, 3\) to match the rig; got \(2, 5, 3\)"):
        solve_weights(rig, good[:, :5], vertex_ids=[1, 2])
    with pytest.raises(BlendrigError, match=r"vertex ids 30, -1, outside 0\.\.29"):
        solve_weights(rig, good[:, :3], vertex_ids=[0, 30, -1])
    with pytest.raises(BlendrigError, match="must not repeat"):
        solve_weights(rig, good[:, :2], vertex_ids=[4, 4])
    with pytest.raises(BlendrigError, match="bounds must have min <= max; not so for t1"):
        solve_weights(rig, good, bounds=[[0, 1], [1, 0], [0, 1]])
    with pytest.raises(ShapeError, match=r"bounds must have shape \(3, 2\)"):
        solve_weights(rig, good, bounds=[[0, 1]])
    with pytest.raises(BlendrigError, match="l2 must be a finite number >= 0"):
        solve_weights(rig, good, l2=-1)
    with pytest.raises(BlendrigError, match="l1 must be a finite number >= 0"):
        solve_weights(rig, good, l1=np.nan)
    with pytest.raises(ShapeError, match=r"l2_target must have shape \(3,\) or \(2, 3\)"):
        solve_weights(rig, good, l2=1.0, l2_target=np.zeros(4))
    with pytest.raises(ShapeError, match=r"confidences must have shape \(30,\)"):
        solve_weights(rig, good, confidences=np.ones(7))
    with pytest.raises(BlendrigError, match="confidences must be >= 0 and not all zero"):
        solve_weights(rig, good, confidences=np.zeros(rig.V))
    with pytest.raises(BlendrigError, match="dtype must be float32 or float64"):
        solve_weights(rig, good, dtype=np.int32)
    with pytest.raises(BlendrigError, match="rig must be a Rig"):
        solve_weights("rig.glb", good)
    with pytest.raises(BlendrigError, match="rigid must be True, False or a dict"):
        solve_weights(rig, good, rigid="yes")


def test_rigid_removes_planted_head_motion(make_rig):
    from blendrig.solve.rigid import Similarity

    rig = make_rig(nx=8, ny=7, K=4, seed=10)
    rigid_ids = np.arange(0, rig.V, 5)
    deltas = np.array(rig.deltas)
    deltas[:, rigid_ids] = 0.0  # these vertices never move with the expression
    rig = rig.replace(deltas=deltas, metadata={"rigid_vertices": rigid_ids.tolist()})
    rng = np.random.default_rng(11)
    w = rng.uniform(size=(6, 4))
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    ok = [0, 1, 2, 4, 5]
    # default: a rigid motion on the rig's rigid vertices
    H = Similarity(np.broadcast_to(R, (6, 3, 3)), rng.normal(size=(6, 3)), np.ones(6))
    frames = H.apply(evaluate(rig, w))
    frames[3, 0, 0] = np.nan
    res = solve_weights(rig, frames, rigid=True)
    assert list(res.skipped) == [3] and res.head_pose.matrix().shape == (6, 4, 4)
    np.testing.assert_allclose(res.weights[ok], w[ok], atol=1e-9)
    assert isinstance(res.head_pose, Similarity) and len(res.head_pose) == 6
    np.testing.assert_allclose(res.head_pose.rotation[ok], H.rotation[ok], atol=1e-9)
    np.testing.assert_allclose(res.head_pose.translation[ok], H.translation[ok], atol=1e-9)
    np.testing.assert_array_equal(res.head_pose.scale[ok], 1.0)  # no scale unless asked
    np.testing.assert_allclose(res.head_pose.matrix()[ok], np.asarray(H)[ok], atol=1e-9)
    assert np.isnan(res.head_pose.matrix()[3][:3]).all() and np.isnan(res.head_pose.rotation[3]).all()
    # a size change too: only with scale asked for
    Hs = Similarity(H.rotation, H.translation, np.full(6, 1.1))
    scaled = Hs.apply(evaluate(rig, w))
    res = solve_weights(rig, scaled, rigid={"scale": True})
    np.testing.assert_allclose(res.weights, w, atol=1e-9)
    np.testing.assert_allclose(res.head_pose.scale, 1.1, atol=1e-9)
    assert np.abs(solve_weights(rig, scaled, rigid=True).weights - w).max() > 1e-3
    # markers: the rigid ids that are markers carry the alignment
    ids = np.arange(0, rig.V, 2)
    res = solve_weights(rig, frames[:, ids], vertex_ids=ids, rigid={"vertex_ids": rigid_ids[::2]})
    np.testing.assert_allclose(res.weights[ok], w[ok], atol=1e-9)
    with pytest.raises(BlendrigError, match="rigid vertex_ids must be among the markers; not so for 5"):
        solve_weights(rig, frames[:, ids], vertex_ids=ids, rigid={"vertex_ids": [0, 5, 10, 20]})
    with pytest.raises(BlendrigError, match="rigid options must be among vertex_ids.*got 'scales'"):
        solve_weights(rig, frames, rigid={"scales": True})


def test_rigid_without_a_list_uses_the_vertices_the_rig_moves_least(make_rig):
    from blendrig.solve import rigid_vertices
    from blendrig.solve.rigid import Similarity

    rig = make_rig(nx=8, ny=7, K=4, seed=15)
    still = np.array([0, 7, 48, 55, 3, 51])  # corners and edges: spread out
    deltas = np.array(rig.deltas)
    deltas[:, still] *= 1e-4
    rig = rig.replace(deltas=deltas)
    ids = rigid_vertices(rig)
    assert set(still) <= set(ids.tolist())  # the still ones first; the rest the least-moving
    motion = np.linalg.norm(rig.deltas, axis=2).max(axis=0)
    assert motion[ids].max() <= np.sort(motion)[len(ids) - 1] + 1e-15
    rng = np.random.default_rng(16)
    w = rng.uniform(size=(5, 4))
    R = Similarity(np.broadcast_to(np.eye(3), (5, 3, 3)), rng.normal(size=(5, 3)), np.ones(5))
    res = solve_weights(rig, R.apply(evaluate(rig, w)), rigid=True)
    np.testing.assert_allclose(res.head_pose.translation, R.translation, atol=1e-3)
    with pytest.raises(BlendrigError, match="still must be a fraction"):
        rigid_vertices(rig, still=2)


def test_frame_errors_match_the_solver_and_measure_other_weights(make_rig):
    from blendrig.solve import frame_errors

    rig = make_rig(K=4, seed=17)
    rng = np.random.default_rng(17)
    frames = evaluate(rig, rng.uniform(size=(9, 4))) + rng.normal(scale=0.01, size=(9, rig.V, 3))
    frames[4, 2, 1] = np.nan
    res = solve_weights(rig, frames)
    rmse, worst = frame_errors(rig, frames, res.weights)
    np.testing.assert_array_equal(np.isnan(rmse), np.isnan(res.rmse))
    np.testing.assert_allclose(rmse, res.rmse, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(worst, res.max_error, rtol=1e-12, equal_nan=True)
    # any weights, measured the naive way; NaN rows give NaN
    other = rng.uniform(size=(9, 4))
    other[6] = np.nan
    rmse, worst = frame_errors(rig, frames, other)
    d = np.linalg.norm(evaluate(rig, np.nan_to_num(other)) - frames, axis=2)
    keep = [0, 1, 2, 3, 5, 7, 8]
    np.testing.assert_allclose(rmse[keep], np.sqrt(np.mean(d[keep] ** 2, axis=1)), rtol=1e-10)
    np.testing.assert_allclose(worst[keep], d[keep].max(axis=1), rtol=1e-10)
    assert np.isnan(rmse[[4, 6]]).all() and np.isnan(worst[[4, 6]]).all()
    # markers, and a single frame
    ids = np.arange(0, rig.V, 3)
    r_m, w_m = frame_errors(rig, frames[:, ids], other, vertex_ids=ids)
    np.testing.assert_allclose(r_m[keep], np.sqrt(np.mean(d[keep][:, ids] ** 2, axis=1)), rtol=1e-10)
    r1, w1 = frame_errors(rig, frames[0], other[0])
    assert np.ndim(r1) == 0 and r1 == pytest.approx(rmse[0], rel=1e-12)
    with pytest.raises(ShapeError, match=r"weights must have shape \(9, 4\)"):
        frame_errors(rig, frames, other[:, :3])


def test_caller_arrays_untouched(make_rig):
    rig = make_rig(K=3)
    frames = evaluate(rig, np.full((2, 3), 0.5))
    frames[1, 0, 0] = np.nan
    before = frames.copy()
    target = np.zeros(3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solve_weights(rig, frames, l2=0.1, l2_target=target)
    np.testing.assert_array_equal(frames, before)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_chunked_stream_equals_one_chunk(make_rig, monkeypatch, dtype):
    import blendrig.solve.linear as linear

    rig = make_rig(K=5, seed=12)
    rng = np.random.default_rng(12)
    frames = evaluate(rig, rng.uniform(-0.2, 1.2, size=(23, 5))) + rng.normal(scale=0.01, size=(23, rig.V, 3))
    frames[[3, 11, 19]] = np.nan
    whole = solve_weights(rig, frames, dtype=dtype, l2=0.01, l2_target=np.full((23, 5), 0.5))
    monkeypatch.setattr(linear, "CHUNK_BYTES", 3 * rig.V * 8 * 4)  # four frames per chunk
    chunked = solve_weights(rig.replace(), frames, dtype=dtype, l2=0.01, l2_target=np.full(5, 0.5))
    assert list(chunked.skipped) == [3, 11, 19] == list(whole.skipped)
    np.testing.assert_allclose(chunked.weights, whole.weights, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(chunked.rmse, whole.rmse, rtol=1e-6, equal_nan=True)
    np.testing.assert_array_equal(chunked.iterations, whole.iterations)
    with pytest.raises(BlendrigError, match=r"NaN or inf in 3 frame\(s\) \(first: 3, 11, 19\)"):
        solve_weights(rig, frames, nan="error")


def _counter():
    """A progress callback recording ``done``; every call must carry the take's frame count."""
    calls: list[int] = []
    totals: set[int] = set()

    def cb(done, total, message=None):
        calls.append(done)
        totals.add(total)
        assert len(totals) == 1 and total >= done

    return calls, cb


@pytest.mark.parametrize("bounded", [False, True])
def test_progress_reports_every_chunk_and_keeps_the_result(make_rig, monkeypatch, bounded):
    import blendrig.solve.linear as linear

    rig = make_rig(K=5, seed=13)
    rng = np.random.default_rng(13)
    T = 23
    frames = evaluate(rig, rng.uniform(-0.2, 1.2, size=(T, 5))) + rng.normal(scale=0.01, size=(T, rig.V, 3))
    frames[[5, 6, 17]] = np.nan
    opts = dict(bounds=bounded, l1=0.01 if bounded else 0.0, l2=0.02, l2_target=np.full((T, 5), 0.3))
    # default chunk: the whole take in one chunk, one call with T
    calls, cb = _counter()
    silent = solve_weights(rig, frames, **opts)
    loud = solve_weights(rig, frames, **opts, progress=cb)
    assert calls == [T]
    np.testing.assert_array_equal(loud.weights, silent.weights)
    # four frames per chunk: one call per chunk, increasing, ending at T; bit-identical result
    monkeypatch.setattr(linear, "CHUNK_BYTES", 3 * rig.V * 8 * 4)
    calls, cb = _counter()
    loud = solve_weights(rig, frames, **opts, progress=cb)
    assert calls == [4, 8, 12, 16, 20, 23]
    quiet = solve_weights(rig, frames, **opts)
    for name in ("weights", "rmse", "max_error", "objective"):
        np.testing.assert_array_equal(getattr(loud, name), getattr(quiet, name))
        # other chunks than the default one: the box QP orders its variables per chunk
        np.testing.assert_allclose(getattr(loud, name), getattr(silent, name), rtol=1e-12,
                                   atol=1e-13, equal_nan=True)
    assert list(loud.skipped) == [5, 6, 17] == list(quiet.skipped)
    assert loud.method == quiet.method == ("bounded" if bounded else "linear")
    if bounded:
        np.testing.assert_array_equal(loud.iterations, quiet.iterations)
        np.testing.assert_array_equal(loud.converged, quiet.converged)
    else:
        assert loud.iterations is None and loud.converged is None
    # NaN as an error still counts the bad frames of the whole take, not of one chunk
    with pytest.raises(BlendrigError, match=r"NaN or inf in 3 frame\(s\) \(first: 5, 6, 17\)"):
        solve_weights(rig, frames, nan="error", progress=lambda done, total, message=None: None)


def test_progress_with_markers_and_a_nonlinear_rig(make_rig, monkeypatch):
    import blendrig.solve.linear as linear

    base = make_rig(nx=8, ny=7, K=4, seed=14)
    rng = np.random.default_rng(1014)  # not the rig's own stream: no duplicate shapes
    rig = (base.with_inbetween("t0", 0.5, 0.5 * base.deltas[0] + rng.normal(scale=0.05, size=(base.V, 3)))
               .with_combination(("t1", "t2"), rng.normal(scale=0.1, size=(base.V, 3))))
    W = rng.uniform(0.05, 0.95, size=(10, 4))
    frames = evaluate(rig, W)
    monkeypatch.setattr(linear, "CHUNK_BYTES", 3 * rig.V * 8 * 3)  # three frames per chunk
    calls, cb = _counter()
    loud = solve_weights(rig, frames, progress=cb)
    assert calls == [3, 6, 9, 10] and loud.method == "nonlinear"
    quiet = solve_weights(rig, frames)
    # Gauss–Newton runs per chunk here: the same optimum, to rounding
    np.testing.assert_allclose(loud.weights, quiet.weights, atol=1e-10)
    np.testing.assert_allclose(loud.weights, W, atol=1e-6)
    # markers: chunks count marker frames (L vertices), the result stays the same
    ids = np.arange(0, base.V, 3)
    calls, cb = _counter()
    loud = solve_weights(base, evaluate(base, W)[:, ids], vertex_ids=ids, progress=cb)
    per = linear.CHUNK_BYTES // (3 * len(ids) * 8)
    assert 1 < per < 10 and calls == [per, 10]
    np.testing.assert_array_equal(loud.weights, solve_weights(base, evaluate(base, W)[:, ids],
                                                              vertex_ids=ids).weights)
    with pytest.raises(BlendrigError, match=r"progress must be a callable .* or None; got int"):
        solve_weights(base, frames, progress=3)


def test_an_error_in_a_parts_thread_reaches_the_caller(make_rig, monkeypatch):
    """A long take runs in parts on threads of their own: an error raised on one of them is
    raised by solve_weights, after every part has ended."""
    import threading

    import blendrig.solve.linear as linear

    rig = make_rig(K=5, seed=31)
    rng = np.random.default_rng(31)
    w = rng.uniform(0, 1, size=(600, 5))
    frames = evaluate(rig, w)
    monkeypatch.setattr(linear, "PARALLEL_MIN_FRAMES", 256)
    monkeypatch.setattr(linear, "_parts", lambda T: [0, T // 2, T])  # two parts, whatever the cores
    real = linear.LinearSystem.project
    seen = []

    def project(self, sub, **options):
        seen.append(threading.current_thread() is threading.main_thread())
        if not seen[-1]:
            raise MemoryError("planted on the part's own thread")
        return real(self, sub, **options)

    monkeypatch.setattr(linear.LinearSystem, "project", project)
    with pytest.raises(MemoryError, match="planted"):
        solve_weights(rig, frames)
    assert sorted(seen) == [False, True]  # one part here, one on its own thread
    monkeypatch.setattr(linear.LinearSystem, "project", real)  # and the next solve is whole
    np.testing.assert_allclose(solve_weights(rig, frames).weights, w, atol=1e-9)
