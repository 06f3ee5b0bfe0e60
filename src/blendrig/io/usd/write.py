"""Build the USD stage of a rig or of weight curves (layout: :mod:`blendrig.io.usd`), in memory;
:func:`blendrig.io.usd.write_usd` exports it."""

from __future__ import annotations

import json

import numpy as np

from ...errors import BlendrigError
from ...rig import UNITS, Rig
from ...validate import check_choice, json_values
from .base import FORMAT_VERSION, Z_UP, new_stage, prim_names, pxr
from .anim import rig_curves, write_animation

__all__ = ["stage_of_rig"]



def _vec3f(u, a) -> object:
    return u.Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32).reshape(-1, 3))


# ---------------------------------------------------------------------------- rigs
def _skeleton(u, stage, rig: Rig):
    """The Skeleton: the joints a USD source had (``metadata["usd_skeleton"]``), else one root."""
    skel = u.UsdSkel.Skeleton.Define(stage, "/Rig/Skel")
    src = rig.metadata.get("usd_skeleton")
    joints, bind, rest = ["root"], [np.eye(4).ravel()], [np.eye(4).ravel()]
    if isinstance(src, dict):
        try:
            j = [str(x) for x in src["joints"]]
            b = np.asarray(src["bind_transforms"], dtype=np.float64).reshape(len(j), 16)
            r = np.asarray(src["rest_transforms"], dtype=np.float64).reshape(len(j), 16)
            joints, bind, rest = j, list(b), list(r)
        except (KeyError, TypeError, ValueError):
            raise BlendrigError("rig.metadata['usd_skeleton'] must hold joints and 16-number bind and rest "
                                "transforms per joint (as read from USD)") from None
    mat = lambda m: u.Vt.Matrix4dArray([u.Gf.Matrix4d(*map(float, x)) for x in m])  # noqa: E731
    skel.CreateJointsAttr(joints)
    skel.CreateBindTransformsAttr(mat(bind))
    skel.CreateRestTransformsAttr(mat(rest))
    return skel


def _shape(u, stage, path, base, inbetweens, normal_sets, sparse, moved) -> None:
    """One BlendShape: float32 ``base`` (Vp,3) offsets, ``inbetweens`` [(weight, (Vp,3))],
    normal offsets per shape (or None), sparse over the points ``moved`` (any of them moves)."""
    idx = np.flatnonzero(moved)
    n_sets = (1 + len(inbetweens)) * (2 if normal_sets else 1)
    use = sparse is True or (sparse == "auto" and 4 * idx.size + 12 * idx.size * n_sets < 12 * base.shape[0] * n_sets)
    take = (lambda a: np.ascontiguousarray(a[idx])) if use else (lambda a: a)  # noqa: E731
    bs = u.UsdSkel.BlendShape.Define(stage, path)
    bs.CreateOffsetsAttr(_vec3f(u, take(base)))
    if use:
        bs.CreatePointIndicesAttr(u.Vt.IntArray.FromNumpy(idx.astype(np.int32)))
    if normal_sets:
        bs.CreateNormalOffsetsAttr(_vec3f(u, take(normal_sets[0])))
    for j, (w, d) in enumerate(inbetweens):
        ib = bs.CreateInbetween(f"ib{j}")
        ib.SetWeight(float(w))
        ib.SetOffsets(_vec3f(u, take(d)))
        if normal_sets:
            ib.SetNormalOffsets(_vec3f(u, take(normal_sets[1 + j])))


def _f32(a, R) -> np.ndarray:
    """``a`` turned to the file's up axis (``R`` None: as is), as contiguous float32."""
    return np.ascontiguousarray(a if R is None else a @ R, dtype=np.float32)


def rig_shapes(rig: Rig) -> tuple[np.ndarray, list]:
    """The rig's basis as (rows, V, 3) and its blend shapes as ``(name, row, [(weight, row) of
    its in-betweens])``: the targets, then the combinations (rows index the basis)."""
    from ...evaluate import basis

    D = np.asarray(basis(rig)).reshape(-1, rig.V, 3)
    K, B = rig.K, len(rig.inbetweens)
    by_target: dict[str, list] = {}
    for j, b in enumerate(rig.inbetweens):
        by_target.setdefault(b.target, []).append((b.weight, 1 + K + j))
    shapes = [(n, 1 + k, by_target.get(n, [])) for k, n in enumerate(rig.names)]
    shapes += [(c.name, 1 + K + B + j, []) for j, c in enumerate(rig.combinations)]
    return D, shapes


