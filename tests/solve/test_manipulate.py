"""Direct manipulation (least surprise): exact QP optimum, incremental drags, real ICT pins."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from blendrig import evaluate
from blendrig.errors import BlendrigError, ShapeError
from blendrig.solve.manipulate import Manipulator, default_l2, manipulate


def objective(rig, ids, y, w, w0, l2):
    face = evaluate(rig, w)
    return np.sum((face[ids] - y) ** 2) + l2 * np.sum((w - w0) ** 2)


def reference(rig, ids, y, w0, l2, lo, hi):
    """scipy's bounded least squares on the stacked system [D_P; √α I] w ≈ [y − b0_P; √α w0]."""
    A = rig.deltas[:, ids].reshape(rig.K, -1).T
    M = np.vstack([A, np.sqrt(l2) * np.eye(rig.K)])
    b = np.concatenate([(y - rig.neutral[ids]).ravel(), np.sqrt(l2) * w0])
    return lsq_linear(M, b, bounds=(lo, hi), method="bvls", tol=1e-14).x


def test_drag_is_the_exact_bounded_optimum(make_rig):
    rig = make_rig(K=12, seed=3)
    rng = np.random.default_rng(0)
    w0 = rng.uniform(0, 1, rig.K)
    m = Manipulator(rig, l2=0.05, weights=w0)
    for P in (1, 3, 5):
        ids = rng.choice(rig.V, P, replace=False)
        m.pin(ids)
        y = m.targets_ + rng.normal(scale=0.3, size=(P, 3))
        w = m.drag(y)
        assert np.all(w >= 0) and np.all(w <= 1)
        ref = reference(rig, ids, y, w0, 0.05, np.zeros(rig.K), np.ones(rig.K))
        f, fr = objective(rig, ids, y, w, w0, 0.05), objective(rig, ids, y, ref, w0, 0.05)
        assert f <= fr * (1 + 1e-9) + 1e-15
        np.testing.assert_allclose(w, ref, atol=1e-6)
        assert m.converged_


def test_pins_left_in_place_change_nothing_and_drag_moves_the_pin(make_rig):
    rig = make_rig(K=6, seed=1)
    w0 = np.full(rig.K, 0.4)
    m = Manipulator(rig, weights=w0)
    m.pin([0, 7, 21])
    np.testing.assert_allclose(m.drag(m.targets_), w0, atol=1e-12)  # least surprise: no motion
    y = m.targets_.copy()
    before = np.linalg.norm(m.current_positions()[0] - (y[0] + [0.0, 0.0, 0.05]))
    y[0] += [0.0, 0.0, 0.05]
    m.drag(y)
    assert m.pin_error()[0] < 0.5 * before
    # an update is path independent: it depends on w0 and the pins, not on earlier updates
    y2 = y.copy()
    y2[0] += [0.02, 0.0, 0.0]
    w_a = m.drag(y2)
    w_b = Manipulator(rig, weights=w0).pin([0, 7, 21]).drag(y2)
    np.testing.assert_allclose(w_a, w_b, atol=1e-10)
    m.commit()
    np.testing.assert_allclose(m.weights0_, w_a)


def test_fully_pinned_face_recovers_planted_weights(make_rig):
    rig = make_rig(K=5, seed=2)
    w = np.array([0.1, 0.9, 0.0, 0.5, 1.0])
    ids = np.arange(rig.V)
    out = manipulate(rig, ids, evaluate(rig, w)[ids], np.zeros(rig.K), l2=1e-9)
    np.testing.assert_allclose(out, w, atol=1e-6)


def test_bounds_hold_and_l2_trades_pin_error_for_surprise(make_rig):
    rig = make_rig(K=8, seed=4)
    m = Manipulator(rig, l2=1e-3)
    m.pin([5])
    far = m.targets_ + 10.0
    w = m.drag(far)
    assert np.all(w >= 0) and np.all(w <= 1) and (np.any(w == 1) or np.any(w == 0))
    free = Manipulator(rig, l2=1e-3, bounds=False).pin([5])
    assert np.abs(free.drag(far)).max() > 1.0
    errs, moves = [], []
    for l2 in (1e-4, 1e-2, 1.0):
        mm = Manipulator(rig, l2=l2).pin([5])
        wa = mm.drag(mm.targets_ + 0.05)
        errs.append(mm.pin_error()[0])
        moves.append(np.linalg.norm(wa))
    assert errs[0] < errs[1] < errs[2] and moves[0] > moves[1] > moves[2]


def test_muted_targets_stay_at_zero(make_rig):
    rig = make_rig(K=4, seed=5).with_muted("t1")
    m = Manipulator(rig, l2=1e-4).pin([3, 9])
    assert m.drag(m.targets_ + 0.1)[1] == 0.0


@pytest.mark.slow
def test_ict_drag_mouth_corner(ict_rig, ict_dir):
    import json

    lm = np.array(json.loads((ict_dir / "vertex_indices.json").read_text())["idx_to_landmark_verts"])
    # the 68-point scheme: 48 and 54 are the mouth corners, 8 the chin
    ids = lm[[48, 54, 8]]
    m = Manipulator(ict_rig)
    assert default_l2(ict_rig) > 0 and m.l2 == default_l2(ict_rig)
    m.pin(ids)
    y = m.targets_.copy()
    y[0] += [0.0, 1.0, 0.0]  # pull one mouth corner up by 1 cm (ICT units)
    w = m.drag(y)
    assert m.pin_error()[0] < 0.5
    assert np.all(m.pin_error()[1:] < 0.3)  # the other pins hold
    lo, hi = ict_rig.limits[:, 0], ict_rig.limits[:, 1]
    assert np.all(w >= lo) and np.all(w <= hi)
    ref = reference(ict_rig, ids, y, np.zeros(ict_rig.K), m.l2, lo, hi)
    f = objective(ict_rig, ids, y, w, np.zeros(ict_rig.K), m.l2)
    assert f <= objective(ict_rig, ids, y, ref, np.zeros(ict_rig.K), m.l2) * (1 + 1e-9)
    # the target that raises that corner is the one that moves most (a smile on that side)
    top = ict_rig.names[int(np.argmax(w))]
    assert "mouthSmile" in top or "cheekRaiser" in top or "mouthUpperUp" in top, top


def test_errors(make_rig):
    rig = make_rig()
    with pytest.raises(BlendrigError, match="l2 must be a finite number > 0"):
        Manipulator(rig, l2=0)
    m = Manipulator(rig)
    with pytest.raises(BlendrigError, match="outside 0..29"):
        m.pin([1, 30])
    m.pin([1, 2])
    with pytest.raises(ShapeError, match=r"positions must have shape \(2, 3\)"):
        m.drag(np.zeros((3, 3)))
    with pytest.raises(BlendrigError, match="min <= max"):
        Manipulator(rig, bounds=[[0, 1], [1, 0], [0, 1], [0, 1]])
    with pytest.raises(ShapeError, match=r"weights must have shape \(4,\)"):
        Manipulator(rig, weights=np.zeros(3))
