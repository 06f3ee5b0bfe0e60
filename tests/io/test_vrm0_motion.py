"""A VRM 0.x avatar faces -z in its file (the writer turns the scene half about y): a take's head
and eye turns, written into it or shown by the viewer, must be those of the same avatar as VRM
1.0 once carried into the rig's frame (the pitch and roll would otherwise come out reversed)."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest

import blendrig
from blendrig.animation import Animation
from blendrig.io.gltf.container import read_container
from blendrig.io.gltf.edit import edit_gltf
from blendrig.io.gltf.nodes import world_matrices
from blendrig.io.gltf.read import read_animation, read_gltf
from blendrig.io.gltf.vrm import write_vrm
from blendrig.testing.avatar import build_avatar

TURN = np.diag([-1.0, 1.0, -1.0, 1.0])
TAKE = {"HeadYaw": [0.0, 0.3], "HeadPitch": [0.0, 0.25], "HeadRoll": [0.0, -0.15],
        "LeftEyePitch": [0.0, 0.2], "RightEyePitch": [0.0, 0.2]}


@pytest.fixture(scope="module")
def avatars(tmp_path_factory):
    d = tmp_path_factory.mktemp("vrm0")
    glb = build_avatar(d / "avatar.glb")
    return {v: write_vrm(glb, d / f"a{v}.vrm", version=v).path for v in (0, 1)}


def _load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return blendrig.load(path)


def _posed_world(path, frame, names):
    """World matrices of the named nodes with the file's animation's rotations at ``frame``."""
    doc, _ = read_container(path)
    anim = read_animation(path)
    nodes = copy.deepcopy(doc["nodes"])
    index = {n.get("name"): i for i, n in enumerate(nodes)}
    for name in names:
        node = nodes[index[name]]
        node["rotation"] = [float(anim.channels[f"{name}.rotation.{c}"][frame]) for c in "xyzw"]
        node.pop("matrix", None)
    world, _ = world_matrices(nodes, doc)
    return {name: world[index[name]] for name in names}


def test_a_take_written_into_a_v0_turns_the_head_as_in_v1(avatars, tmp_path):
    rig = read_gltf(avatars[1])
    take = Animation(np.array([0.0, 1.0]), np.zeros((2, rig.K)), rig.names,
                     channels={k: np.array(v) for k, v in TAKE.items()})
    world = {}
    for v, src in avatars.items():
        edit_gltf(src, tmp_path / f"b{v}.vrm", animation=take)
        world[v] = _posed_world(tmp_path / f"b{v}.vrm", 1, ["Head", "LeftEye", "RightEye"])
    for name in ("Head", "LeftEye", "RightEye"):
        np.testing.assert_allclose(TURN @ world[0][name], world[1][name], atol=1e-6)
    assert not np.allclose(world[1]["Head"][:3, :3], np.eye(3), atol=1e-3)  # the head did turn


def test_the_viewer_shows_a_v0_as_its_v1(avatars):
    from blendrig.viewer.motion import scene_motion
    from blendrig.viewer.props import scene_props

    shown = {}
    for v, path in avatars.items():
        rig = _load(path)
        props = scene_props(path, rig)  # 0.x: its other meshes carried into the rig's frame
        motion, _ = scene_motion(path, rig, props, {k: np.array(x) for k, x in TAKE.items()})
        shown[v] = (props, motion)
    (p0, m0), (p1, m1) = shown[0], shown[1]
    assert p0.names == p1.names and len(p1.names) >= 3
    for a, b in zip(p0.positions, p1.positions):
        np.testing.assert_allclose(a, b, atol=1e-6)
    assert m0.objects == m1.objects
    np.testing.assert_allclose(m0.matrices, m1.matrices, atol=1e-6)
