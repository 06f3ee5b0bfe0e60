"""The Capture pipeline object with planted stages (no camera, no model): every frame goes out
as VMC and Live Link exactly as it is recorded; calibration on planted truth (a person whose
neutral reads as weights) removes the bias and is stored for later takes; One Euro is the
default filter of a live source only."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from blendrig.capture import Capture
from blendrig.capture.calibrate import Calibration, calibrate, calibration_path
from blendrig.capture.landmarks import FaceObservation
from blendrig.capture.sources import ArraySource
from blendrig.errors import BlendrigError
from blendrig.testing.planted_capture import StillTracker

NAMES = ("jawOpen", "eyeBlinkLeft", "mouthSmileRight")


class Pixels:
    """A landmarker whose one 'point' carries the frame's first three pixels."""

    def detect(self, image, box=None):
        return _obs(image)

    def close(self):
        pass


def _obs(image):
    pts = np.zeros((68, 2))
    pts[:3, 0] = image[0, :3, 0] / 255.0
    return FaceObservation(pts, "ibug68", np.zeros(4))


class Planted:
    """Weights read from the frame: w = offset + scale * truth (the person's neutral is not the rig's)."""

    name = "planted"

    def __init__(self, rig, offset=0.0, scale=1.0):
        self.rig, self.offset, self.scale = rig, offset, scale

    def step(self, obs, size=None):
        truth = obs.points[:3, 0]
        return self.offset + self.scale * truth, None

    def reset(self):
        pass


def _rig(make_rig):
    r = make_rig(K=3)
    return dataclasses.replace(r, names=NAMES)


def _frames(truth):
    imgs = np.zeros((len(truth), 4, 4, 3), np.uint8)
    imgs[:, 0, :3, 0] = np.round(np.asarray(truth) * 255)
    return imgs, np.round(np.asarray(truth) * 255) / 255


def test_capture_sends_what_it_records(make_rig, tmp_path):
    from blendrig.capture.livelink import LiveLinkReceiver
    from blendrig.capture.vmc import VmcReceiver
    from blendrig.io import load_weights

    rig = _rig(make_rig)
    truth = np.random.default_rng(0).uniform(0, 1, (12, 3))
    imgs, q = _frames(truth)
    with VmcReceiver(port=0) as vr, LiveLinkReceiver(port=0) as lr:
        cap = Capture(rig, ArraySource(imgs, fps=30), driver=Planted(rig), landmarker=Pixels(), tracker=StillTracker(),
                      outputs=[tmp_path / "take.csv"], vmc=f"127.0.0.1:{vr.port}", livelink=f"127.0.0.1:{lr.port}",
                      filter="none")
        res = cap.run()
        vm = vr.collect(12)
        ll = lr.collect(12)
    assert res.frames == 12 and res.filter is None
    assert res.live["vmc"]["frames"] == 12 and res.live["livelink"]["frames"] == 12
    take = load_weights(tmp_path / "take.csv")
    np.testing.assert_allclose(take.weights, q, atol=1e-12)
    assert len(vm) == 12 and len(ll) == 12
    for i in range(12):
        assert [vm[i].values[n] for n in NAMES] == list(q[i].astype(np.float32))
        assert [ll[i].values[n] for n in NAMES] == list(q[i].astype(np.float32))


def test_calibration_removes_a_planted_neutral_and_is_stored(make_rig, tmp_path):
    rig = _rig(make_rig)
    rng = np.random.default_rng(1)
    T = 90
    truth = np.zeros((T, 3))
    truth[30:] = rng.uniform(0, 0.6, (T - 30, 3))  # the first second (30 frames) is the neutral face
    imgs, q = _frames(truth)
    offset = np.array([0.2, 0.1, 0.3])
    drv = Planted(rig, offset=offset)  # a neutral that reads as weights
    res = Capture(rig, ArraySource(imgs, fps=30), driver=drv, landmarker=Pixels(), tracker=StillTracker(), filter="none",
                  calibrate=1.0).run()
    raw = offset + q
    bias_before = np.abs((raw - q)[30:].mean(axis=0))
    bias_after = np.abs((res.weights - q)[30:].mean(axis=0))
    assert (bias_before > 0.05).all() and (bias_after < 1e-9).all()
    assert res.calibration is not None and res.calibration.neutral_frames == 30
    np.testing.assert_allclose(res.calibration.offset, offset, atol=1e-12)
    stored = calibration_path(rig)
    assert stored.is_file()
    # a later take of the same rig finds it and applies it
    res2 = Capture(rig, ArraySource(imgs, fps=30), driver=Planted(rig, offset=offset),
                   landmarker=Pixels(), tracker=StillTracker(), filter="none", calibration="stored").run()
    np.testing.assert_allclose(res2.weights, q, atol=1e-9)
    assert Calibration.load(stored).person == "default"


