"""The viewer's dragging prior: ``pin`` with ``prior: "learned"`` (``blendrig view --prior TAKE``)."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.errors import BlendrigError
from blendrig.solve import Manipulator, WeightPrior
from blendrig.viewer.protocol import Client, handle
from blendrig.viewer.session import Session


def test_learned_drag_is_the_prior_manipulator(make_rig):
    rig = make_rig(nx=6, ny=5, K=4)
    W = np.random.default_rng(0).uniform(0, 0.6, (40, 4)) @ np.triu(np.ones((4, 4))) / 3
    session = Session(rig)
    session.prior = WeightPrior.from_weights(W, rig.names, source="learned from take.csv")
    assert session.describe()["prior"] == "learned from take.csv"
    client = Client(session)
    y = rig.neutral[[3, 17]] + 0.05
    for mode, prior in (("learned", session.prior), ("least", None)):
        handle(client, {"type": "pin", "seq": 1, "weights": [0.0] * 4, "vertex_ids": [3, 17], "prior": mode})
        [ans] = handle(client, {"type": "drag", "seq": 2, "positions": y.tolist()})
        m = Manipulator(rig, prior=prior, weights=np.zeros(4))
        m.pin([3, 17])
        np.testing.assert_allclose(ans["weights"], m.drag(y), atol=1e-10)
    with pytest.raises(BlendrigError, match="prior must be one of least, learned"):
        handle(client, {"type": "pin", "weights": [0.0] * 4, "vertex_ids": [1], "prior": "pca"})


def test_learned_without_a_take_is_refused(make_rig):
    client = Client(Session(make_rig(nx=6, ny=5, K=4)))
    assert client.session.describe()["prior"] is None
    with pytest.raises(BlendrigError, match="--prior TAKE"):
        handle(client, {"type": "pin", "weights": [0.0] * 4, "vertex_ids": [1], "prior": "learned"})


def test_view_prior_option_builds_the_session(tmp_path, make_rig):
    from blendrig.cli import build_parser
    from blendrig.cli.view import _session

    rig = make_rig(nx=6, ny=5, K=4)
    blendrig.save(rig, tmp_path / "face.npz")
    W = np.random.default_rng(1).uniform(0, 1, (20, 4))
    blendrig.save_weights(blendrig.Animation(np.arange(20) / 30, W, rig.names), tmp_path / "take.csv")
    args = build_parser("view").parse_args(["view", str(tmp_path / "face.npz"), "--prior", str(tmp_path / "take.csv"),
                                            "--no-open"])
    s = _session(args)
    np.testing.assert_allclose(s.prior.mean, W.mean(axis=0), atol=1e-6)
    assert s.describe()["prior"] == "learned from take.csv"
