"""Issue 28, part 4 for capture: ``paper=True`` / ``blendrig capture --paper`` is paper 004's
method as written. On planted data the preset gives what the paper's equations give: eq. 1's
posteriors as the weights, eqs. 3-5's EM without a floor, Viola-Jones on every frame, and a
Kalman filter over the weights (written out here, independently of the code)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from blendrig.capture.drivers import EmotionDriver, make_driver
from blendrig.capture.emotion import PAPER_FLOOR, features, train_emotion
from blendrig.capture.landmarks import FaceObservation
from blendrig.capture.paper import PAPER_DETECT_EVERY, PAPER_SMOOTH, paper_capture
from blendrig.testing.planted_emotion import planted_expressions, planted_transition
from blendrig.capture.sources import ArraySource
from blendrig.data import sample_rig
from blendrig.errors import BlendrigError
from blendrig.solve.filters import DEFAULT_MEASUREMENT_NOISE, DEFAULT_PROCESS_NOISE


@pytest.fixture(scope="module")
def base():
    return sample_rig()


@pytest.fixture(scope="module")
def data(base):
    X, y, _, _ = planted_expressions(base, 60, seed=7)
    return X, y


@pytest.fixture(scope="module")
def paper_model(data):
    return train_emotion(*data, paper=True)


def eq1(model, lm):
    """Pr(i | x, lambda) = w_i g(x | mu_i, Sigma_i) / sum_j w_j g(x | mu_j, Sigma_j), diagonal
    Sigma, written out in the log domain."""
    x = features(lm, model.reference)
    logg = np.stack([-0.5 * np.sum(np.log(2 * np.pi * v) + (x - m) ** 2 / v, axis=1)
                     for m, v in zip(model.means, model.variances)], axis=1)
    a = logg + np.log(model.weights)
    return np.exp(a - logsumexp(a, axis=1, keepdims=True))


def textbook_kalman(z, dt, q, r):
    """Constant-velocity Kalman filter of one channel, started from the first two samples
    (x = the second, v = their difference quotient)."""
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    H = np.array([[1.0, 0.0]])
    out = [z[0]]
    x = np.array([z[1], (z[1] - z[0]) / dt])
    P = np.array([[r, r / dt], [r / dt, 2 * r / dt ** 2]]) + np.array(
        [[0, 0], [0, (q * dt ** 3 / 3) / dt ** 2 - 2 * (q * dt ** 2 / 2) / dt + q * dt]])
    out.append(x[0])
    for zt in z[2:]:
        x = F @ x
        P = F @ P @ F.T + Q
        K = P @ H.T / (H @ P @ H.T + r)
        x = x + (K * (zt - H @ x)).ravel()
        P = (np.eye(2) - K @ H) @ P
        out.append(x[0])
    return np.array(out)


def test_paper_posteriors_are_eq1(paper_model, base):
    lm, _ = planted_transition(base, "happiness", "surprise", 400, seed=1, noise=0.0, pose_sd=(0, 0, 0))
    drv = EmotionDriver(base, paper_model, paper=True)
    got = np.array([drv.step(FaceObservation(p, "ibug68", np.zeros(4)))[0] for p in lm])
    cols = [drv.rig.index(e) for e in paper_model.labels]
    want = eq1(paper_model, lm)
    np.testing.assert_allclose(got[:, cols], want, atol=1e-9)
    # frames where the components share the frame: the check is not only of zeros and ones
    assert np.any((want.max(axis=1) < 0.99)), want.max(axis=1).min()
    assert make_driver("emotion", base, model=paper_model, paper=True).weights == "posterior"
    with pytest.raises(BlendrigError, match="paper=True is paper 004's emotion driver; got driver 'arkit'"):
        make_driver("arkit", base, paper=True)


def test_paper_training_is_eqs_3_to_5_without_a_floor(data):
    X, y = data
    one = train_emotion(X, y, paper=True, em_iter=1, tol=0.0)
    ref = one.reference
    x = features(X, ref)
    labels = list(one.labels)
    floor = PAPER_FLOOR * x.var(axis=0).mean()
    lab = np.array([labels.index(e) for e in y])
    # the labelled start, then one EM step: E (eq. 1), M (eqs. 3, 4, 5)
    w = np.bincount(lab) / len(x)
    mu = np.stack([x[lab == i].mean(0) for i in range(6)])
    var = np.stack([x[lab == i].var(0) for i in range(6)]) + floor
    logg = np.stack([-0.5 * np.sum(np.log(2 * np.pi * v) + (x - m) ** 2 / v, axis=1) for m, v in zip(mu, var)], 1)
    a = logg + np.log(w)
    resp = np.exp(a - logsumexp(a, axis=1, keepdims=True))
    n = resp.sum(0)
    w1 = n / len(x)
    mu1 = resp.T @ x / n[:, None]
    var1 = resp.T @ x ** 2 / n[:, None] - mu1 ** 2 + floor
    np.testing.assert_allclose(one.weights, w1, atol=1e-12)
    np.testing.assert_allclose(one.means, mu1, atol=1e-10)
    np.testing.assert_allclose(one.variances, var1, rtol=1e-6, atol=1e-14)
    assert one.info["paper"] is True and one.info["variance_floor"] == pytest.approx(floor)
    default = train_emotion(X, y)
    assert default.info["variance_floor"] > 1e6 * floor and default.info["paper"] is False


class _Fixed:
    """The planted frame's own points as the landmarker (the paper's tracker's place)."""

    layout = "ibug68"

    def __init__(self, points):
        self.points, self.i, self.boxes = points, 0, []

    def detect(self, image, box=None):
        self.boxes.append(box)
        p = self.points[self.i]
        self.i += 1
        return FaceObservation(p, "ibug68", np.array([0.0, 0.0, 256.0, 256.0]))


