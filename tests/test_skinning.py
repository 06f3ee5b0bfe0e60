"""Hybrid rigs (paper 001 §3.4): a target-driven jaw joint, skinned beside the blendshapes.

evaluate against a hand-written per-vertex linear blend skinning, the skin's Jacobian against
finite differences, solve_weights recovering planted weights through the jaw, the rig edits and
the npz round trip keeping the skin.
"""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig import Rig
from blendrig.errors import BlendrigError
from blendrig.evaluate import basis, expand_weights
from blendrig.skinning import Joint, Skin, skin_jacobian
from blendrig.solve.nonlinear import weights_jacobian
from blendrig.solve.result import SolveWarning


def make_grid_rig(nx: int = 6, ny: int = 5, K: int = 4, seed: int = 0) -> Rig:
    """A planted grid rig in the x/y plane with random deltas (as conftest's make_rig)."""
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(-1, 1, ny))
    neutral = np.stack([X.ravel(), Y.ravel(), 0.1 * np.cos(2 * X.ravel()) * np.cos(Y.ravel())], axis=1)
    faces = [(j * nx + i, j * nx + i + 1, (j + 1) * nx + i) for j in range(ny - 1) for i in range(nx - 1)]
    deltas = rng.normal(scale=0.1, size=(K, neutral.shape[0], 3))
    return Rig(neutral, deltas, tuple(f"t{k}" for k in range(K)), np.array(faces))


def _rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _jaw_rig(seed=0, two=False, inbetween=False):
    rig = make_grid_rig(nx=9, ny=8, K=4, seed=seed)
    rig = rig.renamed({"t0": "jawOpen", "t1": "jawLeft"})
    if inbetween:
        rig = rig.with_inbetween("jawOpen", 0.5, 0.3 * rig.deltas[0] + 0.05)
    rng = np.random.default_rng(seed)
    low = rig.neutral[:, 1] < 0.2
    s = np.zeros((rig.V, 2 if two else 1))
    s[:, 0] = np.where(low, np.clip(0.2 - rig.neutral[:, 1], 0, 1), 0.0)
    joints = [Joint("Jaw", "jawOpen", (0.0, 0.3, -0.5), (1.0, 0.0, 0.0), (0.0, 0.5, 1.0), (0.0, 10.0, 28.0))]
    if two:  # a chin joint under the jaw, turned sideways by jawLeft
        s[:, 1] = np.where(rig.neutral[:, 1] < -0.5, 0.3 * rng.uniform(size=rig.V), 0.0)
        s[:, 0] = np.minimum(s[:, 0], 1 - s[:, 1])
        joints.append(Joint("Chin", "jawLeft", (0.1, -0.4, -0.3), (0.0, 1.0, 0.2), (0.0, 1.0), (0.0, 15.0), parent="Jaw"))
    return rig.replace(skin=Skin(tuple(joints), s))


def _by_hand(rig, w):
    """The hybrid face, one vertex at a time: blendshapes, then each joint's motion (the parent's
    after the child's turn) blended by the skin weights."""
    q = blendrig.evaluate(rig.replace(skin=None), w)
    out = np.empty_like(q)
    motions = {}
    for j in rig.skin.joints:
        x = w[rig.index(j.target)]
        deg = np.interp(x, j.knots, j.degrees) if j.knots[0] <= x <= j.knots[-1] else None
        if deg is None:  # beyond the ends: the end segment goes on
            i = 0 if x < j.knots[0] else -2
            slope = (j.degrees[i + 1] - j.degrees[i]) / (j.knots[i + 1] - j.knots[i])
            deg = j.degrees[i] + slope * (x - j.knots[i])
        R = _rot(j.axis, deg)
        own = (R, j.pivot - R @ j.pivot)
        if j.parent:
            Rp, tp = motions[j.parent]
            own = (Rp @ own[0], Rp @ own[1] + tp)
        motions[j.name] = own
    for v in range(rig.V):
        acc = (1 - rig.skin.weights[v].sum()) * q[v]
        for i, j in enumerate(rig.skin.joints):
            R, t = motions[j.name]
            acc = acc + rig.skin.weights[v, i] * (R @ q[v] + t)
        out[v] = acc
    return out


@pytest.mark.parametrize("two", [False, True])
def test_evaluate_is_hand_written_lbs_after_the_blendshapes(two):
    rig = _jaw_rig(two=two, inbetween=True)
    for w in ([0.7, 0.4, 0.2, 0.9], [1.3, -0.2, 0.0, 0.5], [0.25, 1.0, 0.3, 0.0]):
        w = np.array(w)
        np.testing.assert_allclose(blendrig.evaluate(rig, w), _by_hand(rig, w), atol=1e-12)
    # a batch is the frames one by one; the skin moves the face (not a no-op)
    W = np.random.default_rng(1).uniform(size=(5, rig.K))
    F = blendrig.evaluate(rig, W)
    np.testing.assert_allclose(F[3], blendrig.evaluate(rig, W[3]), atol=1e-12)
    assert np.abs(F - blendrig.evaluate(rig.replace(skin=None), W)).max() > 0.05
    F32 = blendrig.evaluate(rig, W, dtype=np.float32)
    assert F32.dtype == np.float32 and np.abs(F32 - F).max() < 1e-5


