"""One head-angle convention (issue 26, item 5): Live Link Face's, for every take blendrig reads
and writes. Planted rotations go through ``solve --rigid``, ``capture`` (a rendered head turn)
and ``eval`` onto a glb, and come out as the same angles, the same rotation of the head node.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import blendrig
from blendrig.animation import Animation
from blendrig.animation.rotations import (
    CONVENTIONS,
    angles_from_matrices,
    convert_angles,
    convert_channels,
    rotation_matrices,
)
from blendrig.errors import BlendrigError
from blendrig.io.gltf.container import read_container
from blendrig.io.gltf.nodes import local_matrix, node_parents, quaternion_matrix

# planted Live Link angles (yaw, pitch, roll), radians: each alone, then mixed
PLANTED = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.25],
                    [-0.2, 0.1, -0.15], [0.25, -0.12, 0.1]])


def test_the_livelink_angles_turn_the_face_as_documented():
    nose = np.array([0.0, 0.0, 1.0])      # out of the face (+z)
    left = np.array([1.0, 0.0, 0.0])      # the subject's left (+x)
    yaw, pitch, roll = (rotation_matrices(*a)[0] for a in (([0.3], [0], [0]), ([0], [0.3], [0]), ([0], [0], [0.3])))
    assert (yaw @ nose)[0] < -0.2          # positive yaw: the face turns to the subject's right
    assert (pitch @ nose)[1] < -0.2        # positive pitch: looks down
    assert (roll @ left)[1] < -0.2         # positive roll: the subject's left side goes down


def test_right_handed_angles_differ_by_the_sign_of_yaw_and_roll():
    y, p, r = PLANTED.T
    ry, rp, rr = convert_angles(y, p, r, "livelink", "right-handed")
    np.testing.assert_allclose([ry, rp, rr], [-y, p, -r])
    # the right-handed angles are scipy's intrinsic Y-X-Z Euler angles of the same rotation
    want = Rotation.from_euler("YXZ", np.stack([ry, rp, rr], axis=1)).as_matrix()
    np.testing.assert_allclose(rotation_matrices(y, p, r), want, atol=1e-12)
    back = convert_angles(ry, rp, rr, "right-handed", "livelink")
    np.testing.assert_allclose(back, [y, p, r], atol=1e-15)
    ch = convert_channels({"HeadYaw": y, "LeftEyeRoll": r, "HeadX": y}, "livelink", "right-handed")
    np.testing.assert_allclose(ch["HeadYaw"], -y)
    np.testing.assert_allclose(ch["LeftEyeRoll"], -r)
    np.testing.assert_allclose(ch["HeadX"], y)  # a translation is no angle
    assert set(CONVENTIONS) == {"livelink", "right-handed"}
    with pytest.raises(BlendrigError, match="target must be one of"):
        convert_angles(0, 0, 0, "livelink", "unreal")


def _glb_json(path):
    doc, _ = read_container(path)
    return doc


def _world_rotation(nodes, i, local=None):
    """The 3x3 rotation (scale removed) of node i's world matrix, with node i's local matrix
    replaced by ``local`` when given."""
    parents = node_parents(nodes)
    M = local if local is not None else local_matrix(nodes[i])
    j = i
    while j in parents:
        j = parents[j]
        M = local_matrix(nodes[j]) @ M
    R = M[:3, :3]
    return R / np.linalg.norm(R, axis=0)


def _head_node_rotations(path, node_name):
    """(T, 3, 3): the world rotation of the named node at each key, over its rest world rotation."""
    doc = _glb_json(path)
    nodes = doc["nodes"]
    ni = next(i for i, n in enumerate(nodes) if n.get("name") == node_name)
    anim = blendrig.load_weights(path)
    q = np.stack([anim.channels[f"{node_name}.rotation.{c}"] for c in "xyzw"], axis=1)
    rest = _world_rotation(nodes, ni)
    out = []
    for qi in q:
        L = local_matrix(nodes[ni])
        s = np.linalg.norm(L[:3, :3], axis=0)
        L[:3, :3] = quaternion_matrix(qi) * s
        out.append(_world_rotation(nodes, ni, L) @ rest.T)
    return anim, np.array(out)


def test_eval_turns_facecaps_head_node_by_the_planted_rotation(facecap_glb, tmp_path, cli):
    t = np.arange(len(PLANTED)) / 10
    names = ("jawOpen", "eyeBlinkLeft")
    ch = dict(zip(("HeadYaw", "HeadPitch", "HeadRoll"), PLANTED.T))
    take = blendrig.save_weights(Animation(t, np.zeros((len(t), 2)), names, ch), tmp_path / "take.csv")
    out = tmp_path / "take.glb"
    code, stdout, err = cli("eval", facecap_glb, take, "-o", out, "--json")
    assert code == 0, err
    assert json.loads(stdout.splitlines()[-1])["motion"]["bound"]["Head"] == "grp_transform"
    _, R = _head_node_rotations(out, "grp_transform")
    np.testing.assert_allclose(R, rotation_matrices(*PLANTED.T), atol=2e-6)


def _rigid_rig(make_rig):
    rig = make_rig(nx=7, ny=6, K=3, seed=4)
    d = np.array(rig.deltas)
    d[:, :12] = 0  # vertices 0..11 move with the head only
    n = np.array(rig.neutral)
    n[:, 2] += 0.3 * np.sin(3 * n[:, 0]) * np.cos(2 * n[:, 1])  # depth: a well-posed alignment
    return rig.replace(neutral=n, deltas=d)


def test_solve_rigid_writes_the_planted_livelink_angles(make_rig, tmp_path, cli):
    rig = _rigid_rig(make_rig)
    rng = np.random.default_rng(3)
    W = rng.uniform(0, 1, (len(PLANTED), rig.K))
    R = rotation_matrices(*PLANTED.T)
    t = rng.uniform(-0.2, 0.2, (len(PLANTED), 3))
    frames = np.einsum("tij,tvj->tvi", R, blendrig.evaluate(rig, W)) + t[:, None]
    np.savez(tmp_path / "frames.npz", frames=frames)
    (tmp_path / "ids.txt").write_text("\n".join(map(str, range(12))) + "\n")
    rig_path = blendrig.save(rig, tmp_path / "rig.npz")
    out = tmp_path / "take.csv"
    code, _, err = cli("solve", rig_path, tmp_path / "frames.npz", "-o", out, "--rigid",
                       "--rigid-vertices", tmp_path / "ids.txt")
    assert code == 0, err
    got = blendrig.load_weights(out).channels
    np.testing.assert_allclose(np.stack([got[c] for c in ("HeadYaw", "HeadPitch", "HeadRoll")], axis=1),
                               PLANTED, atol=1e-6)
    np.testing.assert_allclose(np.stack([got[c] for c in ("HeadX", "HeadY", "HeadZ")], axis=1), t, atol=1e-6)
    # the help states the formula the written angles follow
    code, help_text, _ = cli("solve", "--help")
    assert "R = Ry(-yaw) Rx(pitch) Rz(-roll)" in " ".join(help_text.split())


@pytest.mark.slow
def test_capture_reads_a_rendered_head_turn_in_the_same_convention(tmp_path, capture_extra):
    from blendrig.capture.drivers import FitDriver
    from blendrig.capture.landmarks import MediaPipeLandmarker
    from blendrig.capture.pipeline import Recorder, run_capture
    from blendrig.testing.planted_capture import planted_take
    from blendrig.capture.sources import ArraySource
    from blendrig.capture.surface_map import shipped_map
    from blendrig.data import sample_rig, sample_session

    rig = sample_rig()
    # yaw, pitch and roll of 14, 10 and 10 degrees, each on its own period
    take = planted_take(rig, sample_session(), fps=4.0, seconds=8.0, start=5.0, size=224,
                        yaw=14.0, pitch=10.0, roll=10.0, periods=(6.0, 7.0), roll_period=5.0)
    rec = Recorder(rig, [tmp_path / "take.csv"])
    with MediaPipeLandmarker() as lm:
        res = run_capture(ArraySource(take.images, times=take.times),
                          FitDriver(rig, shipped_map("sample"), camera=take.intrinsics), lm, recorder=rec)
    got = np.stack([res.channels[c] for c in ("HeadYaw", "HeadPitch", "HeadRoll")], axis=1)
    for k, name in enumerate(("yaw", "pitch", "roll")):
        assert np.corrcoef(got[:, k], take.angles[:, k])[0, 1] > 0.9, (name, np.degrees(got[:, k]).round(1))
    # the same sign and size: the rotation between truth and capture stays small
    err = Rotation.from_matrix(rotation_matrices(*got.T) @ rotation_matrices(*take.angles.T).transpose(0, 2, 1))
    assert np.median(np.degrees(err.magnitude())) < 4.0, np.degrees(err.magnitude()).round(1)
    back = blendrig.load_weights(tmp_path / "take.csv").channels
    np.testing.assert_allclose(back["HeadYaw"], got[:, 0])


def test_capture_glb_turns_the_head_node_by_the_captured_angles(facecap_glb, tmp_path):
    """``capture -o take.glb`` on a glb rig: the head pose its CSV has is the head node's turn."""
    from blendrig.capture.pipeline import Recorder

    rig = blendrig.load(facecap_glb)
    rec = Recorder(rig, [tmp_path / "take.glb", tmp_path / "take.csv"], rig_file=facecap_glb)
    t = np.arange(len(PLANTED)) / 10
    channels = dict(zip(("HeadYaw", "HeadPitch", "HeadRoll"), PLANTED.T))
    written = rec.finish(t, np.zeros((len(t), rig.K)), channels)
    assert set(written) == {tmp_path / "take.glb", tmp_path / "take.csv"} and not rec.notes
    _, R = _head_node_rotations(tmp_path / "take.glb", "grp_transform")
    np.testing.assert_allclose(R, rotation_matrices(*PLANTED.T), atol=2e-6)
    csv = blendrig.load_weights(tmp_path / "take.csv").channels
    np.testing.assert_allclose(angles_from_matrices(R), [csv[c] for c in ("HeadYaw", "HeadPitch", "HeadRoll")],
                               atol=2e-6)


