"""The viewer in a real browser (headless Chromium through Playwright): the page loads the
sample rig, sliders pose it exactly as blendrig.evaluate does (in-betweens and combinations
included), a pin-and-drag gives Manipulator's weights, playback advances beside a captured
sequence, compare shows two meshes with a heat map, a reload leaves the server serving.

Two pages for the module (every page load compiles the shaders in software, seconds here).
"""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.data import sample_performance, sample_rig
from blendrig.solve.manipulate import Manipulator, default_l2

pytestmark = pytest.mark.slow

VIEWPORT = {"width": 720, "height": 440}  # small: the test machine draws in software


def sample_nonlinear():
    """The sample rig with an in-between on jawOpen and a combination shape on jawOpen and
    mouthSmile_L (shapes made from its own targets, so the face stays a face)."""
    rig = sample_rig()
    d = rig.deltas
    jaw, smile, stretch = rig.index("jawOpen"), rig.index("mouthSmile_L"), rig.index("mouthStretch_L")
    return rig.with_inbetween("jawOpen", 0.4, 0.15 * d[jaw]).with_combination(
        ["jawOpen", "mouthSmile_L"], 0.5 * d[stretch] - 0.3 * d[smile])


@pytest.fixture(scope="module")
def viewer(browser):
    from blendrig.viewer import Session, serve_in_thread

    rig = sample_nonlinear()
    other = sample_rig().replace(deltas=sample_rig().deltas * 0.8)
    session = Session(rig, "sample", compare=[
        ("template", other), ("broken.glb", blendrig.FormatError("broken.glb", "not a glTF file"))])
    yield from _open(browser, session, rig=rig, other=other)


def _open(browser, session, **extra):
    from blendrig.viewer import serve_in_thread

    server = serve_in_thread(session.prepare())
    page = browser.new_page(viewport=VIEWPORT, bypass_csp=True)  # evaluate() needs eval
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url)
    page.wait_for_function("() => window.blendrig && window.blendrig.state.loadMs > 0", timeout=90_000)
    yield {"page": page, "session": session, "server": server, "errors": errors, **extra}
    page.close()
    server.close()


@pytest.fixture(scope="module")
def player(browser):
    """The sample rig playing the sample performance beside a captured sequence of it."""
    from blendrig.io.sequence import Sequence
    from blendrig.viewer import Session

    rig = sample_rig()
    curves = blendrig.map_to_rig(sample_performance(), rig)
    frames = blendrig.evaluate(rig.replace(deltas=rig.deltas * 1.2), curves.weights[:40], dtype=np.float32)
    session = Session(rig, "sample", animation=curves, sequences=[("capture", Sequence(frames, curves.times[:40]))])
    yield from _open(browser, session, rig=rig, frames=frames)


def _slider(page, k, value):
    page.locator(f'#sliders input[type=range][data-k="{k}"]').evaluate(
        "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", value)


def test_sliders_pose_as_evaluate(viewer):
    page, rig = viewer["page"], viewer["rig"]
    assert page.evaluate("blendrig.meshes()") == 2
    assert "broken.glb: broken.glb: not a glTF file" in page.locator("#banner").inner_text()
    _slider(page, rig.index("jawOpen"), 0.3)  # below the in-between's knot
    _slider(page, rig.index("mouthSmile_L"), 0.7)
    box = page.locator(f'#sliders input[type=number][data-k="{rig.index("browInnerUp_L")}"]')
    box.fill("1.25")  # numeric entry, past the slider's end
    box.press("Enter")
    w = np.array(page.evaluate("blendrig.weights()"))
    assert w[rig.index("browInnerUp_L")] == 1.25 and w[rig.index("jawOpen")] == pytest.approx(0.3)
    got = np.array(page.evaluate("blendrig.positions(0)"), np.float32).reshape(-1, 3)
    want = blendrig.evaluate(rig, w, dtype=np.float32)
    moved = float(np.abs(want - rig.neutral).max())
    assert moved > 0.5, moved  # the pose moves the face by most of a centimetre
    np.testing.assert_allclose(got, want, atol=2e-5)
    # the compare rig follows the same sliders by name
    got2 = np.array(page.evaluate("blendrig.positions(1)"), np.float32).reshape(-1, 3)
    np.testing.assert_allclose(got2, blendrig.evaluate(viewer["other"], w[:57]), atol=2e-5)
    assert not viewer["errors"]


