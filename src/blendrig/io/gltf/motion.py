"""Head and eye motion on glTF nodes: which node each moving part drives, and its channels.

The parts (:mod:`blendrig.animation.rotations`): ``Head``, ``LeftEye``, ``RightEye``. Each is
bound to one node of the file, found by name unless ``bind`` names it:

* an eye: a node whose name says eye and left/right (``LeftEye``, ``eyeLeft``, ``eye_L``,
  ``Eye.L``, ``grp_eyeLeft``, ``mixamorig:LeftEye``; not eyelids, lashes, brows or ``*_end``),
  a joint first, then a node the file already rotates, then the outermost of a chain;
* the head: a joint named head (``Head``, ``mixamorig:Head``; not ``HeadTop_End``); else a node
  named head above every face mesh and both eyes; else the lowest common ancestor of the face
  meshes and eye nodes (the root of the face: facecap's ``grp_transform``).

Nodes holding a skinned mesh never bind (glTF ignores their transform). The front of a glTF
asset faces +z (glTF 2.0 §3.4), so the subject's left is +x: when both eyes are found by name and
the "left" one lies at the subject's right (facecap names its eyes from the viewer's side), the
two are swapped. A part binds to nothing when no node fits; the caller reports it.

The rotation ``R(t)`` of a part is in the model axes (x to the subject's left, y up, z out of the
face). A node turns about its own origin: its local rotation becomes ``Rp^T R Rp · R_rest``
(``Rp`` its parent's world rotation at rest). With the head translation (HeadX/Y/Z: a solve's head
pose ``x -> R x + t`` about the model origin) the head node's world transform becomes
``H · W_rest`` with ``H(x) = R x + t``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ...animation.rotations import GROUPS, group_of, motion_groups
from ...errors import BlendrigError
from .nodes import local_matrix, node_parents, world_matrices


def point(anim: dict, ci: int, sampler: dict) -> None:
    """Give channel ``ci`` the sampler: edit its own in place, or add one when it is shared."""
    ch = anim["channels"][ci]
    si = ch["sampler"]
    if sum(c.get("sampler") == si for c in anim["channels"]) == 1:
        anim["samplers"][si] = sampler
    else:
        anim["samplers"].append(sampler)
        ch["sampler"] = len(anim["samplers"]) - 1


__all__ = ["Binding", "bind_parts", "node_tracks", "file_tracks", "take_tracks", "write_tracks", "posed_nodes",
           "face_nodes", "eye_shape_turns", "eye_shape_targets", "eye_mode", "hold_eye_shapes", "EYE_MODES", "EYE_TURN_MIN", "parse_bind", "motion_notes"]

#: How a take's eye motion turns the eyes (``--bind eyes=MODE``): "auto" (the eye-look shapes
#: when they turn the eye meshes, else the eye joints), "shapes", "joints" (the eye joints turn,
#: the eye-look shapes of the eye meshes are held at 0), "both" (each turns the eyes: twice).
EYE_MODES = ("auto", "shapes", "joints", "both")
#: An eye-look target whose deltas turn a mesh rigidly by at least this many degrees at full
#: weight turns the eye itself.
EYE_TURN_MIN = 5.0

_EYE_LOOK = re.compile(r"^eyeLook(Up|Down|In|Out)(Left|Right)$")
_EXCLUDE = {"lid", "lids", "lash", "lashes", "brow", "brows", "socket", "end", "target", "look", "top",
            "tear", "shadow", "occlusion", "highlight", "spec"}
_LEFT, _RIGHT = {"l", "left", "lft"}, {"r", "right", "rgt"}


@dataclass(frozen=True)
class Binding:
    """Part ``group`` drives ``nodes[node]`` (named ``name``); ``how`` says why that node."""

    group: str
    node: int
    name: str
    how: str


def _tokens(name: str) -> list[str]:
    base = re.split(r"[:|]", name)[-1]
    base = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", base)
    return [t for t in re.split(r"[^a-z0-9]+", base.lower()) if t]


def _label(doc: dict, i: int) -> str:
    n = doc["nodes"][i].get("name")
    return n if isinstance(n, str) and n else f"nodes[{i}]"


def _is_eye(tokens: list[str], side: set) -> bool:
    eye = any(t in ("eye", "eyeball", "eyes") for t in tokens)
    glued = any(re.fullmatch(r"(eye|eyeball)(l|r|left|right)", t) for t in tokens)
    sided = any(t in side for t in tokens) or any(re.fullmatch(r"(eye|eyeball)" + s, t) for t in tokens for s in side)
    return (eye or glued) and sided and not _EXCLUDE.intersection(tokens)


def _is_head(tokens: list[str]) -> bool:
    return "head" in tokens and not _EXCLUDE.intersection(tokens) and "mesh" not in tokens


def _context(doc: dict):
    nodes = doc.get("nodes", []) or []
    joints = {j for s in doc.get("skins", []) or [] for j in (s.get("joints") or []) if isinstance(j, int)}
    skinned = {i for i, n in enumerate(nodes) if "skin" in n and "mesh" in n}
    rotated = {c.get("target", {}).get("node") for a in doc.get("animations", []) or []
               for c in a.get("channels", []) or [] if c.get("target", {}).get("path") == "rotation"}
    return nodes, node_parents(nodes), joints, skinned, rotated


def _ancestors(parents: dict, i: int) -> list[int]:
    out = [i]
    while out[-1] in parents:
        out.append(parents[out[-1]])
    return out


def face_nodes(doc: dict) -> list[int]:
    """Nodes that show a mesh with morph targets (the face and what moves with it)."""
    meshes = doc.get("meshes", []) or []
    morph = {mi for mi, m in enumerate(meshes) if any(p.get("targets") for p in m.get("primitives", []) or [])}
    return [i for i, n in enumerate(doc.get("nodes", []) or []) if n.get("mesh") in morph]


def _pick(cands: list[int], joints, rotated, parents) -> tuple[int, str] | None:
    if not cands:
        return None
    for pool, how in (([c for c in cands if c in joints], "a joint found by name"),
                      ([c for c in cands if c in rotated], "a node found by name, already rotated by the file")):
        if pool:
            return min(pool, key=lambda c: len(_ancestors(parents, c))), how
    return min(cands, key=lambda c: len(_ancestors(parents, c))), "a node found by name"


def _find(doc: dict, group: str, found: dict[str, int]) -> tuple[int, str] | str:
    nodes, parents, joints, skinned, rotated = _context(doc)
    names = [_tokens(n.get("name")) if isinstance(n.get("name"), str) else [] for n in nodes]
    ok = [i for i in range(len(nodes)) if i not in skinned]
    if group in ("LeftEye", "RightEye"):
        side = _LEFT if group == "LeftEye" else _RIGHT
        hit = _pick([i for i in ok if _is_eye(names[i], side)], joints, rotated, parents)
        return hit if hit else f"no node named like an eye ({'left' if side is _LEFT else 'right'})"
    heads = [i for i in ok if _is_head(names[i])]
    hit = _pick([i for i in heads if i in joints], joints, rotated, parents)
    if hit:
        return hit
    # the face meshes and the eyes (those bound, else those named so: a take with head motion
    # alone still turns the eyes with the head)
    eyes = [found[g] if g in found else _find(doc, g, {}) for g in ("LeftEye", "RightEye")]
    below = face_nodes(doc) + [e if isinstance(e, int) else e[0] for e in eyes if not isinstance(e, str)]
    if not below:
        return "no head joint, and no face mesh to find the root of the face from"
    chains = [_ancestors(parents, i) for i in below]
    common = [a for a in chains[0] if all(a in c for c in chains[1:])]
    named = [i for i in heads if i in common]
    if named:
        return named[0], "a node found by name, above the face meshes and eyes"
    if common:
        return common[0], "the root of the face meshes and eyes"
    return "no head joint, and the face meshes and eyes have no common parent node"


def bind_parts(doc: dict, groups, bind: Mapping[str, str | int | None] | None = None, path=None):
    """Bind the parts ``groups`` to nodes: ``(bindings {group: Binding}, unbound {group: reason})``.

    ``bind`` maps a part or one of its channels (``LeftEye`` or ``LeftEyeYaw``) to a node name or
    index (None or "" leaves the part unbound). A name that is no node is a BlendrigError listing
    what was meant.
    """
    nodes = doc.get("nodes", []) or []
    forced: dict[str, int | None] = {}
    bind = dict(bind or {})
    mode = eye_mode(bind)
    for key, value in bind.items():
        if key == "eyes":
            continue
        g = group_of(str(key))
        if g is None:
            raise BlendrigError(f"--bind {key}=...: {key!r} is no head or eye channel; bind one of "
                                f"{', '.join(GROUPS)} (or a channel such as LeftEyeYaw)")
        if value is None or value == "":
            forced[g] = None
            continue
        if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(nodes):
            forced[g] = value
            continue
        hits = [i for i, n in enumerate(nodes) if n.get("name") == value or str(i) == str(value)]
        if not hits:
            named = [n.get("name") for n in nodes if isinstance(n.get("name"), str)]
            raise BlendrigError(f"--bind {key}={value}: {path or 'the file'} has no node named {value!r}; "
                                f"nodes: {', '.join(named[:40]) or '(none named)'}")
        forced[g] = hits[0]
    bound: dict[str, Binding] = {}
    unbound: dict[str, str] = {}
    order = [g for g in ("LeftEye", "RightEye", "Head") if g in set(groups)]
    for g in order:
        if g in forced:
            if forced[g] is None:
                unbound[g] = "left unbound by --bind"
            else:
                bound[g] = Binding(g, forced[g], _label(doc, forced[g]), "--bind")
            continue
        vrm = _vrm_bone(doc, g, path)
        hit = vrm if vrm is not None else _find(doc, g, {k: b.node for k, b in bound.items()})
        if isinstance(hit, str):
            unbound[g] = hit
        else:
            bound[g] = Binding(g, hit[0], _label(doc, hit[0]), hit[1])
    _by_side(doc, bound)
    if mode != "both" and any(g in bound for g in ("LeftEye", "RightEye")):
        turns = eye_shape_turns(path) if path is not None else {}
        for g in ("LeftEye", "RightEye"):
            if g not in bound or not turns.get(g):
                continue
            what = ", ".join(f"{t} {deg:.0f}°" for _, t, deg in turns[g][:2])
            meshes = ", ".join(sorted({m for m, _, _ in turns[g]}))
            if mode in ("auto", "shapes") and bound[g].how != "--bind":
                unbound[g] = (f"its eye-look shapes already turn the eye mesh {meshes} ({what} at full weight): "
                              f"the eyes turn by the shapes, the eye node {bound[g].name!r} is not turned as well "
                              "(--bind eyes=joints turns the joints instead)")
                del bound[g]
            elif mode == "joints":
                b = bound[g]
                bound[g] = Binding(g, b.node, b.name, b.how + f"; the eye-look shapes of {meshes} are held at 0 "
                                   "(--bind eyes=joints: the joint turns the eye)")
    for g, b in list(bound.items()):
        n = nodes[b.node]
        if "skin" in n and "mesh" in n:
            unbound[g] = f"node {b.name!r} holds a skinned mesh (glTF ignores its transform)"
            del bound[g]
        elif "matrix" in n and _trs(n) is None:
            unbound[g] = f"node {b.name!r} has a sheared matrix transform, which glTF cannot animate"
            del bound[g]
    return bound, unbound


def _vrm_bone(doc: dict, group: str, path) -> tuple[int, str] | None:
    """A VRM avatar's own humanoid bone for the part (head, leftEye, rightEye), if it names one."""
    from .vrm_read import humanoid_nodes

    bone = {"Head": "head", "LeftEye": "leftEye", "RightEye": "rightEye"}[group]
    i = humanoid_nodes(doc, path).get(bone)
    if i is None or (doc["nodes"][i].get("extras") or {}).get("blendrig") is not None:
        return None  # none, or an empty stand-in the VRM writer added
    return i, f"the VRM humanoid's {bone} bone"


