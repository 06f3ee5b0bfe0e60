"""The compiled steps of the box QP and of the measuring pass (blendrig/solve/_boxqp.c) against
the numpy steps they replace: the same splits, the same optimum, the same statistics."""

import threading
import time

import numpy as np
import pytest

import blendrig.solve._pivoting as pivoting
import blendrig.solve.linear as linear
from blendrig import Rig
from blendrig.errors import BlendrigError
from blendrig.solve import solve_weights
from blendrig.solve.bounded import box_qp_objective, kkt_violation, solve_box_qp
from tests.conftest import require


@pytest.fixture
def compiled():
    require(pivoting.COMPILED, "blendrig.solve._boxqp is not built (make venv builds it with the "
                               "C compiler; pip install -e . again after editing _boxqp.c)")
    return pivoting._boxqp


def _case(seed, T=300, K=24, per_frame_bounds=False, scale=25.0):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(60, K)) + 0.7 * rng.normal(size=(60, 1))
    G = M.T @ M
    g = rng.normal(scale=scale, size=(T, K))
    lo = np.zeros(K)
    hi = np.ones(K)
    lo[:3], hi[:3] = -1.0, 2.0  # wider ranges
    lo[3] = hi[3] = 0.5  # a target held where it is
    if per_frame_bounds:
        lo = np.tile(lo, (T, 1))
        hi = np.tile(hi, (T, 1))
        hi[::7, 5] = 0.25
    return G, g, lo, hi


@pytest.mark.parametrize("per_frame_bounds", [False, True])
def test_compiled_pivoting_takes_the_numpy_steps_to_the_same_optimum(compiled, monkeypatch,
                                                                     per_frame_bounds):
    G, g, lo, hi = _case(3, per_frame_bounds=per_frame_bounds)
    w_c, steps_c, ok_c = solve_box_qp(G, g, lo, hi, method="pivoting")
    monkeypatch.setattr(pivoting, "COMPILED", False)
    w_n, steps_n, ok_n = solve_box_qp(G, g, lo, hi, method="pivoting")
    assert ok_c.all() and ok_n.all()
    assert steps_c.max() >= 3  # frames that needed several exchanges
    np.testing.assert_array_equal(steps_c, steps_n)  # the very same splits, step by step
    np.testing.assert_allclose(w_c, w_n, atol=1e-12)
    assert kkt_violation(G, g, lo, hi, w_c).max() < 1e-10 * np.abs(g).max()
    # and the optimum itself: no frame's objective is above the active-set kernel's
    ref, _, _ = solve_box_qp(G, g, lo, hi, method="active-set")
    q_c, q_r = box_qp_objective(G, g, w_c), box_qp_objective(G, g, ref)
    assert np.all(q_c <= q_r + 1e-10 * np.abs(q_r))


