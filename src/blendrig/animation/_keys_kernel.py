"""The dynamic programme of curve simplification, compiled with numba (private; keys.py).

Keys sit on samples of the dense curve, so a key keeps its sample's value. A segment from key
i to key j is *valid* when the interpolated curve stays within the channel's tolerance at every
sample between them. With linear interpolation the chord slopes that keep the samples i+1..j-1
within tolerance form an interval (a cone from key i) that only narrows as j grows; a chord is
valid iff its slope lies in the cone, and once the cone is empty no longer segment is valid, so
the search from i stops there and the programme is exact (for keys at most ``max_gap`` samples
apart). With glTF's cubic Hermite spline
each key has its own in- and out-tangent, so segments are independent: the two free tangents
of a segment are fitted to its samples by least squares (a faint pull towards the chord slope
makes it well posed for one interior sample) and the segment is valid when the fit is within
tolerance. A segment the cone accepts is valid for the spline too (equal tangents give the
chord). Spline fits are not monotone in j, so the search from i ends after ``patience`` failed
lengths in a row once the cone is empty, or at ``max_gap`` samples; and least squares is not
the minimax fit, so a segment some other tangents would save can be missed: the spline result
is the fewest keys over the segments found valid, not a proven optimum.

The fewest keys then follow from a shortest path over the valid segments (the optimal
simplification by dynamic programming that paper 001 §5.4 cites, [SSK*11, LA09]). Only
segments that could shorten the path to their end are tested. In shared mode a segment must
be valid for every channel at once (keys at the same times for all curves, §5.1).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["dp_keys"]

_BIG = 1 << 60
# fast-math without "no NaN / no inf": the slope cone starts at ±inf and must compare as such
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
_PULL = 1e-6  # relative weight of the pull of both tangents towards the chord slope


# Hermite bases as coefficients of 1, u, u², u³: h01 (the end value), h10, h11 (the tangents),
# and their products as coefficients of 1 .. u⁶.
_H01 = np.array([0.0, 0.0, 3.0, -2.0])
_H10 = np.array([0.0, 1.0, -2.0, 1.0])
_H11 = np.array([0.0, 0.0, -1.0, 1.0])
_P = np.stack([np.convolve(x, y) for x, y in
               ((_H01, _H01), (_H10, _H01), (_H11, _H01), (_H10, _H10), (_H10, _H11), (_H11, _H11))])


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def _fit(t, v, i, j, tol, slope, M, N, Z, m, q, pr):
    """(ok, b, a): the Hermite tangents of segment i..j fitted to the samples between by least
    squares, in O(1) from running sums over the interior samples (τ = t_k − t_i):
    M_a = Σ τ^a (a ≤ 6), N_a = Σ τ^a v_k (a ≤ 3), Z = Σ v_k². The fit is valid for sure when
    its squared residual sum is ≤ tol², invalid for sure when it exceeds n·tol²; only between
    are the samples checked one by one."""
    dt = t[j] - t[i]
    vi = v[i]
    dv = v[j] - vi
    n = M[0]
    # scaled moments: Σ u^a = M_a / dt^a, Σ u^a v = N_a / dt^a
    f = 1.0
    for a in range(7):
        m[a] = M[a] * f
        if a < 4:
            q[a] = N[a] * f
        f /= dt
    h01v = 3 * q[2] - 2 * q[3]
    h10v = q[1] - 2 * q[2] + q[3]
    h11v = q[3] - q[2]
    h01 = 3 * m[2] - 2 * m[3]
    h10 = m[1] - 2 * m[2] + m[3]
    h11 = m[3] - m[2]
    for r in range(6):
        pr[r] = 0.0
        for a in range(7):
            pr[r] += _P[r, a] * m[a]
    # y_k = v_k − v_i − Δ h01(u_k): what the tangents must explain
    s_yy = (Z - 2 * vi * N[0] + vi * vi * n) - 2 * dv * (h01v - vi * h01) + dv * dv * pr[0]
    s_py = dt * (h10v - vi * h10 - dv * pr[1])
    s_qy = dt * (h11v - vi * h11 - dv * pr[2])
    s_pp = dt * dt * pr[3]
    s_pq = dt * dt * pr[4]
    s_qq = dt * dt * pr[5]
    mu = _PULL * (s_pp + s_qq) + 1e-300
    a11 = s_pp + mu
    a22 = s_qq + mu
    det = a11 * a22 - s_pq * s_pq
    if det <= 0.0:
        return False, slope, slope
    r1 = s_py + mu * slope
    r2 = s_qy + mu * slope
    b = (a22 * r1 - s_pq * r2) / det
    a = (a11 * r2 - s_pq * r1) / det
    ssr = s_yy - 2 * (b * s_py + a * s_qy) + b * b * s_pp + 2 * a * b * s_pq + a * a * s_qq
    t2 = tol * tol
    if ssr <= t2 * (1.0 - 1e-9):
        return True, b, a
    if ssr > n * t2 * (1.0 + 1e-9):
        return False, b, a
    for k in range(i + 1, j):
        u = (t[k] - t[i]) / dt
        u2 = u * u
        u3 = u2 * u
        f = ((2 * u3 - 3 * u2 + 1) * vi + dt * (u3 - 2 * u2 + u) * b
             + (-2 * u3 + 3 * u2) * v[j] + dt * (u3 - u2) * a)
        if abs(f - v[k]) > tol:
            return False, b, a
    return True, b, a


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def dp_keys(t, V, tol, spline, max_gap, patience):
    """Fewest keys on samples of the curves ``V`` (T, C) at times ``t`` (T,), every curve
    within ``tol`` (C,) of its samples, all curves sharing the keys.

    Returns (prev (T,) int: the key before each key on the best path, -1 at the first;
    b (T, C): the out-tangent at prev[j] of the segment ending at j; a (T, C): its in-tangent
    at j; count (T,) keys on the best path up to each sample)."""
    T, C = V.shape
    best = np.full(T, _BIG, np.int64)
    prev = np.full(T, -1, np.int64)
    tb = np.zeros((T, C))
    ta = np.zeros((T, C))
    lo = np.empty(C)
    hi = np.empty(C)
    bb = np.empty(C)
    aa = np.empty(C)
    M = np.zeros(7)
    work_m = np.empty(7)
    work_q = np.empty(4)
    work_p = np.empty(6)
    N = np.zeros((C, 4))
    Z = np.zeros(C)
    best[0] = 1
    for i in range(T - 1):
        if best[i] == _BIG:
            continue
        for c in range(C):
            lo[c] = -np.inf
            hi[c] = np.inf
        fails = 0
        cone = True
        M[:] = 0.0
        N[:, :] = 0.0
        Z[:] = 0.0
        for j in range(i + 1, min(T, i + max_gap + 1)):
            dt = t[j] - t[i]
            inv = 1.0 / dt
            # an edge can only matter where it shortens the path to j: the others are not
            # tested (the answer stays the fewest keys; this is what keeps the spline fast)
            useful = best[i] + 1 < best[j]
            ok = useful
            for c in range(C if useful else 0):
                s = (V[j, c] - V[i, c]) * inv
                bb[c] = s
                aa[c] = s
                if s < lo[c] - 1e-12 * (1.0 + abs(s)) or s > hi[c] + 1e-12 * (1.0 + abs(s)):
                    if not spline:
                        ok = False
                        break
                    fit_ok, b, a = _fit(t, V[:, c], i, j, tol[c], s, M, N[c], Z[c],
                                          work_m, work_q, work_p)
                    if not fit_ok:
                        ok = False
                        break
                    bb[c] = b
                    aa[c] = a
            if ok:
                fails = 0
                best[j] = best[i] + 1
                prev[j] = i
                for c in range(C):
                    tb[j, c] = bb[c]
                    ta[j, c] = aa[c]
            elif useful:
                fails += 1
            # sample j becomes an interior sample of the longer segments from i
            if spline:
                p = 1.0
                for a in range(7):
                    M[a] += p
                    p *= dt
                for c in range(C):
                    x = V[j, c]
                    p = x
                    for a in range(4):
                        N[c, a] += p
                        p *= dt
                    Z[c] += x * x
            for c in range(C):
                lo[c] = max(lo[c], (V[j, c] - tol[c] - V[i, c]) * inv)
                hi[c] = min(hi[c], (V[j, c] + tol[c] - V[i, c]) * inv)
                if lo[c] > hi[c]:
                    cone = False
            if not cone and (not spline or fails > patience):
                break
    return prev, tb, ta, best

