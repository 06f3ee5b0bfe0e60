"""The page's rig math (static/rigmath.js, run in Node) on rigs with pose-space (RBF)
correctives and combinations with in-betweens (paper 001 §6.3, §3.3): the same derived weights
and the same face as blendrig.evaluate."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.evaluate import expand_weights
from blendrig.viewer.session import Session

from .test_session import _arrays, _deltas, _rigmath


@pytest.fixture(params=["gaussian", "thin_plate", "inverse_multiquadric", "multiquadric", "cubic"])
def rich(request, make_rig):
    rng = np.random.default_rng(11)
    rig = make_rig(K=5, seed=4)
    rig = rig.with_inbetween("t4", 0.4, rng.normal(scale=0.05, size=(rig.V, 3)))
    rig = rig.with_combination(("t1", "t3"), rng.normal(scale=0.05, size=(rig.V, 3)))
    rig = rig.with_combination_inbetween(("t1", "t3"), 0.3, rng.normal(scale=0.05, size=(rig.V, 3)))
    rig = rig.with_combination(("t0", "t4"), rng.normal(scale=0.05, size=(rig.V, 3)), method="min")
    rig = rig.with_combination_inbetween(("t0", "t4"), 0.6, rng.normal(scale=0.05, size=(rig.V, 3)))
    rig = rig.with_corrective("fix", {"t0": 1.0, "t2": 0.5}, rng.normal(scale=0.05, size=(rig.V, 3)),
                              kernel=request.param, width=0.8)
    rig = rig.with_corrective("fix", {"t0": 0.3, "t2": 1.0}, rng.normal(scale=0.05, size=(rig.V, 3)))
    return rig.with_muted("t3") if request.param == "cubic" else rig


def test_rigmath_js_expands_correctives_as_the_library(rich, require, tmp_path):
    desc = Session(rich).describe()["rigs"][0]
    assert not desc["linear"] and desc["correctives"] and desc["combination_inbetweens"]
    W = np.random.default_rng(2).uniform(-0.3, 1.3, (30, rich.K))
    W[0] = [1.0, 0.0, 0.5, 0.0, 0.0]  # a keyed pose
    W[1] = [0.0, 0.5, 0.0, 0.6, 0.0]  # the product combination on its in-between knot
    got = _rigmath(require, tmp_path, "expandWeights(rig, w)", desc, W)
    np.testing.assert_allclose(got, expand_weights(rich, W), atol=1e-12)


def test_page_sum_is_evaluate_with_correctives(rich):
    s = Session(rich)
    a = _arrays(s)
    desc = s.describe()["rigs"][0]
    D = _deltas(a, len(desc["terms"]), rich.V)
    for w in np.random.default_rng(3).uniform(0, 1, (4, rich.K)):
        f = a["neutral"] + expand_weights(rich, w).astype(np.float32) @ D
        np.testing.assert_allclose(f.reshape(-1, 3), blendrig.evaluate(rich, w), atol=1e-5)


def test_viewer_drags_through_correctives(make_rig):
    """The viewer's drag sessions (NonlinearPins; DrivenPins with a driver too) pose a rig with
    correctives: every vertex pinned at a planted face, the drag lands on its weights."""
    from blendrig.viewer.pins import DrivenPins, NonlinearPins

    rng = np.random.default_rng(12)
    rig = make_rig(K=4, seed=7)
    rig = rig.with_corrective("fix", {"t0": 1.0, "t2": 0.5}, rng.normal(scale=0.05, size=(rig.V, 3)))
    truth = np.array([0.8, 0.3, 0.6, 0.2])
    for session, want in ((NonlinearPins(rig, l2=1e-10), truth),
                          (DrivenPins(rig.with_driver("t3", {"linear": [["t1", 0.5]]}), l2=1e-10), None)):
        r = session.rig
        w = r.drive(truth) if want is None else want
        face = blendrig.evaluate(r, w)
        session.set_weights(np.full(r.K, 0.5))
        session.pin(np.arange(r.V))
        got = session.drag(face)
        np.testing.assert_allclose(got, w, atol=1e-5)
