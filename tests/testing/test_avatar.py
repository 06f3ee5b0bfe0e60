"""Real avatars in, real avatars out (issue 11): a skinned, textured, multi-mesh glb goes through
`eval`, `convert` and the personalize writer (`write_rig_onto`) with everything the command did
not change equal to the source, the validator adds nothing, head and eye rotations drive the eye
and head nodes, and units are glTF's metres."""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.errors import BlendrigError
from blendrig.io.gltf.container import read_accessor, read_container
from blendrig.io.gltf.read import read_gltf
from blendrig.testing.avatar import AVATAR_JOINTS, AVATAR_MESHES, AVATAR_TARGETS, build_avatar
from blendrig.io.gltf.edit import edit_gltf, write_rig_onto
from blendrig.io.gltf.keep import authored_normal_deltas
from blendrig.io.gltf.nodes import quaternion_matrix
from blendrig.io.gltf.write import target_normals

#: What the structural diff compares between a source and an edited file.
KEPT_KEYS = ("asset", "scene", "scenes", "nodes", "skins", "materials", "textures", "images", "samplers",
             "cameras", "extensionsUsed", "extensionsRequired", "extras")


def structural_diff(src, dst) -> dict:
    """What differs between two glTF files, by part: {part: description}. Compared: every
    top-level entry of KEPT_KEYS (JSON equal), each mesh (JSON equal), each animation, the
    accessors and bufferViews of the source (the edited file must hold them unchanged, first),
    and the source's buffer bytes (a prefix of the edited buffer)."""
    d0, b0 = read_container(src)
    d1, b1 = read_container(dst)
    out = {}
    for key in KEPT_KEYS:
        if json.dumps(d0.get(key), sort_keys=True) != json.dumps(d1.get(key), sort_keys=True):
            out[key] = "changed"
    for mi, m in enumerate(d0.get("meshes", [])):
        if mi >= len(d1["meshes"]) or json.dumps(m, sort_keys=True) != json.dumps(d1["meshes"][mi], sort_keys=True):
            out[f"meshes[{mi}]"] = "changed"
    for ai, a in enumerate(d0.get("animations", [])):
        if ai >= len(d1.get("animations", [])) or json.dumps(a, sort_keys=True) != json.dumps(d1["animations"][ai], sort_keys=True):
            out[f"animations[{ai}]"] = "changed"
    for key in ("accessors", "bufferViews"):
        if d1.get(key, [])[: len(d0.get(key, []))] != d0.get(key, []):
            out[key] = "source entries changed"
    if bytes(b1[0][: len(b0[0])]) != bytes(b0[0]):
        out["buffers[0]"] = "source bytes changed"
    return out


@pytest.fixture(scope="module")
def avatar(tmp_path_factory):
    return build_avatar(tmp_path_factory.mktemp("avatar") / "avatar.glb")


@pytest.fixture
def eye_take(tmp_path):
    """A take with weights and Live Link eye/head channels (radians): yaw ramps, pitch steps."""
    t = np.arange(31) / 30.0
    w = np.stack([0.5 + 0.5 * np.sin(3 * t), np.linspace(0, 1, 31), np.zeros(31)], axis=1)
    ch = {"LeftEyeYaw": np.linspace(-0.5, 0.5, 31), "LeftEyePitch": np.where(t > 0.5, 0.3, 0.0),
          "RightEyeYaw": np.linspace(-0.5, 0.5, 31), "HeadYaw": np.linspace(0.0, 0.2, 31)}
    return blendrig.save_weights(Animation(t, w, ("JawOpen", "EyeBlinkLeft", "MouthSmileLeft"), channels=ch),
                                 tmp_path / "take.csv")


def _channel(doc, bufs, node_name, path):
    ni = next(i for i, n in enumerate(doc["nodes"]) if n.get("name") == node_name)
    for a in doc.get("animations", []):
        for c in a["channels"]:
            if c["target"] == {"node": ni, "path": path}:
                s = a["samplers"][c["sampler"]]
                return (np.asarray(read_accessor(doc, bufs, s["input"]), float),
                        np.asarray(read_accessor(doc, bufs, s["output"]), float), a.get("name"))
    return None