def test_pin_and_drag_is_manipulator(viewer):
    page, rig, session = viewer["page"], viewer["rig"], viewer["session"]
    page.locator("#reset").click()
    # the front-most vertex among those jawOpen moves most: the lower lip
    moving = np.argsort(-np.linalg.norm(rig.deltas[rig.index("jawOpen")], axis=1))[:200]
    v = int(moving[np.argmax(rig.neutral[moving, 2])])
    page.locator("#pin-mode").check()
    at = page.evaluate(f"blendrig.project({v})")
    page.mouse.move(at["x"], at["y"])
    page.mouse.down()
    for dy in (5, 10, 15, 20, 25):
        page.mouse.move(at["x"], at["y"] + dy)
    page.wait_for_function("() => blendrig.state.lastDrag && !blendrig.state.drag.busy && !blendrig.state.drag.next")
    page.mouse.up()
    drag = page.evaluate("blendrig.state.lastDrag")
    lin = session.linear_rig()
    m = Manipulator(lin, l2=drag["l2_scale"] * default_l2(lin), weights=drag["w0"]).pin(drag["vertex_ids"])
    want = m.drag(drag["positions"])
    np.testing.assert_allclose(drag["weights"], want, atol=1e-9)
    np.testing.assert_allclose(page.evaluate("blendrig.weights()"), want, atol=1e-9)
    assert want[rig.index("jawOpen")] > 0.05  # pulling the lip down opens the jaw
    page.locator("#undo").click()
    assert np.allclose(page.evaluate("blendrig.weights()"), drag["w0"])
    page.locator("#pin-mode").uncheck()


def test_playback_advances_with_the_capture(player):
    page = player["page"]
    assert page.evaluate("blendrig.meshes()") == 2
    page.locator("#play").click()
    page.wait_for_function("() => blendrig.frame() >= 2", timeout=30_000)
    page.locator("#play").click()
    frame = page.evaluate("blendrig.frame()")
    curves = player["session"].animation.weights
    np.testing.assert_allclose(page.evaluate("blendrig.weights()"), curves[frame], atol=1e-6)
    assert page.locator("#time").inner_text().endswith(f"frame {frame + 1}/300")
    page.wait_for_function(f"() => blendrig.shownFrame() === {frame}", timeout=30_000)
    got = np.array(page.evaluate("blendrig.positions(1)"), np.float32).reshape(-1, 3)
    np.testing.assert_allclose(got, player["frames"][min(frame, 39)], atol=1e-6)
    assert not player["errors"]


def test_heat_map_and_screenshot(viewer, tmp_path):
    from PIL import Image

    page = viewer["page"]
    _slider(page, viewer["rig"].index("jawOpen"), 0.9)
    page.locator("#search").fill("jaw")  # searchable by name: the four jaw sliders stay
    assert page.locator("#sliders .slider:visible").count() == 4
    page.locator("#search").fill("")
    page.locator("#heat").check()
    page.wait_for_selector("#colorbar:not([hidden])", timeout=30_000)
    assert page.locator("#cb-max").inner_text().endswith("cm")
    shot = tmp_path / "viewer.png"
    page.locator("#canvas").screenshot(path=str(shot))
    img = np.asarray(Image.open(shot).convert("RGB"), float)
    # two faces on the background: many colours, the heat map's reds among them
    assert img.std() > 20 and len(np.unique(img.reshape(-1, 3), axis=0)) > 500
    assert ((img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] < 90)).sum() > 50


def test_reload(viewer):
    """A reload is a new page on the same server (a closed socket mid-drag: test_server.py)."""
    page, k = viewer["page"], viewer["rig"].index("jawOpen")
    page.reload()
    page.wait_for_function("() => window.blendrig && window.blendrig.state.loadMs > 0 && blendrig.connected()",
                           timeout=90_000)
    _slider(page, k, 0.5)
    assert page.evaluate("blendrig.weights()")[k] == 0.5
    assert page.evaluate("blendrig.meshes()") == 2
