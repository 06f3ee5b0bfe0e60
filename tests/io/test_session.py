"""A capture session read once (blendrig.io.session.load_session): each file opened one time, a
capture of another mesh refused before its frames are read in full."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.errors import BlendrigError, ShapeError
from blendrig.evaluate import evaluate
from blendrig.io.sequence import Sequence, save_sequence
from blendrig.io.session import load_session


def _session(make_rig, path, T=12):
    rig = make_rig(K=3, seed=7)
    W = np.random.default_rng(1).uniform(size=(T, rig.K))
    save_sequence(Sequence(evaluate(rig, W), times=np.arange(T) / 30, weights=W, names=rig.names), path)
    return rig, W


def test_an_npz_session_is_opened_once(make_rig, tmp_path, monkeypatch):
    import blendrig.io.npz as npz

    rig, W = _session(make_rig, tmp_path / "s.npz")
    calls = []
    real = npz.load_npz
    monkeypatch.setattr(npz, "load_npz", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    s = load_session(tmp_path / "s.npz", vertices=rig.V)
    assert len(calls) == 1
    np.testing.assert_allclose(s.weights, W)
    assert s.names == rig.names and s.frames.shape == (12, rig.V, 3) and len(s.times) == 12


def test_another_mesh_and_missing_weights_are_refused(make_rig, tmp_path):
    rig, W = _session(make_rig, tmp_path / "s.npz")
    with pytest.raises(ShapeError, match=r"s.npz: the capture's frames have \d+ vertices but the template has 5"):
        load_session(tmp_path / "s.npz", vertices=5)
    save_sequence(Sequence(evaluate(rig, W)), tmp_path / "bare.npz")
    with pytest.raises(BlendrigError, match="bare.npz has no weights; give the coefficients"):
        load_session(tmp_path / "bare.npz")


def test_weights_from_their_own_file(make_rig, tmp_path):
    import blendrig
    from blendrig.animation import Animation

    rig, W = _session(make_rig, tmp_path / "s.npz")
    blendrig.save_weights(Animation(np.arange(12) / 30, W[:, :2], rig.names[:2]), tmp_path / "w.csv")
    s = load_session(tmp_path / "s.npz", weights=tmp_path / "w.csv")
    assert s.names == rig.names[:2] and s.weights.shape == (12, 2)
    blendrig.save_weights(Animation(np.arange(5) / 30, W[:5, :2], rig.names[:2]), tmp_path / "short.csv")
    with pytest.raises(BlendrigError, match="the capture has 12 frames but the weights have 5 rows"):
        load_session(tmp_path / "s.npz", weights=tmp_path / "short.csv")