def test_a_rebuilt_capture_glb_names_the_head_pose_it_drops(make_rig, tmp_path):
    from blendrig.capture.pipeline import Recorder

    rig = make_rig(K=2)
    rec = Recorder(rig, [tmp_path / "take.glb"])
    rec.finish(np.arange(3) / 10, np.zeros((3, 2)), {"HeadYaw": np.zeros(3)})
    assert len(rec.notes) == 1 and "HeadYaw" in rec.notes[0] and "not written" in rec.notes[0]


def test_a_head_translation_in_cm_moves_the_glb_head_node_in_metres(facecap_glb, tmp_path, cli):
    """A solve's HeadX/Y/Z are in its rig's units (the take's ``units``); glTF is in metres."""
    t = np.arange(3) / 10
    ch = {"HeadX": np.array([0.0, 2.0, 2.0]), "HeadY": np.array([0.0, 0.0, -1.0]), "HeadZ": np.zeros(3)}
    take = blendrig.save_weights(Animation(t, np.zeros((3, 1)), ("jawOpen",), ch, units="cm"), tmp_path / "t.npz")
    out = tmp_path / "take.glb"
    code, _, err = cli("eval", facecap_glb, take, "-o", out)
    assert code == 0, err
    nodes = _glb_json(out)["nodes"]
    ni = next(i for i, n in enumerate(nodes) if n.get("name") == "grp_transform")
    parents = node_parents(nodes)
    P = np.eye(4)
    j = ni
    while j in parents:
        j = parents[j]
        P = local_matrix(nodes[j]) @ P
    anim = blendrig.load_weights(out)
    local = np.stack([anim.channels[f"grp_transform.translation.{c}"] for c in "xyz"], axis=1)
    world = local @ P[:3, :3].T + P[:3, 3]
    np.testing.assert_allclose(world - world[0], [[0, 0, 0], [0.02, 0, 0], [0.02, -0.01, 0]], atol=1e-6)


