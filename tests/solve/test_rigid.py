"""Similarity alignment: closed form vs planted transforms, robustness, disparities, real ICT data."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from blendrig import evaluate
from blendrig.errors import BlendrigError, ShapeError
from blendrig.solve.rigid import (Similarity, align_frames, aligned_rms, procrustes,
                                  procrustes_disparity, rigid_vertices, rotation_angle)


def random_similarity(rng, T=None, max_deg=15.0, shift=3.0, scale_jitter=0.03) -> Similarity:
    n = 1 if T is None else T
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.radians(rng.uniform(0, max_deg, n))
    R = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    t = rng.uniform(-shift, shift, (n, 3))
    s = 1.0 + rng.uniform(-scale_jitter, scale_jitter, n)
    return Similarity(R[0], t[0], s[0]) if T is None else Similarity(R, t, s)


def test_procrustes_recovers_planted_similarity_single_and_batched():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(40, 3))
    H = random_similarity(rng, T=6, max_deg=170)
    Y = H.apply(X)
    est = procrustes(X, Y)
    assert len(est) == 6
    np.testing.assert_allclose(est.rotation, H.rotation, atol=1e-12)
    np.testing.assert_allclose(est.translation, H.translation, atol=1e-12)
    np.testing.assert_allclose(est.scale, H.scale, atol=1e-12)
    # the batch equals a loop of single fits
    for t in range(6):
        one = procrustes(X, Y[t])
        assert not one.batched
        np.testing.assert_allclose(one.matrix(), est[t].matrix(), atol=1e-12)
    # rigid fit keeps scale 1
    assert np.all(procrustes(X, Y, scale=False).scale == 1.0)


def _best_for_rotation(R, X, Y):
    """Residual of the best scale and translation for a fixed rotation R (closed form)."""
    Xc, Yc = X - X.mean(axis=0), Y - Y.mean(axis=0)
    RX = Xc @ R.T
    s = max(np.sum(Yc * RX) / np.sum(Xc * Xc), 0.0)  # s < 0 would make s R a reflection
    return np.sum((s * RX - Yc) ** 2)


def test_procrustes_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(30, 3))
    mirrored = X * np.array([-1.0, 1.0, 1.0])
    est = procrustes(X, mirrored)
    np.testing.assert_allclose(np.linalg.det(est.rotation), 1.0, atol=1e-12)
    # it is the best proper rotation: no random rotation does better, nor one near the optimum
    best = np.sum((est.apply(X) - mirrored) ** 2)
    assert best == pytest.approx(_best_for_rotation(est.rotation, X, mirrored), rel=1e-9)
    assert best > 1.0  # a reflection cannot be matched by a rotation: the test has teeth
    scores = [_best_for_rotation(R, X, mirrored)
              for R in Rotation.random(500, random_state=rng.integers(1 << 30)).as_matrix()]
    near = Rotation.from_rotvec(rng.normal(scale=0.05, size=(200, 3))).as_matrix() @ est.rotation
    scores += [_best_for_rotation(R, X, mirrored) for R in near]
    assert min(scores) >= best - 1e-9
    # the proper reflection-free optimum of a mirrored set keeps det +1 and its best score
    assert np.all(np.linalg.det(near) > 0)


def test_weighted_procrustes_ignores_zero_weight_points():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(25, 3))
    H = random_similarity(rng)
    Y = H.apply(X)
    Y[:5] += rng.normal(scale=5.0, size=(5, 3))  # outliers, weighted out
    w = np.ones(25)
    w[:5] = 0
    est = procrustes(X, Y, weights=w)
    np.testing.assert_allclose(est.matrix(), H.matrix(), atol=1e-12)


def test_similarity_inverse_compose_matrix_round_trip():
    rng = np.random.default_rng(4)
    H = random_similarity(rng, T=3)
    X = rng.normal(size=(3, 10, 3))
    np.testing.assert_allclose(H.inverse().apply(H.apply(X)), X, atol=1e-12)
    np.testing.assert_allclose(H.compose(H.inverse()).matrix(), np.broadcast_to(np.eye(4), (3, 4, 4)),
                               atol=1e-12)
    back = Similarity.from_matrix(np.asarray(H))
    np.testing.assert_allclose(back.rotation, H.rotation, atol=1e-12)
    np.testing.assert_allclose(back.scale, H.scale, atol=1e-12)
    assert np.asarray(H).shape == (3, 4, 4)


def test_disparity_matches_scipy_and_aligned_rms_is_in_units():
    from scipy.spatial import procrustes as scipy_procrustes

    rng = np.random.default_rng(5)
    A = rng.normal(size=(50, 3))
    B = random_similarity(rng, max_deg=60).apply(A + rng.normal(scale=0.05, size=A.shape))
    *_, ref = scipy_procrustes(A, B)
    np.testing.assert_allclose(procrustes_disparity(A, B), ref, rtol=1e-10)
    assert procrustes_disparity(A, random_similarity(rng).apply(A)) < 1e-20
    # batched = loop
    Bs = np.stack([B, 2 * B, B[::-1]])
    np.testing.assert_allclose(procrustes_disparity(A, Bs),
                               [procrustes_disparity(A, b) for b in Bs], rtol=1e-12)
    # aligned RMS: a planted per-vertex offset of known size survives any pose change
    offset = rng.normal(size=A.shape)
    offset -= offset.mean(axis=0)
    offset *= 0.01 / np.sqrt(np.mean(np.sum(offset ** 2, axis=1)))
    moved = random_similarity(rng, max_deg=40).apply(A)
    rms = aligned_rms(moved, A + offset)
    assert 0.009 < rms <= 0.01 + 1e-12  # the fit can absorb a little of the offset, never add


def test_align_frames_trimmed_and_irls_resist_leaking_expression():
    rng = np.random.default_rng(6)
    ref = rng.normal(size=(200, 3)) * 5
    T = 8
    H = random_similarity(rng, T=T)
    frames = np.broadcast_to(ref, (T, 200, 3)).copy()
    frames[:, :30] += rng.normal(scale=1.5, size=(T, 30, 3))  # expression leaking into the set
    moved = H.apply(frames)
    ids = np.arange(200)
    plain, Hp = align_frames(moved, ref, vertex_ids=ids, robust=None)
    err_plain = rotation_angle(np.matmul(Hp.rotation, H.rotation.transpose(0, 2, 1)))
    assert err_plain.max() > 0.2  # the leak biases the least-squares fit
    for robust in ("trimmed", "irls"):
        aligned, He = align_frames(moved, ref, vertex_ids=ids, robust=robust, trim=0.2)
        err = rotation_angle(np.matmul(He.rotation, H.rotation.transpose(0, 2, 1)))
        assert err.max() < 1e-6, robust
        np.testing.assert_allclose(aligned[:, 30:], frames[:, 30:], atol=1e-6)
        np.testing.assert_allclose(He.scale, H.scale, atol=1e-8)


def test_align_frames_accepts_rigid_only_frames_and_single_frame():
    rng = np.random.default_rng(7)
    ref = rng.normal(size=(50, 3))
    H = random_similarity(rng)
    ids = np.arange(10, 40)
    aligned, He = align_frames(H.apply(ref)[ids], ref, vertex_ids=ids)
    assert aligned.shape == (30, 3) and not He.batched
    np.testing.assert_allclose(He.matrix(), H.matrix(), atol=1e-10)


def test_align_frames_errors():
    ref = np.zeros((10, 3))
    with pytest.raises(ShapeError, match=r"frames must have shape \(T, 10, 3\)"):
        align_frames(np.zeros((2, 9, 3)), ref)
    with pytest.raises(BlendrigError, match="robust must be one of"):
        align_frames(np.zeros((2, 10, 3)), ref, robust="ransac")
    with pytest.raises(BlendrigError, match="vertex_ids: .*outside 0..9"):
        align_frames(np.zeros((2, 10, 3)), ref, vertex_ids=[0, 1, 12])
    frames = np.ones((2, 10, 3))
    frames[1, 3, 0] = np.nan
    with pytest.raises(BlendrigError, match="NaN or inf in 1 frame"):
        align_frames(frames, np.random.default_rng(0).normal(size=(10, 3)))
    with pytest.raises(ShapeError, match="same number of points"):
        procrustes(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(BlendrigError, match="positive sum"):
        procrustes(np.eye(3), np.eye(3), weights=np.zeros(3))


# ---------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def ict_take(ict_rig, ict_dir, livelink_csv):
    from blendrig import load_weights
    from blendrig.names import map_names

    anim = load_weights(livelink_csv)
    W = np.asarray(map_names(anim.names, ict_rig.names).apply(anim.weights))
    rigid = np.array(json.loads((ict_dir / "vertex_indices.json").read_text())["idx_to_rigid_verts"])
    return W, rigid


@pytest.mark.slow
def test_ict_head_motion_is_recovered_and_removed(ict_rig, ict_take):
    W_all, rigid = ict_take
    assert len(rigid) == 1487
    rng = np.random.default_rng(8)
    frames_idx = np.linspace(0, len(W_all) - 1, 8).astype(int)
    W = np.clip(W_all[frames_idx], 0, 1)
    faces = evaluate(ict_rig, W)
    H = random_similarity(rng, T=len(W), max_deg=15.0, shift=3.0, scale_jitter=0.02)  # cm
    captured = H.apply(faces) + rng.normal(scale=0.005, size=faces.shape)  # 50 µm noise
    aligned, He = align_frames(captured, ict_rig.neutral, vertex_ids=rigid, robust="trimmed")
    err = rotation_angle(np.matmul(He.rotation, H.rotation.transpose(0, 2, 1)))
    assert err.max() < 0.1, err
    np.testing.assert_allclose(He.scale, H.scale, atol=1e-3)
    np.testing.assert_allclose(He.translation, H.translation, atol=0.05)
    residual = np.sqrt(np.mean(np.sum((aligned - faces) ** 2, axis=-1), axis=1))
    assert residual.max() < 0.02  # cm: back in the rig's frame up to the noise

    from blendrig.solve import solve_weights

    res = solve_weights(ict_rig, aligned, bounds=True)
    face_err = np.sqrt(np.mean(np.sum((evaluate(ict_rig, res.weights) - faces) ** 2, axis=-1), axis=1))
    assert face_err.max() < 0.01
    np.testing.assert_allclose(res.weights, W, atol=0.03)

    # the same through solve_weights' rigid option (it calls align_frames)
    res2 = solve_weights(ict_rig, captured, bounds=True, rigid={"vertex_ids": rigid, "scale": True})
    np.testing.assert_allclose(res2.weights, res.weights, atol=1e-6)
    np.testing.assert_allclose(res2.head_pose.matrix(), He.matrix(), atol=1e-9)
    np.testing.assert_allclose(res2.head_pose.rotation, He.rotation, atol=1e-12)


# ---------------------------------------------------------------------------- the rigid set
def test_rigid_vertices_takes_the_still_ones_spread_and_among_markers(make_rig):
    rig = make_rig(nx=12, ny=10, K=5, seed=20)
    rng = np.random.default_rng(20)
    still = rng.choice(rig.V, size=40, replace=False)
    deltas = np.array(rig.deltas)
    deltas[:, still] *= 1e-5  # a skull: 40 vertices no target moves
    rig = rig.replace(deltas=deltas)
    ids = rigid_vertices(rig)
    np.testing.assert_array_equal(ids, np.sort(still))
    assert rigid_vertices(rig) is ids and not ids.flags.writeable  # cached, read-only
    # more still vertices than asked for: a spread subset of them
    few = rigid_vertices(rig, max_count=6)
    assert len(few) == 6 and set(few) <= set(still)
    P = rig.neutral[few]
    spread = np.min([np.linalg.norm(P[i] - P[j]) for i in range(6) for j in range(i)])
    crowd = rig.neutral[np.sort(still)[:6]]
    assert spread > np.min([np.linalg.norm(crowd[i] - crowd[j]) for i in range(6) for j in range(i)])
    # only among the markers
    markers = np.sort(np.concatenate([still[:5], np.setdiff1d(np.arange(rig.V), still)[::3]]))
    among = rigid_vertices(rig, among=markers)
    assert set(still[:5]) <= set(among) and set(among) <= set(markers)
    # no still vertex at all (a face mask): the least-moving 8%, at least 8
    mask = make_rig(nx=12, ny=10, K=5, seed=21)
    least = rigid_vertices(mask)
    motion = np.linalg.norm(mask.deltas, axis=2).max(axis=0)
    assert len(least) == 10 and motion[least].max() <= np.sort(motion)[9]
    with pytest.raises(BlendrigError, match="max_count must be an integer >= 3"):
        rigid_vertices(rig, max_count=2)
    with pytest.raises(BlendrigError, match="rig must be a Rig"):
        rigid_vertices(rig.neutral)


def test_head_channels_and_remove_head_motion():
    from blendrig.animation.rotations import rotation_matrices
    from blendrig.solve import head_channels, remove_head_motion

    rng = np.random.default_rng(22)
    angles = rng.uniform(-0.4, 0.4, (5, 3))  # yaw, pitch, roll (radians, Live Link's convention)
    R = rotation_matrices(angles[:, 0], angles[:, 1], angles[:, 2])
    H = Similarity(R, rng.normal(size=(5, 3)), np.ones(5))
    ch = head_channels(H)
    assert list(ch) == ["HeadYaw", "HeadPitch", "HeadRoll", "HeadX", "HeadY", "HeadZ"]
    np.testing.assert_allclose(np.stack([ch["HeadYaw"], ch["HeadPitch"], ch["HeadRoll"]], 1), angles,
                               atol=1e-12)
    np.testing.assert_allclose(ch["HeadZ"], H.translation[:, 2])
    # a turn about the up axis (y) toward the subject's right (-x, the face looks down +z) is
    # a positive yaw, as in a Live Link take; nodding the nose down is a positive pitch
    turn = Rotation.from_euler("y", [[-0.3], [0.2]]).as_matrix()
    yaw = head_channels(Similarity(turn, np.zeros((2, 3)), np.ones(2)))
    np.testing.assert_allclose(yaw["HeadYaw"], [0.3, -0.2])
    np.testing.assert_allclose(np.abs([yaw["HeadPitch"], yaw["HeadRoll"]]), 0, atol=1e-12)
    nod = head_channels(Similarity(Rotation.from_euler("x", [[0.25]]).as_matrix(), np.zeros((1, 3)), np.ones(1)))
    assert nod["HeadPitch"][0] == pytest.approx(0.25) and Rotation.from_euler("x", 0.25).apply([0, 0, 1])[1] < 0
    X = rng.normal(size=(5, 8, 3))
    moved = H.apply(X)
    moved[2, 3] = np.nan  # a marker not seen stays not seen
    back = remove_head_motion(moved, H)
    ok = ~np.isnan(moved)
    np.testing.assert_allclose(back[ok], X[ok], atol=1e-12)
    assert np.isnan(back[2, 3]).all() and np.isfinite(back[2, :3]).all()
    lost = Similarity(np.where(np.arange(5)[:, None, None] == 1, np.nan, R), H.translation, H.scale)
    assert np.isnan(head_channels(lost)["HeadYaw"][1]) and np.isnan(remove_head_motion(moved, lost)[1]).all()
    with pytest.raises(BlendrigError, match="head_pose must be a batched Similarity"):
        head_channels(H[0])


@pytest.mark.slow
def test_ict_solve_with_head_motion_is_close_to_the_solve_without(ict_rig, livelink_csv):
    """The default rigid solve on the ICT rig (its own still vertices, no scale, trimmed):
    random head motion of ±15° and ±5 cm plus 0.2 mm noise costs little accuracy."""
    from blendrig import load_weights, map_to_rig
    from blendrig.solve import solve_weights

    T = 30
    w = map_to_rig(load_weights(livelink_csv), ict_rig, clip=True).weights
    w = w[np.linspace(0, len(w) - 1, T).astype(int)]
    rng = np.random.default_rng(23)
    noisy = evaluate(ict_rig, w) + rng.normal(scale=0.02, size=(T, ict_rig.V, 3))
    R = Rotation.from_euler("xyz", rng.uniform(-15, 15, (T, 3)), degrees=True).as_matrix()
    H = Similarity(R, rng.uniform(-5, 5, (T, 3)), np.ones(T))  # cm
    still = solve_weights(ict_rig, noisy)
    res = solve_weights(ict_rig, H.apply(noisy), rigid=True)
    err = rotation_angle(np.matmul(res.head_pose.rotation, H.rotation.transpose(0, 2, 1)))
    assert err.max() < 0.1  # degrees
    np.testing.assert_allclose(res.head_pose.translation, H.translation, atol=0.02)  # cm
    np.testing.assert_array_equal(res.head_pose.scale, 1.0)
    base, moved = np.abs(still.weights - w).mean(), np.abs(res.weights - w).mean()
    assert moved < 1.5 * base + 1e-3 and np.abs(res.weights - w).max() < 0.1
    # the former default (every vertex, with scale) is biased by the expression
    old = solve_weights(ict_rig, H.apply(noisy), rigid={"vertex_ids": np.arange(ict_rig.V), "scale": True})
    old_err = rotation_angle(np.matmul(old.head_pose.rotation, H.rotation.transpose(0, 2, 1)))
    assert old_err.max() > 5 * err.max() and np.abs(old.weights - w).mean() > 2 * moved
