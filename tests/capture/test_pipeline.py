"""The capture loop with planted stages (no camera, no model): lost faces hold then ease, every
frame is recorded as it comes, Ctrl-C and a stopped camera keep everything, outputs read back.
"""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.capture.landmarks import FaceObservation
from blendrig.capture.pipeline import Recorder, run_capture
from blendrig.capture.sources import ArraySource, Source, Frame
from blendrig.errors import BlendrigError
from blendrig.testing.planted_capture import StillTracker


class Seen:
    """A landmarker that sees a face in the frames listed, with weight = the frame's mean pixel / 255."""

    layout = "ibug68"

    def __init__(self, faces):
        self.faces = set(faces)
        self.n = 0

    def detect(self, image, box=None):
        i = self.n
        self.n += 1
        if i not in self.faces:
            return None
        return FaceObservation(np.full((68, 2), float(image.mean())), "ibug68", np.zeros(4))


class Driver:
    """Weights = (value, 2 * value) from the points' value."""

    name = "planted"

    def __init__(self, rig):
        self.rig = rig

    def step(self, obs, size=None):
        v = obs.points[0, 0] / 255.0
        return np.array([v, 2 * v])[: self.rig.K], None

    def reset(self):
        pass


@pytest.fixture
def rig(make_rig):
    return make_rig(nx=4, ny=4, K=2, seed=0)


def _frames(values):
    return [np.full((8, 8, 3), v, np.uint8) for v in values]


def test_lost_faces_hold_then_ease_to_neutral(rig):
    # 10 fps: faces in frames 0..4; hold 0.2 s, ease 0.4 s
    src = ArraySource(_frames([100] * 12), fps=10)
    res = run_capture(src, Driver(rig), Seen(range(5)), tracker=StillTracker(), hold=0.2, ease=0.4)
    v = 100 / 255
    W = res.weights[:, 0]
    assert res.frames == 12 and res.faces_found == 5 and res.no_face == 7
    np.testing.assert_allclose(W[:5], v)
    # lost at frame 5 (t=0.5): 0.5, 0.6, 0.7 hold (gone <= 0.2 s); then ease over 0.4 s
    np.testing.assert_allclose(W[5:8], v)
    np.testing.assert_allclose(W[8:], v * np.clip(1 - (np.arange(3, 7) * 0.1 - 0.2) / 0.4, 0, None), atol=1e-12)
    assert res.held == 3 and res.eased == 4 and W[-1] == 0.0
    assert list(res.found) == [True] * 5 + [False] * 7


def test_outputs_read_back_and_partial_files_go(rig, tmp_path):
    src = ArraySource(_frames(np.arange(0, 200, 20)), fps=10)
    rec = Recorder(rig, [tmp_path / "w.csv", tmp_path / "w.glb"], livelink=tmp_path / "ll.csv")
    res = run_capture(src, Driver(rig), Seen(range(10)), tracker=StillTracker(), recorder=rec)
    back = blendrig.load_weights(tmp_path / "w.csv")
    np.testing.assert_allclose(back.weights, res.weights)
    np.testing.assert_allclose(back.weights[:, 0], np.arange(0, 200, 20) / 255)
    glb = blendrig.load_weights(tmp_path / "w.glb")
    np.testing.assert_allclose(glb.sample(res.times), res.weights, atol=1e-5)
    ll = blendrig.load_weights(tmp_path / "ll.csv")
    assert ll.T == 10 and "HeadYaw" in ll.channels
    assert not list(tmp_path.glob("*.partial.csv"))


class Interrupting(Source):
    """Five frames, then Ctrl-C."""

    def __init__(self):
        super().__init__("planted", 10)

    def __iter__(self):
        for i in range(5):
            self.read += 1
            yield Frame(i, i / 10, np.full((8, 8, 3), 50, np.uint8))
        raise KeyboardInterrupt


class Stopping(Interrupting):
    """Five frames, then the camera stops."""

    live = True

    def __iter__(self):
        for i in range(5):
            yield Frame(i, i / 10, np.full((8, 8, 3), 50, np.uint8))
        self.stopped = True


