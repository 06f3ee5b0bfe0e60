"""The torch backend: batched evaluation and the batched bounded solve equal the NumPy ones
(on CPU always; on a GPU where there is one); devices and rigs it cannot take are refused."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.evaluate import evaluate
from blendrig.solve import solve_weights


@pytest.fixture
def planted(make_rig):
    rig = make_rig(nx=10, ny=8, K=9, seed=5).with_muted("t2")
    rng = np.random.default_rng(2)
    W = rng.uniform(-0.4, 1.4, (300, rig.K))  # many weights beyond the [0, 1] limits
    F = evaluate(rig, W) + rng.normal(scale=0.02, size=(300, rig.V, 3))
    return rig, W, F


def _devices(torch):
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def test_evaluate_equals_numpy(torch, planted):
    from blendrig.batch.torch_backend import evaluate_torch

    rig, W, _ = planted
    mask = np.linspace(0, 1, rig.V)
    rig = rig.with_mask("t0", mask)
    for dev in _devices(torch):
        np.testing.assert_allclose(evaluate_torch(rig, W, device=dev), evaluate(rig, W), rtol=0, atol=1e-12)


@pytest.mark.parametrize("l2", [0.0, 0.05])
def test_bounded_solve_equals_numpy(torch, planted, l2):
    from blendrig.batch.torch_backend import solve_torch

    rig, _, F = planted
    ref = solve_weights(rig, F, l2=l2).weights
    assert (ref <= 1e-12).any() and (ref >= 1 - 1e-12).any()  # the limits are active somewhere
    for dev in _devices(torch):
        got, fallback = solve_torch(rig, F, l2=l2, device=dev)
        assert fallback.size == 0  # the batched active set finished every frame itself
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
        assert np.all(got[:, 2] == 0)  # the muted target


def test_fallback_frames_are_still_exact(torch, planted):
    from blendrig.batch.torch_backend import solve_torch

    rig, _, F = planted
    got, fallback = solve_torch(rig, F, max_iter=1)
    assert fallback.size > 0
    np.testing.assert_allclose(got, solve_weights(rig, F).weights, rtol=0, atol=1e-9)


def test_unconstrained_solve(torch, planted):
    from blendrig.batch.torch_backend import solve_torch

    rig, _, F = planted
    got, _ = solve_torch(rig, F, bounds=False)
    np.testing.assert_allclose(got, solve_weights(rig, F, bounds=False).weights, rtol=0, atol=1e-9)


def test_refusals(torch, planted, make_rig):
    from blendrig.batch.torch_backend import device_of, evaluate_torch, solve_torch

    rig, W, F = planted
    with pytest.raises(BlendrigError, match=r"device must be 'cpu', 'cuda', 'cuda:N' or 'auto'; got 'tpu0'"):
        device_of("tpu0")
    if not torch.cuda.is_available():
        with pytest.raises(BlendrigError, match=r"device 'cuda': no CUDA GPU is available here"):
            device_of("cuda")
    assert device_of("auto").type in ("cpu", "cuda")
    with pytest.raises(BlendrigError, match=r"weights"):
        evaluate_torch(rig, W[:, :3])
    with pytest.raises(BlendrigError, match=r"l2 must be a finite number >= 0; got -1"):
        solve_torch(rig, F, l2=-1)
    with pytest.raises(BlendrigError, match=r"the torch backend handles linear rigs"):
        evaluate_torch(rig.with_inbetween("t0", 0.5, rig.deltas[0] * 0.3), W)
