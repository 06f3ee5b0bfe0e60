"""Read a VRM avatar (.vrm: VRM 1.0 ``VRMC_vrm`` or VRM 0.x ``VRM``) as a rig.

The rig is the glTF rig of the file (:func:`blendrig.io.gltf.read.read_gltf`: its morph targets) with
one target more per expression (preset or custom): the sum of its morph-target binds, each
bind's weight times that morph target's delta — so ``evaluate`` with an expression at 1 poses
the mesh as a VRM client does (three-vrm adds ``weight × bind weight`` to each morph's
influence). Expression targets are named as VRM 1.0 names the presets (a 0.x ``joy`` is
``happy``, ``a`` is ``aa``; a custom 0.x group keeps its ``name``), flagged ``("vrm_expression",)``,
and their binds are kept in ``metadata["vrm"]`` with the humanoid bones (bone -> node name), the
look-at and the version. Binds on meshes outside the rig (a teeth mesh with its own targets)
are named in one warning. The default weights of the bound morph targets are 0: a client's
expression manager sets them from the expressions (the others keep the file's weights).

VRM 0.x bind weights are 0..100 (scaled to 0..1), 1.0's are 0..1; a weight outside its range,
a bind to a node, mesh or morph target the file lacks, or a preset VRM does not define is a
FormatError. A 0.x avatar faces -z; its rig is turned 180° about y so that, as every blendrig
rig from glTF, it faces +z with the subject's left at +x.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from ...errors import BlendrigError, FormatError
from ...evaluate import basis, expanded_names
from ...rig import Rig
from .vrm_presets import PRESETS, V1_FROM_V0, VRM0_PRESETS

__all__ = ["read_vrm", "vrm_extension", "humanoid_nodes", "expression_binds", "scene_morph_weights"]



def _check_doc(doc) -> None:
    if not isinstance(doc, dict):
        raise BlendrigError(f"doc must be a glTF JSON document (a dict); got {type(doc).__name__}")


def vrm_extension(doc: dict, path=None) -> tuple[int, dict] | None:
    """``(version, extension object)`` of a VRM document (1 for VRMC_vrm, 0 for VRM), or None."""
    _check_doc(doc)
    ext = doc.get("extensions")
    if not isinstance(ext, dict):
        return None
    for key, version in (("VRMC_vrm", 1), ("VRM", 0)):
        if key in ext:
            if not isinstance(ext[key], dict):
                raise FormatError(path, f"extensions.{key} must be an object")
            return version, ext[key]
    return None


def humanoid_nodes(doc: dict, path=None) -> dict[str, int]:
    """{VRM bone: node index} of a VRM document's humanoid ({} for a plain glTF)."""
    found = vrm_extension(doc, path)
    if found is None:
        return {}
    version, ext = found
    hum = ext.get("humanoid")
    if not isinstance(hum, dict):
        return {}
    n = len(doc.get("nodes", []) or [])
    out = {}
    bones = hum.get("humanBones")
    items = (bones.items() if version == 1 and isinstance(bones, dict) else
             ((b.get("bone"), b) for b in bones if isinstance(b, dict)) if isinstance(bones, list) else ())
    for bone, spec in items:
        node = spec.get("node") if isinstance(spec, dict) else None
        if not isinstance(bone, str) or isinstance(node, bool) or not isinstance(node, int) or not 0 <= node < n:
            raise FormatError(path, f"humanoid bone {bone!r} names node {node!r}; the file has {n} nodes")
        out[bone] = node
    return out


def _weight(w, scale: float, where: str, path) -> float:
    if w is None:
        return 1.0
    if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or not 0 <= w <= scale:
        rng = "0..100 (VRM 0.x's scale)" if scale == 100 else "0..1 (VRM 1.0's scale)"
        raise FormatError(path, f"{where}.weight must be a number in {rng}; got {w!r}")
    return float(w) / scale


def _morph_count(doc: dict, mi: int) -> int:
    prims = doc["meshes"][mi].get("primitives") or [{}]
    return len(prims[0].get("targets") or []) if isinstance(prims[0], dict) else 0