def eye_mode(bind: Mapping | None) -> str:
    """The eye mode a ``--bind`` mapping asks for (key ``eyes``; default "auto")."""
    mode = (bind or {}).get("eyes") or "auto"
    if mode not in EYE_MODES:
        raise BlendrigError(f"--bind eyes={mode}: say how the eyes turn, one of {', '.join(EYE_MODES)}")
    return str(mode)


def _rigid_turn(P: np.ndarray, D: np.ndarray) -> float | None:
    """Degrees of the rotation that deltas ``D`` make of points ``P`` (best rigid fit about the
    centroid), or None when the deltas are not (close to) a rigid motion or do not move."""
    if P.shape[0] < 3:
        return None
    Pc = P - P.mean(axis=0)
    Q = P + D
    Qc = Q - Q.mean(axis=0)
    spread = float(np.linalg.norm(D - D.mean(axis=0)))
    if spread <= 1e-9 * max(float(np.linalg.norm(Pc)), 1e-30):
        return None
    U, _, Vt = np.linalg.svd(Pc.T @ Qc)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = (U @ S @ Vt).T  # Qc ≈ Pc @ R.T
    if np.linalg.norm(Qc - Pc @ R.T) > 0.35 * spread:
        return None  # a shape, not a turn (an eyelid, a bulge)
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


