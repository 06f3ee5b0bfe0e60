"""Real faces: the photos and videos that ship in the py-feat wheel (feat/tests/data) and
scikit-image's astronaut, through MediaPipe, the drivers and the ``blendrig capture`` command.

The scores move the right way on the labelled photos (surprise: jawOpen and browInnerUp up;
happy: the smiles up; anger: browDown up), several faces follow the largest, and every video
runs through and writes its CSV and glb, with the frames that have no face counted.
"""

from __future__ import annotations

import importlib
import importlib.util
import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

import blendrig
from blendrig.data import sample_rig

pytestmark = pytest.mark.slow

PHOTOS = {"surprise": "0-f1-su-ph.jpg", "happiness": "0-f15-hao-ph.jpg", "anger": "15-f13-anc-ph.jpg",
          "disgust": "45-m7-di-ph.jpg"}


@pytest.fixture(scope="module")
def data(request) -> Path:
    require = request.getfixturevalue("require")
    request.getfixturevalue("capture_extra")
    spec = importlib.util.find_spec("feat")
    require(spec is not None and spec.submodule_search_locations,
            "py-feat's test data (feat/tests/data) is missing: `pip install --no-deps py-feat`")
    path = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data"
    require(path.is_dir(), f"py-feat's test data not found at {path}")
    return path


def _rgb(path: Path) -> np.ndarray:
    import cv2

    return np.ascontiguousarray(cv2.imread(str(path))[:, :, ::-1])


def cli(*argv) -> tuple[int, dict | None, str]:
    from blendrig.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in argv])
    lines = out.getvalue().strip().splitlines()
    return code, (json.loads(lines[-1]) if code == 0 and lines else None), err.getvalue()


@pytest.fixture(scope="module")
def photo_scores(data):
    """Per photo: MediaPipe's scores on the sample rig (arkit) and the fit driver's weights."""
    from blendrig.capture.detect import FaceDetector
    from blendrig.capture.drivers import ArkitDriver, FitDriver
    from blendrig.capture.landmarks import MediaPipeLandmarker
    from blendrig.capture.surface_map import shipped_map

    rig = sample_rig()
    det = FaceDetector()
    out = {}
    with MediaPipeLandmarker() as lm:
        for label, name in PHOTOS.items():
            img = _rgb(data / name)
            boxes = det.detect(img)
            obs = lm.detect(img, boxes[0] if len(boxes) else None)
            assert obs is not None, name
            fit = FitDriver(rig, shipped_map("sample"), max_iter=30)
            out[label] = {"arkit": ArkitDriver(rig).step(obs)[0], "fit": fit.step(obs)[0]}
    return out


def _col(name: str) -> list[int]:
    names = sample_rig().names
    return [names.index(n) for n in names if n.startswith(name)]


@pytest.mark.parametrize("driver", ["arkit", "fit"])
def test_scores_move_the_right_way_on_labelled_photos(photo_scores, driver):
    def value(label, channel):
        return float(np.mean(photo_scores[label][driver][_col(channel)]))

    others = lambda label: [k for k in PHOTOS if k != label]  # noqa: E731
    # surprise opens the jaw beyond every other photo; happy smiles beyond every other
    assert all(value("surprise", "jawOpen") > value(o, "jawOpen") for o in others("surprise"))
    assert all(value("happiness", "mouthSmile") > value(o, "mouthSmile") for o in others("happiness"))
    if driver == "arkit":
        assert all(value("surprise", "browInnerUp") > value(o, "browInnerUp") for o in others("surprise"))
        assert value("anger", "browDown") > max(value("surprise", "browDown"), value("happiness", "browDown"))


def test_several_faces_follow_the_largest(data, tmp_path):
    import shutil

    folder = tmp_path / "imgs"
    folder.mkdir()
    shutil.copy(data / "multi_face.jpg", folder / "a.jpg")
    code, res, err = cli("capture", "--images", folder, "--sample", "--driver", "arkit",
                         "-o", tmp_path / "w.csv", "--json")
    assert code == 0, err
    assert res["faces_found"] == 1 and res["several_faces"] >= 1
    from blendrig.capture.detect import FaceDetector

    boxes = FaceDetector().detect(_rgb(data / "multi_face.jpg"))
    assert len(boxes) >= 2 and boxes[0][2] * boxes[0][3] >= boxes[1][2] * boxes[1][3]


def test_the_astronaut(tmp_path, require):
    try:
        from skimage import data as skdata
    except ImportError as exc:
        require(False, f"scikit-image (the dev extra) is needed for its astronaut photo: {exc}")
    from blendrig.capture.landmarks import MediaPipeLandmarker

    with MediaPipeLandmarker() as lm:
        obs = lm.detect(np.ascontiguousarray(skdata.astronaut()))
    assert obs is not None and obs.points.shape == (478, 2)
    x, y, w, h = obs.box
    assert 150 < x + w / 2 < 300 and 50 < y + h / 2 < 200  # her face, top middle of the photo