def expression_binds(doc: dict, path=None) -> tuple[int, dict[str, list[tuple[int, int, float]]]]:
    """``(version, {expression name: [(mesh, morph index, weight 0..1), ...]})`` of a VRM
    document, checked (see the module docstring)."""
    found = vrm_extension(doc, path)
    if found is None:
        raise FormatError(path, "not a VRM file: the glTF has no VRMC_vrm (1.0) or VRM (0.x) extension")
    version, ext = found
    nodes, meshes = doc.get("nodes", []) or [], doc.get("meshes", []) or []
    out: dict[str, list] = {}

    def mesh_ok(mi, where):
        if isinstance(mi, bool) or not isinstance(mi, int) or not 0 <= mi < len(meshes):
            raise FormatError(path, f"{where}.mesh is {mi!r}; the file has {len(meshes)} meshes")
        return mi

    def index_ok(mi, k, where):
        n = _morph_count(doc, mi)
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < n:
            raise FormatError(path, f"{where}.index is {k!r}; meshes[{mi}] has {n} morph targets")
        return k

    if version == 1:
        exprs = ext.get("expressions", {})
        if not isinstance(exprs, dict):
            raise FormatError(path, "VRMC_vrm.expressions must be an object")
        for group in ("preset", "custom"):
            table = exprs.get(group, {})
            if not isinstance(table, dict):
                raise FormatError(path, f"VRMC_vrm.expressions.{group} must be an object")
            for name, spec in table.items():
                where = f"VRMC_vrm.expressions.{group}.{name}"
                if group == "preset" and name not in PRESETS:
                    raise FormatError(path, f"{where}: {name!r} is no VRM 1.0 expression preset; presets: "
                                            f"{', '.join(PRESETS)} (other names go under expressions.custom)")
                if not isinstance(spec, dict):
                    raise FormatError(path, f"{where} must be an object")
                binds = []
                for j, b in enumerate(spec.get("morphTargetBinds") or []):
                    w = f"{where}.morphTargetBinds[{j}]"
                    node = b.get("node") if isinstance(b, dict) else None
                    if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node < len(nodes):
                        raise FormatError(path, f"{w}.node is {node!r}; the file has {len(nodes)} nodes")
                    mi = mesh_ok(nodes[node].get("mesh"), f"{w} (nodes[{node}])")
                    binds.append((mi, index_ok(mi, b.get("index"), w), _weight(b.get("weight", 1.0), 1.0, w, path)))
                out[name] = binds
        return 1, out
    bsm = ext.get("blendShapeMaster", {})
    if not isinstance(bsm, dict):
        raise FormatError(path, "VRM.blendShapeMaster must be an object")
    groups = bsm.get("blendShapeGroups", [])
    if not isinstance(groups, list):
        raise FormatError(path, "VRM.blendShapeMaster.blendShapeGroups must be a list")
    for gi, g in enumerate(groups):
        where = f"VRM.blendShapeMaster.blendShapeGroups[{gi}]"
        if not isinstance(g, dict):
            raise FormatError(path, f"{where} must be an object")
        preset = g.get("presetName", "unknown") or "unknown"
        if preset not in VRM0_PRESETS:
            raise FormatError(path, f"{where}.presetName {preset!r} is no VRM 0.x preset; presets: {', '.join(VRM0_PRESETS)}")
        name = V1_FROM_V0.get(preset) if preset != "unknown" else g.get("name")
        if not isinstance(name, str) or not name:
            raise FormatError(path, f"{where}: a custom (presetName 'unknown') group needs a name")
        if name in out:
            raise FormatError(path, f"{where}: expression {name!r} is defined twice")
        binds = []
        for j, b in enumerate(g.get("binds") or []):
            w = f"{where}.binds[{j}]"
            if not isinstance(b, dict):
                raise FormatError(path, f"{w} must be an object")
            mi = mesh_ok(b.get("mesh"), w)
            binds.append((mi, index_ok(mi, b.get("index"), w), _weight(b.get("weight", 100.0), 100.0, w, path)))
        out[name] = binds
    return 0, out