def test_convert_writes_the_other_convention_only_when_asked(tmp_path, cli, make_rig):
    t = np.arange(len(PLANTED)) / 10
    ch = dict(zip(("HeadYaw", "HeadPitch", "HeadRoll"), PLANTED.T))
    ch["LeftEyeYaw"] = PLANTED[:, 0] / 2
    take = blendrig.save_weights(Animation(t, np.zeros((len(t), 1)), ("jawOpen",), ch), tmp_path / "t.csv")
    code, _, err = cli("convert", take, tmp_path / "same.npz")
    assert code == 0 and "convention" not in err, err  # nothing converts silently
    np.testing.assert_array_equal(blendrig.load_weights(tmp_path / "same.npz").channels["HeadYaw"], PLANTED[:, 0])
    code, _, err = cli("convert", take, tmp_path / "rh.csv", "--angles", "right-handed", "--json")
    assert code == 0, err
    assert len([ln for ln in err.splitlines() if "right-handed convention" in ln]) == 1
    rh = blendrig.load_weights(tmp_path / "rh.csv").channels
    np.testing.assert_allclose([rh["HeadYaw"], rh["HeadPitch"], rh["HeadRoll"], rh["LeftEyeYaw"]],
                               [-PLANTED[:, 0], PLANTED[:, 1], -PLANTED[:, 2], -PLANTED[:, 0] / 2])
    want = Rotation.from_euler("YXZ", np.stack([rh["HeadYaw"], rh["HeadPitch"], rh["HeadRoll"]], axis=1)).as_matrix()
    np.testing.assert_allclose(want, rotation_matrices(*PLANTED.T), atol=1e-12)  # the same turn
    code, _, err = cli("convert", tmp_path / "rh.csv", tmp_path / "back.npz", "--from-angles", "right-handed",
                       "--angles", "livelink")
    assert code == 0, err
    back = blendrig.load_weights(tmp_path / "back.npz").channels
    np.testing.assert_allclose(np.stack([back[c] for c in ("HeadYaw", "HeadPitch", "HeadRoll")], axis=1), PLANTED)
    code, _, err = cli("convert", blendrig.save(make_rig(), tmp_path / "r.npz"), tmp_path / "r.glb",
                       "--angles", "right-handed")
    assert code == 2 and "is a rig" in err