_TURNS: dict = {}


def eye_shape_turns(path) -> dict[str, list[tuple[str, str, float]]]:
    """Which eye-look targets of glTF file ``path`` turn an eye mesh, measured from their deltas.

    Returns ``{"LeftEye" / "RightEye": [(mesh name, target name, degrees at full weight), ...]}``,
    each list sorted by angle (largest first), for the targets named eyeLook{Up,Down,In,Out} of
    a side (any naming style: ``eyeLookUp_L``, ``EyeLookUpLeft``) whose deltas move their mesh
    rigidly by at least :data:`EYE_TURN_MIN` degrees (a Ready Player Me eye mesh: about 23°).
    Eyelid shapes of the face mesh move it non-rigidly and are not counted. Empty when no
    target turns an eye (facecap: its eyes have no targets), or the file cannot be read here.
    """
    p, key = _turn_key(path)
    if key is None:
        return {}
    return {g: [r[:3] for r in recs] for g, recs in _turn_records(p, key).items()}


def _turn_records(p, key) -> dict[str, list]:
    from ...errors import FormatError
    from ...names import canonical

    if key in _TURNS:
        return _TURNS[key]
    from .scene import load_scene

    try:
        scene = load_scene(p, images=False)
    except (FormatError, OSError):
        return {}
    out: dict[str, list] = {}
    for pr in scene.primitives:
        for k, name in enumerate(pr.target_names):
            m = _EYE_LOOK.match(canonical(str(name)) or "")
            if not m or k >= pr.targets.shape[0]:
                continue
            deg = _rigid_turn(pr.positions, pr.targets[k])
            if deg is not None and deg >= EYE_TURN_MIN:
                out.setdefault(m[2] + "Eye", []).append((pr.name.split("/")[0], str(name), deg, pr.mesh))
    for v in out.values():
        v.sort(key=lambda x: -x[2])
    if len(_TURNS) > 16:
        _TURNS.clear()
    _TURNS[key] = out
    return out


