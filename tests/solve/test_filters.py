"""Kalman filter and RTS smoother over weight curves."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.errors import BlendrigError, ShapeError
from blendrig.solve.filters import kalman_filter, rts_smoother, smooth_animation, smooth_weights


def naive_kalman(z, dt, q, r):
    """Textbook matrix-form filter + RTS for one channel, same two-point start (for comparison)."""
    T = len(z)
    F = lambda h: np.array([[1.0, h], [0.0, 1.0]])  # noqa: E731
    Q = lambda h: q * np.array([[h ** 3 / 3, h ** 2 / 2], [h ** 2 / 2, h]])  # noqa: E731
    H = np.array([[1.0, 0.0]])
    h = dt
    Pq = Q(h)
    x = np.array([z[1], (z[1] - z[0]) / h])
    P = np.array([[r, r / h], [r / h, (2 * r + Pq[0, 0]) / h ** 2 - 2 * Pq[0, 1] / h + Pq[1, 1]]])
    filt, pred, predP, filtP = [None, x], [None, None], [None, None], [None, P]
    for t in range(2, T):
        xp = F(h) @ x
        Pp = F(h) @ P @ F(h).T + Q(h)
        S = H @ Pp @ H.T + r
        G = Pp @ H.T / S
        x = xp + (G * (z[t] - H @ xp)).ravel()
        P = (np.eye(2) - G @ H) @ Pp
        filt.append(x), pred.append(xp), predP.append(Pp), filtP.append(P)
    sm = [None] * T
    sm[T - 1] = filt[T - 1]
    for t in range(T - 2, 0, -1):
        C = filtP[t] @ F(h).T @ np.linalg.inv(predP[t + 1])
        sm[t] = filt[t] + C @ (sm[t + 1] - pred[t + 1])
    sm[0] = np.array([sm[1][0] - sm[1][1] * h, sm[1][1]])
    f = np.array([z[0]] + [s[0] for s in filt[1:]])
    return f, np.array([s[0] for s in sm])


def test_matches_textbook_matrix_form_per_channel():
    rng = np.random.default_rng(0)
    W = np.cumsum(rng.normal(scale=0.05, size=(60, 3)), axis=0)
    q, r = np.array([5.0, 50.0, 500.0]), np.array([1e-3, 2e-3, 1e-2])
    f = kalman_filter(W, fps=30, process_noise=q, measurement_noise=r)
    s = rts_smoother(W, fps=30, process_noise=q, measurement_noise=r)
    for k in range(3):
        nf, ns = naive_kalman(W[:, k], 1 / 30, q[k], r[k])
        np.testing.assert_allclose(f[:, k], nf, atol=1e-10)
        np.testing.assert_allclose(s[:, k], ns, atol=1e-10)


def test_exact_on_noiseless_constant_velocity():
    t = np.sort(np.random.default_rng(1).uniform(0, 3, 90))  # uneven times
    t = np.unique(t)
    W = np.stack([0.2 + 0.3 * t, 1.0 - 0.25 * t, np.full_like(t, 0.5)], axis=1)
    for fn in (kalman_filter, rts_smoother):
        out = fn(W, times=t, process_noise=10.0, measurement_noise=1e-2)
        np.testing.assert_allclose(out[1:], W[1:], atol=1e-9)
    np.testing.assert_allclose(rts_smoother(W, times=t)[0], W[0], atol=1e-9)


def test_filter_reduces_noise_and_smoother_more():
    rng = np.random.default_rng(2)
    t = np.arange(600) / 30.0
    clean = 0.5 + 0.3 * np.sin(2 * np.pi * 0.4 * t)[:, None] * np.array([1.0, -0.6, 0.3]) \
        + 0.1 * np.sin(2 * np.pi * 0.13 * t + 1.0)[:, None]
    noisy = clean + rng.normal(scale=0.05, size=clean.shape)
    rms = lambda a: np.sqrt(np.mean((a - clean)[10:] ** 2))  # noqa: E731
    f = kalman_filter(noisy, times=t, process_noise=1.0, measurement_noise=0.05 ** 2)
    s = rts_smoother(noisy, times=t, process_noise=1.0, measurement_noise=0.05 ** 2)
    assert rms(f) < 0.65 * rms(noisy)
    assert rms(s) < 0.6 * rms(f)
    assert rms(s) < 0.5 * rms(noisy)


def steady_gain(q, r, h, n=2000):
    """Steady-state Kalman gain of the constant-velocity model by iterating the Riccati map."""
    F = np.array([[1.0, h], [0.0, 1.0]])
    Q = q * np.array([[h ** 3 / 3, h ** 2 / 2], [h ** 2 / 2, h]])
    P = np.eye(2)
    for _ in range(n):
        Pp = F @ P @ F.T + Q
        G = Pp[:, 0] / (Pp[0, 0] + r)
        P = Pp - np.outer(G, Pp[0])
    return G


@pytest.mark.parametrize("q", [0.01, 1.0, 1000.0])
def test_step_is_followed_with_the_steady_state_lag(q):
    h, r = 1 / 30, 1e-3
    z = np.zeros(400)
    z[300:] = 1.0
    out = kalman_filter(z, fps=30, process_noise=q, measurement_noise=r)
    # the alpha-beta tracker with the steady-state gains: the expected response from rest
    a, b = steady_gain(q, r, h)
    x, v, expect = 0.0, 0.0, []
    for zt in z[300:]:
        x, v = x + h * v, v
        y = zt - x
        x, v = x + a * y, v + b * y
        expect.append(x)
    np.testing.assert_allclose(out[300:], expect, atol=1e-6)
    assert abs(out[299]) < 1e-9
    half = int(np.argmax(out[300:] >= 0.5))
    assert half == int(np.argmax(np.array(expect) >= 0.5))
    # the lag grows as the process noise shrinks relative to the measurement noise
    assert half == {0.01: 3, 1.0: 1, 1000.0: 0}[q]
    assert out.max() > 1.0  # a constant-velocity filter overshoots a step
    # the smoother is not causal: it straddles the step instead of lagging behind it
    s = rts_smoother(z, fps=30, process_noise=q, measurement_noise=r)
    assert s[290] < 0.5 < s[310] and abs(s[299] + s[300] - 1.0) < 0.35


def test_nan_samples_are_predicted_through_and_limits_clip():
    t = np.arange(50) / 30
    W = np.stack([0.2 + 0.5 * t, 0.8 + 0 * t], axis=1)
    W[10:15, 0] = np.nan
    W[:3, 1] = np.nan
    out = kalman_filter(W, fps=30)
    np.testing.assert_allclose(out[10:15, 0], 0.2 + 0.5 * t[10:15], atol=1e-9)  # CV prediction
    assert np.isnan(out[:3, 1]).all() and np.allclose(out[4:, 1], 0.8)
    clipped = rts_smoother(W * 2, fps=30, limits=(0.0, 1.0))
    assert np.nanmax(clipped) <= 1.0 and np.isnan(clipped[:3, 1]).all()
    assert smooth_weights(W, method="kalman").shape == W.shape


def test_smooth_animation_keeps_names_and_times():
    from blendrig.animation import Animation

    rng = np.random.default_rng(3)
    anim = Animation(np.arange(40) / 30, 0.5 + rng.normal(scale=0.05, size=(40, 2)), ("a", "b"))
    out = smooth_animation(anim, limits=(0, 1))
    assert out.names == ("a", "b") and np.array_equal(out.times, anim.times)
    assert out.weights.std(axis=0).max() < anim.weights.std(axis=0).min()


def test_errors():
    W = np.zeros((10, 2))
    with pytest.raises(BlendrigError, match="measurement_noise must be finite and > 0"):
        kalman_filter(W, measurement_noise=0)
    with pytest.raises(ShapeError, match=r"process_noise must be a number or have shape \(2,\)"):
        kalman_filter(W, process_noise=[1, 2, 3])
    with pytest.raises(BlendrigError, match="strictly increasing"):
        rts_smoother(W, times=np.zeros(10))
    with pytest.raises(BlendrigError, match="times or fps, not both"):
        rts_smoother(W, times=np.arange(10), fps=30)
    with pytest.raises(BlendrigError, match="method must be one of"):
        smooth_weights(W, method="butterworth")
    with pytest.raises(BlendrigError, match="min <= max"):
        kalman_filter(W, limits=[[0, 1], [1, 0]])
