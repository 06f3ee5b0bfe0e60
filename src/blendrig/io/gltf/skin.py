"""Hybrid rigs in glTF (paper 001 §3.4): the skin is glTF's, the driver lives in the joint's extras.

A joint node that a target drives carries ``extras.blendrig.driver``::

    {"target": "jawOpen", "axis": [1, 0, 0], "knots": [0, 1], "degrees": [0, 25]}

``axis`` is in the joint node's own frame (what a player turns: the node's rotation becomes its
rest rotation times the turn, ``rotation = rest · q(axis, θ)``), ``degrees`` the angle at each
slider value of ``knots`` (piecewise linear, extended beyond the ends). Everything else is plain
glTF: the skin's joints and inverse bind matrices, each vertex's JOINTS_n / WEIGHTS_n. Read, the
joint becomes a :class:`blendrig.skinning.Joint` in the rig's space: its pivot and axis are
those of the joint's bind matrix (the inverse of its inverse bind matrix), and each vertex's
skin weight is its glTF weight on that joint. The other joints stay in their bind pose (the rig
is the face in its bind pose); a mesh that is not skinned but hangs under a driven joint
(teeth parented to the jaw) follows that joint with weight 1.

:func:`write_skin` gives a rig written by :func:`blendrig.io.gltf.write.write_gltf` a skin of
its own (a root joint at the origin that keeps the weight the driven joints leave, the driven
joints under it with identity rest rotations); :func:`set_joint_driver` adds or replaces the
driver of a joint of an existing file (``blendrig jaw``), leaving everything else as it was.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ...errors import BlendrigError, FormatError
from ...skinning import Joint, Skin
from .nodes import node_parents, numbers

__all__ = ["read_skin", "write_skin", "set_joint_driver", "joint_drivers", "parse_axis",
           "joint_rotations", "ROOT_JOINT"]

ROOT_JOINT = "blendrig_root"
_DRIVER_KEYS = {"target", "axis", "knots", "degrees"}


def joint_drivers(nodes: list, path=None) -> dict[int, dict]:
    """{node index: its ``extras.blendrig.driver``} of the nodes that have one (checked)."""
    out = {}
    for i, n in enumerate(nodes):
        ex = n.get("extras") if isinstance(n, dict) else None
        br = ex.get("blendrig") if isinstance(ex, dict) else None
        d = br.get("driver") if isinstance(br, dict) else None
        if d is None:
            continue
        where = f"nodes[{i}].extras.blendrig.driver"
        if not isinstance(d, dict) or not isinstance(d.get("target"), str) or set(d) - _DRIVER_KEYS:
            raise FormatError(path, f"{where} must be an object with target (a name), axis, knots and "
                                    f"degrees; got {str(d)[:80]}")
        numbers(d.get("axis"), 3, f"{where}.axis", path)
        k = numbers(d.get("knots", [0, 1]), None, f"{where}.knots", path)
        g = numbers(d.get("degrees"), None, f"{where}.degrees", path)
        if k.size < 2 or k.size != g.size or np.any(np.diff(k) <= 0):
            raise FormatError(path, f"{where}: knots must be 2 or more increasing numbers, as many as degrees; "
                                    f"got {k.tolist()} and {g.tolist()}")
        out[i] = d
    return out


def _node_name(nodes, i) -> str:
    name = nodes[i].get("name")
    return name if isinstance(name, str) and name else f"node_{i}"


def _bind_matrices(f, skin_index: int) -> np.ndarray:
    """The skin's inverse bind matrices (J, 4, 4) (identity when absent)."""
    skin = f.list("skins")[skin_index]
    n = len(skin.get("joints") or [])
    if skin.get("inverseBindMatrices") is None:
        return np.tile(np.eye(4), (n, 1, 1))
    m = np.asarray(f.acc(skin["inverseBindMatrices"]), np.float64)
    if m.shape != (n, 4, 4):
        raise FormatError(f.path, f"skins[{skin_index}].inverseBindMatrices must be {n} MAT4; got shape {m.shape}")
    return m


def _skin_joints(f, s: int) -> list[int]:
    skins = f.list("skins")
    if not isinstance(s, int) or isinstance(s, bool) or not 0 <= s < len(skins):
        raise FormatError(f.path, f"a node's skin must index skins (0..{len(skins) - 1}); got {s!r}")
    joints = skins[s].get("joints")
    if not isinstance(joints, list) or not all(isinstance(j, int) and 0 <= j < len(f.nodes) for j in joints):
        raise FormatError(f.path, f"skins[{s}].joints must list node indices")
    return joints


