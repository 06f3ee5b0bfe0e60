"""Temporal filtering of weight curves: a constant-velocity Kalman filter and the RTS smoother.

Per-frame solves (and classifier probabilities, paper 004 §4: "abrupt expression changes may be
occurred ... we applied Kalman filter [Kalman 1960] which enables us to get smooth transition")
jitter from frame to frame. Each weight channel k is modelled independently as a position x and
a velocity v driven by white-noise acceleration of spectral density q (the "process noise",
weight²/s³), observed with white noise of variance r (the "measurement noise", weight²):

    [x, v]_{t+1} = F [x, v]_t + e,   F = [[1, dt], [0, 1]],
    e ~ N(0, Q),  Q = q [[dt³/3, dt²/2], [dt²/2, dt]],
    z_t = x_t + n,  n ~ N(0, r).

The causal filter is the Kalman recursion (predict, then update with gain P Hᵀ/(H P Hᵀ + r));
the offline smoother is the Rauch–Tung–Striebel backward pass over the filter's predictions.
Each channel starts from its first two valid samples (position = the second sample, velocity =
their difference quotient, with the exact covariance of that estimate) so a noiseless
constant-velocity signal is reproduced exactly from the second sample on. NaN samples (frames
a solver skipped) are predicted through, not used.

Large q / small r follow the data closely; small q / large r smooth more and lag more: the
filter's lag on a step is set by the steady-state gain, which depends on q dt³ / r only.
"""

from __future__ import annotations

import numpy as np

from ..validate import as_array, check_choice
from ..errors import BlendrigError, ShapeError

__all__ = ["kalman_filter", "rts_smoother", "smooth_weights", "smooth_animation", "METHODS"]

METHODS = ("rts", "kalman")
DEFAULT_PROCESS_NOISE = 10.0      # weight² / s³
DEFAULT_MEASUREMENT_NOISE = 2.5e-3  # weight² (a standard deviation of 0.05)
DEFAULT_FPS = 30.0


def _steps(T: int, times, fps) -> np.ndarray:
    """dt per frame (dt[0] unused) from ``times`` (seconds) or ``fps``."""
    if times is not None and fps is not None:
        raise BlendrigError("give times or fps, not both")
    if times is not None:
        t = as_array(times, "times", (T,))
        dt = np.diff(t, prepend=t[:1])
        if np.any(dt[1:] <= 0):
            i = int(np.flatnonzero(dt[1:] <= 0)[0]) + 1
            raise BlendrigError(f"times must be strictly increasing; times[{i}]={t[i]} <= times[{i - 1}]={t[i - 1]}")
        return dt
    fps = DEFAULT_FPS if fps is None else fps
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise BlendrigError(f"fps must be a positive number; got {fps!r}") from None
    if not np.isfinite(fps) or fps <= 0:
        raise BlendrigError(f"fps must be a positive number; got {fps!r}")
    return np.full(T, 1.0 / fps)