def hold_eye_shapes(scene, bind, path, channels) -> list[str]:
    """With ``--bind eyes=joints`` the eye joints turn the eyes: the eye-look targets that turn the
    eye meshes of a loaded scene (:func:`blendrig.io.gltf.scene.load_scene`) are zeroed in it, so
    that posing it turns the eyes once, when ``channels`` turn an eye. Returns the meshes held
    (empty in any other mode)."""
    if eye_mode(bind) != "joints" or path is None or not {"LeftEye", "RightEye"} & set(motion_groups(channels)):
        return []
    held = eye_shape_targets(path)
    out = []
    for pr in scene.primitives:
        names = held.get(pr.mesh)
        if not names:
            continue
        for k, n in enumerate(pr.target_names):
            if n in names and k < pr.targets.shape[0]:
                pr.targets[k] = 0.0
                if pr.normal_targets is not None:
                    pr.normal_targets[k] = 0.0
        out.append(pr.name)
    return out


def _turn_key(path):
    from pathlib import Path

    p = Path(path)
    try:
        return p, (str(p.resolve()), p.stat().st_mtime_ns)
    except OSError:
        return p, None


def eye_shape_targets(path) -> dict[int, set]:
    """``{mesh index: {eye-look target names that turn it}}`` (see :func:`eye_shape_turns`)."""
    p, key = _turn_key(path)
    out: dict[int, set] = {}
    if key is None:
        return out
    for recs in _turn_records(p, key).values():
        for _, target, _, mi in recs:
            out.setdefault(mi, set()).add(target)
    return out


