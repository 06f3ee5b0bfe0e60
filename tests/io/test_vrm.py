"""VRM 1.0 / 0.x: write any avatar glb as .vrm keeping the whole file, presets built from its
ARKit-style targets (overridable by CSV), humanoid bones by name, look-at; read a .vrm back as a
rig whose expression targets pose as the binds say; bad binds, presets and weights refused."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import blendrig
from blendrig.errors import BlendrigError, FormatError
from blendrig.io.gltf.container import read_container, write_glb
from blendrig.testing.avatar import build_avatar
from blendrig.io.gltf.vrm import write_vrm
from blendrig.io.gltf.vrm_humanoid import bone_of
from blendrig.io.gltf.vrm_presets import DEFAULT_RECIPES, FROM_EMOTION, PRESETS, read_presets_csv


def _load(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return blendrig.load(path, **kw)


@pytest.fixture(scope="module")
def avatar(tmp_path_factory):
    return build_avatar(tmp_path_factory.mktemp("vrm") / "avatar.glb", eye_look=20.0)


def _doc(path):
    return read_container(path)


def test_emotion_presets_are_the_emotion_drivers_recipes():
    from blendrig.capture.emotion import RECIPES

    for preset, expression in FROM_EMOTION.items():
        assert DEFAULT_RECIPES[preset] == RECIPES[expression]
    assert set(DEFAULT_RECIPES) == set(PRESETS) - {"neutral"}


def test_write_v1_keeps_the_file_and_adds_the_extension(avatar, tmp_path):
    out = write_vrm(avatar, tmp_path / "a.vrm", name="Ava", authors=["A. Person"])
    (src, sb), (doc, db) = _doc(avatar), _doc(out.path)
    assert db[0] == sb[0]  # buffer 0 byte for byte
    for key in ("meshes", "materials", "textures", "images", "samplers", "skins", "animations", "accessors",
                "bufferViews", "cameras", "asset"):
        assert doc.get(key) == src.get(key), key
    # the nodes: the source's kept, empty required bones added after them
    assert doc["nodes"][:len(src["nodes"])] == [
        {**n, **({"children": doc["nodes"][i]["children"]} if "children" in doc["nodes"][i] else {})}
        for i, n in enumerate(src["nodes"])]
    assert all("mesh" not in n for n in doc["nodes"][len(src["nodes"]):])
    ext = doc["extensions"]["VRMC_vrm"]
    assert "VRMC_vrm" in doc["extensionsUsed"] and ext["specVersion"] == "1.0"
    assert ext["meta"]["name"] == "Ava" and ext["meta"]["authors"] == ["A. Person"]
    assert ext["meta"]["licenseUrl"].startswith("https://vrm.dev/licenses/")
    names = [n.get("name") for n in doc["nodes"]]
    bones = {b: names[v["node"]] for b, v in ext["humanoid"]["humanBones"].items()}
    assert {b: bones[b] for b in ("hips", "spine", "neck", "head", "leftEye", "rightEye")} == {
        "hips": "Hips", "spine": "Spine", "neck": "Neck", "head": "Head", "leftEye": "LeftEye", "rightEye": "RightEye"}
    assert out.added_bones == ["leftUpperLeg", "leftLowerLeg", "leftFoot", "rightUpperLeg", "rightLowerLeg",
                               "rightFoot", "leftUpperArm", "leftLowerArm", "leftHand", "rightUpperArm",
                               "rightLowerArm", "rightHand"]
    assert "leftUpperArm" in out.missing_line()
    # this avatar's eye-look shapes turn its eye meshes: the look-at drives them, not the bones
    assert ext["lookAt"]["type"] == "expression" and out.look_at == "expression"
    assert ext["lookAt"]["rangeMapHorizontalOuter"] == {"inputMaxValue": 30.0, "outputScale": 1.0}
    plain = write_vrm(build_avatar(tmp_path / "plain.glb"), tmp_path / "p.vrm")
    assert plain.look_at == "bone"
    # the eyes' midpoint, in the head bone's space (the avatar's joints are not rotated)
    assert ext["lookAt"]["offsetFromHeadBone"] == pytest.approx([0.0, 0.10, 0.072], abs=1e-6)
    # blink: both eyeBlink targets at 1, on the Head mesh's node
    head_node = names.index("Head") if "Head" in names else None
    tn = src["meshes"][0]["extras"]["targetNames"]
    blink = ext["expressions"]["preset"]["blink"]["morphTargetBinds"]
    assert sorted((b["index"], b["weight"]) for b in blink) == [(tn.index("eyeBlink_L"), 1.0), (tn.index("eyeBlink_R"), 1.0)]
    assert all(doc["nodes"][b["node"]].get("mesh") == 0 for b in blink) and head_node is not None
    # aa moves the teeth too (their own jawOpen)
    aa = ext["expressions"]["preset"]["aa"]["morphTargetBinds"]
    assert len({doc["nodes"][b["node"]]["mesh"] for b in aa}) == 2
    # what the avatar cannot make is named
    assert set(out.skipped) == {"angry", "sad"}
    assert set(out.presets) == set(PRESETS) - {"neutral", "angry", "sad"}  # lookUp... from the eye shapes


def test_read_back_expressions_are_the_binds(avatar, tmp_path):
    out = write_vrm(avatar, tmp_path / "a.vrm")
    base, rig = _load(avatar), _load(out.path)
    np.testing.assert_array_equal(rig.neutral, base.neutral)
    assert rig.names[:base.K] == base.names and set(rig.names[base.K:]) == set(out.presets)
    for preset, rec in DEFAULT_RECIPES.items():
        if preset not in out.presets:
            continue
        want = np.zeros((rig.V, 3))
        for t in base.names:
            from blendrig.io.gltf.vrm import _channel_of

            w = sum(v for c, v in rec.items() if c in _channel_of(t))
            want += min(w, 1.0) * base.deltas[base.index(t)]
        np.testing.assert_allclose(rig.deltas[rig.index(preset)], want, atol=1e-7)
        assert rig.target_flags(preset) == ("vrm_expression",)
    info = rig.metadata["vrm"]
    assert info["version"] == "1.0" and info["look_at"] == "expression" and info["humanoid"]["head"] == "Head"
    assert {b["target"] for b in info["expressions"]["happy"]} == {"mouthSmile_L", "mouthSmile_R"}


def test_v0_scales_weights_faces_minus_z_and_reads_the_same(avatar, tmp_path):
    one = write_vrm(avatar, tmp_path / "a1.vrm", presets={"happy": {"mouthSmileLeft": 0.25, "mouthSmileRight": 0.5}})
    zero = write_vrm(avatar, tmp_path / "a0.vrm", version=0,
                     presets={"happy": {"mouthSmileLeft": 0.25, "mouthSmileRight": 0.5}})
    doc, _ = _doc(zero.path)
    ext = doc["extensions"]["VRM"]
    assert "VRM" in doc["extensionsUsed"] and "VRMC_vrm" not in doc.get("extensions", {})
    groups = {g["presetName"]: g for g in ext["blendShapeMaster"]["blendShapeGroups"]}
    assert sorted(b["weight"] for b in groups["joy"]["binds"]) == [25.0, 50.0]  # 0..100 in 0.x
    assert groups["unknown"]["name"] == "surprised"  # 0.x has no surprised preset
    assert {"a", "i", "u", "e", "o", "blink", "blink_l", "blink_r", "fun"} <= set(groups)
    assert ext["firstPerson"]["lookAtTypeName"] == "BlendShape"
    assert {"chest"} <= set(zero.added_bones)  # 0.x also requires chest and neck
    turn = next(n for n in doc["nodes"] if n.get("name") == "vrm0_facing")
    assert turn["rotation"] == [0.0, 1.0, 0.0, 0.0]
    r1, r0 = _load(one.path), _load(zero.path)
    assert r0.names == r1.names and r0.metadata["vrm"]["version"] == "0.x"
    np.testing.assert_allclose(r0.neutral, r1.neutral, atol=1e-6)
    np.testing.assert_allclose(r0.deltas, r1.deltas, atol=1e-6)
    base = _load(avatar)
    np.testing.assert_allclose(r0.deltas[r0.index("happy")], 0.25 * base.deltas[base.index("mouthSmile_L")]
                               + 0.5 * base.deltas[base.index("mouthSmile_R")], atol=1e-6)


def test_presets_csv_overrides_and_leaves_out(avatar, tmp_path):
    csv = tmp_path / "p.csv"
    csv.write_text("# my avatar's smile\npreset,target,weight\nhappy,mouthSmile_L,0.7\nhappy,jawOpen,0.1\nblink,,0\n")
    assert read_presets_csv(csv) == {"happy": {"mouthSmile_L": 0.7, "jawOpen": 0.1}, "blink": {}}
    out = write_vrm(avatar, tmp_path / "a.vrm", presets=csv)
    assert "blink" not in out.presets and "blinkLeft" in out.presets
    rig, base = _load(out.path), _load(avatar)
    np.testing.assert_allclose(rig.deltas[rig.index("happy")], 0.7 * base.deltas[base.index("mouthSmile_L")]
                               + 0.1 * base.deltas[base.index("jawOpen")], atol=1e-7)
    for text, match in (("preset,target,weight\nsmirk,jawOpen,1\n", "no VRM expression preset"),
                        ("preset,target,weight\nhappy,jawOpen,1.5\n", "0..1"),
                        ("preset,target,weight\nhappy,jawOpen\n", "3 fields"),
                        ("name,value\n", "header"),
                        ("preset,target,weight\nhappy,jawOpen,x\n", "not a number")):
        csv.write_text(text)
        with pytest.raises(FormatError, match=match):
            write_vrm(avatar, tmp_path / "b.vrm", presets=csv)
    with pytest.raises(BlendrigError, match="no VRM expression preset"):
        write_vrm(avatar, tmp_path / "b.vrm", presets={"grin": {"jawOpen": 1}})
    assert not (tmp_path / "b.vrm").exists()


def test_write_refuses_bad_arguments(avatar, tmp_path):
    with pytest.raises(BlendrigError, match="version must be 1"):
        write_vrm(avatar, tmp_path / "a.vrm", version=2)
    with pytest.raises(BlendrigError, match=r"writes a \.vrm"):
        write_vrm(avatar, tmp_path / "a.glb")
    with pytest.raises(BlendrigError, match="required humanoid bone"):
        write_vrm(avatar, tmp_path / "a.vrm", fill_bones=False)
    out = write_vrm(avatar, tmp_path / "a.vrm")
    with pytest.raises(BlendrigError, match="output is the input"):
        write_vrm(out.path, out.path)
    with pytest.raises(BlendrigError, match="license for VRM 0.x must be one of"):
        write_vrm(avatar, tmp_path / "b.vrm", version=0, license="my own")


def _mutate(path, dst, fn):
    doc, bufs = read_container(path)
    fn(doc)
    write_glb(dst, doc, bufs[0])
    return dst


@pytest.mark.parametrize("edit, match", [
    (lambda e: e["expressions"]["preset"]["blink"]["morphTargetBinds"][0].update(index=99), r"has \d+ morph targets"),
    (lambda e: e["expressions"]["preset"]["blink"]["morphTargetBinds"][0].update(node=999), "nodes"),
    (lambda e: e["expressions"]["preset"]["blink"]["morphTargetBinds"][0].update(weight=50), r"0\.\.1"),
    (lambda e: e["expressions"]["preset"].update(grin=e["expressions"]["preset"]["blink"]), "no VRM 1.0 expression preset"),
])
def test_read_refuses_bad_v1(avatar, tmp_path, edit, match):
    out = write_vrm(avatar, tmp_path / "a.vrm")
    bad = _mutate(out.path, tmp_path / "bad.vrm", lambda d: edit(d["extensions"]["VRMC_vrm"]))
    with pytest.raises(FormatError, match=match):
        _load(bad)


@pytest.mark.parametrize("edit, match", [
    (lambda g: g[0]["binds"][0].update(weight=150.0), r"0\.\.100"),
    (lambda g: g[0]["binds"][0].update(weight=-1), r"0\.\.100"),
    (lambda g: g[0]["binds"][0].update(mesh=42), "meshes"),
    (lambda g: g[0].update(presetName="smirk"), "no VRM 0.x preset"),
])
def test_read_refuses_bad_v0(avatar, tmp_path, edit, match):
    out = write_vrm(avatar, tmp_path / "a.vrm", version=0)
    bad = _mutate(out.path, tmp_path / "bad.vrm", lambda d: edit(d["extensions"]["VRM"]["blendShapeMaster"]["blendShapeGroups"]))
    with pytest.raises(FormatError, match=match):
        _load(bad)


def test_v0_weights_in_0_100_read_as_0_1(avatar, tmp_path):
    out = write_vrm(avatar, tmp_path / "a.vrm", version=0, presets={"blinkLeft": {"eyeBlinkLeft": 1.0}})

    def half(doc):
        for g in doc["extensions"]["VRM"]["blendShapeMaster"]["blendShapeGroups"]:
            if g["presetName"] == "blink_l":
                g["binds"][0]["weight"] = 50
    rig, base = _load(_mutate(out.path, tmp_path / "half.vrm", half)), _load(avatar)
    np.testing.assert_allclose(rig.deltas[rig.index("blinkLeft")], 0.5 * base.deltas[base.index("eyeBlink_L")], atol=1e-6)


def test_not_a_vrm(avatar, tmp_path):
    plain = tmp_path / "plain.vrm"
    plain.write_bytes(avatar.read_bytes())
    with pytest.raises(FormatError, match="not a VRM file"):
        _load(plain)


@pytest.mark.parametrize("name, bone", [
    ("mixamorig:Hips", "hips"), ("mixamorig:Spine1", "chest"), ("mixamorig:Spine2", "upperChest"),
    ("mixamorig:LeftArm", "leftUpperArm"), ("mixamorig:RightForeArm", "rightLowerArm"),
    ("mixamorig:LeftUpLeg", "leftUpperLeg"), ("mixamorig:RightLeg", "rightLowerLeg"),
    ("LeftHandIndex2", "leftIndexIntermediate"), ("RightHandThumb1", "rightThumbMetacarpal"),
    ("LeftToeBase", "leftToes"), ("Head", "head"), ("Neck", "neck"),
    ("J_Bip_C_Hips", "hips"), ("J_Bip_C_UpperChest", "upperChest"), ("J_Bip_L_UpperArm", "leftUpperArm"),
    ("J_Bip_R_LowerLeg", "rightLowerLeg"), ("J_Adj_L_FaceEye", "leftEye"), ("J_Bip_L_Little3", "leftLittleDistal"),
    ("upper_arm.L", "leftUpperArm"), ("leftUpperArm", "leftUpperArm"), ("HeadTop_End", None), ("Wolf3D_Head", None),
])
def test_bone_names(name, bone):
    assert bone_of(name) == bone


def test_vrm_thumb_names_v0():
    assert bone_of("mixamorig:LeftHandThumb1", 0) == "leftThumbProximal"
    assert bone_of("mixamorig:LeftHandThumb2", 0) == "leftThumbIntermediate"


def test_facecap_gets_every_preset_and_its_eyes(facecap_glb, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = write_vrm(facecap_glb, tmp_path / "facecap.vrm")
    assert set(out.presets) == set(PRESETS) - {"neutral"} and not out.skipped
    # facecap names its eyes from the viewer's side: grp_eyeRight is the subject's left
    assert (out.humanoid["head"], out.humanoid["leftEye"], out.humanoid["rightEye"]) == (
        "grp_transform", "grp_eyeRight", "grp_eyeLeft")
    doc, _ = _doc(out.path)
    tn = next(m["extras"]["targetNames"] for m in doc["meshes"] if (m.get("extras") or {}).get("targetNames"))
    happy = doc["extensions"]["VRMC_vrm"]["expressions"]["preset"]["happy"]["morphTargetBinds"]
    assert {tn[b["index"]]: b["weight"] for b in happy} == {
        "mouthSmile_L": 1.0, "mouthSmile_R": 1.0, "cheekSquint_L": 0.6, "cheekSquint_R": 0.6,
        "eyeSquint_L": 0.3, "eyeSquint_R": 0.3}
    rig = _load(out.path)
    base = _load(facecap_glb)
    np.testing.assert_array_equal(rig.neutral, base.neutral)
    w = np.zeros(rig.K)
    w[rig.index("lookLeft")] = 1
    want = np.zeros(base.K)
    want[[base.index("eyeLookOut_L"), base.index("eyeLookIn_R")]] = 1
    np.testing.assert_allclose(blendrig.evaluate(rig, w), blendrig.evaluate(base, want), atol=1e-6)


def test_vrm_humanoid_binds_a_takes_head_and_eyes(avatar, tmp_path):
    from blendrig.animation import Animation
    from blendrig.io.gltf.edit import edit_gltf

    from blendrig.io.gltf.read import read_gltf

    out = write_vrm(build_avatar(tmp_path / "plain.glb"), tmp_path / "a.vrm")  # no eye-look shapes
    rig = read_gltf(out.path)  # the morph targets (a take of the expressions is a retarget away)
    t = np.arange(5) / 30
    take = Animation(t, np.zeros((5, rig.K)), rig.names,
                     channels={"HeadYaw": np.linspace(0, 0.3, 5), "LeftEyeYaw": np.linspace(0, 0.2, 5),
                               "RightEyeYaw": np.linspace(0, 0.2, 5)})
    edit = edit_gltf(out.path, tmp_path / "b.vrm", animation=take)
    assert {g: how for g, (_, how) in edit.motion.bound.items()} == {
        "Head": "the VRM humanoid's head bone", "LeftEye": "the VRM humanoid's leftEye bone",
        "RightEye": "the VRM humanoid's rightEye bone"}
    assert _load(tmp_path / "b.vrm").metadata["vrm"]["version"] == "1.0"


def test_save_any_rig_as_vrm(tmp_path):
    from blendrig.data import sample_rig

    rig = sample_rig()
    blendrig.save(rig, tmp_path / "s.vrm")
    back = _load(tmp_path / "s.vrm")
    assert back.names[:rig.K] == rig.names and {"aa", "blink", "happy", "sad", "lookLeft"} <= set(back.names)
    assert back.metadata["vrm"]["version"] == "1.0"


# --------------------------------------------------------------------------- the command
def test_convert_cli(cli, avatar, tmp_path):
    code, out, err = cli("convert", avatar, "-o", tmp_path / "a.vrm", "--vrm", "0", "--vrm-author", "Me", "--json")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["output"] == str(tmp_path / "a.vrm") and res["vrm"]["version"] == "0.x"
    assert res["vrm"]["presets"]["blink"] == 2 and set(res["vrm"]["skipped"]) == {"angry", "sad"}
    lines = [ln for ln in err.splitlines() if "humanoid" in ln]
    assert len(lines) == 1 and "leftUpperArm" in lines[0]
    doc, _ = _doc(tmp_path / "a.vrm")
    assert doc["extensions"]["VRM"]["meta"]["author"] == "Me"
    code, out, err = cli("info", tmp_path / "a.vrm", "--json")
    assert code == 0, err
    assert "happy" in json.loads(out.strip().splitlines()[-1])["targets"]


@pytest.mark.parametrize("argv, match", [
    (["{a}", "{t}/x.glb", "--vrm", "0"], "need an OUT ending in .vrm"),
    (["{a}", "{t}/x.vrm", "--strict-humanoid"], "required humanoid bone"),
    (["{a}", "{t}/x.vrm", "-o", "{t}/y.vrm"], "give OUT once"),
    (["{a}", "{t}/x.vrm", "--presets", "{t}/bad.csv"], "no VRM expression preset"),
    (["{t}/bad.vrm", "{t}/y.glb"], "morph targets"),
])
def test_convert_cli_errors(cli, avatar, tmp_path, argv, match):
    (tmp_path / "bad.csv").write_text("preset,target,weight\nsmirk,jawOpen,1\n")
    good = write_vrm(avatar, tmp_path / "good.vrm")
    _mutate(good.path, tmp_path / "bad.vrm",
            lambda d: d["extensions"]["VRMC_vrm"]["expressions"]["preset"]["aa"]["morphTargetBinds"][0].update(index=99))
    code, out, err = cli("convert", *[a.format(a=avatar, t=tmp_path) for a in argv])
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and match in err, err


@pytest.mark.parametrize("version, edit", [
    (1, lambda d: d["extensions"].update(VRMC_vrm="x")),
    (1, lambda d: d["extensions"]["VRMC_vrm"].update(expressions=[])),
    (1, lambda d: d["extensions"]["VRMC_vrm"]["expressions"].update(preset={"blink": "x"})),
    (1, lambda d: d["extensions"]["VRMC_vrm"]["expressions"]["preset"]["blink"].update(morphTargetBinds="x")),
    (1, lambda d: d["extensions"]["VRMC_vrm"]["expressions"]["preset"]["blink"].update(morphTargetBinds=[1])),
    (1, lambda d: d["extensions"]["VRMC_vrm"]["humanoid"].update(humanBones={"head": {"node": "Head"}})),
    (1, lambda d: d["extensions"]["VRMC_vrm"]["expressions"]["preset"]["blink"]["morphTargetBinds"][0].update(weight=float("nan"))),
    (0, lambda d: d["extensions"]["VRM"]["blendShapeMaster"].update(blendShapeGroups={})),
    (0, lambda d: d["extensions"]["VRM"]["blendShapeMaster"]["blendShapeGroups"][0].update(binds=[1])),
    (0, lambda d: d["extensions"]["VRM"]["blendShapeMaster"]["blendShapeGroups"][0]["binds"][0].update(weight="50")),
    (0, lambda d: d["extensions"]["VRM"]["humanoid"].update(humanBones=[{"bone": "head", "node": -1}])),
])
def test_malformed_vrm_is_a_format_error(avatar, tmp_path, version, edit):
    out = write_vrm(avatar, tmp_path / "a.vrm", version=version)
    with pytest.raises(FormatError):
        _load(_mutate(out.path, tmp_path / "bad.vrm", edit))


def test_convert_cli_v0_weight_out_of_range(cli, avatar, tmp_path):
    good = write_vrm(avatar, tmp_path / "good.vrm", version=0)
    bad = _mutate(good.path, tmp_path / "bad.vrm", lambda d: d["extensions"]["VRM"]["blendShapeMaster"][
        "blendShapeGroups"][0]["binds"][0].update(weight=120))
    code, out, err = cli("info", bad)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "0..100 (VRM 0.x's scale)" in err, err


@pytest.mark.parametrize("version", [1, 0])
def test_written_vrm_passes_the_khronos_validator(avatar, facecap_glb, tmp_path, gltf_validator, version):
    for src in (avatar, facecap_glb):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = write_vrm(src, tmp_path / f"{src.stem}.vrm", version=version)
        report = gltf_validator(out.path)
        before = gltf_validator(src)
        # nothing new to warn about but VRM 0.x's own extension name "VRM" (no vendor prefix)
        codes = lambda r: sorted(m["code"] for m in r["issues"]["messages"] if m["severity"] == 1)  # noqa: E731
        extra = list(codes(report))
        for c in codes(before):
            extra.remove(c)
        assert extra == ([] if version == 1 else ["INVALID_EXTENSION_NAME_FORMAT"]), extra


def test_vrm_to_vrm_carries_expressions_bones_and_meta(avatar, tmp_path):
    one = write_vrm(avatar, tmp_path / "a1.vrm", name="Ava", authors=["A", "B"],
                    presets={"happy": {"mouthSmileLeft": 0.3}})

    def custom(doc):
        ext = doc["extensions"]["VRMC_vrm"]
        ext["expressions"]["custom"] = {"smirk": {"morphTargetBinds": [
            dict(ext["expressions"]["preset"]["blinkLeft"]["morphTargetBinds"][0], weight=0.4)]}}
    src = _mutate(one.path, tmp_path / "c1.vrm", custom)
    zero = write_vrm(src, tmp_path / "c0.vrm", version=0)
    back = write_vrm(zero.path, tmp_path / "c1b.vrm", version=1)
    assert "smirk" in zero.presets and "smirk" in back.presets
    doc0, _ = _doc(zero.path)
    meta0 = doc0["extensions"]["VRM"]["meta"]
    assert (meta0["title"], meta0["author"]) == ("Ava", "A, B")
    doc1, _ = _doc(back.path)
    ext1 = doc1["extensions"]["VRMC_vrm"]
    assert (ext1["meta"]["name"], ext1["meta"]["authors"]) == ("Ava", ["A", "B"])
    assert "smirk" in ext1["expressions"]["custom"] and "happy" in ext1["expressions"]["preset"]
    r1, r0, rb = _load(src), _load(zero.path), _load(back.path)
    assert r0.names == r1.names == rb.names
    for r in (r0, rb):
        np.testing.assert_allclose(r.neutral, r1.neutral, atol=1e-6)
        np.testing.assert_allclose(r.deltas, r1.deltas, atol=1e-6)
    base = _load(avatar)
    np.testing.assert_allclose(rb.deltas[rb.index("happy")], 0.3 * base.deltas[base.index("mouthSmile_L")], atol=1e-6)
    np.testing.assert_allclose(rb.deltas[rb.index("smirk")], 0.4 * base.deltas[base.index("eyeBlink_L")], atol=1e-6)
    # the humanoid is the source's (its empty stand-ins too), not found again
    assert zero.added_bones == ["chest"]  # 0.x requires it; 1.0 keeps it
    assert back.humanoid == zero.humanoid and not back.added_bones
    # a preset asked for is rebuilt from its recipe
    again = write_vrm(src, tmp_path / "d.vrm", presets={"happy": {"mouthSmileRight": 1.0}})
    ra = _load(again.path)
    np.testing.assert_allclose(ra.deltas[ra.index("happy")], base.deltas[base.index("mouthSmile_R")], atol=1e-6)


_LIMBS = {"mixamo": ["mixamorig:{s}Arm", "mixamorig:{s}ForeArm", "mixamorig:{s}Hand", "mixamorig:{s}UpLeg",
                     "mixamorig:{s}Leg", "mixamorig:{s}Foot"],
          "vroid": ["J_Bip_{c}_UpperArm", "J_Bip_{c}_LowerArm", "J_Bip_{c}_Hand", "J_Bip_{c}_UpperLeg",
                    "J_Bip_{c}_LowerLeg", "J_Bip_{c}_Foot"]}
_TRUNK = {"mixamo": {"Hips": "mixamorig:Hips", "Spine": "mixamorig:Spine", "Neck": "mixamorig:Neck",
                     "Head": "mixamorig:Head", "LeftEye": "mixamorig:LeftEye", "RightEye": "mixamorig:RightEye"},
          "vroid": {"Hips": "J_Bip_C_Hips", "Spine": "J_Bip_C_Spine", "Neck": "J_Bip_C_Neck", "Head": "J_Bip_C_Head",
                    "LeftEye": "J_Adj_L_FaceEye", "RightEye": "J_Adj_R_FaceEye"}}


@pytest.mark.parametrize("style", ["mixamo", "vroid"])
def test_a_full_skeleton_maps_every_required_bone(avatar, tmp_path, style):
    """The avatar's skeleton renamed as Mixamo / VRoid name theirs, with arms and legs added as
    joints: every required bone is found (none added), each on the node planted for it."""
    from blendrig.io.gltf.vrm_humanoid import REQUIRED_V1

    planted = {}

    def rename(doc):
        nodes = doc["nodes"]
        by = {n.get("name"): i for i, n in enumerate(nodes)}
        for old, new in _TRUNK[style].items():
            nodes[by[old]]["name"] = new
        joints = doc["skins"][0]["joints"]
        for side, c in (("Left", "L"), ("Right", "R")):
            for parent, chain in ((by["Spine"], _LIMBS[style][:3]), (by["Hips"], _LIMBS[style][3:])):
                for name in chain:
                    i = len(nodes)
                    nodes.append({"name": name.format(s=side, c=c), "translation": [0.1, 0.0, 0.0]})
                    nodes[parent].setdefault("children", []).append(i)
                    joints.append(i)
                    planted[name.format(s=side, c=c)] = i
                    parent = i
        doc["skins"][0].pop("inverseBindMatrices")  # identities: the new joints need their own
    glb = _mutate(avatar, tmp_path / f"{style}.glb", rename)
    out = write_vrm(glb, tmp_path / f"{style}.vrm")
    assert out.added_bones == []
    assert set(REQUIRED_V1) <= set(out.humanoid)
    assert out.humanoid["leftUpperArm"] == _LIMBS[style][0].format(s="Left", c="L")
    assert out.humanoid["rightLowerLeg"] == _LIMBS[style][4].format(s="Right", c="R")
    assert out.humanoid["head"] == _TRUNK[style]["Head"] and out.humanoid["leftEye"] == _TRUNK[style]["LeftEye"]


def _humanoid(doc):
    ext = doc["extensions"]
    if "VRMC_vrm" in ext:
        return {b: v["node"] for b, v in ext["VRMC_vrm"]["humanoid"]["humanBones"].items()}
    return {x["bone"]: x["node"] for x in ext["VRM"]["humanoid"]["humanBones"]}


@pytest.mark.parametrize("version", [1, 0])
def test_a_face_only_head_sits_below_its_new_spine(facecap_glb, tmp_path, version):
    """facecap has a head and eyes but no body: the new hips/spine/... are empty nodes, and the
    head's scene root moves below the new spine (through a node undoing the spine's
    translation), so every bone is below its humanoid parent as VRM asks (UniVRM and Unity's
    humanoid need that), while every node of the avatar keeps its world transform exactly."""
    from blendrig.io.gltf.nodes import node_parents, world_matrices
    from blendrig.io.gltf.vrm_humanoid import bone_parent

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = write_vrm(facecap_glb, tmp_path / "f.vrm", version=version)
    assert {"hips", "spine"} <= set(out.added_bones) and "head" not in out.added_bones
    doc, _ = _doc(out.path)
    bones = _humanoid(doc)
    parents = node_parents(doc["nodes"])

    def ancestors(i):
        while i in parents:
            i = parents[i]
            yield i

    for bone, node in bones.items():
        parent = bone_parent(bone, bones)
        if parent is not None:
            assert bones[parent] in set(ancestors(node)), (bone, parent)
    roots = doc["scenes"][doc.get("scene", 0)]["nodes"]
    assert len(roots) == 1 and roots[0] in {bones["hips"], *ancestors(bones["hips"])}
    src, _ = _doc(facecap_glb)
    before, _ = world_matrices(src["nodes"], src, None)
    after, _ = world_matrices(doc["nodes"], doc, None)
    turn = np.diag([-1.0, 1.0, -1.0, 1.0]) if version == 0 else np.eye(4)  # a 0.x avatar faces -z
    for i in range(len(src["nodes"])):
        np.testing.assert_allclose(after[i], turn @ before[i], atol=1e-12)
    assert doc["nodes"][:len(src["nodes"])][0].get("translation") == src["nodes"][0].get("translation")
    if version == 1:
        np.testing.assert_array_equal(_load(out.path).neutral, _load(facecap_glb).neutral)
