"""Weight curves in USD: a SkelAnimation's ``blendShapeWeights`` time samples <-> an
:class:`~blendrig.animation.Animation`, with the stage's ``timeCodesPerSecond`` (layout:
:mod:`blendrig.io.usd`). Extra channels (Live Link's head and eye rotations) are custom float
attributes ``blendrig:channel:<name>``; the SkelAnimation's customData ``blendrig`` records the
interpolation and which channels are derived (combination shapes' products)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...animation.curves import Animation
from ...errors import BlendrigError, FormatError
from ...rig import UNITS, Rig
from .base import FORMAT_VERSION, new_stage, prim_names, pxr
from .read import document, strings

__all__ = ["time_rate", "rig_curves", "write_animation", "stage_of_animation", "animation_from_stage",
           "RATES", "CHANNEL_NS"]

#: Frame rates tried for ``timeCodesPerSecond`` when the caller gives none.
RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 100.0, 120.0)
#: Namespace of the custom attributes holding an animation's extra channels.
CHANNEL_NS = "blendrig:channel:"


def time_rate(times: np.ndarray, fps) -> float:
    """``timeCodesPerSecond`` for key ``times``: ``fps`` when given, else the first of the
    animation's own rounded rate and :data:`RATES` whose frames the keys fall on (within 1e-4
    frame), else the standard rate nearest to the key rate (time codes are then fractional)."""
    if fps is not None:
        ok = isinstance(fps, (int, float, np.number)) and not isinstance(fps, bool) and np.isfinite(fps) and fps > 0
        if not ok:
            raise BlendrigError(f"fps must be a finite number > 0; got {fps!r}")
        return float(fps)
    t = np.asarray(times, dtype=np.float64)
    mean = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 30.0
    for r in (float(round(mean)),) + RATES:
        if r > 0 and np.all(np.abs(t * r - np.round(t * r)) < 1e-4):
            return r
    return min(RATES, key=lambda r: abs(r - mean))


def _check_times(t: np.ndarray) -> None:
    if t.size > 1 and np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise BlendrigError(f"USD time samples must be strictly increasing; times[{bad}]={t[bad]} repeats "
                            "the key before it (resample the animation first)")


def write_animation(u, stage, path: str, channels, times, values, extra: dict, info: dict, fps,
                    key_times=None):
    """A SkelAnimation at ``path``: ``values`` (T, C) over ``channels`` at ``times`` (s)."""
    # the rate of the animation's own keys: keys added between them may fall between frames
    rate = time_rate(times if key_times is None else key_times, fps)
    codes = np.asarray(times, dtype=np.float64) * rate
    anim = u.UsdSkel.Animation.Define(stage, path)
    anim.CreateBlendShapesAttr(list(channels))
    attr = anim.CreateBlendShapeWeightsAttr()
    v32 = np.ascontiguousarray(values, dtype=np.float32)
    for tc, row in zip(codes.tolist(), v32):
        attr.Set(u.Vt.FloatArray.FromNumpy(row), tc)
    names = {}
    for (name, series), attr_name in zip(extra.items(), prim_names(u, extra, set())):
        a = anim.GetPrim().CreateAttribute(CHANNEL_NS + attr_name, u.Sdf.ValueTypeNames.Float, custom=True)
        names[attr_name] = name
        for tc, x in zip(codes.tolist(), np.asarray(series, dtype=np.float64).tolist()):
            a.Set(float(x), tc)
    doc = dict(info, format_version=FORMAT_VERSION, channels=names)
    anim.GetPrim().SetCustomData({"blendrig": {"json": json.dumps(doc)}})
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    stage.SetStartTimeCode(float(codes[0]))
    stage.SetEndTimeCode(float(codes[-1]))
    return anim


def rig_curves(rig: Rig, animation, key_tol):
    """Times (T',), channel values (T', K + C) and extra channels of ``animation`` on ``rig``:
    slider weights (muted 0), then each combination's product or min."""
    from ..gltf.keys import KEY_TOL, linear_keys

    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    unknown = [n for n in animation.names if n not in rig.names]
    if unknown:
        raise BlendrigError(f"animation names {unknown[:5]} are not targets of the rig ({rig.K} targets)")
    tol = KEY_TOL if key_tol is None else key_tol
    if not (isinstance(tol, (int, float)) and not isinstance(tol, bool) and np.isfinite(tol) and tol > 0):
        raise BlendrigError(f"key_tol must be a positive number (weight units); got {key_tol!r}")
    sel = animation.select(rig.names)
    _check_times(sel.times)
    interp = sel.interpolation
    if (rig.combinations or interp == "cubicspline") and sel.T >= 2:
        # UsdSkel interpolates channel weights linearly: keys where a product (or a cubic) is not
        # linear between keys; in-betweens need none (UsdSkel applies them to the slider value)
        flat = rig.replace(inbetweens=()) if rig.inbetweens else rig
        t, W = linear_keys(flat, sel, float(tol))
        # linear_keys rounds times to float32 (glTF's); USD keeps doubles: the animation's own
        # keys get their exact times and weights back
        orig = sel.times
        j = np.clip(np.searchsorted(orig, t), 1, len(orig) - 1)
        j = np.where(np.abs(orig[j - 1] - t) <= np.abs(orig[j] - t), j - 1, j)
        own = np.abs(orig[j] - t) <= 0.5 * np.spacing(np.abs(orig[j]).astype(np.float32)).astype(np.float64)
        t = np.where(own, orig[j], t)
        W[own] = sel.weights[j[own]] * ~rig.muted
        keep = np.concatenate([[True], np.diff(t) > 0])  # never two samples at one time code
        t, W = t[keep], W[keep]
        interp = "linear"
    else:
        t, W = sel.times, sel.weights * ~rig.muted
        interp = "linear" if interp == "cubicspline" else interp
    cols = [W]
    for c in rig.combinations:
        m = W[:, [rig.index(n) for n in c.members]]
        cols.append((np.prod(m, axis=1) if c.method == "product" else np.min(m, axis=1))[:, None])
    same = t.shape == animation.times.shape and np.array_equal(t, animation.times)
    extra = dict(animation.channels) if same else animation.sample_channels(t)
    return t, np.concatenate(cols, axis=1), extra, interp


