"""glTF animations → :class:`~blendrig.animation.Animation` (used by :func:`.gltf.read_animation`).

A "weights" channel gives the curves (STEP / LINEAR / CUBICSPLINE; for CUBICSPLINE the output
holds in-tangent, value, out-tangent per key, glTF 2.0 Appendix C). Node translation, rotation
and scale channels of the same take become extra channels sampled at the weight keys.
"""

from __future__ import annotations

import numpy as np

from ...animation.curves import Animation
from ...errors import BlendrigError, FormatError

__all__ = ["animation_from_file"]

_INTERP = {"LINEAR": "linear", "STEP": "step", "CUBICSPLINE": "cubicspline"}
_COMPONENTS = {"translation": "xyz", "scale": "xyz", "rotation": "xyzw"}


def _sampler(f, ai: int, anim: dict, si) -> tuple[np.ndarray, np.ndarray, str]:
    """(times (T,), output values (N, C) float64, interpolation) of animations[ai].samplers[si]."""
    where = f"animations[{ai}].samplers[{si}]"
    samplers = anim.get("samplers")
    if isinstance(si, bool) or not isinstance(si, int) or not isinstance(samplers, list) or not 0 <= si < len(samplers) \
            or not isinstance(samplers[si], dict):
        raise FormatError(f.path, f"{where} does not exist")
    s = samplers[si]
    interp = s.get("interpolation", "LINEAR")
    if not isinstance(interp, str) or interp not in _INTERP:
        raise FormatError(f.path, f"{where}.interpolation must be one of {', '.join(_INTERP)}; got {interp!r}")
    t = np.asarray(f.acc(s.get("input")), dtype=np.float64)
    if t.ndim != 1 or not np.isfinite(t).all():
        raise FormatError(f.path, f"{where}.input must be a SCALAR accessor of finite times")
    if t.size == 0:
        raise FormatError(f.path, f"{where}.input has no keys (an empty animation)")
    v = np.asarray(f.acc(s.get("output")), dtype=np.float64)
    v = v.reshape(v.shape[0], -1)
    if not np.isfinite(v).all():
        raise FormatError(f.path, f"{where}.output holds NaN or infinite values")
    return t, v, interp


def _weight_channel(f, ai: int, anim: dict, chosen: list[int]):
    best = None
    channels = anim.get("channels")
    if not isinstance(channels, list):
        raise FormatError(f.path, f"animations[{ai}].channels must be a list")
    for ci, ch in enumerate(channels):
        tgt = ch.get("target") if isinstance(ch, dict) else None
        if not isinstance(tgt, dict) or tgt.get("path") != "weights":
            continue
        ni = tgt.get("node")
        if isinstance(ni, bool) or not isinstance(ni, int) or not 0 <= ni < len(f.nodes):
            raise FormatError(f.path, f"animations[{ai}].channels[{ci}].target.node must index nodes; got {ni!r}")
        mi = f.nodes[ni].get("mesh")
        if mi not in chosen:
            continue
        if best is None or chosen.index(mi) < chosen.index(best[1]):
            best = (ch, mi)
    return best


def _same_times(f, anim: dict, ai: int, times: np.ndarray) -> bool:
    samplers = anim.get("samplers") or []
    for si in range(len(samplers) if isinstance(samplers, list) else 0):
        try:
            t, _, _ = _sampler(f, ai, anim, si)
        except FormatError:
            continue
        if t.shape == times.shape and np.allclose(t, times, rtol=0, atol=1e-6):
            return True
    return False


def _resample(t: np.ndarray, v: np.ndarray, interp: str, at: np.ndarray) -> np.ndarray:
    if interp == "CUBICSPLINE":
        v = v.reshape(t.size, 3, -1)[:, 1]  # the key values; tangents dropped (linear is enough here)
    if interp == "STEP":
        return v[np.clip(np.searchsorted(t, at, side="right") - 1, 0, t.size - 1)]
    return np.stack([np.interp(at, t, v[:, c]) for c in range(v.shape[1])], axis=1)