def test_ctrl_c_keeps_every_frame(rig, tmp_path):
    rec = Recorder(rig, [tmp_path / "w.csv"])
    with pytest.raises(KeyboardInterrupt) as info:
        run_capture(Interrupting(), Driver(rig), Seen(range(5)), tracker=StillTracker(), recorder=rec)
    assert info.value.capture.interrupted and info.value.capture.frames == 5
    assert blendrig.load_weights(tmp_path / "w.csv").T == 5


def test_a_camera_that_stops_is_reported_and_kept(rig, tmp_path):
    rec = Recorder(rig, [tmp_path / "w.csv"])
    res = run_capture(Stopping(), Driver(rig), Seen(range(5)), tracker=StillTracker(), recorder=rec, smooth="kalman")
    assert res.stopped and res.frames == 5
    assert blendrig.load_weights(tmp_path / "w.csv").T == 5


def test_a_failure_mid_take_leaves_the_partial_record(rig, tmp_path):
    class Broken(Driver):
        def step(self, obs, size=None):
            if obs.points[0, 0] > 100:
                raise RuntimeError("planted failure")
            return super().step(obs, size)

    rec = Recorder(rig, [tmp_path / "w.csv"])
    with pytest.raises(RuntimeError, match="planted failure"):
        run_capture(ArraySource(_frames([10, 20, 30, 200])), Broken(rig), Seen(range(4)), tracker=StillTracker(),
                    recorder=rec)
    part = tmp_path / "w.csv.partial.csv"
    rows = part.read_text().splitlines()
    assert len(rows) == 4 and rows[0].startswith("time,") and not (tmp_path / "w.csv").exists()


def test_smoothing_follows_a_ramp_and_keeps_limits(rig):
    vals = np.linspace(0, 250, 30)
    res = run_capture(ArraySource(_frames(vals)), Driver(rig), Seen(range(30)), tracker=StillTracker(), smooth="rts")
    # the second weight (2 v) is clipped to the rig's [0, 1] limits
    assert res.weights[:, 1].max() <= 1.0 and res.weights[:, 1].max() > 0.99
    np.testing.assert_allclose(res.weights[:, 0], np.rint(vals) / 255, atol=0.01)


def test_bad_arguments_are_named(rig, tmp_path):
    src = ArraySource(_frames([1]))
    with pytest.raises(BlendrigError, match="smooth must be"):
        run_capture(src, Driver(rig), Seen([0]), tracker=StillTracker(), smooth="yes")
    with pytest.raises(BlendrigError, match="hold and ease"):
        run_capture(src, Driver(rig), Seen([0]), tracker=StillTracker(), hold=-1)
    with pytest.raises(BlendrigError, match="cannot write a capture as '.png'"):
        Recorder(rig, [tmp_path / "w.png"])
    with pytest.raises(BlendrigError, match=r"images\[0\] must be an \(H, W, 3\) uint8"):
        ArraySource([np.zeros((4, 4))])
    with pytest.raises(BlendrigError, match="exactly one of camera, video, images"):
        from blendrig.capture.sources import open_source

        open_source()
    with pytest.raises(BlendrigError, match="points of layout ibug68 must have shape"):
        FaceObservation(np.zeros((5, 2)), "ibug68", np.zeros(4))


def test_the_cascade_runs_every_n_frames_and_the_landmarks_box_between():
    from blendrig.capture.detect import FaceTracker

    class Cascade:
        calls = 0

        def detect(self, image):
            Cascade.calls += 1
            # two faces: the larger comes first, as FaceDetector orders them
            return np.array([[10.0, 10, 40, 40], [0, 0, 5, 5]])

    tr = FaceTracker(Cascade(), every=3)
    img = np.zeros((8, 8, 3), np.uint8)
    boxes = []
    for i in range(7):
        boxes.append(tr.box(img))
        tr.follow(np.array([[20.0, 20], [30, 40]]) if i != 4 else None)
    assert Cascade.calls == 3 and tr.detections == 3 and tr.several == 3  # frames 0, 3, 6
    np.testing.assert_allclose(boxes[0], [10, 10, 40, 40])
    # frame 1: the landmarks' box grown by the margin (15% of its size on each side)
    np.testing.assert_allclose(boxes[1], [20 - 1.5, 20 - 3, 13, 26])
    assert boxes[5] is None  # lost at frame 4: no box until the cascade's turn
    np.testing.assert_allclose(boxes[6], [10, 10, 40, 40])
    with pytest.raises(BlendrigError, match="every must be an integer >= 1"):
        FaceTracker(Cascade(), every=0)


