"""VRM humanoid bones from a glTF skeleton's node names (Ready Player Me, Mixamo, VRoid, Unity
and VRM's own names), and empty nodes for the required bones a face-only avatar lacks.

A node name is split into a side and a stem: ``mixamorig:LeftForeArm`` -> (left, forearm),
``J_Bip_L_UpperArm`` (VRoid) -> (left, upperarm), ``upper_arm.L`` -> (left, upperarm),
``leftUpperArm`` -> (left, upperarm); the stem table gives the VRM bone. Mixamo and Ready
Player Me spell the upper arm ``Arm``, the lower arm ``ForeArm``, the thigh ``UpLeg`` and the
shin ``Leg``; their ``Spine1``/``Spine2`` are VRM's chest and upperChest. Joints of a skin win
over other nodes; among equals the one nearest the root. The head and eyes fall back on the
search that binds a take's head and eye channels (:func:`blendrig.io.gltf.motion.bind_parts`:
facecap's ``grp_eyeLeft`` and its face root).
"""

from __future__ import annotations

import re

import numpy as np

from ...errors import BlendrigError
from .nodes import node_parents, world_matrices

__all__ = ["map_humanoid", "bone_of", "REQUIRED_V1", "REQUIRED_V0", "add_placeholders", "bone_parent"]

REQUIRED_V1: tuple[str, ...] = (
    "hips", "spine", "head", "leftUpperLeg", "leftLowerLeg", "leftFoot", "rightUpperLeg", "rightLowerLeg",
    "rightFoot", "leftUpperArm", "leftLowerArm", "leftHand", "rightUpperArm", "rightLowerArm", "rightHand")
#: VRM 0.x also requires chest and neck.
REQUIRED_V0: tuple[str, ...] = REQUIRED_V1[:2] + ("chest", "neck") + REQUIRED_V1[2:]

_CENTRE = {"hips": "hips", "pelvis": "hips", "spine": "spine", "spine1": "chest", "chest": "chest",
           "spine2": "upperChest", "upperchest": "upperChest", "neck": "neck", "head": "head", "jaw": "jaw"}
_SIDED = {"eye": "Eye", "faceeye": "Eye", "eyeball": "Eye", "shoulder": "Shoulder", "clavicle": "Shoulder",
          "arm": "UpperArm", "upperarm": "UpperArm", "forearm": "LowerArm", "lowerarm": "LowerArm",
          "hand": "Hand", "upleg": "UpperLeg", "upperleg": "UpperLeg", "thigh": "UpperLeg", "leg": "LowerLeg",
          "lowerleg": "LowerLeg", "calf": "LowerLeg", "shin": "LowerLeg", "foot": "Foot", "toebase": "Toes",
          "toes": "Toes", "toe": "Toes"}
_FINGERS = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring", "little": "Little",
            "pinky": "Little"}
_JOINT_V1 = {"Thumb": ("Metacarpal", "Proximal", "Distal")}
_JOINT_V0 = {"Thumb": ("Proximal", "Intermediate", "Distal")}
_JOINT = ("Proximal", "Intermediate", "Distal")

#: Each bone's parent in the humanoid (the first of the candidates the avatar has).
_PARENTS = {"spine": ("hips",), "chest": ("spine",), "upperChest": ("chest",), "neck": ("upperChest", "chest", "spine"),
            "head": ("neck", "upperChest", "chest", "spine"), "jaw": ("head",), "Eye": ("head",),
            "Shoulder": ("upperChest", "chest", "spine"), "UpperArm": ("@Shoulder", "upperChest", "chest", "spine"),
            "LowerArm": ("@UpperArm",), "Hand": ("@LowerArm",), "UpperLeg": ("hips",), "LowerLeg": ("@UpperLeg",),
            "Foot": ("@LowerLeg",), "Toes": ("@Foot",)}
# where an empty required bone goes, relative to the head's height h (metres, y up, +z forward)
_PLACE = {"hips": (0, .55, 0), "spine": (0, .62, 0), "chest": (0, .72, 0), "neck": (0, .9, 0), "head": (0, .95, 0),
          "UpperArm": (.1, .82, 0), "LowerArm": (.26, .82, 0), "Hand": (.42, .82, 0), "UpperLeg": (.06, .52, 0),
          "LowerLeg": (.06, .28, 0), "Foot": (.06, .04, 0)}


