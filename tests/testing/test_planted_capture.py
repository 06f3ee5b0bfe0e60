"""Planted truth end to end: the embedded sample rig driven by the embedded 60 s Live Link session,
rendered with a slow head motion by blendrig's renderer, then captured with MediaPipe and the
``arkit`` and ``fit`` drivers; the recovered curves are compared with the weights that made the
pictures (per-channel correlation for jawOpen, the blinks, the smiles, browInnerUp, browDown).

Also: the automatic landmark map against the shipped ones (the sample rig's, and MediaPipe's
canonical face, where landmark i *is* vertex i), and what the drivers refuse.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from blendrig.testing.planted_capture import CHANNELS, correlations, planted_take
from blendrig.capture.surface_map import SurfaceMap, compare_maps, fingerprint, shipped_map
from blendrig.data import sample_rig, sample_session
from blendrig.errors import BlendrigError, FormatError

pytestmark = pytest.mark.slow


class Replay:
    """A landmarker that replays the observations of another run (MediaPipe runs once)."""

    layout = "mediapipe478"

    def __init__(self, observations):
        self.obs = list(observations)
        self.i = 0

    def detect(self, image, box=None):
        o = self.obs[self.i]
        self.i += 1
        return o


class Recording:
    def __init__(self, inner):
        self.inner, self.seen = inner, []
        self.layout = inner.layout

    def detect(self, image, box=None):
        o = self.inner.detect(image, box)
        self.seen.append(o)
        return o


@pytest.fixture(scope="module")
def take(request):
    request.getfixturevalue("capture_extra")
    # 30 s of the session at 4 fps (120 frames), 224 px: enough motion of every channel scored
    return planted_take(sample_rig(), sample_session(), fps=4.0, seconds=30.0, start=5.0, size=224)


@pytest.fixture(scope="module")
def captured(take):
    from blendrig.capture.drivers import ArkitDriver, FitDriver
    from blendrig.capture.landmarks import MediaPipeLandmarker
    from blendrig.capture.pipeline import run_capture
    from blendrig.capture.sources import ArraySource

    rig = sample_rig()
    with MediaPipeLandmarker() as lm:
        rec = Recording(lm)
        arkit = run_capture(ArraySource(take.images, times=take.times), ArkitDriver(rig), rec)
    fit = run_capture(ArraySource(take.images, times=take.times),
                      FitDriver(rig, shipped_map("sample"), camera=take.intrinsics), Replay(rec.seen))
    geometry = run_capture(ArraySource(take.images, times=take.times),
                           FitDriver(rig, shipped_map("sample"), camera=take.intrinsics, prior=None),
                           Replay(rec.seen))
    return {"arkit": arkit, "fit": fit, "fit_geometry": geometry}


def test_both_drivers_recover_the_planted_curves(take, captured, capsys):
    rig = sample_rig()
    assert captured["arkit"].faces_found == len(take.times)  # MediaPipe finds every render
    r = {name: correlations(rig, take.weights, res.weights) for name, res in captured.items()}
    with capsys.disabled():
        print("\nplanted take (120 frames): per-channel correlation with the truth")
        for ch in CHANNELS + ("mean",):
            print(f"  {ch:<16} arkit {r['arkit'][ch]:6.3f}   fit {r['fit'][ch]:6.3f}   "
                  f"fit (geometry only) {r['fit_geometry'][ch]:6.3f}")
        print("  " + json.dumps({k: round(v["mean"], 4) for k, v in r.items()}))
    for name in ("arkit", "fit"):
        assert min(r[name]["eyeBlinkLeft"], r[name]["eyeBlinkRight"]) > 0.6, (name, r[name])
        assert r[name]["jawOpen"] > 0.9, (name, r[name])
        assert min(r[name]["mouthSmileLeft"], r[name]["mouthSmileRight"]) > 0.85, (name, r[name])
        assert r[name]["mean"] > 0.5, (name, r[name])
    # the goal: the fit is at least as good as MediaPipe's own scores (0.01: what another CPU's
    # arithmetic may move); here it is ahead (see the printed table)
    assert r["fit"]["mean"] > r["arkit"]["mean"] - 0.01, (r["fit"]["mean"], r["arkit"]["mean"])
    # the geometry alone (no scores) still recovers the jaw, the smiles and the brows' lift
    g = r["fit_geometry"]
    assert g["jawOpen"] > 0.9 and min(g["mouthSmileLeft"], g["mouthSmileRight"]) > 0.85 and g["browInnerUp"] > 0.7, g


def test_the_fit_recovers_the_head_motion(take, captured):
    yaw = captured["fit"].channels["HeadYaw"]
    assert np.corrcoef(yaw, take.angles[:, 0])[0, 1] > 0.9
    err = np.abs(yaw - take.angles[:, 0])
    assert np.median(err) < np.radians(2) and err.max() < np.radians(6), np.degrees(err).round(1)


def test_a_map_for_another_mesh_is_refused(make_rig):
    from blendrig.capture.drivers import FitDriver

    with pytest.raises(BlendrigError, match="belongs to another mesh"):
        FitDriver(make_rig(nx=4, ny=4, K=2), shipped_map("sample"))


def test_the_automatic_map_agrees_with_the_shipped_one(require, capture_extra):
    from blendrig.capture.surface_map import build_surface_map

    rig = sample_rig()
    m = build_surface_map(rig, size=256, views=((0, 0), (-22, 0), (22, 0)))
    s = m.summary()
    assert s["mapped"] > 300 and s["reprojection_px_median"] < 2.0, s
    c = compare_maps(rig, m, shipped_map("sample"))
    # within 0.5% of the face's diagonal (about 1.5 mm on this rig) for the median landmark
    assert c["common"] > 300 and c["median_of_diagonal"] < 0.005, c
    # and the 68 landmarks the rig's own metadata marks (ICT's Multi-PIE 68): MediaPipe's points
    # of the same name sit near those vertices
    from blendrig.capture.layout68 import MEDIAPIPE_68

    ict = np.asarray(rig.metadata["landmarks_multipie68"])
    idx = np.asarray(MEDIAPIPE_68)
    ok = m.valid[idx]
    d = np.linalg.norm(m.points(rig)[idx[ok]] - rig.neutral[ict[ok]], axis=1)
    inner = np.arange(68)[ok] >= 17  # the jaw line of the 68 lies on the silhouette
    assert np.median(d[inner]) < 0.6, np.median(d[inner])  # cm


def test_the_automatic_map_of_the_canonical_face_finds_its_vertices(shared_data, require, capture_extra):
    import blendrig
    from blendrig.capture.surface_map import build_surface_map

    canon = blendrig.load(shared_data / "mediapipe-canonical" / "canonical_face_model.obj")
    exact = shipped_map("canonical")
    assert exact.fingerprint == fingerprint(canon)
    np.testing.assert_array_equal(exact.vertex_ids(canon)[:468], np.arange(468))
    m = build_surface_map(canon, size=320)
    c = compare_maps(canon, m, exact)
    assert c["common"] > 250 and c["median_of_diagonal"] < 0.02, c


def test_map_files_round_trip_and_bad_ones_are_named(tmp_path):
    m = shipped_map("sample")
    back = SurfaceMap.load(m.save(tmp_path / "m.npz"))
    np.testing.assert_array_equal(back.tri, m.tri)
    np.testing.assert_array_equal(back.bary, m.bary)
    np.savez(tmp_path / "bad.npz", kind=np.array("rig"))
    with pytest.raises(FormatError, match="not a landmark map"):
        SurfaceMap.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", kind=np.array("surface_map"), layout=np.array("dlib5"), tri=np.zeros(5),
             bary=np.zeros((5, 3)), spread=np.zeros(5), reprojection_px=np.zeros(5), fingerprint=np.array("x"))
    with pytest.raises(FormatError, match="layout 'dlib5' with 5 points is not one of"):
        SurfaceMap.load(tmp_path / "other.npz")