def stage_of_animation(animation, fps=None):
    """The stage of weight curves alone: SkelAnimation ``/Anim`` (default prim)."""
    from ..gltf.checks import check_float32

    u = pxr()
    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    check_float32(animation, "USD")
    _check_times(animation.times)
    a = animation
    if a.interpolation == "cubicspline" and a.T >= 2:
        a = a.resample(time_rate(a.times, fps))
    stage = new_stage(u, 1.0, "Y")
    anim = write_animation(u, stage, "/Anim", a.names, a.times, a.weights, dict(a.channels),
                            {"interpolation": a.interpolation, "derived": [],
                             **({"units": a.units} if a.units else {})}, fps)
    stage.SetDefaultPrim(anim.GetPrim())
    return stage



def _find_animation(u, stage, p, prim):
    if prim is not None:
        q = stage.GetPrimAtPath(str(prim))
        if not (q and q.IsA(u.UsdSkel.Animation)):
            raise FormatError(p, f"{prim} is not a SkelAnimation prim of the stage")
        return q
    anims = []
    for q in stage.Traverse():
        if q.IsA(u.UsdSkel.Skeleton):
            rel = u.UsdSkel.BindingAPI(q).GetAnimationSourceRel()
            for t in (rel.GetTargets() if rel else []):
                a = stage.GetPrimAtPath(t)
                if a and a.IsA(u.UsdSkel.Animation):
                    return a
        elif q.IsA(u.UsdSkel.Animation) and u.UsdSkel.Animation(q).GetBlendShapesAttr().HasAuthoredValue():
            anims.append(q)
    if not anims:
        raise FormatError(p, "the stage has no SkelAnimation with blendShapes (no weight animation)")
    return anims[0]


def animation_from_stage(stage, p: Path, prim, fps) -> Animation:
    u = pxr()
    q = _find_animation(u, stage, p, prim)
    anim = u.UsdSkel.Animation(q)
    channels = [str(c) for c in (anim.GetBlendShapesAttr().Get() or [])]
    if not channels:
        raise FormatError(p, f"SkelAnimation {q.GetPath()} has no blendShapes")
    if fps is not None:
        rate = time_rate(np.zeros(1), fps)
    else:
        rate = stage.GetTimeCodesPerSecond()
        if not (np.isfinite(rate) and rate > 0):
            raise FormatError(p, f"timeCodesPerSecond is {rate}: an unknown time code rate (it must be a "
                                 "finite number > 0; pass fps= to say it)")
    attr = anim.GetBlendShapeWeightsAttr()
    codes = list(attr.GetTimeSamples())
    if codes:
        rows = [attr.Get(tc) for tc in codes]
    else:
        rows, codes = [attr.Get()], [0.0]
        if rows[0] is None:
            raise FormatError(p, f"SkelAnimation {q.GetPath()} has no blendShapeWeights")
    W = np.zeros((len(rows), len(channels)))
    for i, r in enumerate(rows):
        r = np.asarray(r if r is not None else [], dtype=np.float64)
        if r.shape != (len(channels),):
            raise FormatError(p, f"SkelAnimation {q.GetPath()}: blendShapeWeights at time {codes[i]:g} has "
                                 f"{r.size} values for {len(channels)} blendShapes")
        W[i] = r
    if not np.isfinite(W).all():
        raise FormatError(p, f"SkelAnimation {q.GetPath()}: blendShapeWeights hold NaN or inf")
    doc = document(p, q, f"SkelAnimation {q.GetPath()}") or {}
    derived = set(strings(p, doc, "derived", "customData blendrig"))
    interp = doc.get("interpolation", "linear")
    if interp not in ("linear", "step"):
        raise FormatError(p, f"customData blendrig.interpolation must be linear or step; got {interp!r}")
    names_map = doc.get("channels") or {}
    extra = {}
    for a in q.GetAttributes():
        name = a.GetName()
        if name.startswith(CHANNEL_NS):
            key = name[len(CHANNEL_NS):]
            vals = np.array([a.Get(tc) for tc in codes], dtype=np.float64)
            extra[str(names_map.get(key, key)) if isinstance(names_map, dict) else key] = vals
    keep = [i for i, c in enumerate(channels) if c not in derived]
    times = np.asarray(codes, dtype=np.float64) / rate
    units = doc.get("units")  # the translation channels' length unit (Animation.units), if recorded
    if units is not None and units not in UNITS:
        raise FormatError(p, f"customData blendrig.units must be one of {', '.join(UNITS)}; got {units!r}")
    return Animation(times, W[:, keep], tuple(channels[i] for i in keep), channels=extra, interpolation=interp,
                     units=units)