def _by_side(doc: dict, bound: dict[str, Binding]) -> None:
    """Swap eyes found by name when the file's "left" eye lies at the subject's right (-x): the
    two name-found candidates decide it, also when --bind set or left out the other eye."""
    cands = {g: _find(doc, g, {}) for g in ("LeftEye", "RightEye")}
    if any(isinstance(c, str) for c in cands.values()):
        return
    (left, _), (right, _) = cands["LeftEye"], cands["RightEye"]
    world, _ = world_matrices(doc.get("nodes", []) or [], doc)
    if world[left][0, 3] >= world[right][0, 3]:
        return
    note = "; it lies at the subject's {} (+x in glTF): the file names its eyes from the viewer's side"
    for g, other, where in (("LeftEye", right, "left"), ("RightEye", left, "right")):
        b = bound.get(g)
        if b is not None and b.how != "--bind" and not b.how.startswith("the VRM"):
            bound[g] = Binding(g, other, _label(doc, other), b.how + note.format(where))


def _trs(node: dict):
    """(t, R, s) of a node's local transform, or None when a matrix holds shear."""
    m = local_matrix(node)
    L = m[:3, :3]
    s = np.linalg.norm(L, axis=0)
    if np.any(s == 0):
        return None
    R = L / s
    if np.linalg.det(R) < 0:
        R[:, 0], s[0] = -R[:, 0], -s[0]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        return None
    return m[:3, 3].copy(), R, s


def _rotation_part(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1, 1, -1]) @ Vt
    return R