def test_a_muted_driver_turns_nothing_and_zero_weights_are_the_neutral():
    rig = _jaw_rig()
    np.testing.assert_allclose(blendrig.evaluate(rig, np.zeros(rig.K)), rig.neutral, atol=1e-14)
    w = np.array([0.8, 0, 0, 0])
    muted = rig.with_muted("jawOpen")
    np.testing.assert_allclose(blendrig.evaluate(muted, w), rig.neutral, atol=1e-14)


def test_skin_jacobian_is_finite_differences():
    rig = _jaw_rig(two=True, inbetween=True)
    rng = np.random.default_rng(3)
    w = rng.uniform(0.05, 0.95, size=(3, rig.K))
    w[0, 0] = 0.3  # inside the first in-between segment
    B = basis(rig).reshape(-1, rig.V, 3)

    def faces(x):
        return blendrig.evaluate(rig, x)

    q = B[0][None] + np.einsum("ta,avx->tvx", expand_weights(rig, w), B[1:])
    dq = np.einsum("avx,tak->tvxk", B[1:], weights_jacobian(rig, w))
    f, J = skin_jacobian(rig.skin, rig.names, rig.muted, w, q, dq)
    np.testing.assert_allclose(f, faces(w), atol=1e-12)
    h = 1e-6
    for k in range(rig.K):
        e = np.zeros(rig.K)
        e[k] = h
        fd = (faces(w + e) - faces(w - e)) / (2 * h)
        np.testing.assert_allclose(J[..., k], fd, atol=1e-7)


@pytest.mark.parametrize("two", [False, True])
def test_solve_recovers_planted_weights_through_the_jaw(two):
    rig = _jaw_rig(seed=2, two=two, inbetween=True)
    rng = np.random.default_rng(4)
    W = rng.uniform(0.05, 0.95, size=(12, rig.K))
    frames = blendrig.evaluate(rig, W)
    res = blendrig.solve_weights(rig, frames)
    np.testing.assert_allclose(res.weights, W, atol=1e-7)
    assert res.method == "nonlinear" and res.rmse.max() < 1e-9 and res.converged.all()
    # the blendshapes alone cannot explain the jaw's turn: the plain solve is far off
    plain = blendrig.solve_weights(rig.replace(skin=None), frames)
    assert np.abs(plain.weights - W).max() > 0.02
    # markers (some vertices) and a NaN frame, bounds held
    ids = np.arange(0, rig.V, 2)
    frames[5] = np.nan
    res = blendrig.solve_weights(rig, frames[:, ids], vertex_ids=ids)
    keep = np.arange(12) != 5
    np.testing.assert_allclose(res.weights[keep], W[keep], atol=1e-7)
    assert list(res.skipped) == [5] and np.isnan(res.weights[5]).all()
    from blendrig.solve.weights import frame_errors

    rmse, worst = frame_errors(rig, blendrig.evaluate(rig, W), W)
    assert rmse.max() < 1e-12 and worst.max() < 1e-12


def test_solve_through_the_jaw_respects_bounds_and_noise():
    rig = _jaw_rig(seed=5)
    W = np.array([[1.4, 0.2, 0.3, 0.1], [0.6, 0.5, 0.0, 0.8]])  # 1.4 beyond the jaw's limit
    frames = blendrig.evaluate(rig, W) + np.random.default_rng(0).normal(scale=1e-4, size=(2, rig.V, 3))
    res = blendrig.solve_weights(rig, frames)
    assert res.weights[0, 0] == pytest.approx(1.0) and np.all(res.weights >= 0)
    assert np.abs(res.weights[1] - W[1]).max() < 5e-3
    free = blendrig.solve_weights(rig, frames, bounds=False)
    assert abs(free.weights[0, 0] - 1.4) < 5e-3


def test_skin_validation_names_the_problem():
    rig = make_grid_rig()
    j = Joint("Jaw", "t0", (0, 0, 0), (1, 0, 0))
    with pytest.raises(BlendrigError, match=r"skin weights must have shape \(V, J\) = \(30, 1\)"):
        rig.replace(skin=Skin((j,), np.zeros((29, 1))))
    with pytest.raises(BlendrigError, match="unknown targets .*Jaw: nope"):
        rig.replace(skin=Skin((Joint("Jaw", "nope", (0, 0, 0), (1, 0, 0)),), np.zeros((30, 1))))
    with pytest.raises(BlendrigError, match="sum to at most 1"):
        Skin((j, Joint("B", "t1", (0, 0, 0), (0, 1, 0))), np.full((30, 2), 0.6))
    with pytest.raises(BlendrigError, match="parent 'B' must be a joint listed before it"):
        Skin((Joint("A", "t0", (0, 0, 0), (1, 0, 0), parent="B"), Joint("B", "t1", (0, 0, 0), (0, 1, 0))), np.zeros((30, 2)))
    with pytest.raises(BlendrigError, match="axis must not be zero"):
        Joint("Jaw", "t0", (0, 0, 0), (0, 0, 0))
    with pytest.raises(BlendrigError, match="knots must be finite and increasing"):
        Joint("Jaw", "t0", (0, 0, 0), (1, 0, 0), knots=(0, 0), degrees=(0, 1))
    with pytest.raises(BlendrigError, match="pivot must be 3 finite numbers"):
        Joint("Jaw", "t0", (0, 0), (1, 0, 0))
    with pytest.raises(BlendrigError, match=r"degrees must be within ±360 \(a turn\); got 1e\+09"):
        Joint("Jaw", "t0", (0, 0, 0), (1, 0, 0), knots=(0, 1), degrees=(0, 1e9))
    Joint("Jaw", "t0", (0, 0, 0), (1, 0, 0), knots=(0, 1), degrees=(0, -360))  # a whole turn is a turn
    with pytest.raises(BlendrigError, match="skin must be a blendrig.skinning.Skin"):
        rig.replace(skin={"joints": []})