# --------------------------------------------------------------------------- the test avatar
def test_avatar_is_what_a_web_avatar_holds(avatar, gltf_validator):
    report = gltf_validator(avatar)
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0
    doc, _ = read_container(avatar)
    assert [m["name"] for m in doc["meshes"]] == list(AVATAR_MESHES)
    assert [doc["nodes"][j]["name"] for j in doc["skins"][0]["joints"]] == list(AVATAR_JOINTS)
    assert {i["mimeType"] for i in doc["images"]} == {"image/png", "image/jpeg"}
    head = doc["meshes"][0]["primitives"][0]
    assert {"NORMAL", "TANGENT", "JOINTS_0", "WEIGHTS_0", "TEXCOORD_0"} <= set(head["attributes"])
    assert set(head["targets"][0]) == {"POSITION", "NORMAL", "TANGENT"}
    assert not doc["meshes"][4]["primitives"][0].get("targets")  # Body: a mesh without targets
    rig = read_gltf(avatar)
    assert rig.names == AVATAR_TARGETS and [p.name for p in rig.parts] == ["Head"]


def test_authored_normal_deltas_keep_hard_edges():
    """A box split at its creases, stretched along x: its faces keep their normals (authored
    deltas 0); welding the copies (what a smooth recompute does) would bend the corners."""
    from blendrig.testing.avatar import _box

    pos, nrm, _, _, faces = _box([0, 0, 0], [1, 1, 1])
    d = np.zeros((1,) + pos.shape)
    d[0, :, 0] = pos[:, 0]  # x scaled by 2
    np.testing.assert_allclose(authored_normal_deltas(pos, nrm, d, faces), 0.0, atol=1e-12)
    _, welded = target_normals(pos, d, faces)
    assert np.abs(welded).max() > 0.1


# --------------------------------------------------------------------------- eval keeps the file
def test_eval_keeps_everything_and_animates_eyes(cli, avatar, eye_take, tmp_path, gltf_validator):
    out = tmp_path / "take.glb"
    code, stdout, err = cli("eval", avatar, eye_take, "-o", out, "--json")
    assert code == 0, err
    r = json.loads(stdout.strip().splitlines()[-1])
    assert r["source_kept"] and r["motion"]["bound"] == {"LeftEye": "LeftEye", "RightEye": "RightEye", "Head": "Head"}
    assert r["motion"]["followers"] == ["Teeth"] and "LeftEye motion drives node 'LeftEye'" in err
    # everything but the one animation the take went into is byte-for-byte the source's
    diff = structural_diff(avatar, out)
    assert diff == {"animations[1]": "changed"}, diff
    d0, _ = read_container(avatar)
    d1, b1 = read_container(out)
    assert d1["animations"][0] == d0["animations"][0]  # Idle untouched
    assert len(d1["meshes"][0]["primitives"][0]["targets"]) == len(AVATAR_TARGETS)
    # the validator: nothing new
    before = gltf_validator(avatar)["issues"]
    after = gltf_validator(out)["issues"]
    assert (after["numErrors"], after["numWarnings"]) == (before["numErrors"], before["numWarnings"]) == (0, 0)
    # weights of the face and, by name, of the teeth
    back = blendrig.load_weights(out)
    np.testing.assert_allclose(back.select(["jawOpen"]).weights[:, 0], 0.5 + 0.5 * np.sin(3 * np.arange(31) / 30), atol=1e-6)
    teeth = _channel(d1, b1, "Avatar_Teeth", "weights")
    np.testing.assert_allclose(teeth[1], back.select(["jawOpen"]).weights[:, 0], atol=1e-6)
    # eye rotations: a positive yaw looks to the subject's right (-x), a positive pitch down (-y)
    t, q, name = _channel(d1, b1, "LeftEye", "rotation")
    assert name == "Talk" and q.shape == (31, 4)
    yaw = np.linspace(-0.5, 0.5, 31)
    gaze = np.stack([quaternion_matrix(x) @ [0, 0, 1] for x in q])  # the Head joint has no rotation
    np.testing.assert_allclose(np.arcsin(-gaze[t <= 0.5, 0]), yaw[t <= 0.5], atol=1e-6)
    assert np.all(gaze[t > 0.5, 1] < -0.2)
    head = _channel(d1, b1, "Head", "rotation")[1]
    np.testing.assert_allclose(2 * np.arctan2(-head[:, 1], head[:, 3]), np.linspace(0, 0.2, 31), atol=1e-6)
    assert _channel(d1, b1, "Head", "translation") is None  # Live Link has no head translation


