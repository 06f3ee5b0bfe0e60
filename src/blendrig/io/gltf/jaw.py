"""``blendrig jaw``: add or replace the driver of a joint of an existing glTF file in place (a hybrid
rig, paper 001 §3.4; the layout is :mod:`blendrig.io.gltf.skin`'s), leaving everything else as it was."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import BlendrigError
from ...skinning import Joint
from .skin import _node_name, _skin_joints, _vertex_weights, parse_axis

__all__ = ["set_joint_driver"]


def set_joint_driver(src, dst, *, bone: str, target: str, axis="x", degrees: float | None = None,
                     knots=None, angles=None) -> dict:
    """Write ``src`` (.glb/.gltf) to ``dst`` with joint ``bone`` driven by target ``target``.

    Parameters
    ----------
    bone : str
        The name of a node that is a joint of one of the file's skins.
    target : str
        A morph target of a mesh that skin deforms (e.g. "jawOpen").
    axis : "x", "y", "z" (signed) or 3 numbers
        The turn's axis in the joint's own frame.
    degrees : float, optional
        Degrees per unit weight (knots 0 and 1); or give ``knots`` and ``angles`` (degrees at
        each knot) for a curve.

    Returns
    -------
    dict
        ``{"output", "bone", "target", "axis", "knots", "degrees", "vertices"}`` (vertices: how
        many vertices the joint moves).
    """
    from .container import read_container, write_glb, write_gltf_json
    from .read import _File, _guard
    from .keep import embed_external
    from .builder import _Builder

    src, dst = Path(src), Path(dst)
    if dst.suffix.lower() not in (".glb", ".gltf", ".vrm"):
        raise BlendrigError(f"{dst}: the output must be .glb or .gltf (or .vrm from a .vrm); got suffix "
                            f"{dst.suffix or '(none)'!r}")
    if src.suffix.lower() not in (".glb", ".gltf", ".vrm"):  # a .vrm is a glb
        raise BlendrigError(f"{src}: a joint driver needs a .glb, .gltf or .vrm rig; got suffix {src.suffix or '(none)'!r}")
    if dst.suffix.lower() == ".vrm" and src.suffix.lower() != ".vrm":
        raise BlendrigError(f"{dst}: a .vrm output needs a .vrm input (make the VRM avatar with "
                            "'blendrig convert IN OUT.vrm' first)")
    if dst.resolve() == src.resolve():
        raise BlendrigError(f"{dst}: the output must not be the input; write to a new file")
    ax = parse_axis(axis)
    if (degrees is None) == (knots is None and angles is None):
        raise BlendrigError("give degrees (per unit weight) or knots and angles (a curve), not both or neither")
    if degrees is not None:
        knots, angles = (0.0, 1.0), (0.0, float(degrees))
    Joint(bone, target, (0, 0, 0), ax, tuple(knots), tuple(angles))  # checks the schedule
    with _guard(src):
        f = _File(src)
        nodes = f.nodes
        named = [i for i, n in enumerate(nodes) if n.get("name") == bone]
        joints_of = {s: _skin_joints(f, s) for s in range(len(f.list("skins")))}
        all_joints = sorted({_node_name(nodes, j) for js in joints_of.values() for j in js})
        hit = [i for i in named if any(i in js for js in joints_of.values())]
        if not hit:
            where = "is not a joint of any skin" if named else "is no node of the file"
            raise BlendrigError(f"{src}: bone {bone!r} {where}; joints are {', '.join(all_joints) or '(none: the file has no skin)'}")
        ni = hit[0]
        skins = [s for s, js in joints_of.items() if ni in js]
        targets, moved = set(), 0
        for k, n in enumerate(nodes):
            if n.get("skin") in skins and isinstance(n.get("mesh"), int):
                mi = n["mesh"]
                targets.update(f.morph_names(mi))
                w = _vertex_weights(f, mi, list(range(len(f.prims(mi)))), joints_of[n["skin"]], [ni])
                moved += int(np.count_nonzero(w[:, 0] > 0))
        if target not in targets:
            raise BlendrigError(f"{src}: target {target!r} is not a morph target of a mesh skinned to {bone!r}; "
                                f"targets are {', '.join(sorted(targets)) or '(none)'}")
    doc, buffers = read_container(src)
    node = doc["nodes"][ni]
    extras = node.setdefault("extras", {})
    if not isinstance(extras, dict):
        raise BlendrigError(f"{src}: nodes[{ni}].extras is not an object; blendrig cannot add its driver there")
    extras.setdefault("blendrig", {})["driver"] = {"target": target, "axis": [float(x) for x in ax],
                                                    "knots": [float(x) for x in knots],
                                                    "degrees": [float(x) for x in angles]}
    if not doc.get("buffers"):
        doc["buffers"] = [{"byteLength": 0}]
    blob = bytearray(buffers[0] if buffers else b"")
    with _guard(src):
        embed_external(doc, _Builder(doc, blob), src)
    doc["buffers"][0]["byteLength"] = len(blob)
    if dst.suffix.lower() in (".glb", ".vrm"):
        doc["buffers"][0].pop("uri", None)
        write_glb(dst, doc, bytes(blob))
    else:
        write_gltf_json(dst, doc, bytes(blob))
    return {"output": str(dst), "bone": bone, "target": target, "axis": [float(x) for x in ax],
            "knots": [float(x) for x in knots], "degrees": [float(x) for x in angles], "vertices": moved}