def read_vrm(path, *, expressions: bool = True, mesh=None, apply_transforms: bool = True) -> Rig:
    """Read a .vrm avatar as a rig with a target per VRM expression (see the module docstring).

    Parameters
    ----------
    path : str or Path
    expressions : bool
        Add the expression targets (default); False gives the glTF rig with the VRM facts in
        its metadata.
    mesh, apply_transforms
        As :func:`blendrig.io.gltf.read.read_gltf`.

    Raises
    ------
    FormatError
        Not a VRM file; a bind to a missing node, mesh or morph target; a weight outside its
        version's range; an unknown preset.
    """
    from .read import _File, _guard, _mesh_names, _select, read_gltf
    from .nodes import world_matrices

    p = Path(path)
    if not isinstance(expressions, bool):
        raise BlendrigError(f"expressions must be True or False; got {expressions!r}")
    rig = read_gltf(p, mesh=mesh, apply_transforms=apply_transforms)
    with _guard(p), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # read_gltf has said what it had to say about the file
        f = _File(p)
        version, table = expression_binds(f.doc, p)
        bones = humanoid_nodes(f.doc, p)
        world, mesh_node = world_matrices(f.nodes, f.doc, p)
        display = _mesh_names(f, mesh_node)
        chosen = _select(f, mesh, display)
        ranges = _mesh_ranges(rig, chosen, display)
        names = {mi: f.morph_names(mi) for mi in ranges}
        ext = vrm_extension(f.doc, p)[1]
        if apply_transforms:
            rig = _transform(rig, _rest_skinning(f, ranges, mesh_node, world))
    if version == 0:  # 0.x faces -z: turned to face +z as every glTF rig
        rig = _transform(rig, {r: np.diag([-1.0, 1.0, -1.0, 1.0]) for rr in ranges.values() for r in rr})
    terms = {n: i for i, n in enumerate(expanded_names(rig))}
    B = basis(rig)[1:].reshape(len(terms), rig.V, 3)
    outside = sorted({display[mi] for binds in table.values() for mi, _, _ in binds if mi not in ranges})
    if outside and expressions:
        warnings.warn(f"{p}: expression binds on mesh(es) outside the rig ({', '.join(outside)}) are not in its "
                      "expression targets (read with mesh= to choose the meshes)", stacklevel=2)
    kept: dict[str, list] = {}
    out = rig
    for name, binds in table.items():
        delta = np.zeros((rig.V, 3))
        used = []
        for mi, k, w in binds:
            if mi not in ranges:
                continue
            term = names[mi][k]
            if term not in terms:
                continue  # a target of a mesh outside the rig's target set
            for a, b in ranges[mi]:
                delta[a:b] += w * B[terms[term], a:b]
            used.append({"target": term, "weight": round(w, 9), "mesh": display[mi]})
        kept[name] = used
        if not expressions:
            continue
        tname = name if name not in rig.names else f"{name}_vrm"
        out = out.with_target(tname, delta).with_flags(tname, "vrm_expression")
    bound = {b["target"] for used in kept.values() for b in used}
    if out.default_weights is not None and bound & set(out.names):
        # a VRM client's expression manager sets every bound morph target from the expressions
        # (0 with all of them at 0); the others keep the file's weights
        dw = np.array(out.default_weights, dtype=np.float64)
        dw[[out.index(n) for n in bound if n in out.names]] = 0.0
        out = out.replace(default_weights=dw)
    nodes = f.doc.get("nodes", []) or []
    look = ext.get("lookAt") if version == 1 else (ext.get("firstPerson") or {})
    info = {"version": "1.0" if version == 1 else "0.x", "expressions": kept,
            "humanoid": {b: nodes[i].get("name") or f"nodes[{i}]" for b, i in bones.items()},
            "look_at": (look.get("type") if version == 1 else look.get("lookAtTypeName")) if isinstance(look, dict) else None}
    return out.with_metadata(vrm=info)


def _mesh_ranges(rig: Rig, chosen: list[int], display: list[str]) -> dict[int, list[tuple[int, int]]]:
    """{mesh index: [(first vertex, end vertex) of each of its parts]}: the reader names a part
    after its mesh (``name`` or ``name/<primitive>``) in the order of the chosen meshes."""
    out: dict[int, list] = {}
    parts = list(rig.parts)
    j = 0
    for mi in chosen:
        while j < len(parts) and (parts[j].name == display[mi] or parts[j].name.startswith(display[mi] + "/")):
            out.setdefault(mi, []).append((parts[j].vertex_start, parts[j].vertex_stop))
            j += 1
    return out