def test_eval_rebuild_is_the_old_writer(cli, avatar, eye_take, tmp_path):
    code, stdout, err = cli("eval", avatar, eye_take, "-o", tmp_path / "r.glb", "--rebuild", "--json")
    assert code == 0, err
    doc, _ = read_container(tmp_path / "r.glb")
    assert [m["name"] for m in doc["meshes"]] == ["Head"] and "skins" not in doc
    assert "motion not written: a rebuilt file" in err


def test_bind_overrides_and_unbound_parts_are_reported(cli, avatar, eye_take, tmp_path, make_rig):
    out = tmp_path / "b.glb"
    code, _, err = cli("eval", avatar, eye_take, "-o", out, "--bind", "LeftEyeYaw=Avatar_Hair", "--bind", "Head=")
    assert code == 0, err
    d, b = read_container(out)
    assert _channel(d, b, "Avatar_Hair", "rotation") is not None and _channel(d, b, "Head", "rotation") is None
    assert "LeftEye motion drives node 'Avatar_Hair' (--bind)" in err and "Head motion not written: left unbound" in err
    code, _, err = cli("eval", avatar, eye_take, "-o", out, "--bind", "LeftEye=Nose")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no node named 'Nose'" in err
    # a file with no eye nodes: said, not silently dropped
    plain = blendrig.save(make_rig(K=3).renamed({"t0": "jawOpen", "t1": "eyeBlink_L", "t2": "mouthSmile_L"}), tmp_path / "p.glb")
    code, _, err = cli("eval", plain, eye_take, "-o", tmp_path / "p2.glb")
    assert code == 0, err
    assert "LeftEye motion not written: no node named like an eye (left)" in err


@pytest.mark.slow
def test_eval_on_facecap_binds_its_eye_groups_and_keeps_the_file(cli, facecap_glb, livelink_csv, tmp_path, gltf_validator):
    out = tmp_path / "fc.glb"
    code, stdout, err = cli("eval", facecap_glb, livelink_csv, "-o", out, "--fps", "10", "--json")
    assert code == 0, err
    r = json.loads(stdout.strip().splitlines()[-1])
    # facecap names its eyes from the viewer's side: grp_eyeLeft lies at the subject's right (-x)
    assert r["motion"]["bound"] == {"LeftEye": "grp_eyeRight", "RightEye": "grp_eyeLeft", "Head": "grp_transform"}
    diff = structural_diff(facecap_glb, out)
    assert diff == {"animations[0]": "changed"}, diff
    assert gltf_validator(out)["issues"]["numWarnings"] == gltf_validator(facecap_glb)["issues"]["numWarnings"]


# --------------------------------------------------------------------------- convert and personalize's writer
def test_convert_glb_to_gltf_keeps_everything_but_the_names(cli, avatar, tmp_path, gltf_validator):
    out = tmp_path / "a.gltf"
    code, _, err = cli("convert", avatar, out, "--names", "arkit")
    assert code == 0, err
    diff = structural_diff(avatar, out)
    assert diff == {"meshes[0]": "changed"}, diff
    d0, _ = read_container(avatar)
    d1, _ = read_container(out)
    m0, m1 = d0["meshes"][0], d1["meshes"][0]
    assert m1["primitives"] == m0["primitives"]  # every accessor of the head, targets included
    assert m1["extras"]["targetNames"] == ["jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft", "mouthSmileRight"]
    assert read_gltf(out).names == tuple(m1["extras"]["targetNames"])
    assert gltf_validator(out)["issues"]["numWarnings"] == 0
    # a plain copy changes nothing at all
    code, _, err = cli("convert", avatar, tmp_path / "same.glb")
    assert code == 0, err
    assert structural_diff(avatar, tmp_path / "same.glb") == {}


