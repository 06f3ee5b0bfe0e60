"""Calibration from a personalization (issue 30 item 4): planted truth on the sample rig.

The planted person's face at rest is the template's neutral + 0.25 jawOpen + 0.3 of each smile
(a mouth that rests a little open, a slight smile), seen with a small head turn; their
expressions are the template's deltas. A capture session of them (frames + the device's
coefficients) is personalized; the template's weights of the personalized neutral must give
back those offsets, and a later take of the person, read on the template by ``solve_weights``
(bounded, rigid, as a driver of the template reads a face), must lose its bias once the
calibration is applied — also when ``Capture(calibration="stored", person=...)`` finds it in the
cache.
"""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.capture import Capture
from blendrig.capture.calibrate import (Calibration, calibration_from_personalization, calibration_path,
                                        stored_calibration)
from blendrig.capture.landmarks import FaceObservation
from blendrig.capture.sources import ArraySource
from blendrig.data import sample_rig
from blendrig.errors import BlendrigError
from blendrig.personalize import personalize_session
from blendrig.solve.weights import solve_weights
from blendrig.testing.planted_capture import StillTracker

PLANTED = {"jawOpen": 0.25, "mouthSmile_L": 0.3, "mouthSmile_R": 0.3}
# The offsets are exact (1e-14) on the planted neutral itself; what is left is the personalized
# neutral's error: the session's noise (0.01 cm per coordinate, 120 frames) and the ridge's pull
# toward the template's deltas, which the head turn rotates away from the person's (measured on
# this session: max offset error 0.0013 with no turn, 0.0045 at 1 degree, 0.009 at 3). 0.01 is
# 4% of the smallest planted offset and 25 times below the error of not calibrating (0.25) or
# of reading the template's own neutral; without the rigid alignment the error is 0.95.
TOL = 0.01
TURN = 1.0  # degrees: the session and the take are seen with the head turned (and moved)


def _turn(points: np.ndarray, degrees: float, shift) -> np.ndarray:
    a = np.radians(degrees)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    c = points.reshape(-1, 3).mean(axis=0)
    return (points - c) @ R.T + c + np.asarray(shift)


@pytest.fixture(scope="module")
def planted():
    tpl = sample_rig()
    ix = {n: i for i, n in enumerate(tpl.names)}
    off = np.zeros(tpl.K)
    for n, v in PLANTED.items():
        off[ix[n]] = v
    D = np.asarray(tpl.deltas, np.float64)
    person = tpl.neutral + np.einsum("k,kvc->vc", off, D)  # the person's face at rest

    def pose(W, rng):  # the person making expressions W, head turned TURN degrees and moved 0.45 cm
        F = person + np.einsum("tk,kvc->tvc", W, D)
        return (_turn(F, TURN, (0.4, -0.2, 0.1)) + rng.normal(scale=0.01, size=F.shape)).astype(np.float32)

    rng = np.random.default_rng(0)
    T = 120
    W = rng.random((T, tpl.K)) ** 3 * (rng.random((T, tpl.K)) < 0.3)  # the device's coefficients
    session = personalize_session(tpl, pose(W, rng), W, names=tpl.names, max_targets=0)
    # a later take of the person: expressions within [0, 0.6] so that truth + offset stays
    # inside the template's limits (a smile of 0.75 + 0.3 would clip at 1 before calibration)
    truth = np.clip(rng.random((40, tpl.K)) * 0.6 * (rng.random((40, tpl.K)) < 0.4), 0, 1)
    take = pose(truth, rng)
    raw = solve_weights(tpl, take, bounds=True, rigid=True).weights
    return tpl, ix, off, session, truth, raw


def test_offsets_are_the_planted_neutral(planted):
    tpl, ix, off, session, _, _ = planted
    cal = calibration_from_personalization(tpl, session, person="ana")
    assert cal.names == tpl.names and cal.origin == "personalization" and cal.person == "ana"
    assert (cal.gain == 1).all() and cal.rest == {} and cal.neutral_frames == 0
    err = np.abs(cal.offset - off)
    print(f"\noffsets recovered: {', '.join(f'{n} {cal.offset[ix[n]]:.4f}' for n in PLANTED)}; "
          f"max error over the {tpl.K} curves {err.max():.4f}")
    assert err.max() < TOL, {tpl.names[i]: float(cal.offset[i]) for i in np.argsort(-err)[:4]}
    # the same from the rig alone and from the PersonalizationResult
    for given in (session.rig, session.personalization):
        np.testing.assert_allclose(calibration_from_personalization(tpl, given).offset, cal.offset, atol=1e-9)
    # the template is its own person: nothing to take off
    assert np.abs(calibration_from_personalization(tpl, tpl).offset).max() < 1e-6
    # without the rigid alignment the head turn reads as expressions
    loose = calibration_from_personalization(tpl, session, rigid=False)
    assert np.abs(loose.offset - off).max() > 4 * TOL


def test_a_take_read_on_the_template_is_unbiased_after_it(planted):
    tpl, ix, off, session, truth, raw = planted
    cal = calibration_from_personalization(tpl, session, person="ana")
    after, _ = cal.apply(raw)
    before_bias = (raw - truth).mean(axis=0)
    after_bias = (after - truth).mean(axis=0)
    rows = [f"  {n:<14} bias before {before_bias[ix[n]]:+.4f}  after {after_bias[ix[n]]:+.4f}" for n in PLANTED]
    others = np.delete(np.arange(tpl.K), [ix[n] for n in PLANTED])
    rows.append(f"  {'other 54 curves':<14} max |bias| before {np.abs(before_bias[others]).max():.4f}  "
                f"after {np.abs(after_bias[others]).max():.4f}")
    print("\nthe person's take read on the template (40 frames), per-curve mean(w - truth):\n" + "\n".join(rows))
    for n, v in PLANTED.items():
        assert before_bias[ix[n]] == pytest.approx(v, abs=TOL)
    assert np.abs(after_bias).max() < TOL
    # and the calibration does not cost the curves their shape (it only shifts and clips)
    for n in PLANTED:
        assert np.corrcoef(after[:, ix[n]], truth[:, ix[n]])[0, 1] > 0.99