def _quats(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()  # (x, y, z, w): glTF's order
    # consecutive keys on one hemisphere, so a player's slerp takes the short way
    flip = np.cumsum(np.concatenate([[0], (np.sum(q[1:] * q[:-1], axis=1) < 0).astype(int)])) % 2 == 1
    q[flip] *= -1
    return q


def node_tracks(doc: dict, bound: dict[str, Binding], channels: Mapping[str, np.ndarray]) -> dict[int, dict]:
    """Local ``{"rotation": (T,4) xyzw, "translation": (T,3) or None}`` of each bound node."""
    nodes = doc.get("nodes", []) or []
    world, _ = world_matrices(nodes, doc)
    parents = node_parents(nodes)
    ext = doc.get("extensions") or {}
    # a VRM 0.x avatar faces -z (the model's axes turned half about y in the file's world)
    turn = np.diag([-1.0, 1.0, -1.0]) if isinstance(ext, dict) and "VRM" in ext and "VRMC_vrm" not in ext else None
    out: dict[int, dict] = {}
    for g, data in motion_groups(channels).items():
        if g not in bound:
            continue
        ni = bound[g].node
        t0, R0, _ = _trs(nodes[ni])
        P = world[parents[ni]] if ni in parents else np.eye(4)
        Rp = _rotation_part(P[:3, :3])
        Rw = data["rotation"]  # (T,3,3) in model axes
        if turn is not None:
            Rw = turn @ Rw @ turn
            if data["translation"] is not None:
                data = {**data, "translation": data["translation"] @ turn}
        local = Rp.T @ Rw @ (Rp @ R0)  # (T, 3, 3): Rp^T R(t) Rp R_rest
        track = {"rotation": _quats(local), "translation": None}
        if data["translation"] is not None:
            o = world[ni][:3, 3]
            moved = np.einsum("tij,j->ti", Rw, o) + data["translation"]
            Pinv = np.linalg.inv(P)
            track["translation"] = moved @ Pinv[:3, :3].T + Pinv[:3, 3]
        out[ni] = track
    return out


#: A node channel of a glTF take as :func:`blendrig.io.gltf.read.read_animation` names it:
#: ``<node name>.<path>.<component>`` (an unnamed node ``node_<i>``, a repeated name ``<name>#<i>``).
_NODE_CHANNEL = re.compile(r"^(?P<node>.+)\.(?P<path>translation|rotation|scale)\.(?P<c>[xyzw])$")
_PATHS = {"translation": "xyz", "rotation": "xyzw", "scale": "xyz"}


def _node_named(nodes: list, label: str) -> int | None:
    m = re.fullmatch(r"(.+)#(\d+)", label)
    if m and int(m[2]) < len(nodes) and nodes[int(m[2])].get("name") == m[1]:
        return int(m[2])
    m = re.fullmatch(r"node_(\d+)", label)
    if m and int(m[1]) < len(nodes) and not nodes[int(m[1])].get("name"):
        return int(m[1])
    return next((i for i, n in enumerate(nodes) if n.get("name") == label), None)


def file_tracks(doc: dict, channels: Mapping[str, np.ndarray]) -> tuple[dict[int, dict], list[str]]:
    """The node channels of a glTF take (translation, rotation, scale of named nodes, as
    :func:`blendrig.io.gltf.read.read_animation` gives them) as local tracks of ``doc``'s nodes.

    Returns ``({node: {"translation": (T,3) or None, "rotation": (T,4) xyzw or None,
    "scale": (T,3) or None}}, the channels' node names that ``doc`` lacks)``. A component the
    take lacks keeps the node's rest value; a node whose rest matrix holds shear is left out
    (glTF cannot animate it), named among the missing.
    """
    nodes = doc.get("nodes", []) or []
    found: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    for key, values in channels.items():
        m = _NODE_CHANNEL.match(str(key))
        if m:
            found.setdefault(m["node"], {}).setdefault(m["path"], {})[m["c"]] = np.asarray(values, np.float64)
    tracks: dict[int, dict] = {}
    missing: list[str] = []
    for label, paths in found.items():
        ni = _node_named(nodes, label)
        rest = _trs(nodes[ni]) if ni is not None else None
        if rest is None:
            missing.append(label)
            continue
        t0, R0, s0 = rest
        defaults = {"translation": t0, "rotation": _quats(R0[None])[0], "scale": s0}
        track = {"translation": None, "rotation": None, "scale": None}
        for path, comps in paths.items():
            T = len(next(iter(comps.values())))
            cols = [comps[c] if c in comps and len(comps[c]) == T else np.full(T, defaults[path][j])
                    for j, c in enumerate(_PATHS[path])]
            v = np.stack(cols, axis=1)
            if path == "rotation":
                n = np.linalg.norm(v, axis=1, keepdims=True)
                v = np.where(n > 0, v / np.where(n > 0, n, 1.0), defaults[path])
            track[path] = v
        tracks[ni] = track
    return tracks, missing


def take_tracks(doc: dict, channels: Mapping[str, np.ndarray], bind: Mapping[str, str | int | None] | None = None,
                path=None) -> tuple[dict[int, dict], list[str]]:
    """Every node motion that ``channels`` give ``doc``: a glTF take's own node channels
    (:func:`file_tracks`) and the head and eye parts of a capture (Live Link's ``HeadYaw`` ...,
    bound by :func:`bind_parts`; a part's node takes the part's motion over the file's).
    Returns ``(tracks for posed_nodes, notes: what is not shown and why)``."""
    tracks, missing = file_tracks(doc, channels)
    notes = []
    if missing:
        more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
        notes.append(f"the motion of {', '.join(missing[:4])}{more} is not shown: {path or 'the file'} "
                     "has no such node (or it holds shear)")
    groups = motion_groups(channels)
    if groups:
        bound, unbound = bind_parts(doc, list(groups), bind, path)
        shaped = [g for g, why in unbound.items() if why.startswith("its eye-look shapes")]
        if len(shaped) == 2:  # one line for both eyes
            turns = eye_shape_turns(path)
            meshes = ", ".join(sorted({m for g in shaped for m, _, _ in turns.get(g, [])}))
            deg = max((d for g in shaped for _, _, d in turns.get(g, [])), default=0.0)
            notes.append(f"LeftEye, RightEye motion not shown: the eye-look shapes already turn the eye meshes "
                         f"{meshes} (up to {deg:.0f}° at full weight): the eyes turn by the shapes, their eye "
                         "nodes are not turned as well (--bind eyes=joints turns the joints instead)")
            unbound = {g: w for g, w in unbound.items() if g not in shaped}
        notes += [f"{g} motion not shown: {why}" for g, why in unbound.items()]
        tracks.update(node_tracks(doc, bound, channels))
    return tracks, notes


def posed_nodes(doc: dict, tracks: dict[int, dict], frame: int) -> list[dict]:
    """A copy of ``doc["nodes"]`` with each tracked node at key ``frame`` (for rendering); what a
    track leaves out (None) keeps the node's rest value."""
    nodes = [dict(n) for n in doc.get("nodes", []) or []]
    for ni, tr in tracks.items():
        t0, R0, s = _trs(nodes[ni])
        n = {k: v for k, v in nodes[ni].items() if k not in ("matrix", "translation", "rotation", "scale")}
        for key, rest in (("translation", t0), ("rotation", None), ("scale", s)):
            v = tr.get(key)
            if v is not None:
                rest = v[frame]
            elif rest is None:
                rest = _quats(R0[None])[0]
            n[key] = [float(x) for x in rest]
        nodes[ni] = n
    return nodes


def write_tracks(doc: dict, b, anim: dict, times: np.ndarray, tracks: dict[int, dict]) -> list[tuple[int, str]]:
    """Write the tracks as LINEAR rotation (and translation) channels of ``anim``; a channel of
    ``anim`` on the same node and path is replaced. A node with a matrix gets the same transform
    as translation/rotation/scale (glTF animates only those). Returns the (node, path) written."""

    t = np.asarray(times, dtype=np.float32)
    if t.size > 1 and np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise BlendrigError(f"glTF needs strictly increasing key times; times[{bad}]={t[bad]} repeats the key before it")
    if not tracks:
        return []
    t_acc = b.accessor(t, bounds=True)
    written = []
    for ni, tr in tracks.items():
        node = doc["nodes"][ni]
        if "matrix" in node:
            t0, R, s = _trs(node)
            from scipy.spatial.transform import Rotation

            del node["matrix"]
            node.update(translation=[float(x) for x in t0], rotation=[float(x) for x in Rotation.from_matrix(R).as_quat()],
                        scale=[float(x) for x in s])
        for path in ("rotation", "translation", "scale"):
            if tr.get(path) is None:
                continue
            sampler = {"input": t_acc, "output": b.accessor(np.asarray(tr[path], np.float32)), "interpolation": "LINEAR"}
            hit = [ci for ci, c in enumerate(anim["channels"]) if c.get("target", {}).get("node") == ni and c.get("target", {}).get("path") == path]
            if hit:
                point(anim, hit[0], sampler)
            else:
                anim["samplers"].append(sampler)
                anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": ni, "path": path}})
            written.append((ni, path))
    return written


def parse_bind(items) -> dict[str, str | None]:
    """``PART=NODE`` items (``blendrig eval --bind``) as {part: node name, or None to leave the
    part out}: PART is Head, LeftEye, RightEye, one of their channels, or ``eyes`` (auto, shapes,
    joints, both)."""
    out: dict[str, str | None] = {}
    for item in items or ():
        part, sep, node = str(item).partition("=")
        if not sep or not part.strip():
            raise BlendrigError(f"--bind takes PART=NODE (e.g. LeftEye=eyeLeft, or Head= to leave it out); "
                                f"got {item!r}")
        out[part.strip()] = node.strip() or None
    return out


def motion_notes(notes: list, motion) -> dict:
    """What the head and eye channels of a take drive in a glTF (``motion``: an edit's
    ``.motion``), as note lines appended to ``notes``; the same as a JSON dict (bound, unbound,
    followers, dropped)."""
    for g, (node, how) in motion.bound.items():
        notes.append(f"{g} motion drives node {node!r} ({how})")
    shaped = [g for g, why in motion.unbound.items() if why.startswith("its eye-look shapes")]
    if len(shaped) == 2:  # both eyes turn by their shapes: one note
        meshes = ", ".join(motion.unbound[g].split("the eye mesh ", 1)[-1].split(" (", 1)[0] for g in shaped)
        notes.append(f"LeftEye, RightEye motion not written: the eye-look shapes already turn the eye meshes {meshes}: "
                     "the eyes turn by the shapes, the eye joints are not turned as well (--bind eyes=joints turns "
                     "the joints instead)")
    for g, why in motion.unbound.items():
        if g in shaped and len(shaped) == 2:
            continue
        notes.append(f"{g} motion not written: {why}" + ("" if "--bind" in why else f" (name the node with --bind {g}=NODE)"))
    if getattr(motion, "dropped", None):
        more = f" and {len(motion.dropped) - 6} more" if len(motion.dropped) > 6 else ""
        notes.append(f"channels not written: {', '.join(motion.dropped[:6])}{more}")
    if motion.followers:
        notes.append(f"also animated by target name: {', '.join(motion.followers)}")
    for anim, node, path in motion.also_animated:
        notes.append(f"the file's animation {anim!r} also moves {node} ({path}); kept (a player "
                     "that plays both mixes them)")
    return {"bound": {g: node for g, (node, _) in motion.bound.items()}, "unbound": dict(motion.unbound),
            "followers": list(motion.followers), "dropped": list(getattr(motion, "dropped", []))}
