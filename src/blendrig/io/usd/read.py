"""Read a rig and weight curves from a USD stage (layout: :mod:`blendrig.io.usd`). Stages from other
tools are read too: every Mesh with blend shapes becomes a part, any polygons are fan-split
(:func:`blendrig.geometry.fan_corners`), transforms and the up axis are applied."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ...errors import FormatError
from ...geometry import fan_corners
from ...rig import COMBINATION_METHODS, UNITS, Combination, Inbetween, Part, Rig
from .base import FORMAT_VERSION, Z_UP, pxr

__all__ = ["rig_from_stage", "document", "strings"]


def document(p: Path, prim, what: str) -> dict | None:
    """The JSON blendrig wrote into ``prim``'s customData, checked; None when there is none."""
    data = prim.GetCustomDataByKey("blendrig") if prim else None
    if not data or "json" not in data:
        return None
    try:
        doc = json.loads(data["json"])
    except (TypeError, ValueError) as exc:
        raise FormatError(p, f"{what} customData blendrig.json is not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise FormatError(p, f"{what} customData blendrig.json must be an object")
    v = doc.get("format_version")
    if not isinstance(v, int) or isinstance(v, bool) or v > FORMAT_VERSION:
        raise FormatError(p, f"{what} customData blendrig: format_version {v!r} is not one this blendrig "
                             f"reads (<= {FORMAT_VERSION})")
    return doc


def strings(p, doc, key, where) -> list[str]:
    v = doc.get(key) or []
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise FormatError(p, f"{where}.{key} must be a list of names; got {v!r:.80}")
    return v


def _array(attr, width: int | None = None) -> np.ndarray | None:
    v = attr.Get() if attr else None
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float64 if width else np.int64)
    return a.reshape(-1, width) if width else a.reshape(-1)


def _skeleton_of(u, prim):
    """The Skeleton prim bound to ``prim`` (skel:skeleton is inherited from ancestors), or None."""
    while prim and not prim.IsPseudoRoot():
        rel = u.UsdSkel.BindingAPI(prim).GetSkeletonRel()
        targets = rel.GetTargets() if rel else []
        if targets:
            skel = prim.GetStage().GetPrimAtPath(targets[0])
            return skel if skel and skel.IsA(u.UsdSkel.Skeleton) else None
        prim = prim.GetParent()
    return None


def _matrix(m) -> np.ndarray:
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], dtype=np.float64)


def _mesh_list(u, stage, p, mesh, doc) -> list:
    if doc is not None and mesh is None:
        paths = strings(p, doc, "parts", "customData blendrig")
        prims = [stage.GetPrimAtPath(x) for x in paths]
        missing = [x for x, q in zip(paths, prims) if not (q and q.IsA(u.UsdGeom.Mesh))]
        if missing:
            raise FormatError(p, f"customData blendrig names part {missing[0]}, which is not a Mesh of the stage")
        return prims
    meshes = [q for q in stage.Traverse() if q.IsA(u.UsdGeom.Mesh)]
    if not meshes:
        raise FormatError(p, "the stage has no Mesh prim (nothing to read a rig from)")
    if mesh is not None:
        wanted = [mesh] if isinstance(mesh, str) else list(mesh)
        chosen = [q for q in meshes if q.GetName() in wanted or str(q.GetPath()) in wanted]
        found = {q.GetName() for q in chosen} | {str(q.GetPath()) for q in chosen}
        unknown = [w for w in wanted if w not in found]
        if unknown:
            raise FormatError(p, f"no Mesh named {unknown[0]!r}; meshes are "
                                 f"{', '.join(str(q.GetPath()) for q in meshes[:8])}")
        return chosen
    shaped = [q for q in meshes if u.UsdSkel.BindingAPI(q).GetBlendShapesAttr().HasAuthoredValue()]
    return shaped or meshes