def _rest_skinning(f, ranges: dict, mesh_node: dict, world: dict) -> dict:
    """{(first, end vertex): 4x4} for the parts of skinned meshes whose joints, at rest, all move
    the mesh by one matrix other than the identity (``world(joint) · inverseBind``): a client
    draws the mesh there (a 0.x avatar turned by a node above its skeleton)."""
    out = {}
    skins = f.doc.get("skins", []) or []
    for mi, rr in ranges.items():
        ni = mesh_node.get(mi)
        si = f.nodes[ni].get("skin") if ni is not None else None
        if isinstance(si, bool) or not isinstance(si, int) or not 0 <= si < len(skins):
            continue
        joints = skins[si].get("joints") or []
        if not joints:
            continue
        ibm = (np.asarray(f.acc(skins[si]["inverseBindMatrices"]), dtype=np.float64)
               if skins[si].get("inverseBindMatrices") is not None else np.broadcast_to(np.eye(4), (len(joints), 4, 4)))
        S = np.stack([world[j] @ ibm[n] for n, j in enumerate(joints)])
        scale = max(1.0, float(np.abs(S[:, :3, 3]).max()))
        if np.abs(S - S[0]).max() > 1e-5 * scale or np.allclose(S[0], np.eye(4), atol=1e-6):
            continue  # posed differently per joint (not a rest pose), or already in place
        out.update({r: S[0] for r in rr})
    return out


def _transform(rig: Rig, mats: dict) -> Rig:
    """``rig`` with each vertex range's positions mapped by its 4x4 (deltas by the linear part)."""
    if not mats:
        return rig
    neutral, deltas = rig.neutral.copy(), rig.deltas.copy()
    ib = [b.delta.copy() for b in rig.inbetweens]
    cb = [c.delta.copy() for c in rig.combinations]
    for (a, b), M in mats.items():
        L, t = M[:3, :3], M[:3, 3]
        neutral[a:b] = neutral[a:b] @ L.T + t
        deltas[:, a:b] = deltas[:, a:b] @ L.T
        for d in ib + cb:
            d[a:b] = d[a:b] @ L.T
    return rig.replace(neutral=neutral, deltas=deltas,
                       inbetweens=tuple(type(x)(x.target, x.weight, d) for x, d in zip(rig.inbetweens, ib)),
                       combinations=tuple(type(x)(x.members, d, x.method) for x, d in zip(rig.combinations, cb)))


def fold_expressions(rig, weights):
    """A take on a rig read from a .vrm, as curves of the file's own morph targets: each
    expression target's weight goes to the morph targets it binds (times each bind's weight), so
    a copy of the file can carry the take. Returns (names, weights (T, K')); any other rig's
    names and weights as they are."""
    w = np.asarray(weights, dtype=np.float64)
    exprs = [n for n in rig.names if "vrm_expression" in rig.target_flags(n)]
    if not exprs:
        return list(rig.names), w
    table = (rig.metadata.get("vrm") or {}).get("expressions") or {}
    keep = [n for n in rig.names if n not in exprs]
    out = w[:, [rig.index(n) for n in keep]].copy()
    col = {n: i for i, n in enumerate(keep)}
    for name in exprs:
        for b in table.get(name, table.get(name.removesuffix("_vrm"), [])):
            if b["target"] in col:
                out[:, col[b["target"]]] += w[:, rig.index(name)] * b["weight"]
    return keep, out


def scene_morph_weights(rig: Rig, scene, weights: dict) -> dict:
    """The morph weights a VRM client sets on the whole avatar (every mesh: face, eyes, teeth),
    from weights of ``rig`` (:func:`read_vrm` of the same file) by target name.

    A morph target an expression binds gets, on its own mesh, the rig's weight of its name (0 when
    the rig has none) plus the sum of each expression's weight times its bind weight, under the
    key ``(mesh index, morph index)`` (see :func:`blendrig.io.gltf.scene.pose_scene`); the
    expression names leave the dict and every other name passes through. ``scene`` is
    :func:`blendrig.io.gltf.scene.load_scene` of the .vrm."""
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if not isinstance(weights, dict):
        raise BlendrigError(f"weights must be a dict of target name -> weight; got {type(weights).__name__}")
    _, table = expression_binds(scene.doc, scene.path)
    flagged = {n for n in rig.names if "vrm_expression" in (rig.flags.get(n) or ())}
    morphs = {pr.mesh: pr.target_names for pr in scene.primitives}
    out = {n: v for n, v in weights.items() if n not in flagged}
    bound: dict[tuple[int, int], float] = {}
    for name, binds in table.items():
        target = name if name in flagged else f"{name}_vrm" if f"{name}_vrm" in flagged else None
        we = float(weights.get(target, 0.0)) if target is not None else 0.0
        for mi, k, bw in binds:
            if (mi, k) not in bound:
                names = morphs.get(mi) or []
                bound[mi, k] = float(out.get(names[k], 0.0)) if k < len(names) else 0.0
            bound[mi, k] += we * bw
    out.update(bound)
    return out