def test_rig_edits_keep_the_skin_consistent():
    rig = _jaw_rig(two=True)
    w = np.array([0.6, 0.7, 0.1, 0.2])
    renamed = rig.renamed({"jawOpen": "JawOpen"})
    assert renamed.skin.joints[0].target == "JawOpen"
    np.testing.assert_allclose(blendrig.evaluate(renamed, w), blendrig.evaluate(rig, w))
    ids = np.arange(10, 50)
    np.testing.assert_allclose(blendrig.evaluate(rig.subset(ids), w), blendrig.evaluate(rig, w)[ids], atol=1e-14)
    cm = rig.replace(units="m").in_units("cm")
    np.testing.assert_allclose(blendrig.evaluate(cm, w), 100 * blendrig.evaluate(rig, w), atol=1e-12)
    # removing the jaw's target removes the jaw and the chin that hangs on it
    assert rig.without_targets(["jawOpen"]).skin is None
    only_jaw = rig.without_targets(["jawLeft"]).skin
    assert only_jaw.names == ("Jaw",) and only_jaw.weights.shape == (rig.V, 1)
    assert rig.reordered(list(reversed(rig.names))).skin is rig.skin


def test_npz_keeps_the_skin(tmp_path):
    rig = _jaw_rig(two=True, inbetween=True)
    blendrig.save(rig, tmp_path / "jaw.npz")
    back = blendrig.load(tmp_path / "jaw.npz")
    assert back.skin.names == rig.skin.names
    for a, b in zip(back.skin.joints, rig.skin.joints):
        assert a.as_dict() == b.as_dict()
    np.testing.assert_array_equal(back.skin.weights, rig.skin.weights)
    w = np.array([0.9, 0.3, 0.2, 0.4])
    np.testing.assert_allclose(blendrig.evaluate(back, w), blendrig.evaluate(rig, w), atol=1e-14)
    plain = make_grid_rig()
    blendrig.save(plain, tmp_path / "plain.npz")
    assert blendrig.load(tmp_path / "plain.npz").skin is None


@pytest.mark.slow
def test_real_rig_and_take_solved_through_a_jaw(facecap_decoded_glb, livelink_csv):
    """Real data: the facecap ARKit rig given a jaw joint on its chin, posed by frames of a real
    Live Link take; the solve through the skin recovers the take's weights, the plain one cannot."""
    from blendrig.names import map_names

    face = blendrig.load(facecap_decoded_glb)
    take = blendrig.load_weights(livelink_csv)
    W = np.clip(map_names(take.names, face.names).apply(take.weights[200::600][:5]), 0, 1)
    n = face.neutral
    s = np.clip((-0.45 - n[:, 1]) / 0.15, 0, 1) * np.clip((n[:, 2] + 0.1) / 0.3, 0, 1)
    rig = face.replace(skin=Skin((Joint("Jaw", "jawOpen", (0.0, -0.15, -0.35), (1, 0, 0), (0, 1), (0, 15)),), s[:, None]))
    assert 100 < np.count_nonzero(s) < face.V / 3 and W[:, face.index("jawOpen")].max() > 0.3
    frames = blendrig.evaluate(rig, W)
    with pytest.warns(SolveWarning, match="tongueOut"):  # no delta: a ridge
        res = blendrig.solve_weights(rig, frames)
    moved = np.abs(face.deltas).max(axis=(1, 2)) > 0
    np.testing.assert_allclose(res.weights[:, moved], W[:, moved], atol=5e-3)
    assert res.rmse.max() < 1e-8 and res.converged.all()
    with pytest.warns(SolveWarning):
        plain = blendrig.solve_weights(face, frames)
    assert plain.rmse.max() > 1e-3


def test_formats_without_joints_say_they_drop_the_skin(tmp_path):
    rig = _jaw_rig()
    with pytest.warns(UserWarning, match=r"cannot keep the rig's skin; written without the joints Jaw \(driven by jawOpen\)"):
        blendrig.save(rig, tmp_path / "folder/")
    back = blendrig.load(tmp_path / "folder")
    assert back.skin is None and back.K == rig.K
