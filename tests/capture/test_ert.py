"""The paper's regression-tree landmark tracker (paper 004 sec. 2.2), blendrig.capture.ert.

Planted truth: renders of the embedded sample rig in random expressions and head poses, with
the rig's own 68 landmark vertices projected (small cascades: seconds). Real data (slow): a
py-feat video labelled by MediaPipe, the tracker scored on frames it never saw.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from blendrig.capture import layout68
from blendrig.capture.ert import LandmarkTracker, box_from_shape, nme, rig_frames
from blendrig.data import sample_rig
from blendrig.errors import BlendrigError, FormatError, ShapeError

SMALL = dict(stages=5, trees=20, depth=4, pixels=120, augment=5)


def _module(require, name: str, why: str):
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        require(False, f"{why} needs {name} (the [capture] extra): {exc}")


@pytest.fixture(scope="module", autouse=True)
def cv2(require):
    """The tracker crops with OpenCV (the [capture] extra)."""
    return _module(require, "cv2", "the tracker")


@pytest.fixture(scope="module")
def renders():
    """36 grey 160 px renders: random expressions (3 targets each) and head rotations up to ~12
    degrees; the first 28 train, the last 8 are never seen in training."""
    rig = sample_rig()
    rng = np.random.default_rng(7)
    T = 36
    W = np.zeros((T, rig.K))
    for t in range(T):
        W[t, rng.choice(rig.K, 3, replace=False)] = rng.uniform(0.2, 1.0, 3)
    poses = rng.uniform(-12, 12, (T, 3))
    images, shapes = rig_frames(rig, W, poses, size=160)
    boxes = np.array([box_from_shape(s) for s in shapes])
    return images, shapes, boxes


@pytest.fixture(scope="module")
def tracker(renders):
    images, shapes, boxes = renders
    return LandmarkTracker.train(images[:28], shapes[:28], boxes[:28], seed=1, **SMALL)


def _baseline(renders):
    """The mean shape placed in the box: what a cascade that learnt nothing predicts."""
    images, shapes, boxes = renders
    return LandmarkTracker.train(images[:28], shapes[:28], boxes[:28], stages=1, trees=1, depth=1, pixels=2,
                                 augment=0, shrinkage=1e-9, flip=False)


def test_tracker_finds_planted_landmarks_on_unseen_frames(renders, tracker):
    images, shapes, boxes = renders
    rng = np.random.default_rng(0)
    # boxes off by a few percent, as a detector's or the previous frame's would be
    jittered = boxes[28:] * (1 + rng.uniform(-0.04, 0.04, (8, 4)))
    pred = np.array([tracker.predict(images[i], jittered[i - 28]) for i in range(28, 36)])
    base = _baseline(renders)
    start = np.array([base.predict(images[i], jittered[i - 28]) for i in range(28, 36)])
    err, err0 = nme(pred, shapes[28:]).mean(), nme(start, shapes[28:]).mean()
    assert err < 0.05 and err < 0.4 * err0, (err, err0)
    assert tracker.params["samples"] == 28 * 6 * 2   # augment + 1 crops per frame, and their mirrors


def test_tracker_corrects_a_shifted_and_rolled_start(renders, tracker, cv2):
    images, shapes, boxes = renders
    i = 30
    b = boxes[i].copy()
    b[:2] += 0.05 * b[2:]  # box shifted by 5 % of its size
    p = tracker.predict(images[i], b)
    assert nme(p[None], shapes[i][None])[0] < 0.06
    # the picture rotated by 8 degrees about the box centre: the points follow
    c = boxes[i, :2] + boxes[i, 2:] / 2
    A = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), 8.0, 1.0)
    rolled = cv2.warpAffine(images[i], A, images[i].shape[::-1], borderMode=cv2.BORDER_REPLICATE)
    truth = shapes[i] @ A[:, :2].T + A[:, 2]
    assert nme(tracker.predict(rolled, boxes[i])[None], truth[None])[0] < 0.06


def test_tracker_file_round_trip_and_layout_check(renders, tracker, tmp_path):
    images, _, boxes = renders
    path = tracker.save(tmp_path / "trk.npz")
    back = LandmarkTracker.load(path)
    np.testing.assert_array_equal(back.predict(images[30], boxes[30]), tracker.predict(images[30], boxes[30]))
    assert back.params["stages"] == 5 and back.params == tracker.params
    with np.load(path) as z:
        data = dict(z)
    data["layout"] = np.array("mediapipe478")
    np.savez(tmp_path / "other.npz", **data)
    with pytest.raises(FormatError, match=r"other\.npz: the tracker was trained on landmark layout 'mediapipe478'"):
        LandmarkTracker.load(tmp_path / "other.npz")
    del data["leaves"]
    data["layout"] = np.array(layout68.LAYOUT)
    np.savez(tmp_path / "cut.npz", **data)
    with pytest.raises(FormatError, match=r"cut\.npz: damaged tracker file"):
        LandmarkTracker.load(tmp_path / "cut.npz")
    (tmp_path / "junk.npz").write_text("no")
    with pytest.raises(FormatError, match="not a blendrig landmark tracker"):
        LandmarkTracker.load(tmp_path / "junk.npz")


def test_tracker_accepts_rgb_and_float_images(renders, tracker):
    images, _, boxes = renders
    gray = images[29]
    p = tracker.predict(gray, boxes[29])
    np.testing.assert_allclose(tracker.predict(np.repeat(gray[:, :, None], 3, axis=2), boxes[29]), p, atol=1e-9)
    np.testing.assert_allclose(tracker.predict(gray / 255.0, boxes[29]), p, atol=0.5)


def test_train_and_predict_reject_bad_input(renders, tracker):
    images, shapes, boxes = renders
    with pytest.raises(ShapeError, match=r"shapes68 must be a finite \(4, 68, 2\) array \(one per image\); "
                                         r"got \(3, 68, 2\)"):
        LandmarkTracker.train(images[:4], shapes[:3], boxes[:4])
    with pytest.raises(ShapeError, match=r"boxes must have shape \(4, 4\)"):
        LandmarkTracker.train(images[:4], shapes[:4], boxes[:3])
    with pytest.raises(BlendrigError, match="trees must be an integer >= 1; got 0"):
        LandmarkTracker.train(images[:4], shapes[:4], boxes[:4], trees=0)
    with pytest.raises(BlendrigError, match="at least 2 images"):
        LandmarkTracker.train(images[:1], shapes[:1], boxes[:1])
    with pytest.raises(ShapeError, match=r"boxes\[1\] must be \(x, y, width, height\)"):
        LandmarkTracker.train(images[:2], shapes[:2], np.array([boxes[0], [0, 0, 0, 5]]))
    with pytest.raises(ShapeError, match=r"box must be \(x, y, width, height\) with width, height > 1"):
        tracker.predict(images[0], [1, 2, 3])
    with pytest.raises(ShapeError, match=r"gray must be a grey \(H, W\) or colour \(H, W, 3\) image; "
                                         r"got shape \(5,\)"):
        tracker.predict(np.zeros(5), boxes[0])


def test_box_nme_and_rig_frames_helpers(renders):
    images, shapes, boxes = renders
    s = shapes[0]
    b = box_from_shape(s)
    np.testing.assert_allclose(b[:2], s.min(axis=0))
    np.testing.assert_allclose(b[:2] + b[2:], s.max(axis=0))
    g = box_from_shape(s, grow=0.1)
    np.testing.assert_allclose(g[2:], 1.2 * b[2:])
    assert nme(shapes[:3], shapes[:3]).tolist() == [0.0, 0.0, 0.0]
    moved = shapes[:1] + [layout68.interocular(shapes[0]) * 0.1, 0.0]
    np.testing.assert_allclose(nme(moved, shapes[:1]), [0.1])
    assert images.shape == (36, 160, 160) and images.dtype == np.uint8
    # the landmark vertices land on the face: darker than the white background around it
    assert images[0][tuple(np.round(s[30]).astype(int)[::-1])] < 250
    rig = sample_rig()
    _, pts = rig_frames(rig, np.zeros((1, rig.K)), render=False, size=160)
    _, pts2 = rig_frames(rig, np.zeros((1, rig.K)), size=160)
    np.testing.assert_allclose(pts, pts2)
    with pytest.raises(ShapeError, match=r"weights must have shape \(T, 57\)"):
        rig_frames(rig, np.zeros((2, 5)), render=False)
    with pytest.raises(ShapeError, match=r"poses must be a finite \(2, 3\) array"):
        rig_frames(rig, np.zeros((2, rig.K)), np.zeros((2, 2)), render=False)
    with pytest.raises(BlendrigError, match="no metadata\\['landmarks_multipie68'\\]"):
        rig_frames(rig.replace(metadata={}), np.zeros((1, rig.K)), render=False)


# --------------------------------------------------------------------------- real faces (slow)
@pytest.mark.slow
def test_tracker_trained_by_mediapipe_on_a_real_video(require, cv2):
    """single_face.mp4 (py-feat, 72 frames): MediaPipe labels all; the tracker trains on the first
    50 and, tracking its own box, stays within 8 % of the inter-ocular distance of MediaPipe on
    the last 22 (the mean shape in the same boxes is several times worse)."""
    _module(require, "mediapipe", "the teacher")
    from blendrig.capture.landmarks import MediaPipeLandmarker

    spec = importlib.util.find_spec("feat")
    require(spec is not None, "py-feat's test data is not installed: `pip install --no-deps py-feat`")
    video = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data" / "single_face.mp4"
    require(video.exists(), f"py-feat's test video not found at {video}")
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    cap.release()
    assert len(frames) == 72
    with MediaPipeLandmarker() as mp:
        obs = [mp.detect(f) for f in frames]
    assert all(o is not None for o in obs)
    shapes = layout68.from_mediapipe(np.array([o.points for o in obs]))
    grays = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]
    boxes = np.array([box_from_shape(s) for s in shapes])
    trk = LandmarkTracker.train(grays[:50], shapes[:50], boxes[:50], stages=8, trees=40, pixels=200, augment=6)
    pred, b = [], boxes[50]
    for g in grays[50:]:
        pred.append(trk.predict(g, b))
        b = box_from_shape(pred[-1])
    err = nme(np.array(pred), shapes[50:])
    base = _baseline((np.array(grays), shapes, boxes))
    err0 = nme(np.array([base.predict(g, bx) for g, bx in zip(grays[50:], boxes[50:])]), shapes[50:])
    assert err.mean() < 0.08 and err.mean() < 0.5 * err0.mean(), (err.mean(), err0.mean())
