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
    ae = Autoencoder(epochs=60, batch=32, hidden=64, seed=0, tol=0).fit(F, W, template=tpl, train=TRAIN)
    # the loss falls by two orders of magnitude (tol=0: every epoch is trained)
    assert ae.loss_[-1] < 0.01 * ae.loss_[0] and len(ae.loss_) == ae.epochs_ == ae.best_epoch_ == 60
    assert not ae.converged_
    # its decoder, used as blendshapes, reproduces frames it never saw to within 3% of how much
    # the faces vary (the template's deltas miss them by ~85%)
    rig = ae.rig(tpl)
    assert rig.K == tpl.K and rig.names == tpl.names
    variation = _rms(F[HELD], F[HELD].mean(axis=0))
    assert _rms(evaluate(rig, W[HELD]), F[HELD]) < 0.03 * variation
    assert _rms(evaluate(tpl, W[HELD]), F[HELD]) > 0.5 * variation
    np.testing.assert_allclose(ae.neutral_, neutral, atol=0.03)
    np.testing.assert_allclose(ae.deltas_, deltas, atol=0.03)
    # frame_mse is the per-frame mean squared vertex distance of that face
    direct = np.mean(np.sum((evaluate(rig, W) - F) ** 2, axis=-1), axis=1)
    np.testing.assert_allclose(ae.frame_mse(F, W), direct, rtol=1e-5, atol=1e-12)


def test_decoder_starts_at_the_template(make_rig, torch):
    # a vanishing learning rate leaves the decoder where it starts: the template's deltas, and
    # the bias that fits the training frames' mean with those deltas
    tpl, neutral, deltas, W, F = _person(make_rig)
    ae = Autoencoder(epochs=1, lr=1e-9, seed=0, validation=0).fit(F, W, template=tpl, train=TRAIN)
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
    with pytest.raises(BlendrigError, match=r"decay in \(0, 1\]; got batch=52, lr=0.01, decay=1.5"):
        Autoencoder(decay=1.5, batch=52)
    with pytest.raises(BlendrigError, match=r"validation must be a fraction in \[0, 0.5\); got 0.6"):
        Autoencoder(validation=0.6)
    with pytest.raises(BlendrigError, match="threads must be a positive integer or None; got 0"):
        Autoencoder(threads=0)
    with pytest.raises(BlendrigError, match="hidden must be a positive integer; got 0"):
        Autoencoder(hidden=0)
    with pytest.raises(BlendrigError, match="fit the autoencoder first"):
        Autoencoder().frame_mse(np.zeros((2, 3, 3)), np.zeros((2, 1)))


def test_without_torch_fit_names_the_extra(make_rig, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    tpl, neutral, deltas, W, F = _person(make_rig)
    with pytest.raises(MissingDependencyError, match=r"needs the package 'torch'.*blendrig\[learn\]"):
        Autoencoder(epochs=1).fit(F, W, template=tpl)


def test_training_stops_once_the_loss_stops_falling(make_rig, torch):
    # without validation frames the epoch loss decides: training stops `patience` epochs after
    # the last epoch that beat the best before it by `tol`
    tpl, neutral, deltas, W, F = _person(make_rig)
    ae = Autoencoder(epochs=400, batch=32, hidden=32, seed=0, tol=1e-2, patience=3,
                     validation=0).fit(F, W, template=tpl, train=TRAIN)
    assert ae.converged_ and ae.epochs_ == len(ae.loss_) < 400 and ae.val_rmse_ == []
    best = ae.best_epoch_
    assert ae.epochs_ == best + 3
    assert min(ae.loss_[best:]) > (1 - 1e-2) * ae.loss_[best - 1]
    with pytest.raises(BlendrigError, match="tol must be a number >= 0 and patience a positive integer"):
        Autoencoder(patience=0)


def test_early_stopping_keeps_the_decoder_of_the_best_validation_epoch(make_rig, torch):
    # the validation frames (two contiguous blocks of the training frames, never trained on)
    # decide: the rig kept is the best epoch's, whose error on them is the recorded one
    from blendrig.personalize.autoencoder import validation_rows

    tpl, neutral, deltas, W, F = _person(make_rig)
    F = F + np.random.default_rng(1).normal(scale=0.01, size=F.shape).astype(np.float32)
    ae = Autoencoder(epochs=300, batch=32, hidden=32, seed=0, tol=1e-3, patience=4).fit(
        F, W, template=tpl, train=TRAIN)
    assert ae.converged_ and ae.epochs_ == ae.best_epoch_ + 4 < 300
    assert len(ae.val_rmse_) == ae.epochs_
    val = TRAIN[validation_rows(TRAIN, 0.1)]
    assert len(val) == 24 and len(np.unique(np.diff(val))) == 2  # two runs of consecutive frames
    rmse = float(np.sqrt(ae.frame_mse(F, W)[val].mean()))
    assert rmse == pytest.approx(ae.val_rmse_[ae.best_epoch_ - 1], rel=1e-3)
    assert ae.val_rmse_[ae.best_epoch_ - 1] <= min(ae.val_rmse_) / (1 - 1e-3)


def test_faces_in_metres_or_centimetres_train_alike(make_rig, torch):
    # the frames are made unit-free before training: the same session in units 100x larger
    # gives the same rig, 100x larger (the paper's raw loss would weigh the faces 1e4x more)
    tpl, neutral, deltas, W, F = _person(make_rig)
    big = tpl.replace(neutral=tpl.neutral * 100, deltas=tpl.deltas * 100)
    opts = dict(epochs=8, batch=32, hidden=16, seed=0, tol=0)
    a = Autoencoder(**opts).fit(F, W, template=tpl, train=TRAIN)
    b = Autoencoder(**opts).fit(F * np.float32(100), W, template=big, train=TRAIN)
    assert b.scale_ == pytest.approx(100 * a.scale_, rel=1e-5)
    np.testing.assert_allclose(b.loss_, a.loss_, rtol=2e-3)
    np.testing.assert_allclose(b.deltas_, 100 * a.deltas_, atol=2e-3 * np.abs(100 * a.deltas_).max())
