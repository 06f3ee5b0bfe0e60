"""The animation half of :func:`blendrig.io.gltf.edit.update_gltf`: weights channels on the edited
meshes' nodes and on every other mesh whose morph targets the rig names, the remapping of old
weights channels to a new target order, and head/eye rotation channels
(:mod:`blendrig.io.gltf.motion`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...animation.curves import Animation
from ...errors import BlendrigError
from ...evaluate import expanded_names
from ...rig import Rig
from .motion import point

__all__ = ["MotionReport", "write_animation", "remap_channels", "point", "mesh_nodes", "target_names"]


@dataclass
class MotionReport:
    """What an edit wrote beside the weights.

    Attributes
    ----------
    bound : dict            part (Head, LeftEye, RightEye) -> (node name, how it was found)
    unbound : dict          part -> why no node could take its channels
    followers : list        names of meshes outside the rig animated by their target names
    also_animated : list    (animation name, node name, path) of other animations that move a
                            node this edit drives too (kept: a player that plays both mixes them)
    dropped : list          the take's channels not written, each "name (why)": a node channel
                            (``<node>.rotation.x``) whose node the file lacks, a channel of no
                            node or part
    """

    bound: dict = field(default_factory=dict)
    unbound: dict = field(default_factory=dict)
    followers: list = field(default_factory=list)
    also_animated: list = field(default_factory=list)
    dropped: list = field(default_factory=list)


def mesh_nodes(doc: dict, mi: int) -> list[int]:
    return [i for i, n in enumerate(doc.get("nodes", []) or []) if n.get("mesh") == mi]


def target_names(mesh: dict, n: int) -> list[str]:
    ex = mesh.get("extras") if isinstance(mesh.get("extras"), dict) else {}
    names = ex.get("targetNames")
    if isinstance(names, list) and len(names) == n:
        return [str(x) for x in names]
    return [f"target_{i}" for i in range(n)]



def remap_channels(doc, acc, b, edits: dict, skip: set) -> None:
    """Rewrite the outputs of weights channels on edited meshes' nodes for the new target order."""
    node_edit = {ni: e for mi, e in edits.items() if e.changed for ni in mesh_nodes(doc, mi)}
    for ai, anim in enumerate(doc.get("animations", []) or []):
        for ci, ch in enumerate(anim.get("channels", [])):
            tgt = ch.get("target", {})
            if (ai, ci) in skip or tgt.get("path") != "weights" or tgt.get("node") not in node_edit:
                continue
            e = node_edit[tgt["node"]]
            s = anim["samplers"][ch["sampler"]]
            old = np.asarray(acc(s["output"]), dtype=np.float64).reshape(-1)
            n_old = len(e.old_to_new)
            rows = old.reshape(-1, n_old) if n_old else np.zeros((old.size, 0))
            new = np.zeros((rows.shape[0], len(e.names)))
            new[:, e.old_to_new] = rows
            point(anim, ci, {**s, "output": b.accessor(new.reshape(-1).astype(np.float32))})


def _followers(doc: dict, edits: dict, terms: list[str]) -> dict[int, list[str]]:
    """Meshes outside the edit whose morph targets carry some of the rig's names (a teeth mesh
    with jawOpen): {mesh: its target names}."""
    out = {}
    known = set(terms)
    for mi, m in enumerate(doc.get("meshes", []) or []):
        prims = m.get("primitives") or []
        n = len((prims[0].get("targets") or [])) if prims else 0
        if mi in edits or not n:
            continue
        names = target_names(m, n)
        if known.intersection(names):
            out[mi] = names
    return out


