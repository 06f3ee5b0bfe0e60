"""A rig with pose-space (RBF) correctives and a combination with in-betweens (paper 001 §6.3,
§3.3) in a real browser (headless Chromium, the harness of test_browser.py): sliders pose it as
blendrig.evaluate does, on the page's CPU sum and on three's morph-target path."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig

from .test_browser import _open, _slider

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("query", ["", "?pose=gpu"])
def test_sliders_pose_correctives_as_evaluate(browser, make_rig, query):
    from blendrig.viewer import Session

    rng = np.random.default_rng(8)
    rig = make_rig(nx=6, ny=5, K=4, seed=6, units="cm")
    rig = rig.with_combination(("t1", "t3"), rng.normal(scale=0.1, size=(rig.V, 3)))
    rig = rig.with_combination_inbetween(("t1", "t3"), 0.3, rng.normal(scale=0.1, size=(rig.V, 3)))
    rig = rig.with_corrective("fix", {"t0": 1.0, "t2": 0.5}, rng.normal(scale=0.1, size=(rig.V, 3)),
                              kernel="thin_plate", width=0.8)
    for small in _open(browser, Session(rig, "small"), query=query):
        page = small["page"]
        assert page.evaluate("blendrig.posedOn()") == ("gpu" if query else "cpu")
        for k, v in ((0, 1.0), (2, 0.5), (1, 0.7), (3, 0.6)):  # on the key, then across the knot
            _slider(page, k, v)
            w = np.array(page.evaluate("blendrig.weights()"))
            got = np.array(page.evaluate("blendrig.positions(0)"), np.float32).reshape(-1, 3)
            want = blendrig.evaluate(rig, w, dtype=np.float32)
            np.testing.assert_allclose(got, want, atol=2e-5)
        plain = blendrig.evaluate(rig.replace(correctives=(), combinations=()), w)
        assert float(np.abs(want - plain).max()) > 0.05  # the extra terms show
        assert not small["errors"]
