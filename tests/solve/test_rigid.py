"""Similarity alignment: closed form vs planted transforms, robustness, disparities, real ICT data."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from blendrig import evaluate
from blendrig.errors import BlendrigError, ShapeError
from blendrig.solve.rigid import (Similarity, align_frames, aligned_rms, procrustes,
                                  procrustes_disparity, rotation_angle)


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


def test_procrustes_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(30, 3))
    mirrored = X * np.array([-1.0, 1.0, 1.0])
    est = procrustes(X, mirrored)
    np.testing.assert_allclose(np.linalg.det(est.rotation), 1.0, atol=1e-12)
    # it is the best proper rotation: no random rotation does better
    best = np.sum((est.apply(X) - mirrored) ** 2)
    for _ in range(200):
        R = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
        sim = procrustes(X @ R.T, mirrored, scale=True)  # any start gives the same optimum value
        assert np.sum((sim.apply(X @ R.T) - mirrored) ** 2) >= best - 1e-9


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
    plain, Hp = align_frames(moved, ref, vertices=ids, robust=None)
    err_plain = rotation_angle(np.matmul(Hp.rotation, H.rotation.transpose(0, 2, 1)))
    assert err_plain.max() > 0.2  # the leak biases the least-squares fit
    for robust in ("trimmed", "irls"):
        aligned, He = align_frames(moved, ref, vertices=ids, robust=robust, trim=0.2)
        err = rotation_angle(np.matmul(He.rotation, H.rotation.transpose(0, 2, 1)))
        assert err.max() < 1e-6, robust
        np.testing.assert_allclose(aligned[:, 30:], frames[:, 30:], atol=1e-6)
        np.testing.assert_allclose(He.scale, H.scale, atol=1e-8)


def test_align_frames_accepts_rigid_only_frames_and_single_frame():
    rng = np.random.default_rng(7)
    ref = rng.normal(size=(50, 3))
    H = random_similarity(rng)
    ids = np.arange(10, 40)
    aligned, He = align_frames(H.apply(ref)[ids], ref, vertices=ids)
    assert aligned.shape == (30, 3) and not He.batched
    np.testing.assert_allclose(He.matrix(), H.matrix(), atol=1e-10)


def test_align_frames_errors():
    ref = np.zeros((10, 3))
    with pytest.raises(ShapeError, match=r"frames must have shape \(T, 10, 3\)"):
        align_frames(np.zeros((2, 9, 3)), ref)
    with pytest.raises(BlendrigError, match="robust must be one of"):
        align_frames(np.zeros((2, 10, 3)), ref, robust="ransac")
    with pytest.raises(BlendrigError, match="outside 0..9"):
        align_frames(np.zeros((2, 10, 3)), ref, vertices=[0, 1, 12])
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
    aligned, He = align_frames(captured, ict_rig.neutral, vertices=rigid, robust="trimmed")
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
    res2 = solve_weights(ict_rig, captured, bounds=True, rigid={"vertices": rigid})
    np.testing.assert_allclose(res2.weights, res.weights, atol=1e-6)
    np.testing.assert_allclose(np.asarray(res2.transforms), He.matrix(), atol=1e-9)
