"""Keyframed weight curves (paper 001 §5.1) and the simplification of dense capture into few
keys by dynamic programming (§5.4: "roughly an 80% reduction ... with little or no visible
difference").

:func:`keyframes` makes a cubic-spline :class:`~blendrig.animation.Animation` (glTF's
CUBICSPLINE: Hermite segments with an in- and out-tangent per key) from keys. :func:`simplify`
keeps, for each curve, the fewest samples as keys such that the curve through them stays
within a tolerance of every sample; the algorithm is in :mod:`._keys_kernel`. With a rig the
worst distance of the re-evaluated face from the original is reported in the rig's units, and
the tolerance can be given there (``face_tolerance``) instead of in weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ..validate import as_array, check_choice
from .curves import Animation

__all__ = ["keyframes", "tangents", "simplify", "SimplifyResult", "TANGENTS", "face_error", "channel_kind",
           "channel_tolerances", "ANGLE_TOLERANCE", "POSITION_TOLERANCE"]

#: Default tolerance of a rotation channel (Live Link's HeadYaw.., a glTF node's quaternion
#: components): radians, about 0.1 degree.
ANGLE_TOLERANCE = 0.002
#: Default tolerance of a translation channel (HeadX/Y/Z, a node's translation) as a fraction of
#: the face size (the rig's bounding-box diagonal), or of the channel's own span without a rig.
POSITION_TOLERANCE = 1e-3

TANGENTS = ("monotone", "catmull-rom", "flat")
# frames of faces evaluated at once when measuring the face error
_CHUNK = 256


def tangents(times, values, method: str = "monotone") -> np.ndarray:
    """(T, K) tangents (value units per second) of curves through keys ``values`` (T, K).

    ``"catmull-rom"``: the finite-difference slope of the neighbours; ``"monotone"``:
    Fritsch–Carlson (no overshoot between keys, so weights stay within their keys' range);
    ``"flat"``: zero (ease in and out at every key).
    """
    check_choice(method, "method", TANGENTS)
    t = as_array(times, "times", (None,))
    v = as_array(values, "values", (t.shape[0], None))
    T = t.shape[0]
    out = np.zeros_like(v)
    if T < 2 or method == "flat":
        return out
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise BlendrigError("times must be strictly increasing for keyframes")
    d = np.diff(v, axis=0) / dt[:, None]  # slope of each interval
    out[0], out[-1] = d[0], d[-1]
    if method == "catmull-rom":
        out[1:-1] = (v[2:] - v[:-2]) / (t[2:] - t[:-2])[:, None]
        return out
    # Fritsch–Carlson: the weighted harmonic mean of the two slopes, 0 at an extremum
    w1 = (2 * dt[1:] + dt[:-1])[:, None]
    w2 = (dt[1:] + 2 * dt[:-1])[:, None]
    a, b = d[:-1], d[1:]
    same = a * b > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        h = (w1 + w2) / (w1 / np.where(same, a, 1) + w2 / np.where(same, b, 1))
    out[1:-1] = np.where(same, h, 0.0)
    return out


def keyframes(times, weights, names, *, tangents_method: str = "monotone") -> Animation:
    """A cubic-spline animation through keys (paper 001 §5.1: splines through keyed sliders).

    Parameters
    ----------
    times : (T,) strictly increasing seconds
    weights : (T, K) key values
    names : K str
    tangents_method : "monotone", "catmull-rom" or "flat"  (see :func:`tangents`)
    """
    tan = tangents(times, weights, tangents_method)
    return Animation(times, weights, tuple(names), interpolation="cubicspline",
                     in_tangents=tan, out_tangents=tan)


@dataclass(frozen=True, eq=False)
class SimplifyResult:
    """The result of :func:`simplify`.

    Attributes
    ----------
    animation : Animation
        The simplified curves: keys at the union of every curve's key times (cubic spline or
        linear; the union changes no curve: a spline is split at the extra times exactly).
    keys : tuple of K int arrays   sample indices each curve keeps (first and last included)
    keys_before : int              T · K
    keys_after : int               Σ keys per curve (what an animator edits)
    shared : bool                  all curves keyed at the same times
    tolerance : (K,) array         the weight tolerance each curve met
    errors : (K,) array            worst weight error of each curve at the samples
    max_error : float              the worst of ``errors``
    face_error : float or None     worst vertex distance of the re-evaluated face (rig units)
    channel_keys : dict            channel name -> sample indices it keeps (linear keys)
    channel_tolerance : dict       channel name -> the tolerance it met (radians for rotations,
                                   rig units for translations)
    channel_errors : dict          channel name -> its worst error at the samples
    """

    animation: Animation
    keys: tuple
    keys_before: int
    keys_after: int
    shared: bool
    tolerance: np.ndarray
    errors: np.ndarray
    max_error: float
    face_error: float | None
    channel_keys: dict = None
    channel_tolerance: dict = None
    channel_errors: dict = None

    @property
    def fraction(self) -> float:
        """keys_after / keys_before."""
        return self.keys_after / max(self.keys_before, 1)


def _positive(x, name):
    try:
        v = float(x)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        raise BlendrigError(f"{name} must be a positive number; got {x!r}")
    return v


def _path(prev: np.ndarray) -> np.ndarray:
    out = [len(prev) - 1]
    while prev[out[-1]] >= 0:
        out.append(int(prev[out[-1]]))
    return np.array(out[::-1], np.int64)


def _hermite(t0, t1, v0, v1, m0, m1, t):
    """Value and slope of one Hermite segment at times ``t``."""
    dt = t1 - t0
    u = (t - t0) / dt
    u2, u3 = u * u, u * u * u
    p = (2 * u3 - 3 * u2 + 1) * v0 + dt * (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * v1 + dt * (u3 - u2) * m1
    dp = ((6 * u2 - 6 * u) * (v0 - v1)) / dt + (3 * u2 - 4 * u + 1) * m0 + (3 * u2 - 2 * u) * m1
    return p, dp


def _union(t, W, paths, tb, ta, spline, names, channels, extra=(), units=None) -> Animation:
    keys = np.unique(np.concatenate(list(paths) + list(extra) + [np.array([0, len(t) - 1], np.int64)]))
    tu = t[keys]
    vals = np.empty((len(keys), len(paths)))
    tin = np.zeros_like(vals)
    tout = np.zeros_like(vals)
    for c, idx in enumerate(paths):
        seg = np.clip(np.searchsorted(idx, keys, side="right") - 1, 0, len(idx) - 2)
        i, j = idx[seg], idx[seg + 1]
        if not spline:
            u = (t[keys] - t[i]) / (t[j] - t[i])
            vals[:, c] = W[i, c] + (W[j, c] - W[i, c]) * u
            continue
        p, dp = _hermite(t[i], t[j], W[i, c], W[j, c], tb[c][seg], ta[c][seg], t[keys])
        own = np.isin(keys, idx)
        p[own] = W[keys[own], c]
        vals[:, c] = p
        tin[:, c] = tout[:, c] = dp
        # at a curve's own key the in-tangent ends the segment before, the out-tangent starts the next
        pos = np.searchsorted(idx, keys[own])
        ko = np.flatnonzero(own)
        tin[ko[pos > 0], c] = ta[c][pos[pos > 0] - 1]
        last = pos < len(idx) - 1
        tout[ko[last], c] = tb[c][pos[last]]
        tout[ko[~last], c] = ta[c][-1]
        tin[ko[pos == 0], c] = tb[c][0]
    # a channel keyed at every sample (one holding NaN: a pose the capture did not see) is taken
    # as it is; the others are their linear keys, sampled at the union of the key times
    chans = {k: (np.asarray(v)[keys] if len(idx) == len(t) else np.interp(tu, t[idx], np.asarray(v)[idx]))
             for k, (v, idx) in channels.items()}
    if spline:
        return Animation(tu, vals, names, chans, "cubicspline", tin, tout, units=units)
    return Animation(tu, vals, names, chans, "linear", units=units)


def channel_kind(name: str) -> str:
    """What a take's extra channel measures: ``"angle"`` (radians: Live Link's ``HeadYaw`` ..
    ``RightEyeRoll``; a glTF node's ``<node>.rotation.<x|y|z|w>`` quaternion component, whose
    error is about half the angle's), ``"position"`` (rig units: ``HeadX/Y/Z``, a node's
    ``<node>.translation.<c>``) or ``"other"`` (a node's scale, anything else)."""
    from .rotations import ROTATION_CHANNELS, TRANSLATION_CHANNELS

    n = str(name)
    if any(n in names for names in ROTATION_CHANNELS.values()) or ".rotation." in n:
        return "angle"
    if n in TRANSLATION_CHANNELS or ".translation." in n:
        return "position"
    return "other"


def channel_tolerances(animation: Animation, *, angle: float = ANGLE_TOLERANCE,
                       position: float | None = None, rig=None) -> dict[str, float]:
    """The tolerance each extra channel of ``animation`` is simplified to, in its own units.

    Parameters
    ----------
    animation : Animation
    angle : float
        Radians, for the rotation channels (> 0).
    position : float, optional
        Rig units, for the translation channels (> 0). Default :data:`POSITION_TOLERANCE` of
        the rig's bounding-box diagonal, or without ``rig`` of the channel's own span.
    rig : Rig, optional

    Channels of another kind get :data:`POSITION_TOLERANCE` of their own span (a constant
    channel keeps its two end keys).
    """
    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    a = _positive(angle, "angle")
    p = None if position is None else _positive(position, "position")
    if p is None and rig is not None:
        lo, hi = rig.neutral.min(axis=0), rig.neutral.max(axis=0)
        d = float(np.linalg.norm(hi - lo))
        p = POSITION_TOLERANCE * d if d > 0 else None
    out = {}
    for name, v in animation.channels.items():
        kind = channel_kind(name)
        span = float(np.ptp(v)) if np.isfinite(v).all() else 0.0
        own = POSITION_TOLERANCE * span if span > 0 else 1e-9
        out[name] = a if kind == "angle" else (p if kind == "position" and p is not None else own)
    return out


def _channel_keys(t, animation, tol: dict, max_gap, patience) -> tuple[dict, dict]:
    """Linear keys of every extra channel within its tolerance: ({name: (values, key indices)},
    {name: worst error})."""
    from ._keys_kernel import dp_keys

    out, errs = {}, {}
    for name, v in animation.channels.items():
        v = np.asarray(v, np.float64)
        if not np.isfinite(v).all():
            # a frame whose pose is unknown (NaN) is kept as it is: every sample a key
            out[name] = (v, np.arange(len(v)))
            errs[name] = 0.0
            continue
        prev, _, _, _ = dp_keys(t, np.ascontiguousarray(v[:, None]), np.array([tol[name]]), False,
                                int(max_gap), int(patience))
        idx = _path(prev)
        out[name] = (v, idx)
        errs[name] = float(np.abs(np.interp(t, t[idx], v[idx]) - v).max())
    return out, errs


def face_error(rig, weights, approx) -> float:
    """Worst vertex distance (rig units) between the faces of ``weights`` and of ``approx``
    (both (T, K) on the rig's targets), through the rig's linear part, in chunks of frames."""
    from ..evaluate import linear_basis

    B = linear_basis(rig).T  # (K, 3V)
    E = np.asarray(weights, np.float64) - np.asarray(approx, np.float64)
    worst = 0.0
    for a in range(0, len(E), _CHUNK):
        d = (E[a:a + _CHUNK] @ B).reshape(-1, rig.V, 3)
        worst = max(worst, float(np.sqrt((d * d).sum(axis=2)).max()) if d.size else 0.0)
    return worst


def simplify(animation: Animation, tolerance: float | None = 0.01, *, interpolation: str = "cubicspline",
             shared: bool = False, rig=None, face_tolerance: float | None = None,
             max_gap: int = 60, patience: int = 2, channel_tolerance=None) -> SimplifyResult:
    """Keep the fewest keys per curve so every curve stays within tolerance at every sample.

    Parameters
    ----------
    animation : Animation
        Dense curves (a capture: one key per frame), at least 2 keys, finite.
    tolerance : float or None
        Largest weight error allowed at a sample (> 0); None with ``face_tolerance`` only.
    interpolation : "cubicspline" or "linear"
        The curves between keys: glTF's Hermite spline with fitted tangents, or straight lines.
    shared : bool
        Key all curves at the same times (paper 001 §5.1: many animators want keys on every
        target at once).
    rig : Rig, optional
        Curves named after its targets: the worst face error is reported (rig units).
    face_tolerance : float, optional
        With ``rig``: a tolerance in rig units. Each curve gets ``face_tolerance / m_k`` (m_k
        the largest displacement of its target; capped by ``tolerance`` when given), halved
        (at most 7 times) until the re-evaluated face is within ``face_tolerance``; check
        ``face_error`` of the result.
    max_gap : int
        The most samples between two keys (>= 1).
    patience : int
        Spline only: failed segment lengths in a row before the search from a key gives up.
    channel_tolerance : mapping of str to float, optional
        The tolerance of each extra channel (head and eye rotations in radians, translations in
        rig units); a channel not named gets :func:`channel_tolerances`' default. Channels are
        kept as linear keys (how a take's channels are sampled) within their tolerance, and the
        result's key times are the union of the curves' and the channels' keys.
    """
    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    check_choice(interpolation, "interpolation", ("cubicspline", "linear"))
    if animation.interpolation == "step":
        raise BlendrigError("simplify needs sampled curves (linear or cubicspline); got step keys")
    if animation.T < 2:
        raise BlendrigError(f"simplify needs at least 2 keys per curve; got {animation.T}")
    if np.any(np.diff(animation.times) <= 0):
        raise BlendrigError("simplify needs strictly increasing key times")
    if tolerance is None and face_tolerance is None:
        raise BlendrigError("give tolerance (weight) or face_tolerance (rig units)")
    for name, v in (("max_gap", max_gap), ("patience", patience)):
        if not (isinstance(v, (int, np.integer)) and v >= (1 if name == "max_gap" else 0)):
            raise BlendrigError(f"{name} must be an integer >= {1 if name == 'max_gap' else 0}; got {v!r}")
    tol = None if tolerance is None else _positive(tolerance, "tolerance")
    t = np.array(animation.times, np.float64)  # writeable: one compiled kernel for every caller
    W = np.ascontiguousarray(animation.weights, np.float64)
    K = animation.K
    col = None
    if rig is not None:
        unknown = [n for n in animation.names if n not in rig.names]
        if unknown:
            raise BlendrigError(f"curves {unknown[:5]} are not targets of the rig ({rig.K} targets)")
        col = [rig.index(n) for n in animation.names]
    if face_tolerance is not None:
        if rig is None:
            raise BlendrigError("face_tolerance needs rig=")
        ftol = _positive(face_tolerance, "face_tolerance")
        from ..evaluate import linear_basis

        B = linear_basis(rig).T.reshape(rig.K, rig.V, 3)
        m = np.sqrt((B * B).sum(axis=2)).max(axis=1)[col]
        base = np.where(m > 0, ftol / np.where(m > 0, m, 1.0), np.inf)
        if tol is not None:
            base = np.minimum(base, tol)
        base = np.where(np.isfinite(base), base, tol if tol is not None else 1.0)
    else:
        base = np.full(K, tol)
    ctol = channel_tolerances(animation, rig=rig)
    if channel_tolerance is not None:
        if not hasattr(channel_tolerance, "items"):
            raise BlendrigError(f"channel_tolerance must be a mapping of channel name to tolerance; got "
                                f"{type(channel_tolerance).__name__}")
        unknown = [k for k in channel_tolerance if k not in animation.channels]
        if unknown:
            raise BlendrigError(f"channel_tolerance names {unknown[:5]}, which are not channels of the animation "
                                f"({', '.join(list(animation.channels)[:9]) or 'none'})")
        ctol.update({k: _positive(v, f"channel_tolerance[{k!r}]") for k, v in channel_tolerance.items()})
    chans, cerr = _channel_keys(t, animation, ctol, max_gap, patience)
    spline = interpolation == "cubicspline"
    for _ in range(8):
        res = _run(t, W, base, spline, shared, max_gap, patience, animation, chans)
        res = SimplifyResult(**{**res.__dict__, "channel_keys": {k: idx for k, (_, idx) in chans.items()},
                            "channel_tolerance": {k: ctol[k] for k in chans}, "channel_errors": cerr})
        if rig is None:
            return res
        full = np.zeros((animation.T, rig.K))
        approx = np.zeros_like(full)
        full[:, col] = W
        approx[:, col] = res.animation.sample(t)
        fe = face_error(rig, full, approx)
        res = SimplifyResult(**{**res.__dict__, "face_error": fe})
        if face_tolerance is None or fe <= ftol:
            return res
        base = base / 2
    return res


def _run(t, W, tol, spline, shared, max_gap, patience, animation, chans) -> SimplifyResult:
    from ._keys_kernel import dp_keys

    T, K = W.shape
    if shared:
        prev, tb, ta, _ = dp_keys(t, W, tol, spline, int(max_gap), int(patience))
        path = _path(prev)
        paths = [path] * K
        tbs = [tb[path[1:], c] for c in range(K)]
        tas = [ta[path[1:], c] for c in range(K)]
    else:
        # one curve at a time: a compiled parallel loop costs more to compile than it saves
        paths, tbs, tas = [], [], []
        for c in range(K):
            prev, tb, ta, _ = dp_keys(t, np.ascontiguousarray(W[:, c:c + 1]), tol[c:c + 1], spline,
                                      int(max_gap), int(patience))
            path = _path(prev)
            paths.append(path)
            tbs.append(tb[path[1:], 0])
            tas.append(ta[path[1:], 0])
    anim = _union(t, W, paths, tbs, tas, spline, animation.names, chans,
                  [idx for _, idx in chans.values()], animation.units)
    errors = np.abs(anim.sample(t) - W).max(axis=0) if K else np.zeros(0)
    return SimplifyResult(anim, tuple(paths), T * K, int(sum(len(p) for p in paths)), bool(shared),
                      np.asarray(tol, np.float64), errors, float(errors.max()) if K else 0.0, None)