def _noise(value, name: str, K: int, positive: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(K, float(arr))
    if arr.shape != (K,):
        raise ShapeError(f"{name} must be a number or have shape ({K},) (one per channel); got {arr.shape}")
    if not np.isfinite(arr).all() or np.any(arr < 0) or (positive and np.any(arr <= 0)):
        raise BlendrigError(f"{name} must be finite and {'> 0' if positive else '>= 0'}; got {value!r}")
    return arr


def _run(weights, times, fps, process_noise, measurement_noise, limits, smooth: bool):
    W = np.asarray(weights, dtype=np.float64)
    single = W.ndim == 1
    if single:
        W = W[:, None]
    if W.ndim != 2:
        raise ShapeError(f"weights must have shape (T, K) or (T,); got {np.shape(weights)}")
    T, K = W.shape
    if np.isinf(W).any():
        raise BlendrigError("weights contain inf; use NaN for missing samples")
    dt = _steps(T, times, fps)
    q = _noise(process_noise, "process_noise", K, positive=False)
    r = _noise(measurement_noise, "measurement_noise", K, positive=True)
    lo = hi = None
    if limits is not None:
        lim = np.asarray(limits, dtype=np.float64)
        if lim.shape == (2,):
            lim = np.broadcast_to(lim, (K, 2))
        if lim.shape != (K, 2) or np.isnan(lim).any():
            raise ShapeError(f"limits must have shape ({K}, 2) or (2,) (min, max); got {np.shape(limits)}")
        if np.any(lim[:, 0] > lim[:, 1]):
            raise BlendrigError("limits must have min <= max for every channel")
        lo, hi = lim[:, 0], lim[:, 1]
    if T == 0:
        return W.copy()
    from ._kalman import backward, forward  # compiled per-channel recursions, loaded on first use

    Z = np.ascontiguousarray(W)
    xf, vf, Pf, xp, vp, Pp, phase = forward(Z, dt, q, r, smooth)
    out = backward(xf, vf, Pf, xp, vp, Pp, phase, dt)[0] if smooth else xf
    if lo is not None:
        out = np.clip(out, lo, hi)  # NaN (channels never observed) stays NaN
    return out[:, 0] if single else out


_PARAMS = """
    Parameters
    ----------
    weights : (T, K) or (T,) array
        Weight curves, one column per channel; NaN marks a missing sample.
    times : (T,) array, optional
        Frame times in seconds (strictly increasing); or give ``fps``.
    fps : float, optional
        Frame rate when ``times`` is not given (default 30).
    process_noise : float or (K,) array
        Spectral density q of the acceleration noise, weight²/s³ (larger follows faster).
    measurement_noise : float or (K,) array
        Variance r of the per-frame noise, weight² (larger smooths more).
    limits : (K, 2) or (2,) array, optional
        Clip the result to [min, max] per channel afterwards (e.g. ``rig.limits``).

    Returns
    -------
    (T, K) or (T,) array
        Channels with no valid sample stay NaN.
"""


def kalman_filter(weights, *, times=None, fps=None, process_noise=DEFAULT_PROCESS_NOISE,
                  measurement_noise=DEFAULT_MEASUREMENT_NOISE, limits=None) -> np.ndarray:
    return _run(weights, times, fps, process_noise, measurement_noise, limits, smooth=False)


def rts_smoother(weights, *, times=None, fps=None, process_noise=DEFAULT_PROCESS_NOISE,
                 measurement_noise=DEFAULT_MEASUREMENT_NOISE, limits=None) -> np.ndarray:
    return _run(weights, times, fps, process_noise, measurement_noise, limits, smooth=True)


kalman_filter.__doc__ = ("Causal constant-velocity Kalman filter of each weight channel (real time: "
                         "frame t uses frames ≤ t only).\n" + _PARAMS)
rts_smoother.__doc__ = ("Offline Rauch–Tung–Striebel smoother: the Kalman filter plus a backward "
                        "pass, so every frame uses the whole take (no lag).\n" + _PARAMS)


def smooth_weights(weights, *, method: str = "rts", **options) -> np.ndarray:
    """:func:`rts_smoother` (``method="rts"``) or :func:`kalman_filter` (``"kalman"``)."""
    check_choice(method, "method", METHODS)
    return (rts_smoother if method == "rts" else kalman_filter)(weights, **options)


def smooth_animation(animation, *, method: str = "rts", process_noise=DEFAULT_PROCESS_NOISE,
                     measurement_noise=DEFAULT_MEASUREMENT_NOISE, limits=None):
    """An :class:`~blendrig.animation.Animation` with its weight curves filtered at its own key
    times (extra channels and names kept; cubic tangents dropped, interpolation made linear)."""
    from dataclasses import replace

    from ..animation import Animation

    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    times = np.asarray(animation.times, dtype=np.float64)
    kw = {"times": times} if len(times) < 2 or np.all(np.diff(times) > 0) else {}
    W = smooth_weights(animation.weights, method=method, process_noise=process_noise,
                       measurement_noise=measurement_noise, limits=limits, **kw)
    interp = "linear" if animation.interpolation == "cubicspline" else animation.interpolation
    return replace(animation, weights=W, interpolation=interp, in_tangents=None, out_tangents=None)