def _vertex_weights(f, mi: int, prims: list[int], joint_of: list[int], driven: list[int]) -> np.ndarray:
    """(n, D) weights of the vertices of primitives ``prims`` of mesh ``mi`` on the driven nodes
    (glTF JOINTS_n index the skin's joint list ``joint_of``), normalized by the vertex's total."""
    out = []
    col = {node: c for c, node in enumerate(driven)}
    for pi in prims:
        attrs = f.prims(mi)[pi].get("attributes") or {}
        n = f.floats(attrs["POSITION"], 3, "POSITION").shape[0]
        w = np.zeros((n, len(driven)))
        total = np.zeros(n)
        s = 0
        while f"JOINTS_{s}" in attrs and f"WEIGHTS_{s}" in attrs:
            J = np.asarray(f.acc(attrs[f"JOINTS_{s}"]))
            W = np.asarray(f.acc(attrs[f"WEIGHTS_{s}"]), np.float64)
            where = f"meshes[{mi}].primitives[{pi}]"
            if J.shape != (n, 4) or W.shape != (n, 4) or J.dtype.kind not in "ui":
                raise FormatError(f.path, f"{where}: JOINTS_{s} / WEIGHTS_{s} must be {n} VEC4 (integer joints); "
                                          f"got {J.dtype} {J.shape} and {W.shape}")
            if J.size and J.max() >= len(joint_of):
                raise FormatError(f.path, f"{where}.JOINTS_{s} indexes joint {int(J.max())}; the skin has {len(joint_of)}")
            total += W.sum(axis=1)
            nodes = np.asarray(joint_of)[J.astype(np.int64)] if J.size else J
            for node, c in col.items():
                w[:, c] += np.where(nodes == node, W, 0.0).sum(axis=1)
            s += 1
        out.append(np.where(total[:, None] > 0, w / np.where(total > 0, total, 1.0)[:, None], 0.0))
    return np.concatenate(out) if out else np.zeros((0, len(driven)))


def read_skin(f, parts: list[dict], names, mesh_node: dict) -> Skin | None:
    """The rig's skin from the file's driven joints, or None when no joint has a driver.

    ``parts`` are the reader's part records in the rig's vertex order (``mesh``, ``prims``
    and, for a file blendrig wrote, ``vertex_first``: the glTF vertex kept for each vertex).
    """
    nodes = f.nodes
    drivers = joint_drivers(nodes, f.path)
    if not drivers:
        return None
    lost = sorted({d["target"] for d in drivers.values()} - set(names))
    if lost:
        warnings.warn(f"{f.path}: joints driven by {', '.join(lost)} are not kept: the rig read has no "
                      f"such targets", stacklevel=4)
        drivers = {i: d for i, d in drivers.items() if d["target"] in names}
        if not drivers:
            return None
    parents = node_parents(nodes, f.path)

    def ancestors(i):
        while i in parents:
            i = parents[i]
            yield i

    order = sorted(drivers, key=lambda i: len(list(ancestors(i))))     # parents first
    bind: dict[int, np.ndarray] = {}
    used_skins = {nodes[mesh_node[p["mesh"]]].get("skin") for p in parts if p["mesh"] in mesh_node}
    for s in sorted(x for x in used_skins if x is not None) + list(range(len(f.list("skins")))):
        joints = _skin_joints(f, s)
        ibm = _bind_matrices(f, s)
        for k, node in enumerate(joints):
            if node in drivers and node not in bind:
                bind[node] = np.linalg.inv(ibm[k])
    missing = [_node_name(nodes, i) for i in order if i not in bind]
    if missing:
        raise FormatError(f.path, f"nodes {', '.join(missing)} carry a blendrig driver but are no skin's joint")
    joints = []
    for i in order:
        d = drivers[i]
        m = bind[i]
        axis = m[:3, :3] @ np.asarray(d["axis"], np.float64)
        parent = next((_node_name(nodes, a) for a in ancestors(i) if a in drivers), None)
        joints.append(Joint(_node_name(nodes, i), d["target"], m[:3, 3], axis,
                            tuple(d.get("knots", (0.0, 1.0))), tuple(d["degrees"]), parent))
    weights = []
    for p in parts:
        mi = p["mesh"]
        ni = mesh_node.get(mi)
        skin_i = nodes[ni].get("skin") if ni is not None else None
        if skin_i is not None:
            w = _vertex_weights(f, mi, p["prims"], _skin_joints(f, skin_i), order)
            if p.get("vertex_first") is not None:
                w = w[p["vertex_first"]]
        else:
            w = np.zeros((p["count"], len(order)))
            hang = next((a for a in ancestors(ni) if a in drivers), None) if ni is not None else None
            if hang is not None:  # a rigid mesh under a driven joint moves with it
                w[:, order.index(hang)] = 1.0
        weights.append(w)
    W = np.concatenate(weights)
    W = np.clip(W, 0.0, 1.0)
    over = W.sum(axis=1) > 1.0
    W[over] /= W[over].sum(axis=1, keepdims=True)
    return Skin(tuple(joints), W)


