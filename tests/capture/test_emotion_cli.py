"""``blendrig capture train`` (the subject's own expression shapes, ``--paper``) and ``blendrig
capture --paper`` end to end on rendered frames of the sample rig (slow: renders, MediaPipe as the
teacher, Viola-Jones, the paper's regression-tree tracker)."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.capture.emotion import EXPRESSIONS, EmotionModel, expression_rig
from blendrig.capture.ert import rig_frames
from blendrig.testing.planted_emotion import SUBJECT, labelled_weights
from blendrig.data import sample_rig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def session(request, tmp_path_factory):
    """36 labelled renders (6 of each expression, SUBJECT's own) in a folder, with labels.csv."""
    request.getfixturevalue("capture_extra")
    import cv2

    tmp = tmp_path_factory.mktemp("emotion_cli")
    rig = expression_rig(sample_rig(), recipes=SUBJECT)
    rng = np.random.default_rng(0)
    W, labels, poses = labelled_weights(rig, 6, rng, low=0.7, pose_sd=(2.0, 2.0, 4.0))
    images, _ = rig_frames(rig, np.array(W), poses, size=256)
    folder = tmp / "frames"
    folder.mkdir()
    rows = ["frame,label"]
    for i, (im, e) in enumerate(zip(images, labels)):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), im)
        rows.append(f"f{i:03d}.png,{e}")
    (tmp / "labels.csv").write_text("\n".join(rows) + "\n")
    return tmp, folder, labels, images


def _picked(path):
    anim = blendrig.load_weights(path)
    cols = [anim.names.index(e) for e in EXPRESSIONS]
    return [EXPRESSIONS[j] for j in anim.weights[:, cols].argmax(axis=1)], anim


def test_train_fits_the_subjects_shapes_and_the_driver_uses_them(session, cli):
    import json

    tmp, folder, labels, _ = session
    code, out, err = cli("capture", "train", "--images", folder, "--labels", tmp / "labels.csv",
                         "-o", tmp / "me.npz", "--json")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["frames"] == 36 and res["shapes"] == "subject" and res["shapes_rig"] == "the sample rig"
    model = EmotionModel.load(tmp / "me.npz")
    assert model.info["paper"] is False and set(model.recipes) == set(EXPRESSIONS)
    assert model.recipes["surprise"].get("jawOpen", 0) > 0.3          # SUBJECT's surprise: a jaw drop
    code, out, err = cli("capture", "--images", folder, "--sample", "--driver", "emotion", "--model",
                         tmp / "me.npz", "-o", tmp / "e.csv", "--json")
    assert code == 0, err
    picked, anim = _picked(tmp / "e.csv")
    assert sum(p == t for p, t in zip(picked, labels)) >= 30, list(zip(labels, picked))
    assert np.all(anim.weights[:, [anim.names.index(e) for e in EXPRESSIONS]].sum(axis=1) == pytest.approx(1.0))


def test_capture_paper_end_to_end_is_the_papers_pipeline(session, cli, tmp_path):
    import json

    from blendrig.capture import layout68
    from blendrig.capture.detect import FaceDetector, box_of_points
    from blendrig.capture.ert import LandmarkTracker
    from blendrig.capture.landmarks import MediaPipeLandmarker
    from blendrig.capture.paper import paper_capture
    from blendrig.capture.sources import ImageFolderSource

    tmp, folder, labels, images = session
    code, out, err = cli("capture", "train", "--images", folder, "--labels", tmp / "labels.csv", "--paper",
                         "-o", tmp_path / "paper.npz", "--json")
    assert code == 0, err
    model = EmotionModel.load(tmp_path / "paper.npz")
    assert model.info["paper"] is True and model.template is None and model.recipes
    # the paper's tracker, taught by MediaPipe on the same frames (small, to be quick)
    with MediaPipeLandmarker() as mp:
        teach = np.array([layout68.from_mediapipe(mp.detect(np.repeat(im[:, :, None], 3, axis=2)).points)
                          for im in images])
    boxes = np.array([box_of_points(s, 0.15) for s in teach])
    LandmarkTracker.train(list(images), teach, boxes, stages=5, trees=20, pixels=120, augment=5,
                          seed=1).save(tmp_path / "tr.npz")
    code, out, err = cli("capture", "--images", folder, "--sample", "--paper", "--model", tmp_path / "paper.npz",
                         "--tracker", tmp_path / "tr.npz", "-o", tmp_path / "p.csv", "--json")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["driver"] == "emotion" and res["smooth"] == "kalman" and res["faces_found"] == 36
    _, anim = _picked(tmp_path / "p.csv")
    # the same take in Python: paper_capture (Viola-Jones every frame, the tracker, eq. 1, Kalman)
    with ImageFolderSource(folder) as src:
        py = paper_capture(src, sample_rig(), model, LandmarkTracker.load(tmp_path / "tr.npz"),
                           detector=FaceDetector())
    cols = [py.names.index(e) for e in EXPRESSIONS]
    np.testing.assert_allclose(anim.weights[:, [anim.names.index(e) for e in EXPRESSIONS]], py.weights[:, cols],
                               atol=1e-6)
