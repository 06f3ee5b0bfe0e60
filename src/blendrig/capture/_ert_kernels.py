"""numba kernels of the regression-tree landmark tracker (:mod:`blendrig.capture.ert`).

Shapes are (L, 2) float32 in crop pixels; the "mean frame" is the frame of the cascade's mean
shape, reached from a sample's current shape by the similarity that best maps the mean shape
onto it (so feature offsets and leaf deltas learnt there follow the face's scale and roll).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["similarity", "sample_pixels", "grow_tree", "apply_tree_leaves", "predict_one", "normalize_crop"]


@njit(cache=True)
def normalize_crop(crop, out):
    """out = (crop - mean) / std (std 1 for a flat crop): exposure does not move the features."""
    n = crop.size
    flat = crop.ravel()
    s = 0.0
    for i in range(n):
        s += flat[i]
    mean = s / n
    v = 0.0
    for i in range(n):
        d = flat[i] - mean
        v += d * d
    sd = np.sqrt(v / n)
    if sd <= 1e-3:
        sd = 1.0
    o = out.ravel()
    for i in range(n):
        o[i] = (flat[i] - mean) / sd


@njit(cache=True, fastmath=True)
def _sim(mean, shape):
    """a, b of the similarity [[a, -b], [b, a]] mapping centred ``mean`` onto centred ``shape``
    (least squares), and the two centroids."""
    L = mean.shape[0]
    mx = my = sx = sy = 0.0
    for j in range(L):
        mx += mean[j, 0]
        my += mean[j, 1]
        sx += shape[j, 0]
        sy += shape[j, 1]
    mx /= L
    my /= L
    sx /= L
    sy /= L
    num_a = num_b = den = 0.0
    for j in range(L):
        ux, uy = mean[j, 0] - mx, mean[j, 1] - my
        vx, vy = shape[j, 0] - sx, shape[j, 1] - sy
        num_a += ux * vx + uy * vy
        num_b += ux * vy - uy * vx
        den += ux * ux + uy * uy
    return num_a / den, num_b / den, sx, sy


@njit(cache=True)
def similarity(mean, shapes, out):
    """out[i] = (a, b) for every sample: (N, L, 2) shapes -> (N, 2)."""
    for i in range(shapes.shape[0]):
        a, b, _, _ = _sim(mean, shapes[i])
        out[i, 0] = a
        out[i, 1] = b


@njit(cache=True, fastmath=True)
def _pixels(crop, shape, a, b, anchors, offsets, out):
    S0, S1 = crop.shape
    for p in range(anchors.shape[0]):
        k = anchors[p]
        ox, oy = offsets[p, 0], offsets[p, 1]
        x = shape[k, 0] + a * ox - b * oy
        y = shape[k, 1] + b * ox + a * oy
        xi = min(max(int(x + 0.5), 0), S1 - 1)
        yi = min(max(int(y + 0.5), 0), S0 - 1)
        out[p] = crop[yi, xi]


@njit(cache=True)
def sample_pixels(crops, shapes, sims, anchors, offsets, out):
    """out[i, p] = intensity of crop i at feature pixel p, placed by the current shape i:
    its anchor landmark plus the offset carried by the sample's similarity."""
    for i in range(crops.shape[0]):
        _pixels(crops[i], shapes[i], sims[i, 0], sims[i, 1], anchors, offsets, out[i])


@njit(cache=True)
def _best_pair(rho, resid, idx, n, direction, var, cov, pos, decay):
    """The pixel pair whose difference correlates most with the residuals projected on
    ``direction`` (paper 004 sec. 2.2; correlation of a difference as in Cao et al. 2012:
    corr(y, r_m - r_n) = (cov(y, r_m) - cov(y, r_n)) / sqrt(var(y) (var_m + var_n - 2 cov_mn)),
    var(y) is the same for every pair and dropped). ``decay`` > 0 weighs a pair down by
    exp(-decay x its distance in the mean frame): near pairs generalize better (the prior of
    Kazemi & Sullivan 2014)."""
    P = rho.shape[1]
    D = resid.shape[1]
    y = np.empty(n)
    ybar = 0.0
    for t in range(n):
        s = 0.0
        for d in range(D):
            s += resid[idx[t], d] * direction[d]
        y[t] = s
        ybar += s
    ybar /= n
    cy = np.zeros(P)
    for t in range(n):
        yt = y[t] - ybar
        row = idx[t]
        for p in range(P):
            cy[p] += yt * rho[row, p]
    best, bm, bn = -1.0, 0, 1
    for m in range(P):
        for q in range(m + 1, P):
            den = var[m] + var[q] - 2.0 * cov[m, q]
            if den <= 1e-12:
                continue
            score = abs(cy[m] - cy[q]) / np.sqrt(den)
            if decay > 0.0:
                dx, dy = pos[m, 0] - pos[q, 0], pos[m, 1] - pos[q, 1]
                score *= np.exp(-decay * np.sqrt(dx * dx + dy * dy))
            if score > best:
                best, bm, bn = score, m, q
    return bm, bn


