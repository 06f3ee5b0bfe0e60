"""Eyes turned once (issue 26, item 2): a rig whose eye-look shapes already turn its eye meshes
(a Ready Player Me avatar's: about 23° at full weight) is not also turned by its eye joints when a
Live Link take drives both; ``--bind eyes=joints`` turns the joints instead, ``eyes=both`` both.

Planted truth: the synthetic avatar with eye-look shapes that turn each eye 23° about its joint,
and a take whose eye weights and eye angles describe the same gaze. The eye mesh's total turn in
the written glb (weights and node channels posed at every frame) must equal the take's angle."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import Animation
from blendrig.animation.rotations import rotation_matrices
from blendrig.io.csv import write_weights_csv
from blendrig.io.gltf.read import read_animation
from blendrig.testing.avatar import build_avatar
from blendrig.io.gltf.motion import _rigid_turn, bind_parts, eye_shape_turns, file_tracks, posed_nodes
from blendrig.io.gltf.scene import load_scene, pose_scene

FULL = 23.0  # degrees an eye-look shape turns its eye at weight 1


@pytest.fixture(scope="module")
def rpm(tmp_path_factory):
    return build_avatar(tmp_path_factory.mktemp("eyes") / "rpm.glb", eye_look=FULL)


def _take(tmp_path):
    """A Live Link take: eye angles (radians) and the eye-look weights of the same gaze."""
    deg = np.array([[0, 0], [10, 0], [-15, 0], [0, 12], [0, -20], [20, 0], [8, -8], [0, 0]], float)  # yaw, pitch
    yaw, pitch = np.radians(deg[:, 0]), np.radians(deg[:, 1])
    T = len(deg)
    w = {}
    a = np.radians(FULL)
    for side in ("Left", "Right"):
        w[f"eyeLookDown{side}"] = np.clip(pitch / a, 0, 1)   # + pitch looks down
        w[f"eyeLookUp{side}"] = np.clip(-pitch / a, 0, 1)
        # + yaw looks toward the subject's right: the left eye's in, the right eye's out
        toward_right = np.clip(yaw / a, 0, 1)
        toward_left = np.clip(-yaw / a, 0, 1)
        w[f"eyeLookIn{side}"] = toward_right if side == "Left" else toward_left
        w[f"eyeLookOut{side}"] = toward_left if side == "Left" else toward_right
    channels = {}
    for side in ("Left", "Right"):
        channels[f"{side}EyeYaw"], channels[f"{side}EyePitch"] = yaw, pitch
        channels[f"{side}EyeRoll"] = np.zeros(T)
    anim = Animation(np.arange(T) / 30.0, np.stack(list(w.values()), axis=1), tuple(w), channels=channels)
    path = write_weights_csv(anim, tmp_path / "take.csv", style="livelink")
    truth = np.degrees(np.arccos(np.clip((np.trace(rotation_matrices(yaw, pitch, np.zeros(T)), axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return path, truth


def _eye_turns(out) -> np.ndarray:
    """(T, 2) degrees each eye mesh turns at each frame of the written glb (the weights and the
    node channels of its take posed together), against its rest."""
    from blendrig.io.gltf.container import read_accessor, read_container

    scene = load_scene(out, images=False)
    anim = read_animation(out)
    tracks, _ = file_tracks(scene.doc, anim.channels)
    doc, buffers = read_container(out)
    per_node = {}  # each node's own weights channel (a player morphs each node by its own)
    for a in doc["animations"]:
        for c in a["channels"]:
            if c["target"]["path"] == "weights":
                s = a["samplers"][c["sampler"]]
                per_node[c["target"]["node"]] = read_accessor(doc, buffers, s["output"]).reshape(anim.T, -1)
    eyes = [i for i, pr in enumerate(scene.primitives) if pr.name in ("EyeLeft", "EyeRight")]
    rest = pose_scene(scene, {})
    turns = np.zeros((anim.T, 2))
    for t in range(anim.T):
        nodes = posed_nodes(scene.doc, tracks, t) if tracks else None
        for j, i in enumerate(eyes):
            pr = scene.primitives[i]
            w = dict(zip(pr.target_names, per_node[pr.node][t]))
            posed = pose_scene(scene, w, nodes)
            turns[t, j] = _rigid_turn(rest[i][0], posed[i][0] - rest[i][0]) or 0.0
    return turns


def test_eye_look_shapes_are_measured(rpm, facecap_glb):
    turns = eye_shape_turns(rpm)
    assert sorted(turns) == ["LeftEye", "RightEye"]
    for items in turns.values():
        assert len(items) == 4 and all(abs(deg - FULL) < 0.5 for _, _, deg in items)
        assert {m for m, _, _ in items} <= {"EyeLeft", "EyeRight"}  # the lids' shapes on the head are no turn
    assert eye_shape_turns(facecap_glb) == {}  # facecap's eyes have no shapes: its eye nodes turn them


@pytest.fixture(scope="module")
def rpm_shared(tmp_path_factory):
    """Ready Player Me's layout: the eye meshes carry every target of the face (the rig's parts)."""
    return build_avatar(tmp_path_factory.mktemp("eyes") / "rpm2.glb", eye_look=FULL, shared_eye_targets=True)


@pytest.mark.parametrize("layout", ["own", "shared"])
def test_eval_turns_the_eyes_once(rpm, rpm_shared, tmp_path, cli, layout):
    take, truth = _take(tmp_path)
    rpm = rpm if layout == "own" else rpm_shared
    code, _, err = cli("eval", rpm, take, "-o", tmp_path / "out.glb")
    assert code == 0, err
    assert "eye-look shapes already turn the eye meshes EyeLeft, EyeRight" in err and "--bind eyes=joints" in err
    assert len(err.strip().splitlines()) == 1
    turns = _eye_turns(tmp_path / "out.glb")
    assert np.abs(turns - truth[:, None]).max() < 2.0, (turns, truth)


def test_eyes_joints_mode_turns_the_joints_instead(rpm, tmp_path, cli):
    take, truth = _take(tmp_path)
    code, _, err = cli("eval", rpm, take, "-o", tmp_path / "j.glb", "--bind", "eyes=joints")
    assert code == 0, err
    assert "held at 0" in err
    turns = _eye_turns(tmp_path / "j.glb")
    assert np.abs(turns - truth[:, None]).max() < 2.0, (turns, truth)
    # both: the old behaviour, the eyes turned twice (the fault this guards against)
    code, _, err = cli("eval", rpm, take, "-o", tmp_path / "b.glb", "--bind", "eyes=both")
    assert code == 0, err
    turns = _eye_turns(tmp_path / "b.glb")
    moving = truth > 5
    assert np.all(turns[moving] > 1.6 * truth[moving, None])


def test_facecap_eye_nodes_still_turn(facecap_glb):
    from blendrig.io.gltf.container import read_container

    doc, _ = read_container(facecap_glb)
    bound, unbound = bind_parts(doc, ["LeftEye", "RightEye"], None, facecap_glb)
    assert sorted(bound) == ["LeftEye", "RightEye"] and not unbound


def test_bad_eye_mode_is_named(rpm):
    from blendrig.errors import BlendrigError
    from blendrig.io.gltf.container import read_container

    doc, _ = read_container(rpm)
    with pytest.raises(BlendrigError, match="eyes=sideways.*auto, shapes, joints, both"):
        bind_parts(doc, ["LeftEye"], {"eyes": "sideways"}, rpm)


def test_render_poses_the_eyes_once_in_every_mode(rpm, tmp_path):
    """blendrig render's path (take_tracks, then posing the scene): the eye's turn is the take's
    in auto and joints mode (the shapes held at 0 there), twice in both."""
    from blendrig.io.gltf.motion import hold_eye_shapes, take_tracks
    from blendrig.io.csv import read_weights_csv

    take_path, truth = _take(tmp_path)
    take = read_weights_csv(take_path)
    from blendrig.names import canonical

    weights = {canonical(n) or n: take.weights[:, k] for k, n in enumerate(take.names)}
    for mode, factor in (("auto", 1.0), ("joints", 1.0), ("both", 2.0)):
        scene = load_scene(rpm, images=False)
        bind = {"eyes": mode}
        tracks, _ = take_tracks(scene.doc, take.channels, bind, rpm)
        hold_eye_shapes(scene, bind, rpm, take.channels)
        rest = pose_scene(scene, {})
        i = next(j for j, pr in enumerate(scene.primitives) if pr.name == "EyeLeft")
        for t in (2, 4, 5):
            posed = pose_scene(scene, {n: float(v[t]) for n, v in weights.items()},
                               posed_nodes(scene.doc, tracks, t) if tracks else None)
            turn = _rigid_turn(rest[i][0], posed[i][0] - rest[i][0])
            assert abs(turn - factor * truth[t]) < 2.0 * factor, (mode, t, turn, truth[t])
