"""PCA of rigs and sequences (paper 002 eq. 4) and the exact weights <-> coefficients conversion
of paper 001 eq. 8, both ways, on planted rigs."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import evaluate
from blendrig.analysis.pca import PCAModel, WeightsPCA, fit_pca, rig_pca
from blendrig.evaluate import linear_basis
from blendrig.errors import BlendrigError, ShapeError


def test_fit_pca_recovers_a_planted_subspace():
    rng = np.random.default_rng(0)
    V, r, T = 20, 3, 200
    basis = np.linalg.qr(rng.normal(size=(3 * V, r)))[0]
    coef = rng.normal(size=(T, r)) * [5.0, 2.0, 0.5]
    mean = rng.normal(size=3 * V)
    frames = (coef @ basis.T + mean).reshape(T, V, 3)
    m = fit_pca(frames)
    assert m.r == r  # the numerical rank of the centred data
    np.testing.assert_allclose(m.reconstruct(m.coefficients(frames)), frames, atol=1e-10)
    # the span is the planted one, and the variances are in decreasing order
    P = m.U @ m.U.T
    np.testing.assert_allclose(P @ basis, basis, atol=1e-10)
    assert np.all(np.diff(m.variances) <= 0)
    assert m.explained[-1] == pytest.approx(1.0)
    assert fit_pca(frames, variance=0.8).r < 3


def test_weights_pca_round_trip_both_ways(make_rig):
    rig = make_rig(nx=6, ny=5, K=5, seed=1)
    conv = WeightsPCA(rig)
    assert conv.residual < 1e-10 and conv.r == 5
    w = np.random.default_rng(2).uniform(0, 1, (40, 5))
    c = conv.to_coefficients(w)
    np.testing.assert_allclose(conv.to_weights(c), w, atol=1e-10)
    # the coefficients describe the same faces (eq. 8: B w + f0 = U c + e0)
    model = rig_pca(rig)
    np.testing.assert_allclose(model.reconstruct(c), evaluate(rig, w), atol=1e-10)
    c2 = np.random.default_rng(3).normal(size=(7, 5))
    np.testing.assert_allclose(conv.to_coefficients(conv.to_weights(c2)), c2, atol=1e-9)
    # one frame in, one frame out
    assert conv.to_coefficients(w[0]).shape == (5,)


def test_conversion_with_a_model_of_an_animation(make_rig):
    rig = make_rig(K=4, seed=4)
    w = np.random.default_rng(5).uniform(0, 1, (30, 4))
    model = rig_pca(rig, w)
    conv = WeightsPCA(rig, model)
    np.testing.assert_allclose(conv.to_weights(conv.to_coefficients(w)), w, atol=1e-10)
    # a truncated model no longer spans the rig: the round trip loses what it drops
    small = WeightsPCA(rig, model.truncated(2))
    assert small.residual > 1e-3
    assert np.abs(small.to_weights(small.to_coefficients(w)) - w).max() > 1e-3


def test_linear_basis_applies_masks_and_mutes(make_rig):
    rig = make_rig(K=3, seed=6)
    mask = np.zeros(rig.V)
    mask[:5] = 1
    rig = rig.with_mask("t0", mask).with_muted("t2")
    B = linear_basis(rig)
    assert np.count_nonzero(np.abs(B[:, 0]).reshape(rig.V, 3).sum(axis=1)) == 5
    assert not B[:, 2].any()


def test_errors():
    with pytest.raises(ShapeError, match="at least 2 frames"):
        fit_pca(np.zeros((1, 4, 3)))
    with pytest.raises(BlendrigError, match="more than the data allow"):
        fit_pca(np.random.default_rng(0).normal(size=(3, 4, 3)), n_components=5)
    with pytest.raises(BlendrigError, match="variance must be a fraction"):
        fit_pca(np.random.default_rng(0).normal(size=(3, 4, 3)), variance=1.5)
    with pytest.raises(ShapeError, match=r"frames must have shape \(\?, 4, 3\)"):
        fit_pca(np.random.default_rng(0).normal(size=(3, 4, 3))).coefficients(np.zeros((2, 5, 3)))


def test_errors_of_the_conversion(make_rig):
    rig = make_rig(K=3)
    conv = WeightsPCA(rig)
    with pytest.raises(ShapeError, match=r"weights must have shape \(\?, 3\)"):
        conv.to_coefficients(np.zeros((2, 4)))
    with pytest.raises(BlendrigError, match="model must be a PCAModel"):
        WeightsPCA(rig, "pca")
    other = fit_pca(np.random.default_rng(0).normal(size=(4, 7, 3)))
    with pytest.raises(ShapeError, match="model has 7 vertices; the rig has 30"):
        WeightsPCA(rig, other)
    assert isinstance(other, PCAModel)


def test_rig_pca_of_an_animation_equals_the_pca_of_its_faces(make_rig):
    rig = make_rig(K=4, seed=8)
    w = np.random.default_rng(9).uniform(0, 1, (25, 4))
    a, b = rig_pca(rig, w), fit_pca(evaluate(rig, w))
    np.testing.assert_allclose(a.variances, b.variances, rtol=1e-9)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.einsum("kvc,kvc->k", a.components, b.components)), 1.0, atol=1e-9)
    assert a.total_variance == pytest.approx(b.total_variance)
