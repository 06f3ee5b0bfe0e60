"""A take's node motion in the viewer: the head turning, the eyes looking.

A glb's own take moves nodes (facecap's ``grp_transform`` carries the head, ``grp_eyeLeft`` and
``grp_eyeRight`` turn the eyes), and a capture's head and eye channels (Live Link's ``HeadYaw`` ...
``RightEyeRoll``, a rigid solve's ``HeadX/Y/Z``) turn the nodes they bind to; ``blendrig render``
poses the file's nodes with both (:func:`blendrig.io.gltf.motion.take_tracks`). The page draws the
rig as one mesh and each of its file's other meshes as one more (:mod:`.props`), so here each
moving one gets a rigid transform per frame, in the rig's units and frame: the world matrix of
its node at that frame times the inverse of the one at rest (for a skinned mesh, that of the
joints it uses, when they all move as one). The page sets the matrices as the timeline plays.

A skinned mesh whose joints move apart bends (an avatar's head skinned to its neck and head
joints): the page draws it as one piece turning with the joint that carries most of its weight,
and the banner names it; a rig whose parts move apart (one mesh, one transform) does not move,
and the banner says why.

A live capture (``blendrig view --live``) streams head angles frame by frame: :func:`live_head`
gives the page the head's pivot and the meshes that follow it, and the page turns them by each
frame's rotation about that pivot, as a recorded take with the same angles would.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig
from .props import GLTF_SUFFIXES, own_meshes, read_scene, scene_scale, vrm0_turn

__all__ = ["Motion", "scene_motion", "motion_or_note", "live_head"]

#: Head angles (yaw, pitch, roll) that find what follows the head: any turn about all three axes.
_PROBE = (0.5, 0.3, -0.2)

#: Two transforms are the same motion when they differ by at most this (rotation entries; the
#: translation relative to the scene's size).
SAME = 1e-6


@dataclass
class Motion:
    """Per frame a 4×4 transform (rig units) of each moving object: ``objects[i]`` is
    ``{"kind": "rig"}`` or ``{"kind": "prop", "index": j, "name": ...}`` (the rig's other mesh j)
    and ``matrices[t, i]`` moves it from where the page draws it at rest to frame t."""

    objects: list
    matrices: np.ndarray  # (T, n, 4, 4)
    cache: dict = field(default_factory=dict)

    def describe(self) -> dict:
        return {"objects": self.objects, "frames": int(self.matrices.shape[0])}

    def data(self) -> bytes:
        """(T, n, 16) little-endian float32, each matrix column by column (three.js's order)."""
        if "bytes" not in self.cache:
            self.cache["bytes"] = np.ascontiguousarray(self.matrices.transpose(0, 1, 3, 2), "<f4").tobytes()
        return self.cache["bytes"]


def _worlds(doc: dict, tracks: dict[int, dict], T: int) -> tuple[np.ndarray, np.ndarray]:
    """World matrices of every node at rest (N, 4, 4) and at each of T frames (T, N, 4, 4)."""
    from ..io.gltf.motion import _quats, _trs
    from scipy.spatial.transform import Rotation

    from ..io.gltf.nodes import local_matrix, node_parents

    nodes = doc.get("nodes", []) or []
    parents = node_parents(nodes)
    local = np.stack([local_matrix(n, f"nodes[{i}]") for i, n in enumerate(nodes)]) if nodes else np.zeros((0, 4, 4))
    moving = np.repeat(local[None], T, axis=0)
    for ni, tr in tracks.items():
        t0, R0, s0 = _trs(nodes[ni])
        t = tr["translation"] if tr.get("translation") is not None else np.tile(t0, (T, 1))
        q = tr["rotation"] if tr.get("rotation") is not None else np.tile(_quats(R0[None])[0], (T, 1))
        s = tr["scale"] if tr.get("scale") is not None else np.tile(s0, (T, 1))
        R = Rotation.from_quat(q).as_matrix()  # unit quaternions (x, y, z, w), glTF's order
        moving[:, ni, :3, :3] = R * s[:, None, :]
        moving[:, ni, :3, 3] = t
    rest, now = np.empty_like(local), np.empty_like(moving)
    done: set = set()

    def place(i: int) -> None:
        if i in done:
            return
        p = parents.get(i)
        if p is None:
            rest[i], now[:, i] = local[i], moving[:, i]
        else:
            place(p)
            rest[i], now[:, i] = rest[p] @ local[i], now[:, p] @ moving[:, i]
        done.add(i)

    for i in range(len(nodes)):
        place(i)
    return rest, now


def _delta(scene, pr, rest: np.ndarray, now: np.ndarray, tol: float) -> np.ndarray | None:
    """(T, 4, 4) scene-space motion of primitive ``pr``, or None when it does not move rigidly."""
    if pr.skin is None:
        return now[:, pr.node] @ np.linalg.inv(rest[pr.node])
    joints, _ = scene.skins[pr.skin]
    used = np.unique(pr.joints[pr.joint_weights > 0]) if pr.joints is not None else np.zeros(0, int)
    moves = [now[:, joints[j]] @ np.linalg.inv(rest[joints[j]]) for j in used if 0 <= j < len(joints)]
    if not moves:
        return None
    first = moves[0]
    return first if all(_same(first, m, tol) for m in moves[1:]) else None


def _dominant(scene, pr, rest: np.ndarray, now: np.ndarray) -> tuple[np.ndarray, str, float]:
    """The motion of the joint carrying most of a skinned primitive's weight (the page draws a
    mesh as one piece: a head skinned to its neck and head joints turns with its head joint),
    that joint's name and its share of the weight."""
    joints, _ = scene.skins[pr.skin]
    total = np.zeros(len(joints))
    np.add.at(total, pr.joints.ravel(), pr.joint_weights.ravel())
    j = int(np.argmax(total))
    node = joints[j]
    name = scene.doc["nodes"][node].get("name") or f"nodes[{node}]"
    return now[:, node] @ np.linalg.inv(rest[node]), str(name), float(total[j] / max(total.sum(), 1e-30))


def _bent_note(items: list) -> str:
    what = "; ".join(f"{name} with joint {joint} ({share:.0%} of its skin weight)" for name, joint, share in items)
    return (f"drawn turning as one piece: {what}; the viewer does not bend skins (blendrig render poses "
            "them exactly)")


def _same(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return bool(np.abs(a[..., :3, :3] - b[..., :3, :3]).max() <= SAME and np.abs(a[..., :3, 3] - b[..., :3, 3]).max() <= tol)


def _eyes_here(scene, rig: Rig, path, bind, channels):
    """The page morphs the rig's own meshes only (the file's other meshes are drawn at its default
    weights): eye meshes turned by eye-look shapes that are not the rig's are turned by their
    eye joints here (once, as in ``blendrig eval``), unless ``bind`` says how (``eyes=...``)."""
    from ..animation.rotations import motion_groups
    from ..io.gltf.motion import eye_shape_targets

    if (bind or {}).get("eyes") or not {"LeftEye", "RightEye"} & set(motion_groups(channels)):
        return bind, None
    shaped = eye_shape_targets(path)
    own = own_meshes(scene, rig)
    still = sorted(mi for mi in shaped if mi not in own)
    if not still:
        return bind, None
    names = ", ".join(str((scene.doc.get("meshes") or [])[mi].get("name") or f"meshes[{mi}]") for mi in still)
    return ({**dict(bind or {}), "eyes": "both"},
            f"the eyes turn by their joints here: the page draws {names} without their eye-look shapes")


def scene_motion(path, rig: Rig, props, channels, bind=None) -> tuple[Motion | None, list[str]]:
    """The node motion that ``channels`` (an animation's extra channels, (T,) each, at its
    frames) give the rig of glTF file ``path`` and its other meshes ``props`` (:class:`.props.Props`
    or None): ``(Motion or None when nothing moves, notes on what is not shown)``.

    ``bind`` maps head and eye parts to nodes as ``blendrig render --bind`` does. Raises
    BlendrigError when the file does not read.
    """
    from ..io.gltf.motion import take_tracks

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if not isinstance(path, (str, Path)):
        raise BlendrigError(f"path must be a file path (str or Path); got {type(path).__name__}")
    if channels is not None and not hasattr(channels, "items"):
        raise BlendrigError(f"channels must map channel names to (T,) arrays; got {type(channels).__name__}")
    path = Path(path)
    channels = {str(k): np.asarray(v, dtype=np.float64) for k, v in dict(channels or {}).items()}
    if path.suffix.lower() not in GLTF_SUFFIXES or not channels:
        return None, []
    bad = next((k for k, v in channels.items() if v.ndim != 1), None)
    if bad is not None:
        raise BlendrigError(f"channels[{bad!r}] must be a (T,) array, one value per frame; got shape {channels[bad].shape}")
    lengths = {len(v) for v in channels.values()}
    if len(lengths) != 1:
        raise BlendrigError(f"channels must all have one length (a value per frame); got lengths {sorted(lengths)}")
    T = lengths.pop()
    scene = read_scene(path)
    bind, eye_note = _eyes_here(scene, rig, path, bind, channels)
    tracks, notes = take_tracks(scene.doc, channels, bind, path)
    notes = ([eye_note] if eye_note else []) + notes
    if not tracks or T == 0:
        return None, notes
    rest, now = _worlds(scene.doc, tracks, T)
    f = scene_scale(rig)
    tol = SAME * max(float(np.linalg.norm(np.ptp(rig.neutral, axis=0))) / f, 1e-12)
    own = own_meshes(scene, rig)
    parts = [pr for pr in scene.primitives if pr.mesh in own]
    deltas = [_delta(scene, pr, rest, now, tol) for pr in parts]
    bent = []
    for k, pr in enumerate(parts):
        if deltas[k] is None and pr.skin is not None and pr.joints is not None:
            deltas[k], joint, share = _dominant(scene, pr, rest, now)
            bent.append((pr.name, joint, share))
    if any(d is None for d in deltas) or any(not _same(deltas[0], d, tol) for d in deltas[1:]):
        return None, notes + ["the take's head and eye motion is not shown: its parts move apart (the viewer "
                              "moves each mesh as one piece; blendrig render poses it)"]
    objects, mats = [], []
    identity = np.eye(4)
    turn = vrm0_turn(rig)

    def keep(obj: dict, d: np.ndarray) -> None:
        if not _same(d, np.broadcast_to(identity, d.shape), tol):
            objects.append(obj)
            m = d.copy() if turn is None else turn @ d @ turn  # (a VRM 0.x file: into the rig's frame)
            m[:, :3, 3] *= f
            mats.append(m)

    keep({"kind": "rig"}, deltas[0])
    if props is not None:
        for j, (name, src) in enumerate(zip(props.names, props.sources)):
            pr = scene.primitives[src]
            d = _delta(scene, pr, rest, now, tol)
            if d is None and pr.skin is not None and pr.joints is not None:
                d, joint, share = _dominant(scene, pr, rest, now)
                bent.append((name, joint, share))
            if d is not None:
                keep({"kind": "prop", "index": j, "name": name}, d)
    if bent:
        notes.append(_bent_note(bent))
    if not objects:
        return None, notes
    return Motion(objects, np.stack(mats, axis=1)), notes


def _or_note(compute, path, label: str, errors: list, bind, strict: bool, what: str):
    """``compute()`` -> (result, notes) with its notes and a failure in ``errors`` (the page's
    banner); with ``strict``, a ``bind`` the file cannot follow (a node it lacks) is raised: the
    user asked for it for this file (a compare rig's file is another: there it is said)."""
    if path is None:
        return None
    try:
        result, notes = compute()
    except BlendrigError as exc:
        if strict and bind and str(exc).startswith("--bind"):
            raise
        errors.append(f"{label}: {what} is not shown: {exc}")
        return None
    errors.extend(f"{label}: {n}" for n in notes)
    return result


def motion_or_note(path, rig: Rig, props, channels, label: str, errors: list, bind=None, *,
                   strict: bool = True) -> Motion | None:
    """:func:`scene_motion` through :func:`_or_note`."""
    return _or_note(lambda: scene_motion(path, rig, props, channels, bind), path, label, errors, bind, strict,
                    "the take's head and eye motion")


def live_head(path, rig: Rig, props, bind=None) -> tuple[dict | None, list[str]]:
    """What a live stream's head angles turn in glTF file ``path``: ``({"pivot": [x, y, z] (rig
    units), "objects": [...] as in :class:`Motion`}, notes)``, or None when nothing follows the
    head. A frame's angles (yaw, pitch, roll) then move each object by
    ``x -> R (x - pivot) + pivot`` with ``R`` of :func:`blendrig.animation.rotations.rotation_matrices`:
    the head node turning about its own origin, as :func:`scene_motion` turns it for a take.
    """
    from ..animation.rotations import ROTATION_CHANNELS, rotation_matrices
    from ..io.gltf.motion import bind_parts

    path = Path(path)
    if path.suffix.lower() not in GLTF_SUFFIXES:
        return None, []
    probe = {n: np.array([0.0, a]) for n, a in zip(ROTATION_CHANNELS["Head"], _PROBE)}
    motion, notes = scene_motion(path, rig, props, probe, bind)
    if motion is None:
        return None, notes
    scene = read_scene(path)
    bound, _ = bind_parts(scene.doc, ["Head"], bind, path)
    rest, _ = _worlds(scene.doc, {}, 1)
    pivot = rest[bound["Head"].node][:3, 3] * scene_scale(rig)
    if vrm0_turn(rig) is not None:  # a VRM 0.x file: into the rig's frame, as scene_motion's matrices
        pivot = pivot * vrm0_turn(rig)[:3, :3].diagonal()
    R = rotation_matrices(*(np.array([a]) for a in _PROBE))[0]
    turn = np.eye(4)
    turn[:3, :3], turn[:3, 3] = R, pivot - R @ pivot
    tol = SAME * max(float(np.linalg.norm(np.ptp(rig.neutral, axis=0))), 1e-12)
    objects = [o for o, m in zip(motion.objects, motion.matrices[1]) if _same(m, turn, tol)]
    return ({"pivot": pivot.tolist(), "objects": objects} if objects else None), notes


def live_head_or_note(path, rig: Rig, props, label: str, errors: list, bind=None, *, strict: bool = True):
    """:func:`live_head` through :func:`_or_note`."""
    return _or_note(lambda: live_head(path, rig, props, bind), path, label, errors, bind, strict,
                    "the live head motion")