def test_calibrate_gains_from_extremes():
    T = 60
    t = np.arange(T) / 30
    truth = np.zeros((T, 2))
    truth[30:, 0] = np.linspace(0, 1, 30)  # the extremes: channel 0 goes all the way, channel 1 stays
    W = 0.1 + 0.5 * truth  # reads only half of its range above a 0.1 neutral
    cal = calibrate(W, names=("a", "b"), times=t, neutral=1.0, extremes=1.0)
    np.testing.assert_allclose(cal.offset, [0.1, 0.1])
    assert cal.gain[0] == pytest.approx(1 / 0.5, rel=0.02)  # its 99th percentile to the top
    assert cal.gain[1] == 1.0  # unmoved: left as it is
    with pytest.raises(BlendrigError, match=r"weights must be \(T, 2\)"):
        calibrate(np.zeros((5, 3)), names=("a", "b"))
    with pytest.raises(BlendrigError, match="person must be"):
        calibration_path(None, "../escape")


def test_one_euro_is_the_default_for_a_live_source_only(make_rig):
    rig = _rig(make_rig)
    imgs, _ = _frames(np.full((6, 3), 0.5))
    live = Capture(rig, ArraySource(imgs, fps=60, realtime=True), driver=Planted(rig), landmarker=Pixels(),
                   tracker=StillTracker()).run()
    assert live.filter == "oneeuro"
    offline = Capture(rig, ArraySource(imgs, fps=60), driver=Planted(rig), landmarker=Pixels(), tracker=StillTracker()).run()
    assert offline.filter is None
    with pytest.raises(ValueError, match="filter must be one of"):
        Capture(rig, ArraySource(imgs), filter="median")
    with pytest.raises(ValueError, match="vmc_names must be one of"):
        Capture(rig, ArraySource(imgs), vmc_names="vrm2")
    with pytest.raises(ValueError, match="calibration must be a Calibration"):
        Capture(rig, ArraySource(imgs), calibration={"jawOpen": 0.1})
    with pytest.raises(ValueError, match="calibrate must be seconds > 0"):
        Capture(rig, ArraySource(imgs), calibrate=-1)
    with pytest.raises(ValueError, match="source must be a Source"):
        Capture(rig, None)


def test_quiet_stderr_in_two_threads_gives_fd_2_back():
    """Two landmarkers' first frames silence fd 2 at once (a file take runs one per core): the
    thread that enters second must not save /dev/null as 'the real stderr' and put it back last,
    or every note of the command after is lost."""
    import os
    import threading

    from blendrig.capture.landmarks import quiet_native_stderr

    before = os.fstat(2)
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

    def first():
        with quiet_native_stderr():
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def second():
        a_in.wait(5)
        with quiet_native_stderr():
            b_in.set()
            a_out.wait(5)  # the first leaves while the second is still inside

    ts = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(10)
    after = os.fstat(2)
    assert (after.st_dev, after.st_ino) == (before.st_dev, before.st_ino)


@pytest.mark.slow
def test_calibration_on_a_planted_render_with_the_fit_driver(capture_extra):
    """As users call it: a person whose neutral is the sample rig's with 0.3 of each smile baked
    in, rendered at rest for 2 s then driving the sample session; Capture(driver="fit",
    calibrate=2.0) on MediaPipe's landmarks takes the smiles' bias down, their correlation kept."""
    from blendrig import Animation
    from blendrig.capture.landmarks import MediaPipeLandmarker
    from blendrig.testing.planted_capture import planted_take
    from blendrig.capture.surface_map import shipped_map
    from blendrig.data import sample_rig, sample_session

    rig = sample_rig()
    smiles = [rig.names.index(n) for n in ("mouthSmile_L", "mouthSmile_R")]
    person = dataclasses.replace(rig, neutral=rig.neutral + 0.3 * rig.deltas[smiles].sum(axis=0))
    s = sample_session()
    keep = (s.times >= 14.0) & (s.times <= 20.0)  # six seconds in which the smiles move
    anim = Animation(np.r_[0.0, 1.999, 2.0 + s.times[keep] - 14.0], np.r_[np.zeros((2, s.K)), s.weights[keep]], s.names)
    take = planted_take(person, anim, fps=5.0, seconds=7.8, size=224, yaw=4.0, pitch=2.0)
    with MediaPipeLandmarker() as lm:
        def run(**kw):
            return Capture(rig, ArraySource(take.images, times=take.times), driver="fit",
                           surface_map=shipped_map("sample"), camera=take.intrinsics, landmarker=lm,
                           filter="none", **kw).run()

        raw = run(calibration=None)
        cal = run(calibrate=2.0, store_calibration=False)
    after = take.times >= 2.0
    truth = take.weights[after][:, smiles]
    bias_raw = np.abs((raw.weights[after][:, smiles] - truth).mean(axis=0))
    bias_cal = np.abs((cal.weights[after][:, smiles] - truth).mean(axis=0))
    assert (bias_raw > 0.1).all() and (bias_cal < 0.5 * bias_raw).all(), (bias_raw, bias_cal)
    for j, k in enumerate(smiles):
        r_raw = np.corrcoef(truth[:, j], raw.weights[after][:, k])[0, 1]
        r_cal = np.corrcoef(truth[:, j], cal.weights[after][:, k])[0, 1]
        assert r_cal > r_raw - 0.05
