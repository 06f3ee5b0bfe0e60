"""Drivers of added targets: linear terms plus the channel products chosen by matching pursuit."""

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.personalize._driver import fit_driver


def _session(n=2000, K=8, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((n, K)) ** 2, rng


def test_finds_the_planted_product_and_linear_terms():
    W, rng = _session()
    lin = np.zeros(W.shape[1])
    lin[[1, 4]] = [0.5, -0.3]
    y = 0.2 + W @ lin + 3.0 * W[:, 2] * W[:, 5] + rng.normal(scale=1e-3, size=len(W))
    d = fit_driver(W, y)
    assert [(a, b) for a, b, _ in d.pairs] == [(2, 5)]
    assert abs(d.pairs[0][2] - 3.0) < 0.02
    assert abs(d.bias - 0.2) < 0.01
    np.testing.assert_allclose(d.linear, lin, atol=0.02)
    np.testing.assert_allclose(d(W), y, atol=5e-3)
    np.testing.assert_allclose(d.affine(W), d.bias + W @ d.linear)


def test_squares_and_several_products():
    W, rng = _session(seed=1)
    y = W[:, 0] ** 2 - 2 * W[:, 3] * W[:, 6] + rng.normal(scale=1e-3, size=len(W))
    d = fit_driver(W, y)
    assert {(a, b) for a, b, _ in d.pairs} == {(0, 0), (3, 6)}


def test_linear_target_takes_no_product_and_pure_noise_none():
    W, rng = _session(seed=2)
    assert fit_driver(W, W @ np.arange(W.shape[1]) * 0.1).pairs == ()
    assert fit_driver(W, rng.normal(size=len(W)), min_gain=0.05).pairs == ()
    assert fit_driver(W, W[:, 0] * W[:, 1], max_pairs=0).pairs == ()


def test_channels_that_move_together_get_no_large_opposite_coefficients():
    # two channels that differ by far less than the noise: plain least squares gives them
    # large opposite coefficients; the ridge on the linear terms keeps their difference near 0
    W, rng = _session(seed=3)
    W[:, 1] = W[:, 0] + rng.normal(scale=1e-4, size=len(W))
    y = W[:, 0] + rng.normal(scale=0.05, size=len(W))
    d = fit_driver(W, y, max_pairs=0)
    assert abs(d.linear[0] - d.linear[1]) < 0.1
    assert abs(d.linear[0] + d.linear[1] - 1.0) < 0.05
    free = fit_driver(W, y, max_pairs=0, ridge=0.0)
    assert abs(free.linear[0] - free.linear[1]) > 1.0


def test_bad_input():
    W, _ = _session(n=50)
    with pytest.raises(BlendrigError, match=r"y must have shape \(50,\); got \(49,\)"):
        fit_driver(W, np.zeros(49))
    with pytest.raises(BlendrigError, match="W must have shape"):
        fit_driver(W[0], np.zeros(50))
    with pytest.raises(BlendrigError, match="finite"):
        fit_driver(W, np.full(50, np.nan))
    with pytest.raises(BlendrigError, match="max_pairs"):
        fit_driver(W, np.zeros(50), max_pairs=-1)