def write_skin(doc: dict, b, rig, mesh_nodes: list[int]) -> list[int]:
    """Give the part nodes ``mesh_nodes`` of a document write_gltf built (one per part, in
    order) a skin of the rig's driven joints; returns the new root node (for the scene)."""
    from .write import split_at_seams

    skin = rig.skin
    vertex_maps = [split_at_seams(rig.faces[p.faces] - p.vertex_start, None if rig.uvs is None else rig.uvs[p.faces],
                                  p.vertex_stop - p.vertex_start)[0] for p in rig.parts]
    nodes = doc["nodes"]
    root = len(nodes)
    nodes.append({"name": ROOT_JOINT})
    first = len(nodes)
    index = {j.name: first + k for k, j in enumerate(skin.joints)}
    for j in skin.joints:
        parent = None if j.parent is None else skin.joints[skin.names.index(j.parent)]
        t = j.pivot - (parent.pivot if parent is not None else 0.0)
        driver = {"target": j.target, "axis": j.axis.tolist(), "knots": list(j.knots), "degrees": list(j.degrees)}
        nodes.append({"name": j.name, "translation": [float(x) for x in t], "extras": {"blendrig": {"driver": driver}}})
        host = root if parent is None else index[parent.name]
        nodes[host].setdefault("children", []).append(index[j.name])
    ibm = np.tile(np.eye(4), (1 + len(skin.joints), 1, 1))
    for k, j in enumerate(skin.joints):
        ibm[1 + k, :3, 3] = -j.pivot
    acc = b._add({"bufferView": b.view(ibm.transpose(0, 2, 1).reshape(-1, 16).astype(np.float32)),
                  "componentType": 5126, "count": len(ibm), "type": "MAT4"})
    doc.setdefault("skins", []).append({"name": "blendrig", "joints": [root] + list(index.values()),
                                        "inverseBindMatrices": acc, "skeleton": root})
    s = len(doc["skins"]) - 1
    for node_i, part, vmap in zip(mesh_nodes, rig.parts, vertex_maps):
        w = skin.weights[part.vertex_start:part.vertex_stop][vmap]
        full = np.column_stack([np.clip(1.0 - w.sum(axis=1), 0.0, 1.0), w])   # the root keeps the rest
        sets = -(-full.shape[1] // 4)
        pad = np.zeros((len(full), 4 * sets))
        pad[:, :full.shape[1]] = full
        idx = np.tile(np.arange(4 * sets), (len(full), 1))
        idx[pad == 0] = 0   # a joint of weight 0 is joint 0 (the validator's rule)
        prim = doc["meshes"][nodes[node_i]["mesh"]]["primitives"][0]
        for k in range(sets):
            prim["attributes"][f"JOINTS_{k}"] = b.accessor(idx[:, 4 * k:4 * k + 4].astype(np.uint16), target=34962)
            prim["attributes"][f"WEIGHTS_{k}"] = b.accessor(pad[:, 4 * k:4 * k + 4].astype(np.float32), target=34962)
        nodes[node_i]["skin"] = s
    return [root]


def parse_axis(text) -> np.ndarray:
    """"x", "-y", "z" or three numbers ("1,0,0" or a sequence) as a unit vector."""
    names = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    if isinstance(text, str):
        t = text.strip().lower()
        sign = -1.0 if t.startswith("-") else 1.0
        if t.lstrip("+-") in names:
            return sign * np.array(names[t.lstrip("+-")])
        parts = t.replace(" ", ",").split(",")
        try:
            v = np.array([float(x) for x in parts if x], np.float64)
        except ValueError:
            v = np.zeros(0)
    else:
        try:
            v = np.asarray(text, np.float64).reshape(-1)
        except (TypeError, ValueError):
            v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all() or not np.linalg.norm(v) > 0:
        raise BlendrigError(f"axis must be x, y, z (optionally with a sign) or three numbers like 1,0,0; got {text!r}")
    return v / np.linalg.norm(v)


def _quat_mul(a, b):
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def joint_rotations(node: dict, driver: dict, x) -> np.ndarray:
    """The node's glTF ``rotation`` (x, y, z, w) at driving slider values ``x`` (T,): its rest
    rotation times the driver's turn about its local axis."""
    j = Joint("j", driver["target"], (0, 0, 0), driver["axis"], tuple(driver.get("knots", (0, 1))),
              tuple(driver["degrees"]))
    theta = j.angle(np.asarray(x, np.float64))
    turn = np.concatenate([np.sin(theta / 2)[:, None] * j.axis, np.cos(theta / 2)[:, None]], axis=1)
    rest = np.asarray(node.get("rotation", [0.0, 0.0, 0.0, 1.0]), np.float64)
    return _quat_mul(np.broadcast_to(rest, turn.shape), turn)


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
    from .write import _Builder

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


def write_joint_channels(doc: dict, b, anim: dict, rig, animation, times: np.ndarray, t_acc: int) -> list[str]:
    """Rotation channels in ``anim`` for the driven joints of ``doc`` whose target the take
    keys, sampled at ``times`` (the weights channels' keys, accessor ``t_acc``), so a plain
    glTF player turns the jaw as blendrig does. A channel the animation already had on such a
    node's rotation is replaced. Between keys a player's slerp turns the joint at a constant
    rate, exact where the angle is linear in time over the key interval. Returns the joints
    written."""
    nodes = doc.get("nodes") or []
    drivers = joint_drivers(nodes)
    names = list(animation.names)
    done = []
    for ni, d in drivers.items():
        if d["target"] not in names or (d["target"] in rig.names and rig.muted[rig.index(d["target"])]):
            continue
        x = animation.sample(times)[:, names.index(d["target"])]
        q = joint_rotations(nodes[ni], d, x)
        sampler = {"input": t_acc, "output": b.accessor(q.astype(np.float32)), "interpolation": "LINEAR"}
        chans = anim.setdefault("channels", [])
        samplers = anim.setdefault("samplers", [])
        hit = [c for c in chans if c.get("target", {}).get("node") == ni and c.get("target", {}).get("path") == "rotation"]
        samplers.append(sampler)
        if hit:
            hit[0]["sampler"] = len(samplers) - 1
        else:
            chans.append({"sampler": len(samplers) - 1, "target": {"node": ni, "path": "rotation"}})
        done.append(_node_name(nodes, ni))
    return done


def sync_drivers(doc: dict, acc, rig, renames: dict, path=None) -> None:
    """The in-place editor's part: the file's joint drivers made the rig's (``rig.skin``: each
    joint's target, axis, knots and degrees written into the node of its name, the axis turned
    into the node's frame by its bind matrix; a driver whose target the rig holds but whose
    joint it dropped is removed), and renamed targets followed. The skin itself (weights,
    bind matrices) stays the file's."""
    nodes = doc.get("nodes") or []
    drivers = joint_drivers(nodes, path)
    for i, d in drivers.items():
        if d["target"] in renames:
            d["target"] = renames[d["target"]]
    if rig is None:
        return
    skins = doc.get("skins") or []
    bind: dict[int, np.ndarray] = {}
    for s in skins:
        joints = s.get("joints") or []
        ibm = (np.tile(np.eye(4), (len(joints), 1, 1)) if s.get("inverseBindMatrices") is None
               else np.asarray(acc(s["inverseBindMatrices"]), np.float64).reshape(len(joints), 4, 4))
        for k, node in enumerate(joints):
            bind.setdefault(node, np.linalg.inv(ibm[k]))
    mine = {} if rig.skin is None else {j.name: j for j in rig.skin.joints}
    for i in list(drivers):
        name = _node_name(nodes, i)
        if name not in mine and drivers[i]["target"] in rig.names:
            del nodes[i]["extras"]["blendrig"]["driver"]  # the rig dropped this joint
    for name, j in mine.items():
        hit = [i for i in bind if _node_name(nodes, i) == name]
        if not hit:
            warnings.warn(f"{path}: the rig's joint {name!r} (driven by {j.target}) is no joint of the file's "
                          "skins; its driver is not written", stacklevel=4)
            continue
        i = hit[0]
        local = np.linalg.solve(bind[i][:3, :3], j.axis)
        local = local / np.linalg.norm(local)
        ex = nodes[i].setdefault("extras", {})
        if isinstance(ex, dict):
            ex.setdefault("blendrig", {})["driver"] = {"target": j.target, "axis": [float(x) for x in local],
                                                       "knots": list(j.knots), "degrees": list(j.degrees)}
