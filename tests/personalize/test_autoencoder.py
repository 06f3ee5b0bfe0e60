"""The autoencoder generation (paper 000 §3.1.2) on a planted linear person. Needs torch (the
[learn] extra): the ``torch`` fixture skips locally without it and fails under CI."""

import sys

import numpy as np
import pytest

from blendrig.errors import BlendrigError, MissingDependencyError
from blendrig.evaluate import evaluate
from blendrig.personalize.autoencoder import Autoencoder

TRAIN, HELD = np.arange(240), np.arange(240, 300)


def _person(make_rig):
    """A template and a linear person: shifted neutral, deltas scaled and perturbed (so the
    person's rig is not the template's), 300 noise-free frames of random weights."""
    rng = np.random.default_rng(0)
    tpl = make_rig(nx=8, ny=6, K=4, seed=0)
    W = rng.random((300, tpl.K))
    neutral = tpl.neutral + 0.05
    deltas = tpl.deltas * 1.2 + rng.normal(scale=0.02, size=tpl.deltas.shape)
    F = (neutral + np.einsum("tk,kvc->tvc", W, deltas)).astype(np.float32)
    return tpl, neutral, deltas, W, F


def _rms(a, b) -> float:
    """RMS over frames and vertices of the distance between two (…, V, 3) arrays."""
    return float(np.sqrt(np.mean(np.sum((np.asarray(a, np.float64) - b) ** 2, axis=-1))))


def test_trained_autoencoder_recovers_the_planted_rig_on_held_out_frames(make_rig, torch):
    tpl, neutral, deltas, W, F = _person(make_rig)
    ae = Autoencoder(epochs=60, hidden=64, seed=0, tol=0).fit(F, W, template=tpl, train=TRAIN)
    # the loss falls by two orders of magnitude (tol=0: every epoch is trained)
    assert ae.loss_[-1] < 0.01 * ae.loss_[0] and len(ae.loss_) == ae.epochs_ == 60
    assert not ae.converged_
    # its decoder, used as blendshapes, reproduces frames it never saw to within 1% of how much
    # the faces vary (the template's deltas miss them by ~85%)
    rig = ae.rig(tpl)
    assert rig.K == tpl.K and rig.names == tpl.names
    variation = _rms(F[HELD], F[HELD].mean(axis=0))
    assert _rms(evaluate(rig, W[HELD]), F[HELD]) < 0.01 * variation
    assert _rms(evaluate(tpl, W[HELD]), F[HELD]) > 0.5 * variation
    np.testing.assert_allclose(ae.neutral_, neutral, atol=0.01)
    np.testing.assert_allclose(ae.deltas_, deltas, atol=0.01)
    # frame_mse is the per-frame mean squared vertex distance of that face
    direct = np.mean(np.sum((evaluate(rig, W) - F) ** 2, axis=-1), axis=1)
    np.testing.assert_allclose(ae.frame_mse(F, W), direct, rtol=1e-5, atol=1e-12)


def test_decoder_starts_at_the_template(make_rig, torch):
    # a vanishing learning rate leaves the decoder where it starts: the template's deltas, and
    # the bias that fits the training frames' mean with those deltas
    tpl, neutral, deltas, W, F = _person(make_rig)
    ae = Autoencoder(epochs=1, lr=1e-9, seed=0).fit(F, W, template=tpl, train=TRAIN)
    np.testing.assert_allclose(ae.deltas_, tpl.deltas, atol=1e-6)
    start = F[TRAIN].mean(axis=0) - np.einsum("k,kvc->vc", W[TRAIN].mean(axis=0), tpl.deltas)
    np.testing.assert_allclose(ae.neutral_, start, atol=1e-5)
    assert np.abs(ae.deltas_ - deltas).max() > 0.01  # far from the person: nothing was learned


def test_same_seed_same_model_other_seed_another(make_rig, torch):
    tpl, neutral, deltas, W, F = _person(make_rig)
    a = Autoencoder(epochs=5, hidden=32, seed=3).fit(F, W, template=tpl, train=TRAIN)
    b = Autoencoder(epochs=5, hidden=32, seed=3).fit(F, W, template=tpl, train=TRAIN)
    c = Autoencoder(epochs=5, hidden=32, seed=4).fit(F, W, template=tpl, train=TRAIN)
    assert a.loss_ == b.loss_
    np.testing.assert_array_equal(a.deltas_, b.deltas_)
    np.testing.assert_array_equal(a.neutral_, b.neutral_)
    assert a.loss_ != c.loss_ and not np.array_equal(a.deltas_, c.deltas_)


def test_bad_input(make_rig, torch):
    tpl, neutral, deltas, W, F = _person(make_rig)
    with pytest.raises(BlendrigError, match=r"weights must have shape \(300, 4\); got \(300, 3\)"):
        Autoencoder(epochs=1).fit(F, W[:, :3], template=tpl)


def test_bad_hyper_parameters_and_unfitted_use():
    # checked before torch is needed
    for bad in (0, 2.5, -1):
        with pytest.raises(BlendrigError, match="epochs must be a positive integer"):
            Autoencoder(epochs=bad)
    with pytest.raises(BlendrigError, match=r"decay in \(0, 1\]"):
        Autoencoder(decay=1.5)
    with pytest.raises(BlendrigError, match="fit the autoencoder first"):
        Autoencoder().frame_mse(np.zeros((2, 3, 3)), np.zeros((2, 1)))


def test_without_torch_fit_names_the_extra(make_rig, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    tpl, neutral, deltas, W, F = _person(make_rig)
    with pytest.raises(MissingDependencyError, match=r"needs the package 'torch'.*blendrig\[learn\]"):
        Autoencoder(epochs=1).fit(F, W, template=tpl)


def test_training_stops_once_the_loss_stops_falling(make_rig, torch):
    tpl, neutral, deltas, W, F = _person(make_rig)
    ae = Autoencoder(epochs=400, hidden=64, seed=0, tol=1e-2, patience=3).fit(F, W, template=tpl, train=TRAIN)
    assert ae.converged_ and ae.epochs_ == len(ae.loss_) < 400
    # stopped because the last `patience` epochs did not beat the best before them by tol
    assert min(ae.loss_[-3:]) > (1 - 1e-2) * min(ae.loss_[:-3])
    assert all(min(ae.loss_[i - 3:i]) <= (1 - 1e-2) * min(ae.loss_[:i - 3]) for i in range(4, ae.epochs_))
    with pytest.raises(BlendrigError, match="tol must be a number >= 0 and patience a positive integer"):
        Autoencoder(patience=0)