def _faces(p, where, prim, u, V):
    m = u.UsdGeom.Mesh(prim)
    counts, idx = _array(m.GetFaceVertexCountsAttr()), _array(m.GetFaceVertexIndicesAttr())
    counts = np.zeros(0, np.int64) if counts is None else counts
    idx = np.zeros(0, np.int64) if idx is None else idx
    if counts.sum() != idx.size:
        raise FormatError(p, f"{where}: faceVertexCounts add up to {counts.sum()}, faceVertexIndices has {idx.size}")
    if counts.size and counts.min() < 3:
        raise FormatError(p, f"{where}: face {int(np.argmin(counts))} has {counts.min()} corners; faces need 3 or more")
    if idx.size and (idx.min() < 0 or idx.max() >= V):
        raise FormatError(p, f"{where}: faceVertexIndices reach {idx.max() if idx.max() >= V else idx.min()}; "
                             f"the mesh has {V} points")
    corners, poly = fan_corners(counts)
    if m.GetOrientationAttr().Get() == u.UsdGeom.Tokens.leftHanded:
        corners = corners[:, [0, 2, 1]]  # blendrig's triangles wind counter-clockwise
    return idx, corners, poly


def _uvs(p, where, prim, u, idx, corners, V):
    api = u.UsdGeom.PrimvarsAPI(prim)
    pv = api.GetPrimvar("st")
    if not pv or not pv.HasValue():
        pv = next((q for q in api.GetPrimvarsWithValues()
                   if q.GetTypeName() in (u.Sdf.ValueTypeNames.TexCoord2fArray, u.Sdf.ValueTypeNames.Float2Array)), None)
    if pv is None:
        return None
    val = pv.ComputeFlattened()
    if val is None:
        return None
    uv = np.asarray(val, dtype=np.float64).reshape(-1, 2)
    interp = pv.GetInterpolation()
    per = {"faceVarying": idx.size, "vertex": V, "varying": V, "constant": 1}
    if interp in per and uv.shape[0] != per[interp]:
        raise FormatError(p, f"{where}: primvar {pv.GetPrimvarName()} ({interp}) has {uv.shape[0]} values; "
                             f"expected {per[interp]}")
    if interp == "faceVarying":
        corner_uv = uv
    elif interp in ("vertex", "varying"):
        corner_uv = uv[idx]
    elif interp == "constant":
        corner_uv = np.repeat(uv, idx.size, axis=0)
    else:
        return None  # uniform (one uv per face) carries no texture mapping worth keeping
    return corner_uv[corners]


def _shapes(u, stage, p, where, prim, V, M, R) -> dict:
    """{channel: (base (V,3), [(weight, (V,3))])} of one mesh, offsets put through ``M`` and ``R``."""
    b = u.UsdSkel.BindingAPI(prim)
    channels = list(b.GetBlendShapesAttr().Get() or [])
    rel = b.GetBlendShapeTargetsRel()
    targets = rel.GetTargets() if rel else []
    if len(channels) != len(targets):
        raise FormatError(p, f"{where}: skel:blendShapes lists {len(channels)} names, skel:blendShapeTargets "
                             f"{len(targets)} prims")
    out: dict = {}
    lin = M @ R
    lin = None if np.array_equal(lin, np.eye(3)) else lin  # blendrig's own files: no transform
    for name, tp in zip(channels, targets):
        name = str(name)
        if name in out:
            raise FormatError(p, f"{where}: skel:blendShapes lists {name!r} twice")
        bs_prim = stage.GetPrimAtPath(tp)
        if not (bs_prim and bs_prim.IsA(u.UsdSkel.BlendShape)):
            raise FormatError(p, f"{where}: skel:blendShapeTargets points to {tp}, which is no BlendShape prim")
        bs = u.UsdSkel.BlendShape(bs_prim)
        at = f"BlendShape {tp} ({name!r})"
        off = _array(bs.GetOffsetsAttr(), 3)
        off = np.zeros((0, 3)) if off is None else off
        ind = _array(bs.GetPointIndicesAttr())
        if ind is None:
            if off.shape[0] != V:
                raise FormatError(p, f"{at} has {off.shape[0]} offsets and no pointIndices, but it is bound to "
                                     f"{where} of {V} points: a blend shape of a mesh of another size")
            ind = np.arange(V)
        elif ind.size != off.shape[0]:
            raise FormatError(p, f"{at} has {ind.size} pointIndices for {off.shape[0]} offsets")
        elif ind.size and (ind.min() < 0 or ind.max() >= V):
            bad = int(ind[(ind < 0) | (ind >= V)][0])
            raise FormatError(p, f"{at}: point index {bad} is out of range; {where} has {V} points (0..{V - 1})")
        elif ind.size and np.bincount(ind, minlength=V).max() > 1:
            raise FormatError(p, f"{at}: pointIndices repeat a point")

        def dense(o):
            d = np.zeros((V, 3))
            d[ind] = o if lin is None else o @ lin
            return d

        inb = []
        for ib in bs.GetInbetweens():
            w = ib.GetWeight()
            o = np.asarray(ib.GetOffsets() or [], dtype=np.float64).reshape(-1, 3)
            if w is None or not np.isfinite(w) or w in (0.0, 1.0):
                raise FormatError(p, f"{at}: in-between {ib.GetAttr().GetName()} has weight {w}; it must be "
                                     "finite and neither 0 nor 1")
            if o.shape[0] != off.shape[0]:
                raise FormatError(p, f"{at}: in-between {ib.GetAttr().GetName()} has {o.shape[0]} offsets; "
                                     f"the shape has {off.shape[0]}")
            inb.append((float(w), dense(o)))
        out[name] = (dense(off), sorted(inb, key=lambda x: x[0]))
    return out


