"""The viewer in a real browser (headless Chromium through Playwright): the page loads the
sample rig, sliders pose it exactly as blendrig.evaluate does (in-betweens and combinations
included) and a partial redraw draws the pixels a whole frame does, a pin-and-drag gives the
library's solve (the nonlinear fit on a rig with in-betweens), playback advances beside a
captured sequence, compare shows two meshes with a heat map, a reload leaves the server
serving; on a small rig, three's morph-target path (forced: SwiftShader gets the CPU sum) poses
as evaluate, a driven slider follows rig.drive, and a live capture stream plays through the
timeline (a tab opened mid-take gets the take so far); facecap.glb's eyes and teeth (meshes
without targets) are drawn in their sockets and hidden by their toggle.

Three pages for the module (every page load compiles the shaders in software, seconds here).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import blendrig
from blendrig.data import sample_performance, sample_rig
from blendrig.solve import SolveWarning
from blendrig.solve.manipulate import default_l2

from .conftest import drag_lower_lip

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
    from blendrig.viewer import Session

    rig = sample_nonlinear()
    other = sample_rig().replace(deltas=sample_rig().deltas * 0.8)
    session = Session(rig, "sample", compare=[
        ("template", other), ("broken.glb", blendrig.FormatError("broken.glb", "not a glTF file"))])
    yield from _open(browser, session, rig=rig, other=other)


def _open(browser, session, query="", **extra):
    from blendrig.viewer import serve_in_thread

    server = serve_in_thread(session.prepare())
    page = browser.new_page(viewport=VIEWPORT, bypass_csp=True)  # evaluate() needs eval
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + query)
    page.wait_for_function("() => window.blendrig && window.blendrig.state.readyMs > 0", timeout=90_000)
    try:
        yield {"page": page, "session": session, "server": server, "errors": errors, **extra}
    finally:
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
    assert page.evaluate("blendrig.posedOn()") == "cpu"  # SwiftShader: the page's CPU sum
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
    # a slider redraws only the part of the picture it changes: the same pixels as a whole frame
    page.evaluate("blendrig.stage.tolerance = 0")
    _slider(page, rig.index("eyeBlink_L"), 0.5)
    assert page.evaluate("blendrig.redrawDiff()") == {"partial": True, "diff": 0}
    assert not viewer["errors"]


def test_pin_and_drag_solves_through_inbetweens(viewer):
    """The sample rig here has an in-between and a combination: a drag is the library's
    nonlinear fit (solve_weights on the pinned vertices, l2 toward the pose it started from)."""
    page, rig, session = viewer["page"], viewer["rig"], viewer["session"]
    page.locator("#reset").click()
    drag = drag_lower_lip(page, rig, (5, 10, 15, 20, 25))
    l2 = drag["l2_scale"] * default_l2(session.linear_rig())
    with warnings.catch_warnings():  # a few pins: l2 regularizes (a rank note, if any, is no news)
        warnings.simplefilter("ignore", SolveWarning)
        want = blendrig.solve_weights(rig, np.array(drag["positions"]), vertex_ids=drag["vertex_ids"], l2=l2,
                                      l2_target=drag["w0"]).weights
    np.testing.assert_allclose(drag["weights"], want, atol=1e-6)
    np.testing.assert_allclose(page.evaluate("blendrig.weights()"), want, atol=1e-6)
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
    page.wait_for_function("() => window.blendrig && window.blendrig.state.readyMs > 0 && blendrig.connected()",
                           timeout=90_000)
    _slider(page, k, 0.5)
    assert page.evaluate("blendrig.weights()")[k] == 0.5
    assert page.evaluate("blendrig.meshes()") == 2


def test_gpu_morph_path_and_live_stream(browser, planted):
    """A small planted rig (in-between, combinations, a driver) posed with three's morph
    targets (?pose=gpu, forced: SwiftShader gets the CPU sum by default), then following a live
    capture stream through the timeline."""
    from blendrig.capture.stream import LiveStream
    from blendrig.viewer import Session

    rig = planted.with_driver("t3", {"bias": 0.1, "linear": [["t1", 0.5]], "pairs": [["t0", "t2", 0.25]]})
    with LiveStream(["t2", "t1", "unknown"], port=0) as stream:
        for small in _open(browser, Session(rig, "small", live=stream.url), query="?pose=gpu"):
            page = small["page"]
            assert page.evaluate("blendrig.posedOn()") == "gpu"
            for k, v in ((0, 0.3), (1, 0.8), (2, 0.6), (0, 0.9)):  # across the in-between's knot
                _slider(page, k, v)
            w = np.array(page.evaluate("blendrig.weights()"))
            assert w[3] == pytest.approx(rig.drive(w)[3]) and w[3] != 0  # the driven slider followed
            got = np.array(page.evaluate("blendrig.positions(0)"), np.float32).reshape(-1, 3)
            want = blendrig.evaluate(rig, w, dtype=np.float32)
            assert float(np.abs(want - rig.neutral).max()) > 0.1
            np.testing.assert_allclose(got, want, atol=2e-5)

            page.wait_for_function("() => blendrig.state.live === 'playing'", timeout=20_000)
            for i in range(4):
                stream.publish(i, i / 30, [0.2 * i, 0.7, 0.5])
            page.wait_for_function("() => blendrig.state.liveFrames >= 4 && blendrig.frame() === 3", timeout=20_000)
            w = np.array(page.evaluate("blendrig.weights()"))
            # mapped by name ("unknown" drives nothing; the timeline keeps float32), t3 driven
            assert w[2] == pytest.approx(0.6, abs=1e-6) and w[1] == pytest.approx(0.7, abs=1e-6)
            assert w[0] == 0 and w[4] == 0
            assert w[3] == pytest.approx(rig.drive(w)[3])
            assert page.locator("#time").inner_text().endswith("frame 4/4")
            got = np.array(page.evaluate("blendrig.positions(0)"), np.float32).reshape(-1, 3)
            np.testing.assert_allclose(got, blendrig.evaluate(rig, w, dtype=np.float32), atol=2e-5)

            # a second tab opened mid-take starts with the take so far (the server's backlog),
            # and both follow the next frame
            tab = browser.new_page(viewport=VIEWPORT, bypass_csp=True)
            try:
                tab.goto(small["server"].url)
                tab.wait_for_function("() => window.blendrig && blendrig.state.readyMs > 0 && "
                                      "blendrig.state.liveFrames >= 4 && blendrig.frame() === 3", timeout=90_000)
                assert tab.locator("#time").inner_text().endswith("frame 4/4")
                stream.publish(4, 4 / 30, [0.9, 0.1, 0.5])
                for p in (page, tab):
                    p.wait_for_function("() => blendrig.state.liveFrames === 5 && blendrig.frame() === 4",
                                        timeout=20_000)
                    assert p.locator("#time").inner_text().endswith("frame 5/5")
                    assert p.evaluate("blendrig.weights()")[1] == pytest.approx(0.1, abs=1e-6)
                tab.locator("#scrub").evaluate("(el) => { el.value = 1; el.dispatchEvent(new Event('input')); }")
                w1 = np.array(tab.evaluate("blendrig.weights()"))  # frame 1, from the backlog
                assert w1[2] == pytest.approx(0.2, abs=1e-6) and w1[1] == pytest.approx(0.7, abs=1e-6)
            finally:
                tab.close()
            assert not small["errors"]


def test_a_glbs_eyes_and_teeth_are_drawn_and_hidden(browser, facecap_glb, tmp_path):
    """facecap's eyes and teeth (meshes without targets) are drawn where the file places them,
    in the sockets of its head; the "other meshes" toggle hides them; a slider's partial
    redraw draws them as a whole frame does."""
    from PIL import Image

    from blendrig.viewer import Session

    with pytest.warns(UserWarning, match="KHR_texture_basisu"):
        rig = blendrig.load(facecap_glb)
    for small in _open(browser, Session(rig, "facecap", path=facecap_glb)):
        page, session = small["page"], small["session"]
        assert page.evaluate("blendrig.props()") == [
            {"name": n, "V": v, "visible": True} for n, v in (("eyeLeft", 530), ("eyeRight", 530), ("teeth", 614))]
        assert page.locator("#props-controls").is_visible()
        props = session.main.props
        centres = [page.evaluate("(p) => blendrig.projectPoint(p)", p.mean(axis=0).tolist()) for p in props.positions[:2]]
        box = page.locator("#canvas").bounding_box()

        def shot(name):
            path = tmp_path / name
            page.locator("#canvas").screenshot(path=str(path))
            return np.asarray(Image.open(path).convert("RGB"), float)

        def at(img, c):  # the pixel under client point c
            return img[int(c["y"] - box["y"]), int(c["x"] - box["x"])]

        on = shot("facecap.png")
        page.locator("#props").uncheck()
        assert all(not p["visible"] for p in page.evaluate("blendrig.props()"))
        off = shot("facecap_hidden.png")
        changed = np.abs(on - off).sum(axis=2) > 30
        assert changed.sum() > 300, changed.sum()  # the eyes (and the teeth behind the lips) went
        for c in centres:  # under each eye's centre: its eyeball, then the empty socket
            assert np.abs(at(on, c) - at(off, c)).sum() > 30, (at(on, c), at(off, c))
        # the changed pixels lie within the eyes' and teeth's place on screen, not elsewhere
        ys, xs = np.nonzero(changed)
        pts = np.vstack(props.positions)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        corners = [page.evaluate("(p) => blendrig.projectPoint(p)", [float(x), float(y), float(z)])
                   for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        cx = [c["x"] - box["x"] for c in corners]
        cy = [c["y"] - box["y"] for c in corners]
        assert min(cx) - 2 <= xs.min() and xs.max() <= max(cx) + 2
        assert min(cy) - 2 <= ys.min() and ys.max() <= max(cy) + 2
        pick = "([x, y]) => blendrig.stage.pick(0, x, y)"
        # hidden, a click on an eye goes through the socket and pins the head behind it ...
        assert all(page.evaluate(pick, [c["x"], c["y"]]) is not None for c in centres)
        page.locator("#props").check()
        assert np.abs(shot("facecap_again.png") - on).max() == 0
        # ... shown, the eyeball is in front: no pin there
        assert all(page.evaluate(pick, [c["x"], c["y"]]) is None for c in centres)
        # a slider's partial redraw over the eyes: the pixels of a whole frame, the eyes included
        page.evaluate("blendrig.stage.tolerance = 0")
        _slider(page, rig.index("eyeBlink_L"), 0.6)
        assert page.evaluate("blendrig.redrawDiff()") == {"partial": True, "diff": 0}
        assert not small["errors"]


def test_facecaps_take_turns_its_head_and_eyes_in_the_page(browser, facecap_glb):
    """facecap played with its own take: at each frame the head and the eyes and teeth have the
    matrices the server computed from the file's node channels (test_motion checks those against
    the posed scene); a pin on the turned head sits on its vertex and a drag moves it in the
    rig's own frame; a slider's partial redraw after a turn draws what a whole frame does."""
    from blendrig.viewer import Session

    with pytest.warns(UserWarning):
        rig = blendrig.load(facecap_glb)
        curves = blendrig.map_to_rig(blendrig.io.load_weights(facecap_glb), rig)
    other = rig.replace(deltas=rig.deltas * 0.8)
    for small in _open(browser, Session(rig, "facecap", path=facecap_glb, animation=curves,
                                        compare=[("other", other, facecap_glb)])):
        page, motion = small["page"], small["session"].main.motion
        assert [o.get("name", "rig") for o in motion.objects] == ["rig", "eyeLeft", "eyeRight", "teeth"]
        for t in (200, 0, 120):
            page.locator("#scrub").evaluate("(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", t)
            assert page.evaluate("blendrig.frame()") == t
            want = motion.matrices[t].transpose(0, 2, 1).reshape(4, 16)  # column by column
            for i in (0, 1):  # the compared face (its file's nodes) turns with it
                got = page.evaluate(f"blendrig.matrices({i})")
                np.testing.assert_allclose(got["rig"], want[0], atol=1e-6)
                np.testing.assert_allclose(got["props"], want[1:], atol=1e-6)
            np.testing.assert_allclose(page.evaluate("blendrig.matrices(0)")["world"], want[0], atol=1e-6)
        assert np.abs(want[0] - np.eye(4).ravel()).max() > 0.05  # frame 120 has the head moved
        # the vertex under the pointer on the moved head is picked, and a point on the view plane
        # through it comes back in the rig's frame
        v = int(np.argmax(rig.neutral[:, 2]))  # the tip of the nose
        s = page.evaluate(f"blendrig.project({v})")
        hit = page.evaluate("([x, y]) => blendrig.stage.pick(0, x, y)", [s["x"], s["y"]])
        posed = np.array(page.evaluate("blendrig.positions(0)")).reshape(-1, 3)
        assert np.linalg.norm(np.array([hit["point"][k] for k in "xyz"]) - posed[v]) < 1e-3 * np.ptp(rig.neutral)
        back = page.evaluate("([x, y, p]) => { const q = blendrig.stage.onViewPlane(x, y, new (blendrig.stage.camera.position.constructor)(...p), 0); return [q.x, q.y, q.z]; }",
                             [s["x"], s["y"], posed[v].tolist()])
        np.testing.assert_allclose(back, posed[v], atol=1e-3 * np.ptp(rig.neutral))
        page.evaluate("blendrig.stage.tolerance = 0")
        _slider(page, rig.index("jawOpen"), 0.5)
        _slider(page, rig.index("eyeBlink_L"), 0.6)
        assert page.evaluate("blendrig.redrawDiff()") == {"partial": True, "diff": 0}
        assert not small["errors"]


def test_a_live_streams_head_angles_turn_facecaps_head(browser, facecap_glb):
    """A live capture's head angles turn facecap's face, eyes and teeth frame by frame as a take
    with those angles turns them (scene_motion: the file's nodes posed); a tab opened mid-take
    gets the angles of the frames so far with its backlog, and scrubbing back turns the head
    back; a frame without angles leaves the head as it was."""
    from blendrig.capture.stream import LiveStream
    from blendrig.viewer import Session
    from blendrig.viewer.motion import scene_motion

    with pytest.warns(UserWarning):
        rig = blendrig.load(facecap_glb)
    angles = np.array([[0.0, 0.0, 0.0], [0.4, -0.2, 0.1], [-0.3, 0.25, -0.15]])
    with LiveStream(["jawOpen", "eyeBlink_L"], port=0) as stream:
        for small in _open(browser, Session(rig, "facecap", path=facecap_glb, live=stream.url)):
            page, session = small["page"], small["session"]
            want, _ = scene_motion(facecap_glb, rig, session.main.props,
                                   {"HeadYaw": angles[:, 0], "HeadPitch": angles[:, 1], "HeadRoll": angles[:, 2]})
            want = want.matrices.transpose(0, 1, 3, 2).reshape(len(angles), -1, 16)
            page.wait_for_function("() => blendrig.state.live === 'playing'", timeout=20_000)
            for i, a in enumerate(angles):
                stream.publish(i, i / 30, [0.2 * i, 0.1], head=a.tolist())
            page.wait_for_function("() => blendrig.state.liveFrames >= 3 && blendrig.frame() === 2", timeout=20_000)
            got = page.evaluate("blendrig.matrices(0)")
            np.testing.assert_allclose(got["rig"], want[2, 0], atol=2e-6)
            np.testing.assert_allclose(got["props"], want[2, 1:], atol=2e-6)
            stream.publish(3, 3 / 30, [0.5, 0.1])  # no angles: the head stays turned
            page.wait_for_function("() => blendrig.frame() === 3", timeout=20_000)
            np.testing.assert_allclose(page.evaluate("blendrig.matrices(0)")["rig"], want[2, 0], atol=2e-6)
            tab = browser.new_page(viewport=VIEWPORT, bypass_csp=True)
            try:
                tab.goto(small["server"].url)
                tab.wait_for_function("() => window.blendrig && blendrig.state.readyMs > 0 && "
                                      "blendrig.state.liveFrames >= 4 && blendrig.frame() === 3", timeout=90_000)
                tab.locator("#scrub").evaluate("(el) => { el.value = 1; el.dispatchEvent(new Event('input')); }")
                got = tab.evaluate("blendrig.matrices(0)")
                np.testing.assert_allclose(got["rig"], want[1, 0], atol=2e-6)
                np.testing.assert_allclose(got["props"], want[1, 1:], atol=2e-6)
            finally:
                tab.close()
            assert not small["errors"]


def test_a_skinned_avatar_off_its_bind_pose_is_drawn_whole_and_turns(browser, tmp_path):
    """Issue 26: an avatar whose skinned meshes sit 6 mm off its skeleton's rest: the page draws
    its hair, body, eyes and teeth (at the bind pose, where its head is), and a take's head and
    eye angles move them with the matrices the server computed (test_motion checks those)."""
    from blendrig import Animation
    from blendrig.io.gltf.container import read_container, write_glb
    from blendrig.testing.avatar import build_avatar
    from blendrig.viewer import Session

    src = build_avatar(tmp_path / "a.glb")
    doc, bufs = read_container(src)
    hips = next(n for n in doc["nodes"] if n.get("name") == "Hips")
    hips["translation"] = [hips["translation"][0] + 0.006] + hips["translation"][1:]
    path = tmp_path / "off.glb"
    write_glb(path, doc, bufs[0])
    rig = blendrig.load(path)
    T = 30
    s = np.linspace(0, 1, T)
    take = Animation(np.arange(T) / 30, np.zeros((T, rig.K)), rig.names,
                     channels={"HeadYaw": 0.4 * s, "LeftEyeYaw": 0.2 * s, "RightEyeYaw": 0.2 * s})
    for small in _open(browser, Session(rig, "off", path=path, animation=take)):
        page, motion = small["page"], small["session"].main.motion
        drawn = page.evaluate("blendrig.props(0)")
        assert [p["name"] for p in drawn] == ["Teeth", "EyeLeft", "EyeRight", "Body", "Hair"]
        names = [o.get("name", "rig") for o in motion.objects]
        t = T - 1
        page.locator("#scrub").evaluate("(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", t)
        assert page.evaluate("blendrig.frame()") == t
        got = page.evaluate("blendrig.matrices(0)")
        want = motion.matrices[t].transpose(0, 2, 1).reshape(len(names), 16)
        np.testing.assert_allclose(got["rig"], want[0], atol=1e-6)
        for k, name in enumerate(names[1:], start=1):
            np.testing.assert_allclose(got["props"][[p["name"] for p in drawn].index(name)], want[k], atol=1e-6)
        assert np.abs(want[0] - np.eye(4).ravel()).max() > 0.1  # the head has turned
        assert not small["errors"]