def test_write_rig_onto_writes_only_what_changed(avatar, tmp_path, gltf_validator):
    rig = read_gltf(avatar)
    d = np.array(rig.deltas)
    k = rig.index("jawOpen")
    d[k] *= 1.5
    new = np.zeros((rig.V, 3))
    new[:, 2] = 0.002 * (rig.neutral[:, 1] > 1.7)
    edited = rig.replace(deltas=d).with_target("browInnerUp", new)
    out = write_rig_onto(avatar, edited, tmp_path / "p.glb")
    diff = structural_diff(avatar, out)
    assert diff == {"meshes[0]": "changed", "animations[1]": "changed"}, diff  # Talk: remapped to 6 targets
    d0, _ = read_container(avatar)
    d1, b1 = read_container(out)
    p0, p1 = d0["meshes"][0]["primitives"][0], d1["meshes"][0]["primitives"][0]
    assert p1["attributes"] == p0["attributes"]  # authored NORMAL and TANGENT kept
    assert [p1["targets"][i] == p0["targets"][i] for i in range(5)] == [i != k for i in range(5)]
    assert p1["targets"][k]["TANGENT"] == p0["targets"][k]["TANGENT"]  # no recomputed tangent deltas
    back = read_gltf(out)
    np.testing.assert_allclose(back.deltas, edited.deltas, atol=1e-6)
    # the nose box did not move: its normal deltas stay zero (its creases are kept)
    nd = np.asarray(read_accessor(d1, b1, p1["targets"][k]["NORMAL"]))
    np.testing.assert_allclose(nd[-24:], 0.0, atol=1e-7)
    assert gltf_validator(out)["issues"]["numWarnings"] == 0
    with pytest.raises(BlendrigError, match="rig must be a Rig"):
        write_rig_onto(avatar, "face.npz", tmp_path / "x.glb")


def test_a_gltf_with_external_files_is_embedded_when_moved(avatar, tmp_path):
    """A .gltf naming its image by uri keeps it when edited into another folder."""
    src_dir = tmp_path / "src"
    src_dir.mkdir()
    doc, bufs = read_container(avatar)
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    (src_dir / "iris.png").write_bytes(bytes(bufs[0][view["byteOffset"]: view["byteOffset"] + view["byteLength"]]))
    del doc["images"][0]["bufferView"]
    doc["images"][0]["uri"] = "iris.png"
    from blendrig.io.gltf.container import write_gltf_json

    write_gltf_json(src_dir / "a.gltf", doc, bytes(bufs[0]))
    rig = read_gltf(src_dir / "a.gltf")
    edit = edit_gltf(src_dir / "a.gltf", tmp_path / "moved.glb", animation=Animation([0.0, 1.0], np.zeros((2, rig.K)), rig.names))
    assert edit.embedded == ["iris.png"]
    d1, b1 = read_container(tmp_path / "moved.glb")
    v = d1["bufferViews"][d1["images"][0]["bufferView"]]
    assert bytes(b1[0][v["byteOffset"]: v["byteOffset"] + v["byteLength"]]) == (src_dir / "iris.png").read_bytes()