def write_animation(doc, b, rig: Rig, edits: dict, animation: Animation, *, motion: bool = True,
                    bind=None, path=None) -> tuple[set, MotionReport]:
    """Write the weights channels (and head/eye channels when ``motion``); returns the
    (animation, channel) pairs written and the report."""
    from .motion import _NODE_CHANNEL, bind_parts, file_tracks, node_tracks, write_tracks
    from .write import animation_samples
    from ...animation.rotations import group_of, motion_groups

    report = MotionReport()
    times, out, interp = animation_samples(rig, animation)
    terms = list(expanded_names(rig))
    T = times.shape[0]
    values = out.reshape(T, -1, len(terms))  # (T, 1 or 3, K_all)
    t_acc = b.accessor(times, bounds=True)
    by_order: dict[tuple, int] = {}
    anims = doc.setdefault("animations", [])
    node_names = {}
    for mi, e in edits.items():
        for ni in mesh_nodes(doc, mi):
            node_names[ni] = e.names
    follow = _followers(doc, edits, terms)
    for mi, names in follow.items():
        for ni in mesh_nodes(doc, mi):
            node_names[ni] = names
        report.followers.append(str(doc["meshes"][mi].get("name", f"meshes[{mi}]")))
    if not node_names:
        raise BlendrigError(f"no node shows the edited meshes {sorted(edits)}; a weights animation needs one")
    home = next((ai for ai, a in enumerate(anims) for c in a.get("channels", [])
                 if c.get("target", {}).get("path") == "weights" and c.get("target", {}).get("node") in node_names), None)
    if home is None:
        anims.append({"name": "blendrig weights", "samplers": [], "channels": []})
        home = len(anims) - 1
    anim = anims[home]
    replaced = set()
    col = {n: i for i, n in enumerate(terms)}
    held = _held_eye_shapes(doc, animation, motion, bind, path)
    for ni, names in node_names.items():
        off = held.get(doc["nodes"][ni].get("mesh"), set())
        key = (tuple(names), frozenset(off))
        if key not in by_order:
            cols = np.zeros((T, values.shape[1], len(names)))
            for j, n in enumerate(names):
                if n in col and n not in off:
                    cols[:, :, j] = values[:, :, col[n]]
            by_order[key] = b.accessor(cols.reshape(-1).astype(np.float32))
        sampler = {"input": t_acc, "output": by_order[key], "interpolation": interp}
        hit = [ci for ci, c in enumerate(anim["channels"]) if c.get("target", {}).get("path") == "weights" and c.get("target", {}).get("node") == ni]
        if hit:
            old = anim["samplers"][anim["channels"][hit[0]]["sampler"]]
            point(anim, hit[0], {**{k: v for k, v in old.items() if k not in ("input", "output", "interpolation")}, **sampler})
            replaced.add((home, hit[0]))
        else:
            anim["samplers"].append(sampler)
            anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": ni, "path": "weights"}})
            replaced.add((home, len(anim["channels"]) - 1))
    channels = dict(animation.channels)
    if animation.units is not None and animation.units != "m":
        # a solve's HeadX/Y/Z are in its rig's units; glTF is in metres
        from ...animation.rotations import TRANSLATION_CHANNELS
        from ...rig import UNITS

        channels = {k: (np.asarray(v) * UNITS[animation.units] if k in TRANSLATION_CHANNELS else v)
                    for k, v in channels.items()}
    groups = motion_groups(channels) if motion else {}
    tracks: dict = {}
    if motion:
        # a glTF take's own node channels ("<node>.rotation.x", as read_animation gives them)
        tracks, missing = file_tracks(doc, channels)
        report.dropped += [f"{n} (the file has no node {n.rsplit('.', 2)[0]!r})" for n in channels
                           if _NODE_CHANNEL.match(n) and _NODE_CHANNEL.match(n)["node"] in missing]
        report.dropped += [f"{n} (neither a head or eye channel nor a node's)" for n in channels
                           if group_of(n) is None and not _NODE_CHANNEL.match(n)]
    if groups:
        bound, report.unbound = bind_parts(doc, list(groups), bind, path)
        report.bound = {g: (bd.name, bd.how) for g, bd in bound.items()}
        tracks.update(node_tracks(doc, bound, channels))
    if tracks:
        written = write_tracks(doc, b, anim, animation.times, tracks)
        report.also_animated = _also_animated(doc, home, written)
    if rig.skin is not None:  # a hybrid rig: its driven joints turn with their targets' keys
        from .skin import write_joint_channels

        write_joint_channels(doc, b, anim, rig, animation, times, t_acc)
    return replaced, report


def _held_eye_shapes(doc, animation, motion: bool, bind, path) -> dict:
    """``{mesh: eye-look targets held at 0}``: with ``--bind eyes=joints`` the eye joints turn
    the eyes, so the eye-look shapes that turn the eye meshes too stay at 0 there."""
    from .motion import eye_mode, eye_shape_targets
    from ...animation.rotations import motion_groups

    if not motion or path is None or eye_mode(bind) != "joints":
        return {}
    if not {"LeftEye", "RightEye"} & set(motion_groups(animation.channels)):
        return {}
    return eye_shape_targets(path)


def _also_animated(doc: dict, home: int, written: list) -> list:
    hits = []
    want = set(written)
    for ai, a in enumerate(doc.get("animations", []) or []):
        if ai == home:
            continue
        for c in a.get("channels", []) or []:
            key = (c.get("target", {}).get("node"), c.get("target", {}).get("path"))
            if key in want:
                name = doc["nodes"][key[0]].get("name", f"nodes[{key[0]}]")
                hits.append((a.get("name", f"animations[{ai}]"), name, key[1]))
    return hits
