"""The viewer's "least change / learned from TAKE" choice in a real browser (headless Chromium):
the control shows only with a prior, and a drag with "learned" is the library's MAP under it."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.data import sample_performance, sample_rig
from blendrig.solve import Manipulator, WeightPrior
from blendrig.solve.manipulate import default_l2

from .conftest import drag_lower_lip

pytestmark = pytest.mark.slow

VIEWPORT = {"width": 720, "height": 440}


def test_learned_prior_drag_in_the_page(browser):
    from blendrig.viewer import Session, serve_in_thread

    rig = sample_rig()
    take = blendrig.map_to_rig(sample_performance(), rig)
    session = Session(rig, "sample")
    session.prior = WeightPrior.from_weights(take.weights, rig.names, source="learned from take.csv")
    server = serve_in_thread(session.prepare())
    page = browser.new_page(viewport=VIEWPORT, bypass_csp=True)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(server.url)
        page.wait_for_function("() => window.blendrig && window.blendrig.state.readyMs > 0", timeout=90_000)
        assert page.locator("#prior").is_visible()
        assert page.locator("#prior option").nth(1).text_content() == "learned from take.csv"
        page.locator("#prior").select_option("learned")
        drag = drag_lower_lip(page, rig)
        m = Manipulator(rig, l2=drag["l2_scale"] * default_l2(rig), prior=session.prior, weights=drag["w0"])
        m.pin(drag["vertex_ids"])
        want = m.drag(np.array(drag["positions"]))
        np.testing.assert_allclose(drag["weights"], want, atol=1e-6)
        least = Manipulator(rig, l2=drag["l2_scale"] * default_l2(rig), weights=drag["w0"]).pin(drag["vertex_ids"])
        assert np.abs(least.drag(np.array(drag["positions"])) - want).max() > 1e-3  # not least change
        assert not errors
    finally:
        page.close()
        server.close()