# --------------------------------------------------------------------------- units
def test_gltf_is_written_in_metres_and_read_back_in_the_rigs_units(cli, make_rig, tmp_path):
    rig = make_rig(K=2, units="cm")
    npz = blendrig.save(rig, tmp_path / "cm.npz")
    code, _, err = cli("convert", npz, tmp_path / "cm.glb")
    assert code == 0 and "glTF is in metres: positions scaled from cm to m" in err
    doc, bufs = read_container(tmp_path / "cm.glb")
    pos = read_accessor(doc, bufs, doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"])
    np.testing.assert_allclose(pos, rig.neutral / 100, rtol=1e-6)  # what Blender and three.js load
    back = blendrig.load(tmp_path / "cm.glb")
    assert back.units == "cm"
    np.testing.assert_allclose(back.neutral, rig.neutral, rtol=1e-6, atol=1e-6)
    # a cm rig written onto a glTF source is scaled there too
    avatar = build_avatar(tmp_path / "a.glb")
    a = read_gltf(avatar).in_units("cm")
    out = write_rig_onto(avatar, a, tmp_path / "acm.glb")
    assert structural_diff(avatar, out) == {"meshes[0]": "changed"}  # the extras record cm; the data is the source's
    assert read_gltf(out).units == "cm"
    # unknown units: said, written as metres
    code, _, err = cli("convert", blendrig.save(make_rig(K=1), tmp_path / "u.npz"), tmp_path / "u.glb")
    assert code == 0 and "units are unknown" in err


def test_float32_overflow_is_refused_before_writing(cli, make_rig, tmp_path):
    for value in (1e39, 1e308):
        rig = make_rig(K=1)
        n = np.array(rig.neutral)
        n[3, 1] = value
        path = tmp_path / "big.glb"
        with pytest.raises(BlendrigError, match=r"rig.neutral\[3, 1\] is 1e\+(39|308), beyond the largest float32 \(3.402823e\+38\)"):
            blendrig.save(rig.replace(neutral=n), path)
        assert not path.exists()
    obj = tmp_path / "big.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1e39 0\nf 1 2 3\n")
    code, _, err = cli("convert", obj, tmp_path / "big2.glb")
    assert code == 2 and "1e+39" in err and "float32" in err and not (tmp_path / "big2.glb").exists()
    rig = make_rig(K=1)
    with pytest.raises(BlendrigError, match="animation weights.* is 1e\\+308"):
        blendrig.io.gltf.write.write_gltf(rig, tmp_path / "w.glb", animation=Animation([0.0], [[1e308]], rig.names))


def test_a_skinned_meshs_node_transform_is_ignored_as_gltf_says(avatar, tmp_path):
    """glTF 2.0 §3.7.3: only the joints move a skinned mesh; its own node's transform is ignored
    (a Blender export puts the mesh under a moved armature). The rig, the posed scene and a rig
    written back onto the file all stay where the joints put the mesh."""
    from blendrig.io.gltf.container import write_glb
    from blendrig.io.gltf.scene import load_scene, pose_scene

    doc, bufs = read_container(avatar)
    moved = json.loads(json.dumps(doc))
    head = next(i for i, n in enumerate(moved["nodes"]) if n.get("mesh") == 0)
    assert moved["nodes"][head].get("skin") is not None  # the rig's face is skinned
    moved["nodes"][head]["translation"] = [0.0, 0.0, -1.4]
    moved["nodes"][head]["rotation"] = [0.0, 0.38268343, 0.0, 0.92387953]  # 45° about y
    path = tmp_path / "moved.glb"
    write_glb(path, moved, bytes(bufs[0]))
    rig0, rig1 = read_gltf(avatar), read_gltf(path)
    np.testing.assert_allclose(rig1.neutral, rig0.neutral, atol=1e-7)
    np.testing.assert_allclose(rig1.deltas, rig0.deltas, atol=1e-7)
    # the rig is where the scene's own skinning puts the mesh at rest
    posed = pose_scene(load_scene(path, images=False))
    face = rig1.part(rig1.parts[0].name).neutral
    assert any(p.shape == face.shape and np.allclose(p, face, atol=1e-6) for p, _ in posed)
    # a changed rig written back lands as it was read: nothing rotated or moved twice
    d = np.array(rig1.deltas)
    d[rig1.index("jawOpen")] *= 1.5
    back = read_gltf(write_rig_onto(path, rig1.replace(deltas=d), tmp_path / "back.glb"))
    np.testing.assert_allclose(back.deltas, d, atol=1e-6)
    np.testing.assert_allclose(back.neutral, rig1.neutral, atol=1e-7)
