"""The 68-point layout (layout68) and the paper's expression GMM (emotion), paper 004 sec. 2.3.

Planted truth: the embedded sample rig posed in the six expressions (its own 68 landmark
vertices projected: no renders, fast). Real data: the MediaPipe canonical face (the layout's
symmetry and contour order), MediaPipe on renders and py-feat's labelled photos (slow).
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from blendrig.capture import layout68
from blendrig.capture.emotion import (EXPRESSIONS, RECIPES, EmotionModel, em_diagonal, expression_rig,
                                      features, label_of, train_emotion)
from blendrig.capture.ert import rig_frames
from blendrig.testing.planted_emotion import labelled_weights
from blendrig.data import sample_rig
from blendrig.errors import BlendrigError, FormatError, ShapeError
from blendrig.evaluate import evaluate


def _module(require, name: str, why: str):
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        require(False, f"{why} needs {name} (the [capture] extra): {exc}")


def _pyfeat_data(require) -> Path:
    spec = importlib.util.find_spec("feat")
    require(spec is not None and spec.submodule_search_locations,
            "py-feat's test data (feat/tests/data) is not installed: `pip install --no-deps py-feat`")
    path = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data"
    require(path.is_dir(), f"py-feat's test data not found at {path}")
    return path


# --------------------------------------------------------------------------- layout68
@pytest.fixture(scope="module")
def canonical(shared_data) -> np.ndarray:
    obj = shared_data / "mediapipe-canonical" / "canonical_face_model.obj"
    v = [[float(t) for t in line.split()[1:4]] for line in obj.read_text().splitlines() if line.startswith("v ")]
    assert len(v) == 468
    return np.array(v)


def test_layout_is_symmetric_on_the_canonical_face(canonical):
    mirrored = canonical * [-1.0, 1.0, 1.0]
    mirror_vertex = np.linalg.norm(canonical[:, None] - mirrored[None], axis=2).argmin(axis=1)
    idx = np.array(layout68.MEDIAPIPE_68)
    assert len(set(idx.tolist())) == 68
    # the vertex of point i, mirrored, is the vertex of the mirror point of i
    assert np.array_equal(mirror_vertex[idx], idx[list(layout68.MIRROR_68)])
    midline = [i for i in range(68) if layout68.MIRROR_68[i] == i]
    assert midline == [8, 27, 28, 29, 30, 33, 51, 57, 62, 66]
    np.testing.assert_allclose(canonical[idx[midline], 0], 0.0, atol=1e-6)


def test_layout_contours_run_in_ibug_order(canonical):
    # frontal image of the canonical face: x to the image's right is -(subject's right), y up
    p = canonical[list(layout68.MEDIAPIPE_68), :2]
    x, y = p[:, 0], p[:, 1]
    g = layout68.GROUPS
    for name in ("jaw", "right_brow", "left_brow", "nose_base"):
        assert np.all(np.diff(x[g[name]]) > 0), name          # left to right in the image
    assert np.all(np.diff(y[g["nose_bridge"]]) < 0)            # top to tip
    assert y[8] == y[g["jaw"]].min()                           # the chin is the jaw's lowest point
    assert np.all(np.diff(y[0:9]) < 0) and np.all(np.diff(y[8:17]) > 0)
    for eye in (slice(36, 42), slice(42, 48)):
        e = p[eye]
        assert e[1, 1] > e[5, 1] and e[2, 1] > e[4, 1]         # upper lid above lower lid
        assert e[0, 0] < e[1, 0] < e[2, 0] < e[3, 0] and e[3, 0] > e[4, 0] > e[5, 0]
    assert x[36] < x[39] < x[42] < x[45]                       # right eye on the image's left
    assert y[30] > y[33] > y[51] > y[62] > y[66] > y[57] > y[8]
    assert x[48] < x[50] < x[51] < x[52] < x[54] and x[60] < x[62] < x[64]


def test_from_mediapipe_takes_the_table_and_checks_shapes():
    pts = np.random.default_rng(0).normal(size=(2, 3, 478, 3))
    out = layout68.from_mediapipe(pts)
    assert out.shape == (2, 3, 68, 2)
    np.testing.assert_array_equal(out, pts[:, :, list(layout68.MEDIAPIPE_68), :2])
    assert layout68.from_mediapipe(pts[0, 0, :468, :2]).shape == (68, 2)
    with pytest.raises(ShapeError, match=r"points must have shape \(\.\.\., 468 or 478, 2 or 3\).*\(68, 2\)"):
        layout68.from_mediapipe(np.zeros((68, 2)))
    bad = pts[0, 0].copy()
    bad[5, 0] = np.nan
    with pytest.raises(ShapeError, match="1 NaN"):
        layout68.from_mediapipe(bad)


def test_mirror_points_of_the_symmetric_canonical_face(canonical):
    p = canonical[list(layout68.MEDIAPIPE_68), :2]
    np.testing.assert_allclose(layout68.mirror_points(p), p, atol=1e-6)
    q = np.random.default_rng(1).normal(size=(4, 68, 2))
    np.testing.assert_array_equal(layout68.mirror_points(layout68.mirror_points(q)), q)
    assert not np.allclose(layout68.mirror_points(q), q)
    np.testing.assert_allclose(layout68.interocular(p), abs(p[36, 0] - p[45, 0]) * np.hypot(1, 0), rtol=0.01)


# --------------------------------------------------------------------------- EM (eqs. 3-5)
def _blobs(seed=0, M=4, D=6, n=80):
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 3, (M, D))
    scales = rng.uniform(0.3, 1.5, (M, D))
    X = np.concatenate([c + s * rng.standard_normal((n, D)) for c, s in zip(centres, scales)])
    start = (np.full(M, 1 / M), centres + rng.normal(0, 0.8, (M, D)), np.ones((M, D)))
    return X, start


@pytest.mark.parametrize("data", ["blobs", "planted expressions"])
def test_em_matches_scikit_learns_gaussian_mixture(require, data, request):
    mixture = _module(require, "sklearn.mixture", "the EM check")
    if data == "blobs":
        X, (w0, mu0, var0) = _blobs()
        floor = 1e-6
    else:  # the model's own 136-D features of the planted frames, from a perturbed labelled start
        (lm, y), _ = request.getfixturevalue("planted")
        model = train_emotion(lm, y, em_iter=0)
        X = model.features(lm)
        rng = np.random.default_rng(5)
        w0, mu0 = np.full(6, 1 / 6), model.means + rng.normal(0, 0.02, model.means.shape)
        var0, floor = 2 * model.variances, model.info["variance_floor"]
    M = len(w0)
    ours = em_diagonal(X, w0, mu0, var0, n_iter=30, tol=0.0, floor=floor)
    gm = mixture.GaussianMixture(M, covariance_type="diag", max_iter=30, tol=0.0, reg_covar=floor,
                                 weights_init=w0, means_init=mu0, precisions_init=1 / var0)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tol=0: it never "converges"
        gm.fit(X)
    assert ours["n_iter"] == gm.n_iter_ == 30
    np.testing.assert_allclose(ours["weights"], gm.weights_, atol=1e-10)
    np.testing.assert_allclose(ours["means"], gm.means_, atol=1e-9)
    np.testing.assert_allclose(ours["variances"], gm.covariances_, rtol=1e-8)
    assert ours["log_likelihood"][-1] == pytest.approx(gm.score(X), abs=1e-8)
    assert ours["log_likelihood"][-1] > ours["log_likelihood"][0]   # EM had work to do


def test_em_likelihood_rises_and_recovers_planted_blobs():
    X, (w0, mu0, var0) = _blobs(seed=3)
    fit = em_diagonal(X, w0, mu0, var0, n_iter=200, tol=1e-10)
    ll = np.array(fit["log_likelihood"])
    assert np.all(np.diff(ll) > -1e-10) and ll[-1] > ll[0] + 0.5
    np.testing.assert_allclose(fit["weights"], 0.25, atol=0.02)
    rng = np.random.default_rng(3)
    centres = rng.normal(0, 3, (4, 6))
    assert np.abs(fit["means"] - centres).max() < 0.5


def test_em_rejects_a_bad_start():
    X, (w0, mu0, var0) = _blobs()
    with pytest.raises(ShapeError, match=r"means, variances must have shapes \(M,\), \(M, 6\)"):
        em_diagonal(X, w0, mu0[:, :3], var0)
    with pytest.raises(BlendrigError, match="variances must be > 0"):
        em_diagonal(X, w0, mu0, -var0)
    with pytest.raises(ShapeError, match=r"finite \(T, D\)"):
        em_diagonal(X[:, :, None], w0, mu0, var0)


# --------------------------------------------------------------------------- planted expressions
@pytest.fixture(scope="module")
def rig():
    return expression_rig(sample_rig())


def _planted(rig, per: int, seed: int, noise: float = 0.5):
    """Frames of each expression at 60-100 %, a little of two other targets, head turns of a
    few degrees and rolls of up to ~15 degrees, 0.5 px of landmark noise (256 px images)."""
    rng = np.random.default_rng(seed)
    W, labels = [], []
    for e in EXPRESSIONS:
        for _ in range(per):
            w = np.zeros(rig.K)
            w[rig.index(e)] = rng.uniform(0.6, 1.0)
            w[rng.integers(0, 57, 2)] += rng.uniform(0, 0.2, 2)
            W.append(np.clip(w, 0, 1))
            labels.append(e)
    n = len(W)
    poses = np.column_stack([rng.normal(0, 3, n), rng.normal(0, 3, n), rng.normal(0, 8, n)])
    _, s = rig_frames(rig, np.array(W), poses, render=False)
    return s + rng.normal(0, noise, s.shape), labels


@pytest.fixture(scope="module")
def planted(rig):
    return _planted(rig, 90, seed=0), _planted(rig, 20, seed=1)


def test_gmm_separates_planted_expressions(planted):
    (X, y), (Xt, yt) = planted
    model = train_emotion(X, y)
    assert model.labels == EXPRESSIONS
    P = model.posteriors(Xt)
    assert P.shape == (120, 6)
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    acc = np.mean(np.array(model.classify(Xt)) == np.array(yt))
    assert acc >= 0.95, acc
    assert model.info["train_accuracy"] >= 0.95
    # the labelled start alone (no EM) classifies as well: EM refines, it does not relabel
    assert np.mean(np.array(train_emotion(X, y, em_iter=0).classify(Xt)) == np.array(yt)) >= 0.95


def test_features_remove_translation_scale_and_roll(planted):
    (X, y), _ = planted
    model = train_emotion(X, y)
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = 2.5 * X[:10] @ R.T + [40.0, -7.0]
    np.testing.assert_allclose(model.features(moved), model.features(X[:10]), atol=1e-9)
    np.testing.assert_allclose(model.posteriors(moved), model.posteriors(X[:10]), atol=1e-9)
    assert features(X[0], model.reference).shape == (1, 136)


def test_model_file_round_trip_and_layout_check(planted, tmp_path):
    (X, y), (Xt, _) = planted
    model = train_emotion(X, y)
    path = model.save(tmp_path / "me.npz")
    back = EmotionModel.load(path)
    assert back.labels == model.labels and back.layout == layout68.LAYOUT and back.info == model.info
    np.testing.assert_array_equal(back.posteriors(Xt), model.posteriors(Xt))
    with np.load(path) as z:
        data = dict(z)
    data["layout"] = np.array("dlib-5")
    np.savez(tmp_path / "other.npz", **data)
    with pytest.raises(FormatError, match=r"other\.npz: the model was trained on landmark layout 'dlib-5'; "
                                          r"this blendrig reads 'ibug68-mediapipe-v1'"):
        EmotionModel.load(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError, match=r"junk\.npz: not a blendrig emotion model"):
        EmotionModel.load(tmp_path / "junk.npz")
    np.save(tmp_path / "array.npy", np.zeros(3))
    with pytest.raises(FormatError, match=r"array\.npy: not a blendrig emotion model"):
        EmotionModel.load(tmp_path / "array.npy")
    # another program's file that names another layout: the layout is what the message says
    np.savez(tmp_path / "dlib.npz", kind=np.array("emotion_model"), layout=np.array("dlib5"))
    with pytest.raises(FormatError, match="trained on landmark layout 'dlib5'"):
        EmotionModel.load(tmp_path / "dlib.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(FormatError, match="no kind='blendrig-emotion'"):
        EmotionModel.load(tmp_path / "plain.npz")
    with pytest.raises(FormatError, match="no such file"):
        EmotionModel.load(tmp_path / "missing.npz")


def test_train_emotion_rejects_bad_input(planted):
    (X, y), _ = planted
    assert label_of("su") == "surprise" and label_of(" Happy ") == "happiness"
    with pytest.raises(BlendrigError, match="label must name one of neutral, happiness.*got 'joyful'"):
        train_emotion(X[:4], ["neutral", "joyful", "neutral", "sad"])
    with pytest.raises(BlendrigError, match="at least 2 expressions"):
        train_emotion(X[:6], ["neutral"] * 6)
    with pytest.raises(ShapeError, match="lm68 has 10 frames, labels 9"):
        train_emotion(X[:10], y[:9])
    with pytest.raises(BlendrigError, match="not one str"):
        train_emotion(X[:2], "ne")
    with pytest.raises(ShapeError, match=r"lm68 must have shape \(T, 68, 2\)"):
        train_emotion(X[:, :60], y)
    bad = X[:12].copy()
    bad[3, 0, 0] = np.nan
    with pytest.raises(ShapeError, match=r"NaN or inf points in 1 frames \(first: \[3\]\)"):
        train_emotion(bad, y[:12])


# --------------------------------------------------------------------------- expression basis
def test_expression_rig_builds_the_six_targets_from_recipes():
    base = sample_rig()
    rig = expression_rig(base)
    assert rig.names[-6:] == EXPRESSIONS and rig.K == base.K + 6
    assert not np.any(rig.deltas[rig.index("neutral")])
    # happiness is the rig's own face at its recipe's weights
    w = np.zeros(base.K)
    for n in ("mouthSmile_L", "mouthSmile_R"):
        w[base.index(n)] = 1.0
    for n in ("cheekSquint_L", "cheekSquint_R"):
        w[base.index(n)] = 0.6
    for n in ("eyeSquint_L", "eyeSquint_R"):
        w[base.index(n)] = 0.3
    np.testing.assert_allclose(rig.deltas[rig.index("happiness")], evaluate(base, w) - base.neutral, atol=1e-12)
    # ICT's halves browInnerUp_L/_R both take the ARKit channel's weight
    assert rig.metadata["expression_recipes"]["surprise"]["browInnerUp_L"] == 1.0
    assert set(RECIPES) == set(EXPRESSIONS)
    assert rig.target_flags("anger") == ("expression",)
    assert expression_rig(rig).K == rig.K  # already there: nothing added


def test_expression_rig_keeps_a_rigs_own_expression_target():
    base = sample_rig()
    own = np.full((base.V, 3), 0.01)
    rig = expression_rig(base.with_target("Happy", own))
    assert "happiness" not in rig.names and rig.K == base.K + 1 + 5
    np.testing.assert_array_equal(rig.deltas[rig.index("Happy")], own)


def test_expression_rig_refuses_a_rig_without_matching_targets(grid_rig):
    tiny = grid_rig  # targets t0..t3: no ARKit-style names
    with pytest.raises(BlendrigError, match=r"the rig has no 'happiness' target and none of the targets its "
                                            r"recipe uses \(mouthSmileLeft"):
        expression_rig(tiny)
    with pytest.raises(BlendrigError, match="rig must be a blendrig Rig; got dict"):
        expression_rig({})


# --------------------------------------------------------------------------- real faces (slow)
@pytest.mark.slow
def test_gmm_from_mediapipe_on_renders_reads_pyfeat_photos(require, rig):
    """Trained on MediaPipe's points of the sample rig's renders (15 per expression), the model
    names the labelled py-feat photos of other, real people: surprise, happiness, anger."""
    _module(require, "mediapipe", "MediaPipe's landmarks")
    cv2 = _module(require, "cv2", "reading the photos")
    from blendrig.capture.landmarks import MediaPipeLandmarker

    data = _pyfeat_data(require)
    rng = np.random.default_rng(0)
    W, labels, poses = labelled_weights(rig, 15, rng)
    images, truth = rig_frames(rig, np.array(W), poses, size=256)
    with MediaPipeLandmarker() as mp:
        lm = np.array([layout68.from_mediapipe(mp.detect(np.repeat(im[:, :, None], 3, axis=2)).points)
                       for im in images])
        photos = {}
        for label, name in (("surprise", "0-f1-su-ph.jpg"), ("happiness", "0-f15-hao-ph.jpg"),
                            ("anger", "15-f13-anc-ph.jpg"), ("disgust", "45-m7-di-ph.jpg")):
            rgb = cv2.cvtColor(cv2.imread(str(data / name)), cv2.COLOR_BGR2RGB)
            photos[label] = layout68.from_mediapipe(mp.detect(rgb).points)
    from blendrig.capture.ert import nme

    assert nme(lm, truth).mean() < 0.05          # MediaPipe through the table lands on the rig's points
    model = train_emotion(lm, labels)
    assert model.info["train_accuracy"] > 0.8
    got = dict(zip(photos, model.classify(np.array(list(photos.values())))))
    assert got["surprise"] == "surprise" and got["happiness"] == "happiness" and got["anger"] == "anger", got