class _Landmarks:
    def detect(self, image, box=None):
        pts = np.zeros((68, 2))
        pts[0, 0] = image[0, 0, 0]  # the frame's index
        return FaceObservation(pts, "ibug68", np.zeros(4))

    def close(self):
        pass


class _Reads:
    """A driver of the template that reads frame i as ``raw[i]`` (the solve above)."""

    name = "planted"

    def __init__(self, rig, raw):
        self.rig, self.raw = rig, raw

    def step(self, obs, size=None):
        return self.raw[int(obs.points[0, 0])], None

    def reset(self):
        pass


def test_capture_applies_the_stored_one_for_the_person(planted, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    tpl, _, _, session, truth, raw = planted
    cal = calibration_from_personalization(tpl, session, person="ana")
    p = calibration_path(tpl, "ana")
    p.parent.mkdir(parents=True)
    cal.save(p)
    back = stored_calibration(tpl, "ana")
    assert back.origin == "personalization" and np.array_equal(back.offset, cal.offset)
    imgs = np.zeros((len(raw), 4, 4, 3), np.uint8)
    imgs[:, 0, 0, 0] = np.arange(len(raw))

    def run(person):
        c = Capture(tpl, ArraySource(imgs, fps=30), driver=_Reads(tpl, raw), landmarker=_Landmarks(),
                    tracker=StillTracker(), filter="none", calibration="stored", person=person)
        return c.run(), c.notes

    res, notes = run("ana")
    np.testing.assert_allclose(res.weights, cal.apply(raw)[0], atol=1e-6)
    assert np.abs((res.weights - truth).mean(axis=0)).max() < TOL
    assert any("ana's calibration from the personalization" in n and str(p) in n for n in notes), notes
    res, notes = run("bo")  # nobody stored for bo: the take as it reads, and a line saying so
    np.testing.assert_allclose(res.weights, raw, atol=1e-6)
    assert any("no calibration stored for bo" in n for n in notes), notes
    # a driver of other curves on the same mesh (the emotion driver's expression rig) finds
    # ana's file but not her curves: the take goes on uncalibrated and says why
    import dataclasses

    other = dataclasses.replace(tpl, names=tuple(f"x{k}" for k in range(tpl.K)))
    c = Capture(other, ArraySource(imgs, fps=30), driver=_Reads(other, raw), landmarker=_Landmarks(),
                tracker=StillTracker(), filter="none", calibration="stored", person="ana")
    res = c.run()
    np.testing.assert_allclose(res.weights, raw, atol=1e-6)
    assert any("stored for ana was not applied" in n and "calibrate on this rig" in n for n in c.notes), c.notes


def test_bad_input_is_named(planted, make_rig):
    tpl = planted[0]
    with pytest.raises(BlendrigError, match="personalized must be a personalized Rig"):
        calibration_from_personalization(tpl, np.zeros((tpl.V, 3)))
    with pytest.raises(BlendrigError, match="template must be a Rig"):
        calibration_from_personalization("tpl.glb", tpl)
    with pytest.raises(BlendrigError, match="person must be"):
        calibration_from_personalization(tpl, tpl, person="../x")
    with pytest.raises(BlendrigError, match="share the template's topology .22752 vertices"):
        calibration_from_personalization(tpl, make_rig(K=3))
    old = Calibration(("a",), np.zeros(1), np.ones(1), np.array([[0.0, 1.0]]))
    assert old.origin == "take"


@pytest.mark.slow
def test_capture_cli_applies_the_personalization_calibration(planted, capture_extra, cli, tmp_path, monkeypatch,
                                                             require):
    """`blendrig capture --rig TEMPLATE --person ana` on a real video: the frames are the
    uncalibrated take's minus ana's offsets (clipped at 0), and stderr says which was applied."""
    import importlib.util
    from pathlib import Path

    import blendrig

    spec = importlib.util.find_spec("feat")  # py-feat's test data (installed --no-deps by the Makefile)
    require(spec is not None and spec.submodule_search_locations, "py-feat's test data: `pip install --no-deps py-feat`")
    video = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data" / "single_face.mp4"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    tpl, _, _, session, _, _ = planted
    blendrig.save(tpl, tmp_path / "tpl.npz")
    cal = calibration_from_personalization(tpl, session, person="ana")
    p = calibration_path(blendrig.load(tmp_path / "tpl.npz"), "ana")
    p.parent.mkdir(parents=True)
    cal.save(p)
    base = ("capture", "--video", video, "--rig", tmp_path / "tpl.npz", "--max-frames", "8")
    code, out, err = cli(*base, "-o", tmp_path / "raw.csv", "--person", "ana", "--no-calibration")
    assert code == 0 and "calibration" not in err, err
    code, out, err = cli(*base, "-o", tmp_path / "cal.csv", "--person", "ana")
    assert code == 0, err
    assert "note: applied ana's calibration from the personalization" in err and str(p) in err, err
    raw = blendrig.load_weights(tmp_path / "raw.csv")
    got = blendrig.load_weights(tmp_path / "cal.csv")
    assert got.names == tpl.names and len(got.weights) == 8
    np.testing.assert_allclose(got.weights, cal.apply(raw.weights)[0], atol=1e-5)
    assert np.abs(got.weights - raw.weights).max() > 0.01  # the offsets did take something off (0.03 here)
