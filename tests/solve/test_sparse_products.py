"""The sparse products of a local rig (linear._segments): the same solve as the dense products,
NaN where no target moves still found, the cut itself sound; on the real facecap rig too."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import BlendrigError, Rig, evaluate, load
from blendrig.solve import frame_errors, solve_weights
from blendrig.solve import linear
from blendrig.solve.linear import F32_BLOCK, LinearSystem, _segments


def local_rig(V: int = 1500, K: int = 30, seed: int = 0, still: float = 0.3) -> Rig:
    """Targets that each move a patch of the face (about a tenth of it, exact zeros elsewhere);
    ``still`` of the vertices (the back of the head) no target moves; the vertex order is
    mostly by patch, as a mesh's usually is, with a few vertices out of place."""
    rng = np.random.default_rng(seed)
    neutral = rng.normal(size=(V, 3))
    deltas = np.zeros((K, V, 3))
    moving = int(V * (1 - still))
    for k in range(K):
        a = int(rng.integers(0, moving - moving // 10))
        ids = np.arange(a, a + moving // 10)
        deltas[k, ids] = rng.normal(scale=0.1, size=(len(ids), 3)) * np.hanning(len(ids) + 2)[1:-1, None]
    swap = rng.choice(moving, size=(10, 2), replace=False)
    for i, j in swap:  # a few vertices out of their patch
        deltas[:, [i, j]] = deltas[:, [j, i]]
    faces = np.arange(V - V % 3).reshape(-1, 3)
    return Rig(neutral, deltas, tuple(f"t{k}" for k in range(K)), faces)


def _dense(monkeypatch):
    monkeypatch.setattr(linear, "SPARSE_DENSITY", -1.0)


def _system(rig, dtype=np.float64, vertices=None, conf=None):
    return LinearSystem(rig, np.arange(rig.K), vertices, conf, dtype)


def test_a_local_rig_gets_segments_and_a_dense_one_does_not(make_rig):
    rig = local_rig()
    S = _system(rig)
    assert S._segs is not None and S._gaps
    # every nonzero delta lies in a segment that lists its target
    N = 3 * rig.V
    Dt = rig.deltas.reshape(rig.K, N)
    seen = np.zeros_like(Dt, bool)
    for seg in S._segs:
        ks = np.arange(rig.K)[seg["cols"]]
        seen[ks, seg["c0"]:seg["c1"]] = True
    assert np.all(seen[Dt != 0])
    # covered and gap ranges tile the coordinates exactly once
    marks = np.zeros(N, int)
    for c0, c1 in S._covered + S._gaps:
        marks[c0:c1] += 1
    assert np.all(marks == 1)
    cost = sum(seg["nb"] * len(np.arange(rig.K)[seg["cols"]]) for seg in S._segs)
    assert cost < 0.5 * (-(-N // F32_BLOCK)) * rig.K  # well below the dense work
    assert _system(make_rig(K=6, seed=3))._segs is None  # every target moves every vertex


def test_segments_of_a_planted_pattern(monkeypatch):
    monkeypatch.setattr(linear, "SEGMENT_COST", 1)  # a segment costs one block-target
    # blocks 0-1 move targets {0}, blocks 2-9 nothing, blocks 10-11 targets {1, 2}
    Dt = np.zeros((3, 12 * F32_BLOCK))
    Dt[0, :2 * F32_BLOCK] = 1.0
    Dt[1:, 10 * F32_BLOCK:] = 1.0
    segs = _segments(Dt)
    assert [(a, b, list(A)) for a, b, A in segs] == [(0, 2, [0]), (10, 12, [1, 2])]
    assert _segments(np.ones((3, 12 * F32_BLOCK))) is None
    # a segment's price decides between one wide segment and two narrow ones
    Dt = np.zeros((2, 4 * F32_BLOCK))
    Dt[0, :2 * F32_BLOCK] = Dt[1, 2 * F32_BLOCK:] = 1.0
    assert [(a, b, list(A)) for a, b, A in _segments(Dt)] == [(0, 2, [0]), (2, 4, [1])]
    monkeypatch.setattr(linear, "SEGMENT_COST", 3)  # two segments cost 2 + 3 + 2 + 3 = 10
    assert _segments(Dt) is None  # above 0.8 of the dense 4 * 2 + 3: the dense products win


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("T", [5, 40, 700])  # dense products (a short chunk), one part, parts
def test_the_sparse_solve_is_the_dense_one(monkeypatch, dtype, T):
    rig = local_rig()
    rng = np.random.default_rng(1)
    w = rng.uniform(-0.05, 1.05, size=(T, rig.K)) * (rng.uniform(size=(T, rig.K)) < 0.4)
    frames = (evaluate(rig, w) + rng.normal(scale=1e-3, size=(T, rig.V, 3))).astype(dtype)
    conf = rng.uniform(0.5, 2.0, size=rig.V)
    other = np.float32 if dtype == np.float64 else np.float64  # products in the other width
    cases = [{}, {"bounds": False}, {"confidences": conf}, {"dtype": other},
             {"vertex_ids": np.sort(rng.choice(rig.V, 600, replace=False))}]
    sparse = [solve_weights(rig, frames, **kw) for kw in cases]
    assert all(S._segs is not None for k, S in rig.cache.items() if k[0] == "solve.system")
    _dense(monkeypatch)
    rig.cache.clear()
    dense = [solve_weights(rig, frames, **kw) for kw in cases]
    # float64: the same sums; float32: the same to BLAS's float32 round-off (the blocks are
    # the same, only the kernels' summation order differs)
    for kw, a, b in zip(cases, sparse, dense):
        tol = 1e-10 if kw.get("dtype", dtype) == np.float64 else 1e-5
        np.testing.assert_allclose(a.weights, b.weights, atol=tol)
        np.testing.assert_allclose(a.rmse, b.rmse, rtol=tol * 10)
        np.testing.assert_allclose(a.max_error, b.max_error, rtol=tol * 10)
        np.testing.assert_allclose(a.objective, b.objective, rtol=tol * 10, atol=1e-14)


def test_nan_where_no_target_moves_is_found(monkeypatch):
    rig = local_rig()
    S = _system(rig)
    still = S._gaps[-1][0] // 3 + 1  # a vertex in the last gap: no target moves it
    assert not np.any(rig.deltas[:, still])
    rng = np.random.default_rng(2)
    for T in (20, 40, 700):  # a short chunk (dense products), one part, parts on threads
        w = rng.uniform(0, 1, size=(T, rig.K))
        frames = evaluate(rig, w)
        frames[3, still, 0], frames[17, still, 2] = np.nan, np.inf
        res = solve_weights(rig, frames)
        assert list(res.skipped) == [3, 17]
        assert np.isnan(res.weights[[3, 17]]).all() and np.isnan(res.rmse[[3, 17]]).all()
        assert np.isnan(res.max_error[[3, 17]]).all() and np.isnan(res.objective[[3, 17]]).all()
        keep = np.setdiff1d(np.arange(T), [3, 17])
        np.testing.assert_allclose(res.weights[keep], w[keep], atol=1e-9)
        with pytest.raises(BlendrigError, match=r"frames contain NaN or inf in 2 frame\(s\) \(first: 3, 17\)"):
            solve_weights(rig, frames, nan="error")
        # the projection alone (the other solvers' way in) checks those coordinates itself
        h, bad = S.project(frames)
        assert list(np.flatnonzero(bad)) == [3, 17] and np.all(h[bad] == 0)
        _, bad_fast = S.project(frames, check_all=False)
        # what stream's measuring pass is there to catch (a short chunk's dense products see it)
        assert bad_fast.any() == (T < linear.SPARSE_MIN_FRAMES)
    rmse, worst = frame_errors(rig, frames, w)
    assert np.isnan(rmse[[3, 17]]).all() and np.isfinite(rmse[keep]).all()


def test_the_real_facecap_rig_takes_the_sparse_products(facecap_glb, monkeypatch):
    """facecap's ARKit targets are local (18% of its vertex-target pairs move): the solve takes
    the sparse products and returns the dense products' solve, on a planted take."""
    rig = load(facecap_glb)
    S = _system(rig, np.float32)
    assert S._segs is not None
    cost = sum(seg["nb"] * len(np.arange(rig.K)[seg["cols"]]) for seg in S._segs)
    assert cost < 0.6 * S._Db.shape[0] * rig.K
    rng = np.random.default_rng(3)
    w = rng.uniform(0, 1, size=(300, rig.K)) * (rng.uniform(size=(300, rig.K)) < 0.3)
    frames = evaluate(rig, w, dtype=np.float32)
    frames += rng.normal(scale=1e-4, size=frames.shape).astype(np.float32)
    sparse = solve_weights(rig, frames)
    _dense(monkeypatch)
    rig.cache.clear()
    dense = solve_weights(rig, frames)
    np.testing.assert_allclose(sparse.weights, dense.weights, atol=1e-4)
    # measured in float32 (faces ~0.1 m, errors ~0.4 mm: float32 round-off is ~1e-5 of them)
    np.testing.assert_allclose(sparse.max_error, dense.max_error, rtol=5e-4)
    # the optimum itself, measured in float64: the same objective to far below the noise
    exact = [frame_errors(rig, frames.astype(np.float64), res.weights)[0] for res in (sparse, dense)]
    np.testing.assert_allclose(exact[0], exact[1], rtol=1e-6)


def test_a_local_rig_with_inbetweens_solves_as_with_dense_products(monkeypatch):
    """The nonlinear solver (in-betweens) projects and measures through the same system."""
    from blendrig.rig import Inbetween

    base = local_rig(V=1200, K=12, seed=4)
    half = 0.5 * base.deltas[3] + 0.02 * np.roll(base.deltas[3], 1, axis=0)  # its own shape at 0.5
    rig = Rig(base.neutral, base.deltas, base.names, base.faces,
              inbetweens=(Inbetween(base.names[3], 0.5, half),))
    rng = np.random.default_rng(5)
    w = rng.uniform(0, 1, size=(60, rig.K)) * (rng.uniform(size=(60, rig.K)) < 0.5)
    frames = evaluate(rig, w) + rng.normal(scale=1e-4, size=(60, rig.V, 3))
    frames[7, -1, 1] = np.nan  # the last vertex: no target moves it
    sparse = solve_weights(rig, frames)
    assert any(S._segs is not None for k, S in rig.cache.items() if k[0] == "solve.system")
    _dense(monkeypatch)
    rig.cache.clear()
    dense = solve_weights(rig, frames)
    assert sparse.method == "nonlinear" and list(sparse.skipped) == list(dense.skipped) == [7]
    np.testing.assert_allclose(sparse.weights, dense.weights, atol=1e-8)
    np.testing.assert_allclose(sparse.rmse, dense.rmse, rtol=1e-8)
    keep = np.setdiff1d(np.arange(60), [7])
    np.testing.assert_allclose(sparse.weights[keep], w[keep], atol=2e-3)