@njit(cache=True)
def _best_threshold(rho, resid, idx, n, m, q):
    """Threshold on r_m - r_n that most reduces the squared residual error of the two halves."""
    D = resid.shape[1]
    f = np.empty(n)
    for t in range(n):
        f[t] = rho[idx[t], m] - rho[idx[t], q]
    order = np.argsort(f)
    total = np.zeros(D)
    for t in range(n):
        for d in range(D):
            total[d] += resid[idx[t], d]
    left = np.zeros(D)
    best, thr = -1.0, f[order[n - 1]] + 1.0
    for t in range(n - 1):
        row = idx[order[t]]
        for d in range(D):
            left[d] += resid[row, d]
        if f[order[t + 1]] <= f[order[t]]:
            continue
        nl, nr = t + 1.0, n - t - 1.0
        gain = 0.0
        for d in range(D):
            gain += left[d] * left[d] / nl + (total[d] - left[d]) ** 2 / nr
        if gain > best:
            best, thr = gain, 0.5 * (f[order[t]] + f[order[t + 1]])
    return thr


@njit(cache=True)
def grow_tree(rho, resid, depth, directions, var, cov, pos, decay, shrinkage, feat_m, feat_n, thresholds, leaves,
              leaf_of):
    """Grow one tree of ``depth`` levels on residuals (N, D) and pixel values rho (N, P).

    Fills the node arrays (2**depth - 1 split nodes, breadth first), the leaf deltas
    (2**depth, D) = shrinkage x the mean residual of the leaf, and leaf_of (N,).
    """
    N, D = resid.shape
    n_nodes = 2 ** depth - 1
    node = np.zeros(N, np.int64)  # node index of each sample as it falls
    for level in range(depth):
        first = 2 ** level - 1
        count = 2 ** level
        # samples per node of this level, grouped (counting sort)
        start = np.zeros(count + 1, np.int64)
        for i in range(N):
            start[node[i] - first + 1] += 1
        for c in range(count):
            start[c + 1] += start[c]
        fill = start[:-1].copy()
        order = np.empty(N, np.int64)
        for i in range(N):
            c = node[i] - first
            order[fill[c]] = i
            fill[c] += 1
        for c in range(count):
            j = first + c
            n = start[c + 1] - start[c]
            idx = order[start[c]:start[c + 1]]
            if n < 2:
                feat_m[j], feat_n[j], thresholds[j] = 0, 0, 1.0  # 0 - 0 < 1: all go left
                continue
            m, q = _best_pair(rho, resid, idx, n, directions[j], var, cov, pos, decay)
            feat_m[j], feat_n[j] = m, q
            thresholds[j] = _best_threshold(rho, resid, idx, n, m, q)
        for i in range(N):
            j = node[i]
            right = rho[i, feat_m[j]] - rho[i, feat_n[j]] >= thresholds[j]
            node[i] = 2 * j + 1 + (1 if right else 0)
    counts = np.zeros(2 ** depth)
    leaves[:] = 0.0
    for i in range(N):
        leaf = node[i] - n_nodes
        leaf_of[i] = leaf
        counts[leaf] += 1.0
        for d in range(D):
            leaves[leaf, d] += resid[i, d]
    for leaf in range(2 ** depth):
        if counts[leaf] > 0:
            for d in range(D):
                leaves[leaf, d] *= shrinkage / counts[leaf]


@njit(cache=True)
def apply_tree_leaves(resid, leaves, leaf_of, acc):
    """resid -= leaves[leaf_of]; acc += leaves[leaf_of] (per sample)."""
    for i in range(resid.shape[0]):
        for d in range(resid.shape[1]):
            v = leaves[leaf_of[i], d]
            resid[i, d] -= v
            acc[i, d] += v


@njit(cache=True, fastmath=True)
def predict_one(raw, mean, anchors, offsets, feat_m, feat_n, thresholds, leaves, shape):
    """Run the cascade on one uint8 crop from ``shape`` (the mean shape placed in the crop).

    anchors (T, P), offsets (T, P, 2), feat_m/feat_n/thresholds (T, K, nodes),
    leaves (T, K, 2**depth, 2L). ``shape`` (L, 2) is updated in place.
    """
    T, K, n_nodes = thresholds.shape
    L = mean.shape[0]
    P = anchors.shape[1]
    rho = np.empty(P, np.float32)
    delta = np.empty(2 * L)
    crop = np.empty(raw.shape, np.float32)
    normalize_crop(raw, crop)
    for t in range(T):
        a, b, _, _ = _sim(mean, shape)
        _pixels(crop, shape, a, b, anchors[t], offsets[t], rho)
        delta[:] = 0.0
        for k in range(K):
            j = 0
            while j < n_nodes:
                right = rho[feat_m[t, k, j]] - rho[feat_n[t, k, j]] >= thresholds[t, k, j]
                j = 2 * j + 1 + (1 if right else 0)
            leaf = j - n_nodes
            for d in range(2 * L):
                delta[d] += leaves[t, k, leaf, d]
        for p in range(L):
            dx, dy = delta[2 * p], delta[2 * p + 1]
            shape[p, 0] += a * dx - b * dy
            shape[p, 1] += b * dx + a * dy
