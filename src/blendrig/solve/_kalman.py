"""The Kalman filter's and RTS smoother's per-channel recursions, compiled with numba (private;
:mod:`blendrig.solve.filters` loads this module on its first filtering call, so importing the
filters' names and defaults loads no compiled code). The model is in filters.py's docstring.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["forward", "backward"]


@njit(cache=True, nogil=True)
def forward(z, dt, q, r, keep):
    """Filter every channel. Returns filtered (x, v, P) and, when ``keep``, the predictions
    and the phase (0 before any sample, 1 after one, 2 running) the smoother needs."""
    T, K = z.shape
    xf = np.full((T, K), np.nan)
    vf = np.full((T, K), np.nan)
    n = T if keep else 1
    Pf = np.zeros((n, K, 3))
    xp = np.zeros((n, K))
    vp = np.zeros((n, K))
    Pp = np.zeros((n, K, 3))
    phase = np.zeros((n, K), np.int8)
    for k in range(K):
        ph = 0
        x = v = p00 = p01 = p11 = 0.0
        z0 = tau = 0.0
        qk, rk = q[k], r[k]
        for t in range(T):
            zt = z[t, k]
            ok = np.isfinite(zt)
            h = dt[t]
            if ph == 2:
                # predict: P <- F P Fᵀ + Q
                x = x + h * v
                a = p00 + 2.0 * h * p01 + h * h * p11 + qk * h * h * h / 3.0
                b = p01 + h * p11 + qk * h * h / 2.0
                c = p11 + qk * h
                p00, p01, p11 = a, b, c
                if keep:
                    xp[t, k], vp[t, k] = x, v
                    Pp[t, k, 0], Pp[t, k, 1], Pp[t, k, 2] = p00, p01, p11
                if ok:
                    s = p00 + rk
                    g0 = p00 / s
                    g1 = p01 / s
                    y = zt - x
                    x += g0 * y
                    v += g1 * y
                    a = (1.0 - g0) * p00
                    b = (1.0 - g0) * p01
                    c = p11 - g1 * p01
                    p00, p01, p11 = a, b, c
            elif ph == 1:
                tau += h
                if ok:
                    # two-point start with a diffuse velocity prior: exact posterior covariance
                    v = (zt - z0) / tau
                    x = zt
                    qxx = qk * tau ** 3 / 3.0
                    qxv = qk * tau ** 2 / 2.0
                    qvv = qk * tau
                    p00 = rk
                    p01 = rk / tau
                    p11 = (2.0 * rk + qxx) / (tau * tau) - 2.0 * qxv / tau + qvv
                    ph = 2
                else:
                    x, v = z0, 0.0
            else:
                if ok:
                    x, v, z0, tau = zt, 0.0, zt, 0.0
                    ph = 1
            if ph > 0:
                xf[t, k], vf[t, k] = x, v
            if keep:
                Pf[t, k, 0], Pf[t, k, 1], Pf[t, k, 2] = p00, p01, p11
                phase[t, k] = ph
    return xf, vf, Pf, xp, vp, Pp, phase


@njit(cache=True, nogil=True)
def backward(xf, vf, Pf, xp, vp, Pp, phase, dt):
    """RTS means: xs_t = xf_t + C_t (xs_{t+1} − xp_{t+1}), C_t = Pf_t Fᵀ Pp_{t+1}⁻¹."""
    T, K = xf.shape
    xs = xf.copy()
    vs = vf.copy()
    for k in range(K):
        start = -1  # first running frame of this channel
        for t in range(T - 2, -1, -1):
            if phase[t, k] != 2:
                continue
            start = t
            h = dt[t + 1]
            a, b, c = Pf[t, k, 0], Pf[t, k, 1], Pf[t, k, 2]
            # Pf Fᵀ = [[a + h b, b], [b + h c, c]]
            m00, m01, m10, m11 = a + h * b, b, b + h * c, c
            e, f, g = Pp[t + 1, k, 0], Pp[t + 1, k, 1], Pp[t + 1, k, 2]
            det = e * g - f * f
            if det <= 1e-300:
                det = 1e-300
            i00, i01, i11 = g / det, -f / det, e / det
            c00 = m00 * i00 + m01 * i01
            c01 = m00 * i01 + m01 * i11
            c10 = m10 * i00 + m11 * i01
            c11 = m10 * i01 + m11 * i11
            dx = xs[t + 1, k] - xp[t + 1, k]
            dv = vs[t + 1, k] - vp[t + 1, k]
            xs[t, k] = xf[t, k] + c00 * dx + c01 * dv
            vs[t, k] = vf[t, k] + c10 * dx + c11 * dv
        if phase[T - 1, k] == 2 and start < 0:
            start = T - 1
        if start > 0:
            # frames before the second sample: the smoothed motion extrapolated back (exact for
            # q = 0, where RTS is a straight-line fit)
            elapsed = 0.0
            for t in range(start - 1, -1, -1):
                elapsed += dt[t + 1]
                if phase[t, k] > 0:  # before the first sample stays NaN
                    xs[t, k] = xs[start, k] - vs[start, k] * elapsed
                    vs[t, k] = vs[start, k]
    return xs, vs
