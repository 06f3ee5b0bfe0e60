"""The face norm and its outliers (paper 001 §7.9, Fig. 17), mutual coherence (Fig. 11) and the
sparsity of blendshape vs PCA encodings (Fig. 14), on planted data."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import Rig
from blendrig.analysis.coherence import active_fraction, encodings, hoyer_sparsity, mutual_coherence
from blendrig.analysis.pca import fit_pca
from blendrig.analysis.probability import expression_norm, log_density, outlier_frames, outside_unit_sphere
from blendrig.errors import BlendrigError


@pytest.fixture
def gaussian_faces():
    rng = np.random.default_rng(0)
    V, r, T = 10, 4, 4000
    U = np.linalg.qr(rng.normal(size=(3 * V, r)))[0]
    sd = np.array([3.0, 2.0, 1.0, 0.5])
    frames = ((rng.normal(size=(T, r)) * sd) @ U.T + 1.0).reshape(T, V, 3)
    return frames, U, sd


def test_norm_of_typical_faces_is_near_the_dimension(gaussian_faces):
    frames, U, sd = gaussian_faces
    m = fit_pca(frames)
    n = expression_norm(m, frames, regularization=1e-9)
    # §7.9's caveat: a typical face is at squared norm ≈ r, not near 0 (the mode)
    assert n.mean() == pytest.approx(m.r, rel=0.02)
    # ... and it follows χ²₄: P(norm < 0.5) = 1 − e^(−1/4)(1 + 1/4) ≈ 0.0265
    assert np.mean(n < 0.5) == pytest.approx(1 - np.exp(-0.25) * 1.25, abs=0.01)
    assert expression_norm(m, m.mean, regularization=1e-9) == pytest.approx(0.0, abs=1e-12)
    ld = log_density(m, frames[:5])
    assert ld.shape == (5,)
    np.testing.assert_array_equal(np.argsort(-ld), np.argsort(n[:5]))  # denser = smaller norm


def test_outliers_are_the_planted_ones(gaussian_faces):
    frames, U, sd = gaussian_faces
    m = fit_pca(frames[:3000])
    test = frames[3000:].copy()
    test[[7, 300, 901]] += np.random.default_rng(1).normal(scale=0.3, size=(3, test.shape[1], 3))  # glitches off the span
    test[50] = m.reconstruct(8 * np.sqrt(m.variances))  # far along the model's own axes
    out = outlier_frames(m, test, p=1e-4)
    assert set(out.frames.tolist()) == {7, 50, 300, 901}
    assert out.dof == 4 and out.norms[out.frames[0]] == out.norms.max()


def test_outside_unit_sphere_matches_fig_17():
    p = outside_unit_sphere([1, 2, 10, 100])
    assert p[0] == pytest.approx(0.3173, abs=1e-4)  # P(|x| > 1) in one dimension
    assert p[1] == pytest.approx(np.exp(-0.5), abs=1e-12)  # χ²₂ tail is exp(-x/2)
    assert np.all(np.diff(p) > 0) and p[-1] > 0.999999
    with pytest.raises(BlendrigError, match="positive integers"):
        outside_unit_sphere(0)


def test_probability_errors(gaussian_faces):
    m = fit_pca(gaussian_faces[0][:50])
    with pytest.raises(BlendrigError, match="regularization must be a positive number"):
        expression_norm(m, gaussian_faces[0][:2], regularization=0)
    with pytest.raises(BlendrigError, match=r"p must be a probability in \(0, 1\)"):
        outlier_frames(m, gaussian_faces[0][:2], p=2)
    with pytest.raises(BlendrigError, match="model must be a PCAModel"):
        expression_norm("m", gaussian_faces[0][:2])


def _rig(deltas):
    V = deltas.shape[1]
    return Rig(np.zeros((V, 3)), deltas, tuple(f"t{k}" for k in range(len(deltas))), np.zeros((0, 3), int))


def test_coherence_of_orthogonal_duplicate_and_still_targets():
    d = np.zeros((4, 6, 3))
    d[0, 0] = [1, 0, 0]
    d[1, 1] = [0, 2, 0]            # orthogonal to t0
    d[2] = 3 * d[0]                # a duplicate of t0 (up to scale): coherence 1
    c = mutual_coherence(_rig(d))  # t3 does not move
    assert c.max == pytest.approx(1.0) and c.pair == ("t0", "t2")
    assert c.duplicates == (("t0", "t2"),) and c.still == ("t3",)
    assert c.matrix[0, 1] == 0.0 and np.isnan(c.matrix[3]).all()
    d[2] = 0
    d[2, 0] = [1, 1, 0]            # 45° from t0 and from t1
    c = mutual_coherence(_rig(d))
    assert c.max == pytest.approx(np.sqrt(0.5)) and c.duplicates == ()


def test_hoyer_sparsity_hand_values():
    s = hoyer_sparsity([[1, 0, 0, 0], [1, 1, 1, 1], [0, 0, 0, 0], [-2, 0, 0, 0]])
    np.testing.assert_allclose(s, [1, 0, 1, 1], atol=1e-12)
    assert active_fraction([[1, 0.01], [0.5, 0]], relative=0.05) == 0.5
    with pytest.raises(BlendrigError, match="at least 2 columns"):
        hoyer_sparsity([[1], [2]])


def test_blendshape_encoding_is_sparser_than_pca(make_rig):
    # planted sparse animation: at most two targets active per frame (Fig. 14's situation)
    rig = make_rig(nx=8, ny=6, K=10, seed=3)
    rng = np.random.default_rng(4)
    W = np.zeros((200, 10))
    for t in range(200):
        W[t, rng.choice(10, 2, replace=False)] = rng.uniform(0.3, 1.0, 2)
    e = encodings(rig, W)
    assert e.pca.shape == (200, 10)
    assert e.sparsity_blendshape > e.sparsity_pca + 0.2
    assert e.active_blendshape < e.active_pca