def _at(base, inb, w) -> np.ndarray:
    """A shape's delta at weight ``w``: piecewise linear through (0, 0), its in-betweens and
    (1, base), the end segments extended (paper 001 §3.2, as :func:`blendrig.evaluate`)."""
    knots = [(0.0, np.zeros_like(base)), (1.0, base)] + list(inb)
    knots.sort(key=lambda x: x[0])
    ws = np.array([k for k, _ in knots])
    i = int(np.clip(np.searchsorted(ws, w, side="right"), 1, len(ws) - 1))
    (w0, d0), (w1, d1) = knots[i - 1], knots[i]
    return d0 + (d1 - d0) * (w - w0) / (w1 - w0)


def _read_mesh(u, stage, p, prim, R, scale, label) -> dict:
    where = f"mesh {prim.GetPath()}"
    pts = _array(u.UsdGeom.Mesh(prim).GetPointsAttr(), 3)
    if pts is None:
        pts = np.asarray(u.UsdGeom.Mesh(prim).GetPointsAttr().Get(u.Usd.TimeCode.EarliestTime()) or [],
                         dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        raise FormatError(p, f"{where} has no points")
    V = pts.shape[0]
    b = u.UsdSkel.BindingAPI(prim)
    skel = _skeleton_of(u, prim)
    skinned = skel is not None and b.GetJointIndicesPrimvar().HasAuthoredValue()
    if skinned:
        # UsdSkel: a skinned mesh's points map to skeleton space by geomBindTransform; the
        # skeleton's own transform places them in the world (the mesh's transform is ignored)
        gb = b.GetGeomBindTransformAttr().Get()
        M = (_matrix(gb) if gb is not None else np.eye(4)) @ _matrix(
            u.UsdGeom.Xformable(skel).ComputeLocalToWorldTransform(u.Usd.TimeCode.Default()))
    else:
        M = _matrix(u.UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(u.Usd.TimeCode.Default()))
    if not np.isfinite(pts).all() or not np.isfinite(M).all():
        raise FormatError(p, f"{where} has non-finite points or transforms")
    positions = (pts @ M[:3, :3] + M[3, :3]) @ R * scale
    idx, corners, poly = _faces(p, where, prim, u, V)
    shapes = _shapes(u, stage, p, where, prim, V, M[:3, :3] * scale, R)
    data = prim.GetCustomDataByKey("blendrig") or {}
    masks = {}
    for k, m in dict(data.get("masks") or {}).items():
        m = np.asarray(m, dtype=np.float64).reshape(-1)
        if m.size != V or not np.isfinite(m).all():
            raise FormatError(p, f"{where}: customData blendrig.masks[{k}] must be {V} finite values; got {m.size}")
        masks[str(k)] = m
    return {"label": str(data.get("part") or label), "positions": positions, "faces": idx[corners],
            "uvs": _uvs(p, where, prim, u, idx, corners, V), "poly": poly, "shapes": shapes, "masks": masks,
            "skinned": skinned and not _rigid_at_rest(u, b, skel), "skel": skel}


def _rigid_at_rest(u, binding, skel) -> bool:
    """A mesh bound rigidly (one influence per point) to joints whose bind transforms are their
    rest transforms: its bind pose is the rest pose (nothing to warn about)."""
    if binding.GetJointIndicesPrimvar().GetElementSize() != 1:
        return False
    s = u.UsdSkel.Skeleton(skel)
    bind = s.GetBindTransformsAttr().Get()
    if not bind:
        return False
    cache = u.UsdSkel.Cache()
    q = cache.GetSkelQuery(s)
    if not q:
        return False
    rest = q.ComputeJointSkelTransforms(u.Usd.TimeCode.Default(), True)
    if rest is None or len(rest) != len(bind):
        return False
    idx = {int(i) for i in (binding.GetJointIndicesPrimvar().Get() or [])}
    return all(0 <= i < len(bind) and np.allclose(_matrix(bind[i]), _matrix(rest[i]), atol=1e-6) for i in idx)


def _units(u, stage, p, doc):
    mpu = u.UsdGeom.GetStageMetersPerUnit(stage)
    if not (np.isfinite(mpu) and mpu > 0):
        raise FormatError(p, f"metersPerUnit is {mpu}; it must be a finite number > 0")
    if doc is not None:
        units = doc.get("units")
        if not (units is None or units in UNITS):
            raise FormatError(p, f"customData blendrig.units must be one of {', '.join(UNITS)} or null; got {units!r}")
        return units, 1.0
    for name, m in UNITS.items():
        if abs(mpu - m) <= 1e-9 * m:
            return name, 1.0
    return "m", float(mpu)  # inches, feet, ...: converted to metres


def _skeleton_meta(u, p, parts) -> dict:
    skinned = [d for d in parts if d["skinned"]]
    skel = next((d["skel"] for d in parts if d["skel"] is not None), None)
    if skinned:
        warnings.warn(f"{p}: {', '.join(d['label'] for d in skinned[:3])} skinned to {skel.GetPath()}: read in "
                      "the bind pose (joint animation and skin weights are not applied)", stacklevel=5)
    if skel is None:
        return {}
    s = u.UsdSkel.Skeleton(skel)
    joints = [str(j) for j in (s.GetJointsAttr().Get() or [])]
    flat = lambda a: [list(np.asarray(_matrix(m)).ravel()) for m in (a.Get() or [])]  # noqa: E731
    bind, rest = flat(s.GetBindTransformsAttr()), flat(s.GetRestTransformsAttr())
    if joints == ["root"] and not skinned:
        return {}  # blendrig's own placeholder skeleton
    if len(bind) != len(joints) or len(rest) != len(joints):
        bind = bind if len(bind) == len(joints) else [list(np.eye(4).ravel())] * len(joints)
        rest = rest if len(rest) == len(joints) else bind
    return {"usd_skeleton": {"path": str(skel.GetPath()), "joints": joints, "bind_transforms": bind,
                             "rest_transforms": rest, "skinned_parts": [d["label"] for d in skinned]}}


def rig_from_stage(stage, p: Path, mesh) -> Rig:
    u = pxr()
    root = stage.GetDefaultPrim()
    doc = document(p, root, f"prim {root.GetPath()}" if root else "") if root else None
    prims = _mesh_list(u, stage, p, mesh, doc)
    R = Z_UP.T if u.UsdGeom.GetStageUpAxis(stage) == u.UsdGeom.Tokens.z else np.eye(3)
    units, scale = _units(u, stage, p, doc)
    names_seen = [q.GetName() for q in prims]
    parts = [_read_mesh(u, stage, p, q, R, scale, q.GetName() if names_seen.count(q.GetName()) == 1
                        else str(q.GetPath())) for q in prims]
    where = "customData blendrig"
    combos = []
    if doc is not None:
        names = strings(p, doc, "targets", where)
        for j, c in enumerate(doc.get("combinations") or []):
            ok = isinstance(c, dict) and isinstance(c.get("channel"), str) and c.get("method", "product") in COMBINATION_METHODS
            if not ok or not isinstance(c.get("members"), list) or not all(m in names for m in c["members"]):
                raise FormatError(p, f"{where}.combinations[{j}] must have members (targets), a method and a channel; got {c!r:.80}")
            combos.append((tuple(c["members"]), c.get("method", "product"), c["channel"]))
    else:
        names = list(dict.fromkeys(n for d in parts for n in d["shapes"]))
    if len(set(names)) != len(names):
        raise FormatError(p, f"{where}.targets repeats a name")
    sizes = [d["positions"].shape[0] for d in parts]
    zero = [np.zeros((s, 3)) for s in sizes]
    # one in-between schedule per target over every part (parts lacking a knot interpolate it)
    knots = {n: sorted({round(w, 6) for d in parts if n in d["shapes"] for w, _ in d["shapes"][n][1]}) for n in names}
    masks = [None] * len(names)
    for k in range(len(names)):
        got = [d["masks"].get(str(k)) for d in parts]
        if any(m is not None for m in got):
            masks[k] = np.concatenate([np.ones(s) if m is None else m for m, s in zip(got, sizes)])

    def unmask(d, m):
        return d if m is None else np.where(m[:, None] != 0, d / np.where(m == 0, 1.0, m)[:, None], 0.0)

    def gather(n, w=None):
        cols = []
        for d, z in zip(parts, zero):
            if n not in d["shapes"]:
                cols.append(z)
                continue
            base, inb = d["shapes"][n]
            if w is None:
                cols.append(base)
            else:
                hit = [x for ww, x in inb if round(ww, 6) == w]
                cols.append(hit[0] if hit else _at(base, inb, w))
        return np.concatenate(cols)

    deltas = np.stack([unmask(gather(n), masks[k]) for k, n in enumerate(names)]) if names else np.zeros((0, sum(sizes), 3))
    inbetweens = tuple(Inbetween(n, float(w), unmask(gather(n, w), masks[k]))
                       for k, n in enumerate(names) for w in knots[n])
    combinations = tuple(Combination(m, gather(ch), meth) for m, meth, ch in combos)
    V = np.cumsum([0] + sizes)
    Mc = np.cumsum([0] + [d["faces"].shape[0] for d in parts])
    rig_parts = tuple(Part(d["label"], int(V[i]), int(V[i + 1]), int(Mc[i]), int(Mc[i + 1])) for i, d in enumerate(parts))
    has_uv = any(d["uvs"] is not None for d in parts)
    uvs = np.concatenate([d["uvs"] if d["uvs"] is not None else np.zeros((d["faces"].shape[0], 3, 2))
                          for d in parts]) if has_uv else None
    poly_base = np.cumsum([0] + [int(d["poly"].max()) + 1 if d["poly"].size else 0 for d in parts])
    kw = {"units": units, "metadata": _skeleton_meta(u, p, parts)}
    if doc is not None:
        kw.update(_facts(p, doc, names))
        kw["metadata"] = {**(doc.get("metadata") or {}), **kw["metadata"]}
        if not doc.get("polygon_ids", True):
            poly_base = None
    return Rig(
        np.concatenate([d["positions"] for d in parts]), deltas, tuple(names),
        np.concatenate([d["faces"] + V[i] for i, d in enumerate(parts)]).reshape(-1, 3),
        uvs=uvs, parts=rig_parts, masks=tuple(masks), inbetweens=inbetweens, combinations=combinations,
        polygon_ids=None if poly_base is None else np.concatenate([d["poly"] + poly_base[i] for i, d in enumerate(parts)]),
        **kw)


def _facts(p, doc, names) -> dict:
    where = "customData blendrig"
    K = len(names)
    limits = np.tile([0.0, 1.0], (K, 1))
    lim = doc.get("limits") or {}
    dw = doc.get("default_weights") or {}
    meta = doc.get("metadata") or {}
    if not isinstance(lim, dict) or not isinstance(dw, dict) or not isinstance(meta, dict):
        raise FormatError(p, f"{where}: limits, default_weights and metadata must be objects")
    for n, v in lim.items():
        ok = n in names and isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v)
        if not ok:
            raise FormatError(p, f"{where}.limits[{n!r}] must be [min, max] of a target; got {v!r:.60}")
        limits[names.index(n)] = v
    weights = np.zeros(K)
    for n, v in dw.items():
        if n not in names or isinstance(v, bool) or not isinstance(v, (int, float)):
            raise FormatError(p, f"{where}.default_weights[{n!r}] must be a number of a target; got {v!r:.60}")
        weights[names.index(n)] = v
    muted = strings(p, doc, "muted", where)
    if any(n not in names for n in muted):
        raise FormatError(p, f"{where}.muted names unknown targets")
    return {"limits": limits, "default_weights": weights, "muted": np.isin(names, muted) if K else np.zeros(0, bool)}