def _split(name: str) -> tuple[str | None, str, str | None]:
    """(side "left"/"right"/None, lower-case stem, digits) of a node name."""
    base = re.split(r"[:|]", name)[-1]
    m = re.match(r"^J_(?:Bip|Adj|Sec)_([LCR])_(.+)$", base)
    side = None
    if m:
        side = {"L": "left", "R": "right", "C": None}[m.group(1)]
        base = m.group(2)
    else:
        for pat, s in ((r"^(?:Left|left|L_|l_)(.+)$", "left"), (r"^(?:Right|right|R_|r_)(.+)$", "right"),
                       (r"^(.+?)[._\- ](?:L|l|Left|left)$", "left"), (r"^(.+?)[._\- ](?:R|r|Right|right)$", "right")):
            mm = re.match(pat, base)
            if mm:
                side, base = s, mm.group(1)
                break
    stem = re.sub(r"[^a-z0-9]", "", base.lower())
    digits = re.search(r"(\d+)$", stem)
    return side, stem, digits.group(1) if digits else None


def bone_of(name: str, version: int = 1) -> str | None:
    """The VRM bone a node name spells (VRM ``version`` 1 or 0: they name the thumb's joints
    differently), or None."""
    if not isinstance(name, str):
        raise BlendrigError(f"name must be a node name (str); got {type(name).__name__}")
    if version not in (0, 1) or isinstance(version, bool):
        raise BlendrigError(f"version must be 1 or 0; got {version!r}")
    side, stem, digits = _split(name)
    if side is None:
        return _CENTRE.get(stem)
    if stem in _SIDED:
        return side + _SIDED[stem]
    body = stem[4:] if stem.startswith("hand") and stem[4:6] != "" and not stem[4:].isdigit() else stem
    for key, finger in _FINGERS.items():
        if body.startswith(key) and digits is not None and body == key + digits:
            i = int(digits) - 1
            joints = (_JOINT_V1 if version == 1 else _JOINT_V0).get(finger, _JOINT)
            if 0 <= i < 3:
                return f"{side}{finger}{joints[i]}"
        if body.startswith(key) and digits is None:  # VRM's own names: leftIndexProximal
            rest = body[len(key):]
            for j in ("metacarpal", "proximal", "intermediate", "distal"):
                if rest == j:
                    return f"{side}{finger}{j.capitalize()}"
    return None


def _depth(parents: dict, i: int) -> int:
    d = 0
    while i in parents:
        i, d = parents[i], d + 1
    return d


def map_humanoid(doc: dict, version: int = 1) -> dict[str, tuple[int, str]]:
    """``{vrm bone: (node index, how)}`` found in ``doc``'s node names (see the module docstring)."""
    from .motion import bind_parts

    if not isinstance(doc, dict):
        raise BlendrigError(f"doc must be a glTF JSON document (a dict); got {type(doc).__name__}")

    nodes = doc.get("nodes", []) or []
    parents = node_parents(nodes)
    joints = {j for s in doc.get("skins", []) or [] for j in (s.get("joints") or []) if isinstance(j, int)}
    found: dict[str, tuple[int, tuple]] = {}
    for i, n in enumerate(nodes):
        name = n.get("name")
        if not isinstance(name, str) or ("mesh" in n and "skin" in n):
            continue
        bone = bone_of(name, version)
        if bone is None:
            continue
        rank = (i not in joints, _depth(parents, i), i)
        if bone not in found or rank < found[bone][1]:
            found[bone] = (i, rank)
    out = {b: (i, "a joint named " + repr(nodes[i].get("name")) if i in joints else "a node named " + repr(nodes[i].get("name")))
           for b, (i, _) in found.items()}
    for b in ("head", "leftEye", "rightEye"):  # a head or eye that is no joint: the motion binder decides
        if b in out and out[b][0] not in joints:
            del out[b]
    missing = [g for g, b in (("Head", "head"), ("LeftEye", "leftEye"), ("RightEye", "rightEye")) if b not in out]
    if missing:
        bound, _ = bind_parts(doc, missing)
        for g, bd in bound.items():
            bone = {"Head": "head", "LeftEye": "leftEye", "RightEye": "rightEye"}[g]
            if bd.node not in {i for i, _ in out.values()}:
                out[bone] = (bd.node, bd.how)
    return out


