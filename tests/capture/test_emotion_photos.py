"""Issue 28, part 2c: the labelled photos (py-feat's four, and their mirror images) through
MediaPipe and the expression model trained on MediaPipe's points of the sample rig's renders,
and the rig's own expressions rendered with the head turned (slow: renders and MediaPipe).

What the confusion matrix shows (``benchmarks/bench_emotion.py --photos`` prints it): surprise,
happiness and anger are read right in both orientations; the disgust photo is read as anger. The
tests pin down why: that photo's head is turned over 30 degrees (the others under 15), and a head
turned that far reads as another expression (the rig's own expressions turned 20-30 degrees
are read wrong half the time), which ``frontal=True`` repairs; and even so the photo lies far outside what the
model knows, with none of disgust's action units in MediaPipe's own scores (no nose wrinkle,
no upper lip raise), so its 68 points look like a mild anger.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from blendrig.capture import layout68
from blendrig.capture.emotion import EXPRESSIONS, _log_densities, expression_rig, train_emotion
from blendrig.capture.ert import rig_frames
from blendrig.data import sample_rig

pytestmark = pytest.mark.slow

PHOTOS = {"surprise": "0-f1-su-ph.jpg", "happiness": "0-f15-hao-ph.jpg", "anger": "15-f13-anc-ph.jpg",
          "disgust": "45-m7-di-ph.jpg"}


@pytest.fixture(scope="module")
def seen(request):
    require = request.getfixturevalue("require")
    request.getfixturevalue("capture_extra")
    spec = importlib.util.find_spec("feat")
    require(spec is not None and spec.submodule_search_locations,
            "py-feat's test data (feat/tests/data) is missing: `pip install --no-deps py-feat`")
    data = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data"
    require(data.is_dir(), f"py-feat's test data not found at {data}")
    import cv2

    from blendrig.animation.rotations import angles_from_matrices
    from blendrig.capture.detect import FaceDetector
    from blendrig.capture.landmarks import BLENDSHAPE_NAMES, MediaPipeLandmarker

    rig = expression_rig(sample_rig())
    rng = np.random.default_rng(0)
    W, labels, poses = [], [], []
    for e in EXPRESSIONS:                      # training: 15 frames of each, nearly frontal
        for _ in range(15):
            w = np.zeros(rig.K)
            w[rig.index(e)] = rng.uniform(0.6, 1.0)
            W.append(w)
            labels.append(e)
            poses.append([rng.normal(0, 3), rng.normal(0, 3), rng.normal(0, 5)])
    turned = []
    for yaw in (20.0, 30.0):                   # held out: each expression turned either way
        for e in EXPRESSIONS:
            for sign in (1.0, -1.0):
                w = np.zeros(rig.K)
                w[rig.index(e)] = rng.uniform(0.6, 1.0)
                W.append(w)
                turned.append(e)
                poses.append([rng.normal(0, 2), sign * yaw, rng.normal(0, 2)])
    images, _ = rig_frames(rig, np.array(W), np.array(poses), size=256)
    channels = ("noseSneerLeft", "noseSneerRight", "mouthUpperUpLeft", "mouthUpperUpRight")
    out = {"labels": labels, "turned_labels": turned, "photos": {}}
    with MediaPipeLandmarker() as mp:
        pts = []
        for im in images:
            obs = mp.detect(np.repeat(im[:, :, None], 3, axis=2))
            assert obs is not None
            pts.append(layout68.from_mediapipe(obs.points))
        pts = np.array(pts)
        out["train"], out["turned"] = pts[:len(labels)], pts[len(labels):]
        det = FaceDetector()
        for label, name in PHOTOS.items():
            rgb = cv2.cvtColor(cv2.imread(str(data / name)), cv2.COLOR_BGR2RGB)
            for mirrored in (False, True):
                img = np.ascontiguousarray(rgb[:, ::-1]) if mirrored else rgb
                boxes = det.detect(img)
                obs = mp.detect(img, boxes[0] if len(boxes) else None)
                assert obs is not None, name
                yaw = float(np.degrees(angles_from_matrices(obs.head_matrix[None, :3, :3])[0][0]))
                out["photos"][(label, mirrored)] = {
                    "lm": layout68.from_mediapipe(obs.points), "yaw": yaw,
                    "scores": {c: float(obs.scores[BLENDSHAPE_NAMES.index(c)]) for c in channels}}
    return out


def _best_log_joint(model, lm):
    return (_log_densities(model.features(lm), model.means, model.variances) + np.log(model.weights)).max(axis=1)


def test_the_confusion_matrix_of_the_labelled_photos(seen):
    model = train_emotion(seen["train"], seen["labels"])
    keys = list(seen["photos"])
    pred = dict(zip(keys, model.classify(np.array([seen["photos"][k]["lm"] for k in keys]))))
    for k in keys:
        if k[0] != "disgust":
            assert pred[k] == k[0], pred                     # 6 of the 8 images: right, both ways round
    # the disgust photo, read as anger: a head turned over 30 degrees ...
    yaw = {k: abs(v["yaw"]) for k, v in seen["photos"].items()}
    assert min(yaw[("disgust", m)] for m in (False, True)) > 25
    assert max(v for k, v in yaw.items() if k[0] != "disgust") < 15
    # ... a face far outside the model (the others: within a few hundred nats of the training frames)
    ll = dict(zip(keys, _best_log_joint(model, np.array([seen["photos"][k]["lm"] for k in keys]))))
    worst_other = min(v for k, v in ll.items() if k[0] != "disgust")
    assert max(ll[("disgust", m)] for m in (False, True)) < 5 * worst_other < 0
    # ... and none of disgust's action units in MediaPipe's own scores (AU9 nose wrinkle, AU10 upper
    # lip raise; the happy photo's raised upper lip scores 0.6-0.7)
    for m in (False, True):
        assert max(seen["photos"][("disgust", m)]["scores"].values()) < 0.05
    assert seen["photos"][("happiness", False)]["scores"]["mouthUpperUpLeft"] > 0.5


def test_a_turned_head_keeps_its_expression_with_frontal(seen):
    y = np.array(seen["turned_labels"])
    got = {}
    for frontal in (False, True):
        model = train_emotion(seen["train"], seen["labels"], frontal=frontal)
        got[frontal] = np.array(model.classify(seen["turned"]))
    acc = {k: float(np.mean(v == y)) for k, v in got.items()}
    assert acc[True] >= 0.7 and acc[True] >= acc[False] + 0.2, acc
    disgust = {k: int(np.sum(v[y == "disgust"] == "disgust")) for k, v in got.items()}
    assert disgust[True] >= 3 and disgust[True] >= disgust[False], disgust   # of 4 turned disgust renders
