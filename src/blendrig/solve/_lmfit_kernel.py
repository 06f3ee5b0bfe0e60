"""The per-frame Levenberg–Marquardt loop of :mod:`blendrig.solve._lmfit`, compiled (private).

The same algorithm as the numpy form it replaces (projection, its Jacobian in the weights and an
axis-angle pose increment, a damped step that is the exact box-constrained QP of the active-set
kernel), with every small product written as a loop: a frame of 80 landmarks and 50 targets is
a few hundred microseconds of arithmetic, and in numpy the calls around it cost ten times more.
Loaded (compiled, or read from numba's cache) on the first fit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._active_set import _frame as _box_qp

# status codes of lm_frame
OK = 0
BEHIND = 1  # the start puts landmarks behind the camera


@njit(cache=True, nogil=True)
def _rotation(v, out):
    """``exp([v]×)`` (Rodrigues) into out (3, 3)."""
    th2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    th = math.sqrt(th2)
    if th < 1e-8:  # second order: exact to round-off at these angles
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    x, y, z = v[0], v[1], v[2]
    out[0, 0] = 1.0 - b * (y * y + z * z)
    out[0, 1] = -a * z + b * x * y
    out[0, 2] = a * y + b * x * z
    out[1, 0] = a * z + b * x * y
    out[1, 1] = 1.0 - b * (x * x + z * z)
    out[1, 2] = -a * x + b * y * z
    out[2, 0] = -a * y + b * x * z
    out[2, 1] = a * x + b * y * z
    out[2, 2] = 1.0 - b * (x * x + y * y)


@njit(cache=True, nogil=True)
def _cost(b0, D, pts, w, R, t, s, l2, prior, cam, Y, r):
    """Residuals r (2L,) and rotated model points Y (L, 3); the cost, or inf when a landmark
    is behind the camera."""
    L, K = b0.shape[0], D.shape[2]
    persp = cam[0] > 0.0
    total = 0.0
    for l in range(L):
        X0 = b0[l, 0]
        X1 = b0[l, 1]
        X2 = b0[l, 2]
        for k in range(K):
            X0 += D[l, 0, k] * w[k]
            X1 += D[l, 1, k] * w[k]
            X2 += D[l, 2, k] * w[k]
        for i in range(3):
            Y[l, i] = R[i, 0] * X0 + R[i, 1] * X1 + R[i, 2] * X2
        if persp:
            z = Y[l, 2] + t[2]
            if z <= 0.0:
                return np.inf
            u = cam[0] * (Y[l, 0] + t[0]) / z + cam[2]
            v = cam[1] * (Y[l, 1] + t[1]) / z + cam[3]
        else:
            u = s * Y[l, 0] + t[0]
            v = s * Y[l, 1] + t[1]
        r[2 * l] = u - pts[l, 0]
        r[2 * l + 1] = v - pts[l, 1]
        total += r[2 * l] ** 2 + r[2 * l + 1] ** 2
    for k in range(K):
        total += l2 * (w[k] - prior[k]) ** 2
    return total


@njit(cache=True, nogil=True)
def _jacobian(D, R, t, s, cam, Y, J):
    """The Jacobian, transposed: J (K + 6, 2L), rows w, then the rotation increment, then
    (log s, t_x, t_y) under weak perspective or t under perspective (rows are contiguous for
    the normal products)."""
    L, K = D.shape[0], D.shape[2]
    persp = cam[0] > 0.0
    M = np.empty((3, K + 6))
    for l in range(L):
        for i in range(3):
            for k in range(K):
                M[i, k] = R[i, 0] * D[l, 0, k] + R[i, 1] * D[l, 1, k] + R[i, 2] * D[l, 2, k]
        # d(exp([δ]×) y)/dδ = −[y]×
        y0, y1, y2 = Y[l, 0], Y[l, 1], Y[l, 2]
        M[0, K], M[0, K + 1], M[0, K + 2] = 0.0, y2, -y1
        M[1, K], M[1, K + 1], M[1, K + 2] = -y2, 0.0, y0
        M[2, K], M[2, K + 1], M[2, K + 2] = y1, -y0, 0.0
        if persp:
            for i in range(3):
                for j in range(3):
                    M[i, K + 3 + j] = 1.0 if i == j else 0.0
            z = y2 + t[2]
            a00, a02 = cam[0] / z, -cam[0] * (y0 + t[0]) / (z * z)
            a11, a12 = cam[1] / z, -cam[1] * (y1 + t[1]) / (z * z)
            for c in range(K + 6):
                J[c, 2 * l] = a00 * M[0, c] + a02 * M[2, c]
                J[c, 2 * l + 1] = a11 * M[1, c] + a12 * M[2, c]
        else:
            for i in range(2):
                for c in range(K + 3):
                    J[c, 2 * l + i] = s * M[i, c]
                J[K + 3, 2 * l + i] = s * Y[l, i]
                J[K + 4, 2 * l + i] = 1.0 if i == 0 else 0.0
                J[K + 5, 2 * l + i] = 1.0 if i == 1 else 0.0


@njit(cache=True, nogil=True, fastmath=True)
def _normal(J, r, JtJ, grad):
    """``JtJ = J Jᵀ`` and ``grad = J r`` for the transposed Jacobian J (n, m). fastmath lets
    the sums be reassociated into vector lanes (4.5x here, the loop's largest cost); the
    rounding stays at the level of any BLAS product."""
    n, m = J.shape
    for a in range(n):
        Ja = J[a]
        acc = 0.0
        for i in range(m):
            acc += Ja[i] * r[i]
        grad[a] = acc
        for b in range(a, n):
            Jb = J[b]
            acc = 0.0
            for i in range(m):
                acc += Ja[i] * Jb[i]
            JtJ[a, b] = acc
            JtJ[b, a] = acc


@njit(cache=True, nogil=True)
def lm_frame(b0, D, pts, w, R, t, s, lo, hi, l2, prior, max_iter, tol, cam, r):
    """Fit one frame in place: w (K,), R (3, 3), t (3,) are updated; returns (status, s,
    iterations, converged); r (2L,) gets the final residuals. ``cam`` is (fx, fy, cx, cy), or
    fx = 0 for weak perspective."""
    L, K = b0.shape[0], D.shape[2]
    n = K + 6
    Y = np.empty((L, 3))
    Y2 = np.empty((L, 3))
    r2 = np.empty(2 * L)
    cost = _cost(b0, D, pts, w, R, t, s, l2, prior, cam, Y, r)
    if not np.isfinite(cost):
        return BEHIND, s, 0, False
    J = np.empty((n, 2 * L))
    JtJ = np.empty((n, n))
    G = np.empty((n, n))
    grad = np.empty(n)
    g = np.empty(n)
    diag = np.empty(n)
    lo_d = np.empty(n)
    hi_d = np.empty(n)
    dx = np.empty(n)
    w2 = np.empty(K)
    R2 = np.empty((3, 3))
    dR = np.empty((3, 3))
    t2 = np.empty(3)
    delta = np.empty(3)
    # scratch of the box QP
    free = np.zeros(n, np.bool_)
    blocked = np.zeros(n, np.bool_)
    qa = np.empty(n)
    qb = np.empty(n)
    sg = np.empty(n)
    idx = np.empty(n, np.int64)
    bidx = np.empty(n, np.int64)
    Lq = np.zeros((n, n))
    rhs = np.empty(n)
    z = np.empty(n)
    Lfull = np.zeros((0, 0))
    order = np.zeros(0, np.int64)
    persp = cam[0] > 0.0
    mu = 1e-3
    converged = False
    it = 0
    s2 = s
    for it in range(1, max_iter + 1):
        _jacobian(D, R, t, s, cam, Y, J)
        _normal(J, r, JtJ, grad)
        dmax = 0.0
        for a in range(n):
            e = l2 if a < K else 0.0
            if a < K:
                grad[a] += l2 * (w[a] - prior[a])
            diag[a] = JtJ[a, a] + e
            dmax = max(dmax, diag[a])
        floor = 1e-9 * max(dmax, 1e-300)
        for a in range(n):
            diag[a] = max(diag[a], floor)
            g[a] = -grad[a]
            if a < K:
                lo_d[a], hi_d[a] = lo[a] - w[a], hi[a] - w[a]
            else:
                lo_d[a], hi_d[a] = -np.inf, np.inf
        improved = False
        cost2 = np.inf
        for _ in range(12):
            for a in range(n):
                for b in range(n):
                    G[a, b] = JtJ[a, b]
                G[a, a] += (l2 if a < K else 0.0) + mu * diag[a]
                dx[a] = min(max(0.0, lo_d[a]), hi_d[a])
            _box_qp(G, g, lo_d, hi_d, 0.0, dx, 10 * n + 50, free, qa, qb, sg, idx, bidx, Lq, rhs,
                    z, blocked, Lfull, order)
            # the decrease the (undamped) linearization predicts for this step: where even that
            # is below the tolerance, the frame is at its optimum, and more damping would only
            # shorten the step further (it used to cost up to 12 QPs per frame to find out)
            pred = 0.0
            for a in range(n):
                q = 0.0
                for b in range(n):
                    q += JtJ[a, b] * dx[b]
                if a < K:
                    q += l2 * dx[a]
                pred -= dx[a] * (grad[a] + 0.5 * q)
            if pred <= tol * max(cost, 1e-12):
                break
            for k in range(K):
                w2[k] = w[k] + dx[k]
            for i in range(3):
                delta[i] = dx[K + i]
            _rotation(delta, dR)
            for i in range(3):
                for j in range(3):
                    R2[i, j] = dR[i, 0] * R[0, j] + dR[i, 1] * R[1, j] + dR[i, 2] * R[2, j]
            if persp:
                s2 = s
                for i in range(3):
                    t2[i] = t[i] + dx[K + 3 + i]
            else:
                s2 = s * math.exp(dx[K + 3])
                t2[0], t2[1], t2[2] = t[0] + dx[K + 4], t[1] + dx[K + 5], t[2]
            cost2 = _cost(b0, D, pts, w2, R2, t2, s2, l2, prior, cam, Y2, r2)
            if cost2 < cost:
                improved = True
                break
            mu *= 4.0
        if not improved:
            converged = True  # no descent direction left at this damping: a (local) optimum
            break
        drop = cost - cost2
        step = 0.0
        for a in range(n):
            step = max(step, abs(dx[a]))
        for k in range(K):
            w[k] = min(max(w2[k], lo[k]), hi[k])
        for i in range(3):
            t[i] = t2[i]
            for j in range(3):
                R[i, j] = R2[i, j]
        s = s2
        cost = cost2
        for i in range(2 * L):
            r[i] = r2[i]
        for l in range(L):
            for i in range(3):
                Y[l, i] = Y2[l, i]
        mu = max(mu / 3.0, 1e-12)
        if drop <= tol * max(cost, 1e-12) or step < 1e-12:
            converged = True
            break
    return OK, s, it, converged
