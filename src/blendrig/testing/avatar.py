"""A small synthetic avatar as glTF: what a web avatar holds, at a size tests can afford.

:func:`build_avatar` writes a skinned, textured, multi-mesh .glb/.gltf (about 1,500 vertices)
with what a typical exported character has and what an editor must keep:

* a skeleton ``Hips > Spine > Neck > Head > LeftEye, RightEye`` (one skin, inverse bind
  matrices; the rest pose is the bind pose);
* meshes ``Head`` (morph targets jawOpen, eyeBlink_L, eyeBlink_R, mouthSmile_L, mouthSmile_R
  with POSITION, NORMAL and TANGENT deltas; skinned to Neck and Head; authored normals with hard
  edges on a box nose; TANGENT), ``Teeth`` (one target, jawOpen: another target set), ``EyeLeft``
  and ``EyeRight`` (skinned to the eye joints), ``Body`` (no targets, skinned), ``Hair`` (no
  targets, not skinned: a child of the Head joint);
* with ``jaw_bone=True``, a seventh joint ``Jaw`` (a child of Head, its hinge below the ears)
  holding the chin of the head mesh and the lower teeth (a hybrid rig's jaw, paper 001 §3.4;
  ``blendrig jaw`` adds the driver that turns it by jawOpen);
* materials with colours, an embedded PNG (the eyes' iris) and an embedded JPEG (the skin);
  KHR_materials_emissive_strength on the hair;
* a camera node, extras on the asset and on nodes, and two animations ("Idle": a Spine
  rotation; "Talk": the Head's weights).

Units are metres, y up, the face looks along +z, the subject's left is +x (glTF's convention).
The file passes the Khronos glTF validator with no error or warning.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BlendrigError
from ..io.gltf.container import write_glb, write_gltf_json
from ..io.gltf.builder import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, _Builder

__all__ = ["build_avatar", "AVATAR_TARGETS", "AVATAR_MESHES", "AVATAR_JOINTS"]

AVATAR_TARGETS = ("jawOpen", "eyeBlink_L", "eyeBlink_R", "mouthSmile_L", "mouthSmile_R")
AVATAR_MESHES = ("Head", "Teeth", "EyeLeft", "EyeRight", "Body", "Hair")
AVATAR_JOINTS = ("Hips", "Spine", "Neck", "Head", "LeftEye", "RightEye")

# joint world positions (rest = bind pose, no rotations)
_JOINT_POS = {"Hips": (0.0, 1.0, 0.0), "Spine": (0.0, 1.2, 0.0), "Neck": (0.0, 1.5, 0.0),
              "Head": (0.0, 1.6, 0.0), "LeftEye": (0.03, 1.70, 0.072), "RightEye": (-0.03, 1.70, 0.072)}
_PARENT = {"Spine": "Hips", "Neck": "Spine", "Head": "Neck", "LeftEye": "Head", "RightEye": "Head"}
_HEAD_C, _HEAD_R, _EYE_R = np.array([0.0, 1.68, 0.0]), 0.09, 0.013
# the optional jaw joint: its hinge, below the ears and a little behind the head's centre
JAW_JOINT, JAW_PIVOT = "Jaw", (0.0, 1.66, -0.02)


def jaw_share(pos: np.ndarray) -> np.ndarray:
    """The fraction of each point's Head weight the optional Jaw joint takes: the front of the
    face below the mouth corners, fading over 1.5 cm up and toward the back."""
    rel = pos - _HEAD_C
    below = np.clip((-0.025 - rel[:, 1]) / 0.015, 0, 1)
    front = np.clip((rel[:, 2] + 0.01) / 0.03, 0, 1)
    return below * front


def _sphere(nu: int, nv: int, radius, center, axis: str = "y"):
    """A uv sphere: positions, unit normals, tangents (VEC4), uvs, faces. Poles on ``axis``."""
    u = np.linspace(0, 1, nu + 1)
    v = np.linspace(0, 1, nv + 1)
    U, Vv = np.meshgrid(u, v)
    phi, theta = 2 * np.pi * U.ravel(), np.pi * Vv.ravel()
    n = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], axis=1)
    t = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], axis=1)
    if axis == "z":  # poles on +z/-z: (x, y, z) -> (x, -z, y)... keep right-handed
        swap = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
        n, t = n @ swap.T, t @ swap.T
    faces = []
    for j in range(nv):
        for i in range(nu):
            a = j * (nu + 1) + i
            b, c, d = a + 1, a + nu + 2, a + nu + 1
            if j > 0:
                faces.append((a, d, b))
            if j < nv - 1:
                faces.append((b, d, c))
    pos = np.asarray(center, float) + np.asarray(radius, float) * n
    tang = np.column_stack([t, np.ones(len(t))])
    return pos, n, tang, np.column_stack([U.ravel(), Vv.ravel()]), np.array(faces, np.int64)


def _box(center, half):
    """A box with hard edges: 24 vertices (4 per side, each with its side's normal)."""
    center, half = np.asarray(center, float), np.asarray(half, float)
    pos, nrm, tan, uv, faces = [], [], [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            nvec = np.zeros(3)
            nvec[axis] = sign
            a, b = [(axis + 1) % 3, (axis + 2) % 3]
            ua, ub = np.zeros(3), np.zeros(3)
            ua[a], ub[b] = 1.0, 1.0
            if sign < 0:
                ua, ub = ub, ua
            base = len(pos)
            for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                pos.append(center + half * (nvec + s * ua + t * ub))
                nrm.append(nvec)
                tan.append(np.append(ua, 1.0))
                uv.append(((s + 1) / 4 + 0.25, (t + 1) / 4 + 0.25))
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(pos), np.array(nrm), np.array(tan), np.array(uv), np.array(faces, np.int64)


def _image(kind: str, fmt: str) -> bytes:
    from PIL import Image

    n = 64
    yy, xx = np.mgrid[0:n, 0:n] / (n - 1)
    img = np.zeros((n, n, 3), np.uint8)
    if kind == "eye":  # white sclera, blue iris and black pupil at the front pole (v near 0)
        img[:] = (240, 240, 235)
        img[yy < 0.2] = (40, 90, 200)
        img[yy < 0.07] = (10, 10, 10)
    else:  # skin with red lips across the lower front
        img[:] = (224, 172, 140)
        img[(yy > 0.58) & (yy < 0.64) & ((xx < 0.08) | (xx > 0.92))] = (170, 40, 50)
    out = io.BytesIO()
    Image.fromarray(img).save(out, format=fmt.upper())
    return out.getvalue()


def _skin_attrs(b: _Builder, joints: np.ndarray, weights: np.ndarray) -> dict:
    # heaviest influence first, and joint 0 wherever a weight is 0 (the validator's rule)
    order = np.argsort(-weights, axis=1, kind="stable")
    weights = np.take_along_axis(weights, order, axis=1)
    joints = np.where(weights > 0, np.take_along_axis(joints, order, axis=1), 0)
    return {"JOINTS_0": b.accessor(joints.astype(np.uint16), target=ARRAY_BUFFER),
            "WEIGHTS_0": b.accessor(weights.astype(np.float32), target=ARRAY_BUFFER)}


def _one_joint(n: int, j: int):
    joints = np.zeros((n, 4), np.uint16)
    joints[:, 0] = j
    weights = np.zeros((n, 4), np.float32)
    weights[:, 0] = 1.0
    return joints, weights


def _head_targets(pos):
    """Deltas (K, V, 3) of the planted head targets (metres)."""
    rel = pos - _HEAD_C
    K, V = len(AVATAR_TARGETS), len(pos)
    d = np.zeros((K, V, 3))
    low = np.clip((-0.01 - rel[:, 1]) / 0.06, 0, 1) * (rel[:, 2] > 0)
    d[0, :, 1] = -0.025 * low
    d[0, :, 2] = -0.005 * low
    for k, sx in ((1, 1.0), (2, -1.0)):
        near = np.exp(-(((rel[:, 0] - sx * 0.03) ** 2 + (rel[:, 1] - 0.03) ** 2) / 0.0004)) * (rel[:, 2] > 0.04)
        d[k, :, 1] = -0.008 * near
    for k, sx in ((3, 1.0), (4, -1.0)):
        corner = np.exp(-(((rel[:, 0] - sx * 0.035) ** 2 + (rel[:, 1] + 0.03) ** 2) / 0.0003)) * (rel[:, 2] > 0.03)
        d[k, :, 0] = sx * 0.006 * corner
        d[k, :, 1] = 0.008 * corner
    return d


def _hard_normal_deltas(pos, faces, deltas):
    """NORMAL deltas that keep hard edges: each side of a crease is its own set of vertices (the
    box is split), so plain vertex normals of the split mesh keep the creases."""
    from ..geometry import vertex_normals

    base = vertex_normals(pos, faces)
    return np.stack([vertex_normals(pos + d, faces) - base for d in deltas])


def _eye_look_targets(pos, centre, side: str, degrees: float) -> dict:
    """ARKit eye-look targets of one eye mesh that turn it about ``centre`` by ``degrees`` (as a
    Ready Player Me eye mesh's do: the gaze, +z at rest, turns up, down, in and out)."""
    from ..animation.rotations import _axis

    a = np.radians(degrees)
    out_sign = 1.0 if side == "Left" else -1.0  # the left eye looks out toward +x
    turns = {"Up": _axis(0, np.array(-a)), "Down": _axis(0, np.array(a)),
             "Out": _axis(1, np.array(out_sign * a)), "In": _axis(1, np.array(-out_sign * a))}
    rel = pos - np.asarray(centre)
    return {f"eyeLook{d}{side}": rel @ R.T - rel for d, R in turns.items()}


def build_avatar(path, *, name: str = "avatar", detail: int = 1, extra_targets: int = 0,
                 eye_look: float = 0.0, shared_eye_targets: bool = False, jaw_bone: bool = False) -> Path:
    """Write the synthetic avatar (see the module docstring) to ``path`` (.glb or .gltf).

    Parameters
    ----------
    detail : int
        Multiplies the sphere resolutions (1: about 900 vertices; 6: about 30,000, the size of a
        typical web avatar).
    extra_targets : int
        Smooth random targets added to the head after the five named ones (``extra_00`` ...).
    eye_look : float
        Degrees: when not 0, each eye mesh gets ARKit targets ``eyeLook{Up,Down,In,Out}{Left,Right}``
        (its own side) whose deltas turn it about its joint by this angle at full weight, as a
        Ready Player Me avatar's eye meshes do (about 23°).
    shared_eye_targets : bool
        With ``eye_look``: the eye meshes carry every target of the head (zero but their own
        eye-look ones), as a Ready Player Me avatar's do, so the rig holds the eyes as parts.
    jaw_bone : bool
        Add the joint ``Jaw`` (a child of Head at :data:`JAW_PIVOT`) and skin the chin of the
        head (:func:`jaw_share` of its Head weight) and the lower teeth to it. No driver: the
        file is what an exported character with a jaw bone holds.

    Returns
    -------
    Path
    """
    p = Path(path)
    if not isinstance(jaw_bone, bool):
        raise BlendrigError(f"jaw_bone must be True or False; got {jaw_bone!r}")
    if not (isinstance(eye_look, (int, float)) and not isinstance(eye_look, bool) and 0 <= eye_look <= 60):
        raise BlendrigError(f"eye_look must be degrees in 0..60; got {eye_look!r}")
    if not (isinstance(detail, int) and 1 <= detail <= 16) or not (isinstance(extra_targets, int) and 0 <= extra_targets <= 1000):
        raise BlendrigError(f"detail must be an integer in 1..16 and extra_targets in 0..1000; got {detail!r}, {extra_targets!r}")
    n = detail
    if p.suffix.lower() not in (".glb", ".gltf"):
        raise BlendrigError(f"{p}: build_avatar writes .glb or .gltf; got suffix {p.suffix or '(none)'!r}")
    doc: dict[str, Any] = {"asset": {"version": "2.0", "generator": "blendrig test avatar",
                                     "extras": {"author": "blendrig tests"}}}
    blob = bytearray()
    b = _Builder(doc, blob)
    joint_names = AVATAR_JOINTS + ((JAW_JOINT,) if jaw_bone else ())
    jidx = {j: i for i, j in enumerate(joint_names)}

    # images, textures, materials
    doc["images"] = [
        {"name": "iris", "mimeType": "image/png", "bufferView": b.view(np.frombuffer(_image("eye", "png"), np.uint8))},
        {"name": "skin", "mimeType": "image/jpeg", "bufferView": b.view(np.frombuffer(_image("skin", "jpeg"), np.uint8))},
    ]
    doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}]
    doc["textures"] = [{"sampler": 0, "source": 0}, {"sampler": 0, "source": 1}]
    doc["materials"] = [
        {"name": "Skin", "pbrMetallicRoughness": {"baseColorTexture": {"index": 1}, "metallicFactor": 0.0, "roughnessFactor": 0.7}},
        {"name": "Teeth", "pbrMetallicRoughness": {"baseColorFactor": [0.95, 0.93, 0.85, 1.0], "metallicFactor": 0.0}},
        {"name": "Eye", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 0.2}},
        {"name": "Outfit", "pbrMetallicRoughness": {"baseColorFactor": [0.15, 0.3, 0.75, 1.0], "metallicFactor": 0.0}},
        {"name": "Hair", "pbrMetallicRoughness": {"baseColorFactor": [0.3, 0.18, 0.08, 1.0], "metallicFactor": 0.0},
         "emissiveFactor": [0.05, 0.03, 0.01], "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 2.0}}},
    ]
    doc["extensionsUsed"] = ["KHR_materials_emissive_strength"]

    meshes, mesh_nodes = [], []

    def add_mesh(mname, pos, nrm, tan, uv, faces, material, *, skin=None, targets=None, target_normals=None,
                 node_extra=None):
        attrs = {"POSITION": b.accessor(pos.astype(np.float32), target=ARRAY_BUFFER, bounds=True),
                 "NORMAL": b.accessor(nrm.astype(np.float32), target=ARRAY_BUFFER)}
        if tan is not None:
            attrs["TANGENT"] = b.accessor(tan.astype(np.float32), target=ARRAY_BUFFER)
        attrs["TEXCOORD_0"] = b.accessor(uv.astype(np.float32), target=ARRAY_BUFFER)
        if skin is not None:
            attrs.update(_skin_attrs(b, *skin))
        prim: dict[str, Any] = {"attributes": attrs, "mode": 4, "material": material,
                                "indices": b.accessor(faces.reshape(-1).astype(np.uint16), target=ELEMENT_ARRAY_BUFFER)}
        mesh: dict[str, Any] = {"name": mname, "primitives": [prim]}
        if targets is not None:
            names = list(targets)
            prim["targets"] = []
            for k, nm in enumerate(names):
                t = {"POSITION": b.accessor(targets[nm].astype(np.float32), target=ARRAY_BUFFER, bounds=True)}
                if target_normals is not None:
                    t["NORMAL"] = b.accessor(target_normals[k].astype(np.float32), target=ARRAY_BUFFER)
                    t["TANGENT"] = b.accessor((0.5 * target_normals[k]).astype(np.float32), target=ARRAY_BUFFER)
                prim["targets"].append(t)
            mesh["weights"] = [0.0] * len(names)
            mesh["extras"] = {"targetNames": names}
        meshes.append(mesh)
        node = {"name": f"Avatar_{mname}", "mesh": len(meshes) - 1}
        if skin is not None:
            node["skin"] = 0
        if node_extra:
            node["extras"] = node_extra
        mesh_nodes.append(node)
        return len(meshes) - 1

    # head: a sphere plus a hard-edged box nose, skinned to Neck (bottom) and Head
    sp, sn, st, su, sf = _sphere(24 * n, 16 * n, _HEAD_R, _HEAD_C)
    bp, bn, bt, bu, bf = _box(_HEAD_C + [0.0, -0.005, _HEAD_R + 0.004], [0.009, 0.012, 0.008])
    hp = np.concatenate([sp, bp])
    hn = np.concatenate([sn, bn])
    ht = np.concatenate([st, bt])
    hu = np.concatenate([su, bu])
    hf = np.concatenate([sf, bf + len(sp)])
    hd = _head_targets(hp)
    if extra_targets:
        rng = np.random.default_rng(0)
        centre = rng.normal(size=(extra_targets, 3))
        centre = _HEAD_C + _HEAD_R * centre / np.linalg.norm(centre, axis=1, keepdims=True)
        fall = np.clip(1 - np.linalg.norm(hp[None] - centre[:, None], axis=2) / 0.05, 0, None) ** 2
        hd = np.concatenate([hd, fall[..., None] * rng.normal(scale=0.004, size=(extra_targets, 1, 3))])
    names_all = list(AVATAR_TARGETS) + [f"extra_{i:02d}" for i in range(extra_targets)]
    if eye_look:  # the face's own eye-look shapes: the lids follow the gaze a little (not a turn)
        looks = [f"eyeLook{d}{s}" for s in ("Left", "Right") for d in ("Up", "Down", "In", "Out")]
        rel = hp - _HEAD_C
        lids = np.zeros((len(looks),) + hp.shape)
        for k, nm in enumerate(looks):
            sx = 1.0 if nm.endswith("Left") else -1.0
            near = np.exp(-(((rel[:, 0] - sx * 0.03) ** 2 + (rel[:, 1] - 0.035) ** 2) / 0.0003)) * (rel[:, 2] > 0.04)
            lids[k, :, 1] = 0.002 * near * (1.0 if "Up" in nm else -1.0 if "Down" in nm else 0.0)
            lids[k, :, 0] = 0.001 * near * (sx if "Out" in nm else -sx if "In" in nm else 0.0)
        hd = np.concatenate([hd, lids])
        names_all += looks
    hd[:, len(sp):] = 0.0  # the nose stays rigid (its creases stay where they are)
    hnd = _hard_normal_deltas(hp, hf, hd)
    w_head = np.clip((hp[:, 1] - 1.6) / 0.04, 0, 1)
    joints = np.zeros((len(hp), 4), np.uint16)
    joints[:, 0], joints[:, 1] = jidx["Head"], jidx["Neck"]
    weights = np.zeros((len(hp), 4), np.float32)
    weights[:, 0] = w_head
    weights[:, 1] = 1.0 - weights[:, 0]
    if jaw_bone:  # the chin's share of the Head weight goes to the jaw
        joints[:, 2] = jidx[JAW_JOINT]
        weights[:, 2] = weights[:, 0] * jaw_share(hp)
        weights[:, 0] -= weights[:, 2]
    add_mesh("Head", hp, hn, ht, hu, hf, 0, skin=(joints, weights),
             targets={nm: hd[k] for k, nm in enumerate(names_all)}, target_normals=hnd,
             node_extra={"role": "face"})
    # teeth: a box behind the lips, one target of its own
    tp, tn, _, tu, tf = _box(_HEAD_C + [0.0, -0.035, 0.07], [0.02, 0.006, 0.006])
    td = np.zeros((1,) + tp.shape)
    td[0, tp[:, 1] < _HEAD_C[1] - 0.035, 1] = -0.012
    teeth_skin = _one_joint(len(tp), jidx["Head"])
    if jaw_bone:  # the lower half of the teeth box rides on the jaw
        teeth_skin[0][tp[:, 1] < _HEAD_C[1] - 0.035, 0] = jidx[JAW_JOINT]
    add_mesh("Teeth", tp, tn, None, tu, tf, 1, skin=teeth_skin, targets={"jawOpen": td[0]})
    # eyes: poles on z, the iris at the front pole
    for side, joint in (("EyeLeft", "LeftEye"), ("EyeRight", "RightEye")):
        ep, en, et, eu, ef = _sphere(12 * n, 8 * n, _EYE_R, _JOINT_POS[joint], axis="z")
        looks = _eye_look_targets(ep, _JOINT_POS[joint], joint[:-3], eye_look) if eye_look else None
        normals_of = _eye_look_targets(en, (0, 0, 0), joint[:-3], eye_look) if eye_look else {}
        if looks is not None and shared_eye_targets:  # every target of the face, as Ready Player Me's
            looks = {nm: looks.get(nm, np.zeros_like(ep)) for nm in names_all}
        look_n = None if looks is None else np.stack([normals_of.get(k, np.zeros_like(en)) for k in looks])
        add_mesh(side, ep, en, et, eu, ef, 2, skin=_one_joint(len(ep), jidx[joint]), targets=looks,
                 target_normals=look_n)
    # body: a cylinder from the hips to the neck, blended over the three lower joints
    ang = np.linspace(0, 2 * np.pi, 16 * n + 1)
    ys = np.linspace(0.95, 1.55, 4 * n + 1)
    A, Y = np.meshgrid(ang, ys)
    r = 0.16 - 0.06 * (Y.ravel() > 1.5)
    bpos = np.stack([r * np.sin(A.ravel()), Y.ravel(), r * np.cos(A.ravel())], axis=1)
    bnrm = np.stack([np.sin(A.ravel()), np.zeros(A.size), np.cos(A.ravel())], axis=1)
    buv = np.column_stack([A.ravel() / (2 * np.pi), (Y.ravel() - 0.95) / 0.6])
    bfaces = []
    for j in range(len(ys) - 1):
        for i in range(len(ang) - 1):
            a = j * len(ang) + i
            bfaces += [(a, a + 1, a + len(ang) + 1), (a, a + len(ang) + 1, a + len(ang))]
    bj = np.zeros((len(bpos), 4), np.uint16)
    bw = np.zeros((len(bpos), 4), np.float32)
    s = np.clip((bpos[:, 1] - 1.0) / 0.5, 0, 1)
    bj[:, 0], bj[:, 1], bj[:, 2] = jidx["Hips"], jidx["Spine"], jidx["Neck"]
    bw[:, 0] = np.clip(1 - 2 * s, 0, 1)
    bw[:, 2] = np.clip(2 * s - 1, 0, 1)
    bw[:, 1] = 1 - bw[:, 0] - bw[:, 2]
    add_mesh("Body", bpos, bnrm, None, buv, np.array(bfaces, np.int64), 3, skin=(bj, bw))
    # hair: the upper back of a slightly larger sphere, attached to the Head joint (not skinned)
    hp2, hn2, _, hu2, hf2 = _sphere(16 * n, 8 * n, _HEAD_R * 1.06, _HEAD_C - np.array(_JOINT_POS["Head"]))
    keep = (hp2[:, 1] > 0.09) | (hp2[:, 2] < -0.02)
    tri_keep = keep[hf2].all(axis=1)
    used = np.unique(hf2[tri_keep])
    remap = -np.ones(len(hp2), np.int64)
    remap[used] = np.arange(len(used))
    add_mesh("Hair", hp2[used], hn2[used], None, hu2[used], remap[hf2[tri_keep]], 4)

    # nodes: skinned meshes at the root; joints; the hair under the Head joint; a camera
    nodes: list[dict] = list(mesh_nodes)
    hair_node = nodes.index(next(n for n in nodes if n["name"] == "Avatar_Hair"))
    base = len(nodes)
    parent_of = dict(_PARENT, **({JAW_JOINT: "Head"} if jaw_bone else {}))
    joint_pos = dict(_JOINT_POS, **({JAW_JOINT: JAW_PIVOT} if jaw_bone else {}))
    for j in joint_names:
        parent = parent_of.get(j)
        t = np.subtract(joint_pos[j], joint_pos[parent]) if parent else np.array(joint_pos[j])
        nodes.append({"name": j, "translation": [float(x) for x in t]})
    for j, parent in parent_of.items():
        nodes[base + jidx[parent]].setdefault("children", []).append(base + jidx[j])
    nodes[base + jidx["Head"]]["children"].append(hair_node)
    doc["cameras"] = [{"name": "Front", "type": "perspective", "perspective": {"yfov": 0.5, "znear": 0.01, "zfar": 100.0, "aspectRatio": 1.0}}]
    nodes.append({"name": "FrontCamera", "camera": 0, "translation": [0.0, 1.68, 0.8], "extras": {"purpose": "preview"}})
    ibm = np.zeros((len(joint_names), 16), np.float32)
    for j, i in jidx.items():
        m = np.eye(4)
        m[:3, 3] = -np.asarray(joint_pos[j])
        ibm[i] = m.T.reshape(-1)  # column-major
    ibm_acc = b._add({"bufferView": b.view(ibm), "componentType": 5126, "count": len(joint_names), "type": "MAT4"})
    doc["skins"] = [{"name": "Armature", "joints": [base + jidx[j] for j in joint_names],
                     "inverseBindMatrices": ibm_acc, "skeleton": base + jidx["Hips"]}]
    roots = [i for i, n in enumerate(mesh_nodes) if "skin" in n] + [base + jidx["Hips"], len(nodes) - 1]
    doc["nodes"], doc["meshes"] = nodes, meshes
    doc["scenes"] = [{"name": name, "nodes": roots}]
    doc["scene"] = 0

    # animations: Idle (a Spine rotation) and Talk (the Head's weights)
    t = b.accessor(np.array([0.0, 0.5, 1.0], np.float32), bounds=True)
    half = np.radians(4) / 2
    q = np.array([[0, 0, 0, 1], [0, np.sin(half), 0, np.cos(half)], [0, 0, 0, 1]], np.float32)
    tw = np.zeros((3, len(names_all)), np.float32)
    tw[1, 0], tw[1, 3], tw[1, 4] = 0.6, 0.3, 0.3
    doc["animations"] = [
        {"name": "Idle", "samplers": [{"input": t, "output": b.accessor(q), "interpolation": "LINEAR"}],
         "channels": [{"sampler": 0, "target": {"node": base + jidx["Spine"], "path": "rotation"}}]},
        {"name": "Talk", "samplers": [{"input": t, "output": b.accessor(tw.reshape(-1)), "interpolation": "LINEAR"}],
         "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]},
    ]
    doc["buffers"] = [{"byteLength": len(blob)}]
    (write_glb if p.suffix.lower() == ".glb" else write_gltf_json)(p, doc, bytes(blob))
    return p