def test_a_68_point_tracker_fills_the_same_observations(require):
    import importlib.util

    require(importlib.util.find_spec("cv2") is not None, "opencv (the [capture] extra) is not installed")
    from blendrig.capture.landmarks import TrackerLandmarker

    class Planted:
        def predict(self, gray, box):
            assert gray.ndim == 2  # the tracker gets grey pixels
            x, y, w, h = box
            return np.stack([np.linspace(x, x + w, 68), np.linspace(y, y + h, 68)], axis=1)

    lm = TrackerLandmarker(Planted())
    img = np.zeros((40, 40, 3), np.uint8)
    assert lm.detect(img, None) is None  # no box, no face: the tracker needs the detector's box
    obs = lm.detect(img, np.array([4.0, 6.0, 20.0, 10.0]))
    assert obs.layout == "ibug68" and obs.scores is None
    np.testing.assert_allclose(obs.box, [4, 6, 20, 10])
    with pytest.raises(BlendrigError, match="tracker must have predict"):
        TrackerLandmarker(object())


def test_the_shipped_map_gives_the_68_point_map():
    from blendrig.capture.layout68 import MEDIAPIPE_68
    from blendrig.capture.surface_map import shipped_map
    from blendrig.data import sample_rig

    m = shipped_map("sample")
    m68 = m.to_ibug68()
    assert m68.layout == "ibug68" and len(m68.tri) == 68
    np.testing.assert_allclose(m68.points(sample_rig()), m.points(sample_rig())[np.asarray(MEDIAPIPE_68)])


def test_a_take_without_frames_leaves_nothing(rig, tmp_path):
    rec = Recorder(rig, [tmp_path / "w.csv"])
    res = run_capture(ArraySource([]), Driver(rig), Seen([]), tracker=StillTracker(), recorder=rec)
    assert res.frames == 0 and res.outputs == [] and not list(tmp_path.iterdir())


class ByPixel:
    """A stateless landmarker: a face unless the frame's grey value is in ``none``; it records
    which thread ran it."""

    layout = "ibug68"

    def __init__(self, none=()):
        self.none = set(none)
        self.threads = set()
        self.calls = 0

    def detect(self, image, box=None):
        import threading
        import time as _time

        self.threads.add(threading.current_thread().name)
        self.calls += 1
        _time.sleep(0.002)  # long enough for the frames to overlap
        v = int(image[0, 0, 0])
        if v in self.none:
            return None
        return FaceObservation(np.full((68, 2), float(v)), "ibug68", np.zeros(4))


def test_several_landmarkers_give_the_serial_result_in_frame_order(rig, tmp_path):
    values = list(range(0, 250, 5))
    serial = run_capture(ArraySource(_frames(values), fps=10), Driver(rig), ByPixel(none={40, 45, 200}),
                         tracker=StillTracker())
    lms = [ByPixel(none={40, 45, 200}), ByPixel(none={40, 45, 200})]
    rec = Recorder(rig, [tmp_path / "w.csv"])
    par = run_capture(ArraySource(_frames(values), fps=10), Driver(rig), lms, tracker=StillTracker(), recorder=rec)
    np.testing.assert_array_equal(par.weights, serial.weights)
    np.testing.assert_array_equal(par.times, serial.times)
    assert (par.faces_found, par.no_face, par.held) == (serial.faces_found, serial.no_face, serial.held)
    assert all(lm.calls > 0 for lm in lms) and sum(lm.calls for lm in lms) == len(values)
    assert all(name.startswith("blendrig-landmarks") for lm in lms for name in lm.threads)
    np.testing.assert_allclose(blendrig.load_weights(tmp_path / "w.csv").weights, par.weights)
    # max_frames stops the take there, whatever was read ahead
    short = run_capture(ArraySource(_frames(values), fps=10), Driver(rig), lms, tracker=StillTracker(), max_frames=7)
    assert short.frames == 7
    np.testing.assert_array_equal(short.weights, serial.weights[:7])


def test_a_live_source_keeps_one_landmarker(rig):
    lms = [ByPixel(), ByPixel()]
    src = ArraySource(_frames(range(0, 50, 5)), fps=10)
    src.live = True
    run_capture(src, Driver(rig), lms, tracker=StillTracker())
    assert lms[0].calls == 10 and lms[1].calls == 0