def _mesh(u, stage, path, rig: Rig, part, D, shapes, skel_path, sparse, normals, R):
    """The Mesh of ``part``: its points, polygons, st, normals and blend shapes. ``D`` is the
    masked basis (1 + K_all, V, 3); ``shapes`` [(channel, row, [(weight, row)])]."""
    from ..gltf.write import target_normals
    from ..obj import _polygons

    vs = part.vertices
    faces = rig.faces[part.faces] - part.vertex_start
    if faces.size and (faces.min() < 0 or faces.max() >= part.vertex_stop - part.vertex_start):
        raise BlendrigError(f"part {part.name!r} has faces on vertices of another part; a USD mesh holds "
                            "its own points (give each part its own vertices)")
    uvs = None if rig.uvs is None else rig.uvs[part.faces]
    pid = None if rig.polygon_ids is None else rig.polygon_ids[part.faces]
    tri, corner, sizes = _polygons(faces, uvs, pid)
    mesh = u.UsdGeom.Mesh.Define(stage, path)
    points = rig.neutral[vs] if R is None else rig.neutral[vs] @ R
    mesh.CreatePointsAttr(_vec3f(u, points))
    if points.size:
        mesh.CreateExtentAttr(_vec3f(u, np.stack([points.min(0), points.max(0)])))
    mesh.CreateFaceVertexCountsAttr(u.Vt.IntArray.FromNumpy(sizes.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(u.Vt.IntArray.FromNumpy(faces[tri, corner].astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(u.UsdGeom.Tokens.none)  # a scanned face is no subdivision cage
    if uvs is not None:
        st = u.UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", u.Sdf.ValueTypeNames.TexCoord2fArray,
                                                        u.UsdGeom.Tokens.faceVarying)
        st.Set(u.Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uvs[tri, corner], dtype=np.float32)))
    nd = None
    if normals:
        rows = [r for _, r, ibs in shapes for r in [r] + [x for _, x in ibs]]
        n0, nd_all = target_normals(points, D[rows][:, vs] if R is None else D[rows][:, vs] @ R, faces)
        mesh.CreateNormalsAttr(_vec3f(u, n0))
        mesh.SetNormalsInterpolation(u.UsdGeom.Tokens.vertex)
        nd = {r: _f32(n, None) for r, n in zip(rows, nd_all)}
    binding = u.UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel_path])
    channels, targets, taken = [], [], set()
    for channel, row, ibs in shapes:
        base = _f32(D[row][vs], R)
        inb = [(w, _f32(D[r][vs], R)) for w, r in ibs]
        sets = None if nd is None else [nd[row]] + [nd[r] for _, r in ibs]
        moved = np.zeros(base.shape[0], bool)
        for a in [base] + [d for _, d in inb] + (sets or []):
            moved |= (a != 0).any(axis=1)
        if not moved.any():
            continue  # this part does not move for this channel: the reader fills zeros
        name = prim_names(u, [channel], taken)[0]
        _shape(u, stage, f"{path}/{name}", base, inb, sets, sparse, moved)
        channels.append(channel)
        targets.append(f"{path}/{name}")
    binding.CreateBlendShapesAttr(channels)
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    masks = {str(k): u.Vt.FloatArray.FromNumpy(np.ascontiguousarray(m[vs], dtype=np.float32))
             for k, m in enumerate(rig.masks) if m is not None}
    mesh.GetPrim().SetCustomData({"blendrig": {"part": part.name, "masks": masks}})


def _rig_document(rig: Rig, parts: list[str]) -> dict:
    dflt = (rig.limits[:, 0] == 0) & (rig.limits[:, 1] == 1)
    return json_values({
        "format_version": FORMAT_VERSION, "targets": list(rig.names), "parts": parts,
        "combinations": [{"members": list(c.members), "method": c.method, "channel": c.name}
                         for c in rig.combinations],
        "limits": {n: rig.limits[k].tolist() for k, n in enumerate(rig.names) if not dflt[k]},
        "muted": [n for n, m in zip(rig.names, rig.muted) if m],
        "default_weights": {n: float(w) for n, w in zip(rig.names, rig.default_weights) if w != 0},
        "units": rig.units, "polygon_ids": rig.polygon_ids is not None,
        "metadata": {k: v for k, v in rig.metadata_document().items() if k != "usd_skeleton"},
    }, "rig metadata")


def stage_of_rig(rig, *, animation=None, sparse="auto", normals=False, up_axis="Y", fps=None,
                 key_tol=None):
    """The stage of ``rig`` (see :func:`blendrig.io.usd.write_usd` for the parameters)."""
    from ..gltf.checks import check_float32

    u = pxr()
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if sparse not in ("auto", True, False):
        raise BlendrigError(f"sparse must be 'auto', True or False; got {sparse!r}")
    check_choice(up_axis, "up_axis", ("Y", "Z"))
    check_float32(rig, "USD")
    clash = sorted({c.name for c in rig.combinations} & set(rig.names))
    if clash:
        raise BlendrigError(f"combination channel {clash[0]!r} has the name of a target; rename the target")
    curves = None if animation is None else rig_curves(rig, animation, key_tol)
    stage = new_stage(u, UNITS.get(rig.units, 1.0), up_axis)
    root = u.UsdSkel.Root.Define(stage, "/Rig")
    stage.SetDefaultPrim(root.GetPrim())
    skel = _skeleton(u, stage, rig)
    R = Z_UP if up_axis == "Z" else None
    D, shapes = rig_shapes(rig)
    prims = prim_names(u, [p.name for p in rig.parts], {"Skel"})
    for part, prim in zip(rig.parts, prims):
        _mesh(u, stage, f"/Rig/{prim}", rig, part, D, shapes, skel.GetPath(), sparse, normals, R)
    doc = _rig_document(rig, [f"/Rig/{p}" for p in prims])
    root.GetPrim().SetCustomData({"blendrig": {"json": json.dumps(doc)}})
    if curves is not None:
        t, values, extra, interp = curves
        channels = list(rig.names) + [c.name for c in rig.combinations]
        anim = write_animation(u, stage, "/Rig/Skel/Anim", channels, t, values, extra,
                                {"interpolation": interp, "derived": [c.name for c in rig.combinations],
                                **({"units": animation.units} if animation.units else {})}, fps,
                               key_times=animation.times)
        u.UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return stage