def _node_channels(f, times: np.ndarray, takes: list[tuple[int, dict]]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for ai, anim in takes:
        channels = anim.get("channels") or []
        for ci, ch in enumerate(channels if isinstance(channels, list) else []):
            tgt = ch.get("target") if isinstance(ch, dict) else None
            path = tgt.get("path") if isinstance(tgt, dict) else None
            if not isinstance(path, str) or path not in _COMPONENTS:
                continue
            ni = tgt.get("node")
            if isinstance(ni, bool) or not isinstance(ni, int) or not 0 <= ni < len(f.nodes):
                raise FormatError(f.path, f"animations[{ai}].channels[{ci}].target.node must index nodes; got {ni!r}")
            t, v, interp = _sampler(f, ai, anim, ch.get("sampler"))
            comps = _COMPONENTS[path]
            keys = t.size * (3 if interp == "CUBICSPLINE" else 1)
            if v.size != keys * len(comps):
                raise FormatError(f.path, f"animations[{ai}].channels[{ci}] ({path}) has {v.size} output values; expected {keys * len(comps)}")
            vals = _resample(t, v.reshape(keys, len(comps)), interp, times)
            if path == "rotation":
                n = np.linalg.norm(vals, axis=1, keepdims=True)
                vals = np.divide(vals, n, out=np.zeros_like(vals), where=n > 0)
            name = f.nodes[ni].get("name")
            name = name if isinstance(name, str) and name else f"node_{ni}"
            if any(k.startswith(f"{name}.{path}.") for k in out):
                name = f"{name}#{ni}"
            for c, label in enumerate(comps):
                out[f"{name}.{path}.{label}"] = vals[:, c]
    return out


def _slider_weights(f, mi: int, v: np.ndarray, K: int) -> np.ndarray:
    """(T, per, n) stored weights -> (T, per, K) slider weights.

    A blendrig file stores derived weights: a target with in-betweens plays its knot shapes
    with hat weights (see :mod:`blendrig.evaluate`), and the slider value is the knots'
    positions weighted by them, w = sum_j x_j c_j (the full target's knot is x = 1).
    """
    out = np.array(v[:, :, :K])
    br = f.extras(mi)
    if br is None:
        return out
    names = f.base_names(mi)
    for e in br.get("inbetweens") or []:
        k, w = e.get("index") if isinstance(e, dict) else None, e.get("weight") if isinstance(e, dict) else None
        if e.get("target") not in names or isinstance(k, bool) or not isinstance(k, int) or not K <= k < v.shape[2] \
                or isinstance(w, bool) or not isinstance(w, (int, float)):
            raise FormatError(f.path, f"meshes[{mi}].extras.blendrig.inbetweens has a malformed entry {e!r}")
        out[:, :, names.index(e["target"])] += float(w) * v[:, :, k]
    return out


def animation_from_file(f, chosen: list[int], index) -> Animation | None:
    """The Animation of the first part's weight channel, or None when no animation has one."""
    anims = f.list("animations")
    if index is not None:
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(anims):
            raise BlendrigError(f"{f.path}: index must be an animation index in 0..{len(anims) - 1}; got {index!r}")
        order = [index]
    else:
        order = list(range(len(anims)))
    for ai in order:
        found = _weight_channel(f, ai, anims[ai], chosen)
        if found is None:
            continue
        ch, mi = found
        times, v, interp = _sampler(f, ai, anims[ai], ch.get("sampler"))
        n = f.n_targets(mi)
        names = f.base_names(mi)
        K, T = len(names), times.size
        per = 3 if interp == "CUBICSPLINE" else 1
        if v.size != per * T * n:
            raise FormatError(f.path, f"animations[{ai}] weights output has {v.size} values; expected {per} × {T} keys × {n} targets")
        v = v.reshape(T, per, n)
        v = _slider_weights(f, mi, v, K)
        takes = [(ai, anims[ai])] + [(aj, a) for aj, a in enumerate(anims) if aj != ai and _same_times(f, a, aj, times)]
        channels = _node_channels(f, times, takes)
        if per == 3:
            return Animation(times, v[:, 1], tuple(names), channels, "cubicspline", v[:, 0], v[:, 2])
        return Animation(times, v[:, 0], tuple(names), channels, _INTERP[interp])
    if index is not None:
        raise FormatError(f.path, f"animations[{index}] has no 'weights' channel on the rig's meshes")
    return None
