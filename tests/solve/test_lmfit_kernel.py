"""The compiled landmark fit: its Jacobian against finite differences of its own projection,
and its fit against planted weights and poses."""

import numpy as np
import pytest

from blendrig.solve._lmfit_kernel import OK, _cost, _jacobian, _rotation, lm_frame
from blendrig.transform import rotation_from_vector

CAMERAS = {"weak": np.zeros(4), "perspective": np.array([800.0, 790.0, 320.0, 240.0])}


def _problem(seed, cam):
    rng = np.random.default_rng(seed)
    L, K = 30, 7
    b0 = rng.normal(size=(L, 3))
    D = np.ascontiguousarray(rng.normal(scale=0.3, size=(L, 3, K)))
    w = rng.random(K) * 0.8 + 0.1
    R = rotation_from_vector(rng.normal(scale=0.3, size=3))
    if cam[0] > 0:
        t, s = np.array([0.2, -0.1, 12.0]), 1.0
    else:
        t, s = np.array([300.0, 200.0, 0.0]), 40.0
    return b0, D, w, R, t, s


def _residuals(b0, D, w, R, t, s, cam):
    L = b0.shape[0]
    r = np.empty(2 * L)
    _cost(b0, D, np.zeros((L, 2)), w, R, t, s, 0.0, np.zeros(D.shape[2]), cam, np.empty((L, 3)), r)
    return r


@pytest.mark.parametrize("camera", sorted(CAMERAS))
def test_jacobian_matches_finite_differences(camera):
    cam = CAMERAS[camera]
    b0, D, w, R, t, s = _problem(1, cam)
    L, K = b0.shape[0], D.shape[2]
    Y = np.empty((L, 3))
    _cost(b0, D, np.zeros((L, 2)), w, R, t, s, 0.0, np.zeros(K), cam, Y, np.empty(2 * L))
    J = np.empty((K + 6, 2 * L))
    _jacobian(D, R, t, s, cam, Y, J)
    h = 1e-6
    for c in range(K + 6):
        def moved(e):
            w2, R2, t2, s2 = w.copy(), R, t.copy(), s
            if c < K:
                w2[c] += e
            elif c < K + 3:
                dR = np.empty((3, 3))
                v = np.zeros(3)
                v[c - K] = e
                _rotation(v, dR)
                R2 = dR @ R
            elif cam[0] > 0:
                t2[c - K - 3] += e
            elif c == K + 3:
                s2 = s * np.exp(e)
            else:
                t2[c - K - 4] += e
            return _residuals(b0, D, w2, R2, t2, s2, cam)
        fd = (moved(h) - moved(-h)) / (2 * h)
        np.testing.assert_allclose(J[c], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


def test_rotation_is_rodrigues():
    rng = np.random.default_rng(0)
    out = np.empty((3, 3))
    for v in [np.zeros(3), np.array([1e-9, 0, 0]), *rng.normal(size=(5, 3))]:
        _rotation(v, out)
        np.testing.assert_allclose(out, rotation_from_vector(v), atol=1e-12)


@pytest.mark.parametrize("camera", sorted(CAMERAS))
def test_fit_recovers_planted_weights_and_pose(camera):
    cam = CAMERAS[camera]
    b0, D, w_true, R_true, t_true, s_true = _problem(2, cam)
    L, K = b0.shape[0], D.shape[2]
    pts = _residuals(b0, D, w_true, R_true, t_true, s_true, cam).reshape(L, 2)  # r = proj − 0
    # start off the truth: weights at 0.5, the pose turned by ~6 degrees
    w = np.full(K, 0.5)
    R = rotation_from_vector(np.array([0.1, 0.0, 0.05])) @ R_true
    t = t_true * (1.02 if cam[0] > 0 else 1.0) + (np.array([0, 0, 0.0]) if cam[0] > 0 else np.array([3.0, -2.0, 0]))
    r = np.empty(2 * L)
    status, s, it, ok = lm_frame(b0, D, pts, w, R, t, s_true * 1.05, np.zeros(K), np.ones(K), 0.0,
                                 np.zeros(K), 100, 1e-14, cam, r)
    assert status == OK and ok
    np.testing.assert_allclose(w, w_true, atol=1e-5)
    np.testing.assert_allclose(R, R_true, atol=1e-6)
    assert np.abs(r).max() < 1e-5


def test_fit_keeps_weights_in_their_bounds():
    cam = CAMERAS["weak"]
    b0, D, w_true, R, t, s = _problem(3, cam)
    w_true[:3] = [1.6, -0.4, 0.9]  # outside [0, 1] for two of them
    L, K = b0.shape[0], D.shape[2]
    pts = _residuals(b0, D, w_true, R, t, s, cam).reshape(L, 2)
    w = np.full(K, 0.5)
    r = np.empty(2 * L)
    lm_frame(b0, D, pts, w, R.copy(), t.copy(), s, np.zeros(K), np.ones(K), 0.0, np.zeros(K), 100,
             1e-14, cam, r)
    assert w.min() >= 0.0 and w.max() <= 1.0
    assert w[0] == pytest.approx(1.0) and w[1] == pytest.approx(0.0)