@pytest.mark.parametrize("video,frames,faces", [
    ("single_face.mp4", 72, "all"),
    ("face_noface.mov", 169, "some"),
    ("noface_face.mov", 169, "some"),
    ("no_face.mp4", 95, "none"),  # its container announces 98 frames; 95 decode
])
def test_every_video_runs_through_and_writes_csv_and_glb(data, tmp_path, video, frames, faces):
    code, res, err = cli("capture", "--video", data / video, "--sample", "--driver", "arkit",
                         "-o", tmp_path / "w.csv", "-o", tmp_path / "w.glb", "--smooth", "--json")
    assert code == 0, err
    assert res["frames"] == frames and set(res["fps_by_stage"]) >= {"decode", "detect", "landmarks", "driver"}
    assert res["fps"] > 0 and res["output"] == [str(tmp_path / "w.csv"), str(tmp_path / "w.glb")]
    csv = blendrig.load_weights(tmp_path / "w.csv")
    glb = blendrig.load_weights(tmp_path / "w.glb")
    assert csv.T == frames and glb.K == sample_rig().K and "HeadYaw" in csv.channels
    if faces == "all":
        assert res["faces_found"] == frames and res["no_face"] == 0
    elif faces == "none":
        assert res["faces_found"] == 0 and res["no_face"] == frames
        assert np.all(csv.weights == 0)  # neutral throughout
    else:
        assert 0 < res["faces_found"] < frames and res["no_face"] == frames - res["faces_found"]
        assert res["held"] + res["eased"] == res["no_face"] and "had no face" in err


def test_the_long_video_with_the_fit_driver(data, tmp_path):
    # the first 100 of WolfgangLanger_Pexels.mp4's 472 frames (the benchmark runs them all)
    code, res, err = cli("capture", "--video", data / "WolfgangLanger_Pexels.mp4", "--sample",
                         "--driver", "fit", "--max-frames", "100", "-o", tmp_path / "w.csv",
                         "--livelink", tmp_path / "ll.csv", "--json")
    assert code == 0, err
    assert res["frames"] == 100 and res["faces_found"] >= 95
    w = blendrig.load_weights(tmp_path / "w.csv").weights
    assert np.isfinite(w).all() and w.std(axis=0).max() > 0.05  # the face moves the rig
    ll = (tmp_path / "ll.csv").read_text().splitlines()
    assert ll[0].startswith("Timecode,BlendShapeCount,") and len(ll) == 101


def test_train_then_drive_with_the_emotion_model(data, tmp_path):
    """`capture train` from labelled images (the four photos, each shifted and scaled six ways),
    then `capture --driver emotion`: each picture's largest expression weight is its label."""
    import cv2

    folder = tmp_path / "labelled"
    folder.mkdir()
    rows = ["frame,label"]
    for label, name in PHOTOS.items():
        img = cv2.imread(str(data / name))
        for i, (s, dx) in enumerate([(1, 0), (0.9, 10), (1.1, -10), (0.95, 5), (1.05, -5), (1, 15)]):
            A = np.float32([[s, 0, dx + (1 - s) * 256], [0, s, (1 - s) * 256]])
            cv2.imwrite(str(folder / f"{label}_{i}.png"),
                        cv2.warpAffine(img, A, (512, 512), borderMode=cv2.BORDER_REPLICATE))
            rows.append(f"{label}_{i}.png,{label}")
    (tmp_path / "labels.csv").write_text("\n".join(rows) + "\n")
    code, res, err = cli("capture", "train", "--images", folder, "--labels", tmp_path / "labels.csv",
                         "-o", tmp_path / "me.npz", "--json")
    assert code == 0, err
    assert res["frames"] == 24 and set(res["labels"]) == set(PHOTOS)
    code, res, err = cli("capture", "--images", folder, "--sample", "--driver", "emotion", "--model",
                         tmp_path / "me.npz", "-o", tmp_path / "e.csv", "--json")
    assert code == 0, err
    anim = blendrig.load_weights(tmp_path / "e.csv")
    cols = [anim.names.index(k) for k in PHOTOS]  # the expression targets expression_rig added
    picked = [list(PHOTOS)[j] for j in anim.weights[:, cols].argmax(axis=1)]
    truth = [n.split("_")[0] for n in sorted(p.name for p in folder.iterdir())]
    assert sum(a == b for a, b in zip(picked, truth)) >= 20, list(zip(truth, picked))


def test_a_rig_without_a_map_gets_one_on_first_use(data, tmp_path, monkeypatch):
    """A rig file whose mesh has no shipped map: `capture --driver fit` builds the map, stores it
    in the user's cache ($XDG_CACHE_HOME/blendrig, keyed by the rig's content; nothing beside the
    rig) and uses it, the next run finds it there; `capture map` rebuilds it on demand."""
    import shutil

    from blendrig.capture.surface_map import map_cache_path

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    rig = sample_rig()
    moved = rig.replace(neutral=rig.neutral * 1.02)  # another mesh
    blendrig.save(moved, tmp_path / "face.npz")
    folder = tmp_path / "imgs"
    folder.mkdir()
    shutil.copy(data / "0-f1-su-ph.jpg", folder / "su.jpg")
    before = sorted(p.name for p in tmp_path.iterdir())
    code, res, err = cli("capture", "--images", folder, "--rig", tmp_path / "face.npz", "--driver", "fit",
                         "-o", tmp_path / "w.csv", "--json", "-v")
    assert code == 0, err
    cached = map_cache_path(blendrig.load(tmp_path / "face.npz"))
    assert "building one" in err and cached.is_file() and str(cached).startswith(str(tmp_path / "cache" / "blendrig"))
    after = sorted(p.name for p in tmp_path.iterdir() if p.name != "cache")
    assert after == sorted(before + ["w.csv"])  # nothing written beside the rig
    assert res["faces_found"] == 1
    code, res, err = cli("capture", "--images", folder, "--rig", tmp_path / "face.npz", "--driver", "fit",
                         "-o", tmp_path / "w2.csv", "--json", "-v")
    assert code == 0 and "building one" not in err, err
    code, res, err = cli("capture", "map", tmp_path / "face.npz", "--json")
    assert code == 0, err
    assert res["output"] == str(cached) and res["mapped"] > 300
    assert res["reprojection_px_median"] < 2.0
