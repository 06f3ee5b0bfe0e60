"""Key times for baked weight animations (used by :mod:`blendrig.io.gltf.write`): where a plain
player's linear interpolation of the derived morph-target weights needs extra keys to show what
:func:`blendrig.evaluate.expand_weights` computes between the animation's own keys. The rules
and the error bounds are in :func:`blendrig.io.gltf.write.animation_samples`.
"""

from __future__ import annotations

import numpy as np

from ...animation.curves import Animation
from ...evaluate import inbetween_knots
from ...rig import Rig

__all__ = ["linear_keys", "KEY_TOL", "MAX_SPLIT"]

#: Default ``tol`` of :func:`blendrig.io.gltf.write.animation_samples`: the largest error (weight
#: units) a player's linear interpolation may leave between keys where it cannot be exact.
KEY_TOL = 1e-3
#: Keys added at most inside one key interval by each refinement step (cubic curves, products).
MAX_SPLIT = 256


def linear_keys(rig: Rig, sel: Animation, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Keys whose linear interpolation gives every derived weight exactly (in-betweens, min
    combinations) or within ``tol`` (products, cubic curves).

    Parameters
    ----------
    rig : Rig
    sel : Animation
        Curves over ``rig.names`` in order (``animation.select(rig.names)``), T >= 2 keys.
    tol : float
        Error allowed where linear keys cannot be exact (weight units).

    Returns
    -------
    times : (T',) float64
        The animation's key times and the added ones, each exactly representable in float32
        (what glTF stores), strictly increasing.
    weights : (T', K) float64
        Slider values at those times (muted targets 0).
    """
    live = ~rig.muted
    t = np.asarray(sel.times, dtype=np.float64)
    W = sel.weights * live
    if sel.interpolation == "cubicspline":
        dt = np.diff(t)[:, None]
        m0 = dt * sel.out_tangents[:-1] * live
        m1 = dt * sel.in_tangents[1:] * live
        p0, p1 = W[:-1], W[1:]
        # p'' of a Hermite segment is linear in s, so its largest magnitude is at an end
        a0 = np.abs(-6 * p0 - 4 * m0 + 6 * p1 - 2 * m1)
        a1 = np.abs(6 * p0 + 2 * m0 - 6 * p1 + 4 * m1)
        j, f = _fractions(_parts(np.maximum(a0, a1).max(axis=1, initial=0.0) / 8.0, tol))
        t = np.sort(np.concatenate([t, t[j] + (t[j + 1] - t[j]) * f]))
        W = sel.sample(t) * live
    original = np.isin(t, sel.times)
    t, W, original = _insert(t, W, original, *_crossings(rig, W))
    t, W, original = _insert(t, W, original, *_product_splits(rig, W, tol))
    if rig.correctives or any(c.inbetweens for c in rig.combinations):
        t, W, original = _insert(t, W, original, *_smooth_splits(rig, W, tol))
    # glTF stores float32 times, which must stay strictly increasing: of keys that round to one
    # float32 time keep the animation's own key (else the first)
    t32 = t.astype(np.float32)
    order = np.lexsort((~original, t32))
    first = np.concatenate([[True], np.diff(t32[order]) > 0])
    keep = np.sort(order[first])
    return t32[keep].astype(np.float64), W[keep]


def _smooth_splits(rig: Rig, W: np.ndarray, tol: float, probes: int = 8):
    """(interval, fraction) of equal splits for the derived weights no rule above makes linear:
    pose correctives' RBF cardinal functions and combinations' in-betweens (hat functions of a
    product or min). The second derivative along each interval is *estimated* from ``probes``
    second differences of the derived weights (not a bound), and the interval cut so that
    ``max|f''| / 8 / n² ≤ tol``."""
    from ...evaluate import expand_weights

    n_old = rig.K + len(rig.inbetweens) + len(rig.combinations)
    W0, W1 = W[:-1], W[1:]
    s = np.linspace(0.0, 1.0, probes + 1)
    pts = W0[:, None, :] + (W1 - W0)[:, None, :] * s[None, :, None]  # (J, probes+1, K)
    vals = expand_weights(rig, pts.reshape(-1, rig.K)).reshape(W0.shape[0], probes + 1, -1)[:, :, n_old:]
    base = rig.K + len(rig.inbetweens)
    extra = [base + j for j, c in enumerate(rig.combinations) if c.inbetweens]  # their hat weights too
    if extra:
        comb = expand_weights(rig, pts.reshape(-1, rig.K)).reshape(W0.shape[0], probes + 1, -1)[:, :, extra]
        vals = np.concatenate([vals, comb], axis=2)
    if vals.shape[2] == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    f2 = np.abs(vals[:, 2:] - 2 * vals[:, 1:-1] + vals[:, :-2]).max(axis=(1, 2)) * probes ** 2
    return _fractions(_parts(f2 / 8.0, tol))


def _parts(bound: np.ndarray, tol: float) -> np.ndarray:
    """Equal parts per interval that bring an error bound ``bound / n²`` under ``tol``."""
    n = np.ceil(np.sqrt(np.maximum(bound, 0.0) / tol))
    return np.clip(np.nan_to_num(n, nan=1.0), 1, MAX_SPLIT).astype(np.int64)


def _fractions(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(interval, fraction) of the inner cut points when interval j is cut in ``n[j]`` parts."""
    j = np.repeat(np.arange(n.size), n - 1)
    k = np.arange(j.size) - np.repeat(np.cumsum(n - 1) - (n - 1), n - 1) + 1
    return j, k / n[j]


def _insert(t: np.ndarray, W: np.ndarray, original: np.ndarray, j: np.ndarray, s: np.ndarray):
    """Keys added inside intervals ``j`` at fractions ``s`` in (0, 1), values interpolated
    linearly (the curve is linear between the keys: nothing changes but the key count)."""
    if j.size == 0:
        return t, W, original
    pairs = np.unique(np.column_stack([j, s]), axis=0)
    j, s = pairs[:, 0].astype(np.int64), pairs[:, 1]
    tn = t[j] + (t[j + 1] - t[j]) * s
    Wn = W[j] + (W[j + 1] - W[j]) * s[:, None]
    order = np.argsort(np.concatenate([t, tn]), kind="stable")
    flags = np.concatenate([original, np.zeros(tn.size, bool)])
    return np.concatenate([t, tn])[order], np.concatenate([W, Wn])[order], flags[order]


def _crossings(rig: Rig, W: np.ndarray):
    """(interval, fraction) where a slider crosses an interior in-between knot, or two members
    of a min combination cross: the breaks of the piecewise-linear derived weights."""
    W0, W1 = W[:-1], W[1:]
    js, ss = [np.zeros(0, np.int64)], [np.zeros(0)]

    def add(start, stop, level):
        d = stop - start
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = (level - start) / d
        ok = (d != 0) & (frac > 0) & (frac < 1)
        js.append(np.nonzero(ok)[0])
        ss.append(frac[ok])

    for k, knots, _ in inbetween_knots(rig):
        # outside [first, last] the end segments extend linearly: only interior knots break
        inner = knots[1:-1][None, :]
        add(W0[:, k:k + 1], W1[:, k:k + 1], inner)
    for c in rig.combinations:
        if c.method == "product":
            continue
        idx = [rig.index(m) for m in c.members]
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                gap0 = W0[:, idx[a]] - W0[:, idx[b]]
                gap1 = W1[:, idx[a]] - W1[:, idx[b]]
                add(gap0[:, None], gap1[:, None], np.zeros((1, 1)))
    return np.concatenate(js), np.concatenate(ss)


def _product_splits(rig: Rig, W: np.ndarray, tol: float):
    """(interval, fraction) of the equal splits that bound every product combination's linear
    interpolation error by ``tol`` (the bound of animation_samples' docstring)."""
    W0, W1 = W[:-1], W[1:]
    bound = np.zeros(W0.shape[0])
    for c in rig.combinations:
        if c.method != "product":
            continue
        idx = [rig.index(m) for m in c.members]
        D = np.abs(W1[:, idx] - W0[:, idx])
        M = np.maximum(np.abs(W0[:, idx]), np.abs(W1[:, idx]))
        f2 = np.zeros(W0.shape[0])
        for a in range(len(idx)):
            for b in range(len(idx)):
                if a != b:
                    rest = [m for m in range(len(idx)) if m not in (a, b)]
                    f2 += D[:, a] * D[:, b] * np.prod(M[:, rest], axis=1)
        bound = np.maximum(bound, f2 / 8.0)
    return _fractions(_parts(bound, tol))