class _CountingDetector:
    def __init__(self):
        self.calls = 0

    def detect(self, image):
        self.calls += 1
        return np.array([[10.0, 10.0, 200.0, 200.0]])


def test_paper_capture_is_eq1_then_the_kalman_filter(paper_model, base):
    T, fps = 60, 30.0
    lm, _ = planted_transition(base, "neutral", "surprise", T, seed=2, noise=0.3)
    detector, marks = _CountingDetector(), _Fixed(lm)
    src = ArraySource(np.zeros((T, 8, 8, 3), np.uint8), fps=fps)
    res = paper_capture(src, base, paper_model, marks, detector=detector)
    assert detector.calls == T and PAPER_DETECT_EVERY == 1 and PAPER_SMOOTH == "kalman"  # Viola-Jones every frame
    assert all(b is not None for b in marks.boxes)
    drv = EmotionDriver(base, paper_model, paper=True)
    assert res.names == drv.rig.names
    post = eq1(paper_model, lm)
    for j, e in enumerate(paper_model.labels):
        want = np.clip(textbook_kalman(post[:, j], 1 / fps, DEFAULT_PROCESS_NOISE, DEFAULT_MEASUREMENT_NOISE), 0, 1)
        np.testing.assert_allclose(res.weights[:, drv.rig.index(e)], want, atol=1e-9, err_msg=e)
    with pytest.raises(BlendrigError, match="landmarks must be the paper's LandmarkTracker"):
        paper_capture(src, base, paper_model, object())


def test_capture_cli_paper_checks_its_inputs(cli, tmp_path, paper_model):
    folder = tmp_path / "imgs"
    folder.mkdir()
    model = paper_model.save(tmp_path / "me.npz")
    (tmp_path / "tr.npz").write_bytes(b"")
    for argv, msg in [
        ([], "--paper needs --model MODEL.npz"),
        (["--model", model], "--paper needs the paper's regression-tree landmarks: --tracker TRACKER.npz"),
        (["--model", model, "--tracker", tmp_path / "tr.npz", "--driver", "arkit"],
         "--paper is paper 004's emotion driver; drop --driver arkit"),
    ]:
        code, out, err = cli("capture", "--images", folder, "--sample", "--paper", "-o", tmp_path / "w.csv", *argv)
        assert code == 2 and msg in err and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "w.csv").exists()


def test_capture_cli_paper_notes_a_model_that_is_not_the_papers(cli, tmp_path, data):
    from blendrig.capture.emotion import fit_expression_recipes

    X, y = data
    plain = train_emotion(X, y)
    plain.save(tmp_path / "plain.npz")
    (tmp_path / "tr.npz").write_bytes(b"")
    folder = tmp_path / "imgs"
    folder.mkdir()
    code, out, err = cli("capture", "--images", folder, "--sample", "--paper", "--model", tmp_path / "plain.npz",
                         "--tracker", tmp_path / "tr.npz", "-o", tmp_path / "w.csv", "-v")
    assert code == 2                                   # the empty tracker file is refused after the notes
    assert "trained with the default variance floor" in err and "no expression shapes of the subject" in err
    paper = train_emotion(X, y, paper=True)
    paper.recipes = fit_expression_recipes(paper, sample_rig())
    paper.save(tmp_path / "paper.npz")
    code, out, err = cli("capture", "--images", folder, "--sample", "--paper", "--model", tmp_path / "paper.npz",
                         "--tracker", tmp_path / "tr.npz", "-o", tmp_path / "w.csv", "-v")
    assert code == 2 and "variance floor" not in err and "no expression shapes" not in err