def bone_parent(bone: str, have) -> str | None:
    """The humanoid parent of ``bone`` among the bones ``have``."""
    side = "left" if bone.startswith("left") else "right" if bone.startswith("right") else ""
    key = bone[len(side):] if side else bone
    for c in _PARENTS.get(key, ()):
        c = side + c[1:] if c.startswith("@") else c
        if c in have:
            return c
    return None


def add_placeholders(doc: dict, bones: dict[str, int], required) -> list[str]:
    """Add an empty node for each bone of ``required`` missing from ``bones`` (updated in place),
    under its humanoid parent (or a new scene root), at a place scaled to the head's height.
    Returns the bones added. The nodes carry no mesh, skin or animation: nothing is drawn
    differently.

    VRM asks every humanoid bone to sit below its parent bone (a head below the spine): an
    avatar's own bone whose parent bone is a new one (a face-only head below the new hips and
    spine) has its scene root moved below that parent, through one more empty node whose
    translation undoes the parent's (so every node keeps its world transform exactly, and the
    root's own transform and animation stay as they were)."""
    if not isinstance(doc, dict) or not isinstance(bones, dict):
        raise BlendrigError("add_placeholders needs a glTF JSON document (dict) and a {bone: node index} dict")
    nodes = doc.setdefault("nodes", [])
    world, _ = world_matrices(nodes, doc, None)
    h = 1.6
    if "head" in bones:
        y = float(world[bones["head"]][1, 3])
        h = y / _PLACE["head"][1] if y > 0.3 else h
    added = []
    for bone in required:
        if bone in bones:
            continue
        side = "left" if bone.startswith("left") else "right" if bone.startswith("right") else ""
        key = bone[len(side):] if side else bone
        x, y, z = _PLACE.get(key, (0, .8, 0))
        pos = np.array([x * (1 if side != "right" else -1), y, z], float) * h
        parent = bone_parent(bone, bones)
        i = len(nodes)
        if parent is not None:
            P = world.get(bones[parent], np.eye(4))
            local = np.linalg.solve(P, np.append(pos, 1.0))[:3]
            nodes[bones[parent]].setdefault("children", []).append(i)
        else:
            local = pos
            scenes = doc.get("scenes") or [{"nodes": []}]
            doc["scenes"] = scenes
            scenes[doc.get("scene", 0) if isinstance(doc.get("scene", 0), int) else 0].setdefault("nodes", []).append(i)
        nodes.append({"name": f"vrm_{bone}", "translation": [round(float(v), 6) for v in local],
                      "extras": {"blendrig": "an empty humanoid bone VRM requires (the avatar has none)"}})
        world[i] = np.eye(4)
        world[i][:3, 3] = pos
        bones[bone] = i
        added.append(bone)
    if added:
        _below_new_parents(doc, bones, set(added))
    return added


def _below_new_parents(doc: dict, bones: dict[str, int], added: set) -> None:
    """Move the scene root of each of the avatar's own bones whose humanoid parent is a new
    (placeholder) bone below that parent (see :func:`add_placeholders`)."""
    nodes = doc["nodes"]
    for bone, i in list(bones.items()):
        parent = bone_parent(bone, bones)
        if bone in added or parent not in added:
            continue
        parents = node_parents(nodes)
        p = bones[parent]
        up, root = i, i
        while up in parents:
            up = parents[up]
            if up == p:
                break
            root = up
        if up == p:
            continue  # already below it
        chain, q = set(), p
        while q in parents:
            q = parents[q]
            chain.add(q)
        if root in chain or root == p:
            continue  # its root holds the parent too: moving it would make a loop
        world, _ = world_matrices(nodes, doc, None)
        W = world[p]
        if not np.array_equal(W[:3, :3], np.eye(3)):
            continue  # a placeholder below a turned node of the avatar: left as it is
        k = len(nodes)
        nodes.append({"name": f"vrm_offset_{bone}", "translation": [float(-v) for v in W[:3, 3]],
                      "children": [root],
                      "extras": {"blendrig": f"undoes {nodes[p].get('name')}'s translation: the avatar's "
                                             "nodes below keep their world transforms"}})
        nodes[p].setdefault("children", []).append(k)
        top = p
        while top in parents:
            top = parents[top]
        for scene in doc.get("scenes") or []:
            roots = scene.get("nodes") or []
            if root in roots:
                roots = [top if r == root else r for r in roots]
                scene["nodes"] = list(dict.fromkeys(roots))