def test_compiled_pivoting_hands_unsettled_frames_to_primal_steps(compiled, monkeypatch):
    """With one pivoting step allowed, the frames it leaves go on with primal steps (numpy)
    and every frame still ends at the optimum; a step cap still reports them unconverged."""
    G, g, lo, hi = _case(4)
    # half the frames have their optimum inside the box (one step settles them)
    inside = np.random.default_rng(8).uniform(0.1, 0.9, size=(len(g) // 2, len(lo)))
    inside[:, 3] = 0.5
    g[::2] = inside @ G
    exact, _, _ = solve_box_qp(G, g, lo, hi, method="active-set")
    capped, steps1, ok1 = solve_box_qp(G, g, lo, hi, method="pivoting", max_iter=1)
    assert (steps1 == 1).all() and 0 < ok1.sum() < len(ok1)
    np.testing.assert_allclose(capped[ok1], exact[ok1], atol=1e-9)
    monkeypatch.setattr(pivoting, "PIVOT_STEPS", 1)
    w, steps, ok = solve_box_qp(G, g, lo, hi, method="pivoting")
    assert ok.all() and steps.max() > 2
    np.testing.assert_allclose(w, exact, atol=1e-9)


def test_compiled_steps_refuse_a_hessian_that_is_not_positive_definite(compiled):
    K = 4
    G = np.diag([1.0, 1.0, 1.0, -1.0])  # symmetric, indefinite
    g = np.tile([3.0, -2.0, 0.5, 4.0], (20, 1))
    with pytest.raises(BlendrigError, match="positive definite"):
        solve_box_qp(G, g, np.zeros(K), np.ones(K), method="pivoting")


def test_compiled_steps_check_their_buffers(compiled):
    """A wrong-sized buffer is a ValueError naming it, never a read past its end."""
    K, T = 3, 4
    H = np.eye(K)
    u = np.zeros((T, K))
    lo, hi = np.zeros((1, K)), np.ones((1, K))
    st = np.zeros((T, K), np.int8)
    w, z = np.empty((T, K)), np.empty((T, K - 1))
    with pytest.raises(ValueError, match="z holds 64 bytes, expected 96"):
        compiled.split(T, K, H, u, st, lo, hi, 1, w, z)
    with pytest.raises(ValueError, match="state"):
        compiled.pivot(T, K, H, u, u, lo, hi, 1, np.ones(1), 1.0, 1e-12, st[:2].copy(), 1, w,
                       np.empty(T), np.zeros(T, np.int32), np.zeros(T, np.uint8), 4)
    with pytest.raises(ValueError, match="read-only"):
        w.flags.writeable = False
        compiled.split(T, K, H, u, st, lo, hi, 1, w, np.empty((T, K)))


def test_compiled_pivoting_runs_beside_another_thread(compiled):
    """The compiled loop lets go of the GIL: a Python thread counting beside it keeps counting
    (with the GIL held throughout, it could not count while the frames are solved)."""
    G, g, lo, hi = _case(5, T=20000)
    H = np.linalg.inv(G)
    T, K = g.shape
    args = (T, K, H, g, g @ H, lo[None], hi[None], 1, np.full(1, 2.0), float(G.max()), 1e-12,
            np.empty((T, K), np.int8), 1, np.empty((T, K)), np.empty(T))
    count = [0]
    stop = threading.Event()

    def counter():
        while not stop.is_set():
            count[0] += 1

    th = threading.Thread(target=counter)
    th.start()
    try:
        time.sleep(0.01)
        before = count[0]
        compiled.pivot(*args, np.zeros(T, np.int32), np.zeros(T, np.uint8), 12)
        during = count[0] - before
    finally:
        stop.set()
        th.join()
    assert during > 1000


def _rig_and_frames(seed, V=400, K=12, T=700, dtype=np.float32):
    rng = np.random.default_rng(seed)
    neutral = rng.normal(size=(V, 3))
    deltas = rng.normal(scale=0.1, size=(K, V, 3))
    rig = Rig(neutral, deltas, tuple(f"t{k}" for k in range(K)), np.zeros((0, 3), int))
    w = rng.uniform(0.0, 1.0, size=(T, K))
    frames = rig.neutral + np.einsum("tk,kvc->tvc", w, rig.deltas)
    frames += rng.normal(scale=0.01, size=frames.shape)
    return rig, frames.astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("weighted", [False, True])
def test_compiled_measuring_equals_numpy(compiled, monkeypatch, dtype, weighted):
    """rmse, max error and objective from the compiled measuring pass equal numpy's, with and
    without per-vertex confidences, for float32 and float64 frames; a NaN frame is skipped
    alike."""
    rig, frames = _rig_and_frames(6, dtype=dtype)
    frames[17, 5, 1] = np.nan
    conf = np.random.default_rng(7).uniform(0.2, 1.0, rig.V) if weighted else None
    kw = {"confidences": conf, "nan": "skip"}
    ours = solve_weights(rig, frames, **kw)
    monkeypatch.setattr(linear, "_boxqp", None)
    rig.cache.clear()
    ref = solve_weights(rig, frames, **kw)
    for name in ("rmse", "max_error", "objective"):
        a, b = getattr(ours, name), getattr(ref, name)
        assert np.isnan(a[17]) and np.isnan(b[17])
        ok = np.isfinite(b)
        assert ok.sum() == len(b) - 1
        np.testing.assert_allclose(a[ok], b[ok], rtol=2e-5 if dtype == np.float32 else 1e-12)
    np.testing.assert_array_equal(ours.skipped, [17])
    np.testing.assert_allclose(ours.weights[~np.isnan(ours.weights[:, 0])],
                               ref.weights[~np.isnan(ref.weights[:, 0])], atol=1e-9)
    # the planted noise, 0.01 per coordinate: rmse (per vertex) near sqrt(3) * 0.01
    assert 0.012 < np.nanmedian(ours.rmse) < 0.02


@pytest.mark.parametrize("K", [5, 51, 70])  # one partial tile, one tile of 56 columns less 5, two
def test_compiled_projection_equals_the_numpy_blocks(compiled, monkeypatch, K):
    """The compiled float32 projection (neutral subtracted inside the block products) gives
    numpy's blocked products to float32 round-off, on a dense rig and on one whose targets are
    local (the sparse segments), with the frames' NaN and inf found alike, also where no target
    moves."""
    from blendrig.solve.linear import linear_system

    rng = np.random.default_rng(K)
    V, T = 700, 301  # 2,100 coordinates: the last block is partial; an odd frame count
    neutral = rng.normal(size=(V, 3))
    dense = rng.normal(scale=0.05, size=(K, V, 3))
    local = np.zeros_like(dense)
    for k in range(K):  # each target moves a window of 64 vertices; the last 40 never move
        start = (k * 37) % (V - 104)
        local[k, start:start + 64] = dense[k, start:start + 64]
    for deltas in (dense, local):
        rig = Rig(neutral, deltas, tuple(f"t{k}" for k in range(K)), np.zeros((0, 3), int))
        w = rng.uniform(0, 1, size=(T, K))
        frames = (rig.neutral + np.einsum("tk,kvc->tvc", w, deltas)).astype(np.float32)
        frames[5, 3, 0] = np.nan
        frames[9, V - 1, 2] = np.inf  # a vertex no local target moves
        system = linear_system(rig, np.arange(K), None, None, np.float32)
        ours, bad = system.project(frames)
        monkeypatch.setattr(linear, "_boxqp", None)
        ref, ref_bad = system.project(frames)
        monkeypatch.undo()
        np.testing.assert_array_equal(bad, ref_bad)
        assert sorted(np.flatnonzero(bad)) == [5, 9]
        scale = np.abs(ref).max()
        assert np.abs(ours - ref).max() < 1e-6 * scale
        # and both against the float64 product of the same float32 differences
        x = frames.reshape(T, -1).astype(np.float64) - rig.neutral.reshape(-1)
        exact = x @ rig.deltas.reshape(K, -1).T.astype(np.float32).astype(np.float64)
        ok = ~bad
        assert np.abs(ours[ok] - exact[ok]).max() < 1e-6 * scale
