"""Hybrid rigs in glTF (paper 001 §3.4): the avatar's own jaw bone driven by jawOpen.

The skin is glTF's (JOINTS_0 / WEIGHTS_0, inverse bind matrices), the driver sits in the joint
node's extras. Read, the rig turns the jaw as a hand-written LBS of the file's own skin
attributes does; written (write_gltf and the in-place editor) the skin and the mapping come back;
a take gets the jaw's rotation channel; `blendrig jaw` adds the driver, one-line errors on misuse.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.io.gltf.container import read_accessor, read_container
from blendrig.testing.avatar import AVATAR_JOINTS, JAW_JOINT, JAW_PIVOT, build_avatar, jaw_share
from blendrig.io.gltf.jaw import set_joint_driver
from blendrig.skinning import Joint, Skin


@pytest.fixture(scope="module")
def jaw_glb(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("jaw")
    src = build_avatar(tmp / "avatar.glb", jaw_bone=True)
    out = tmp / "hybrid.glb"
    set_joint_driver(src, out, bone="Jaw", target="jawOpen", axis="x", knots=(0.0, 0.5, 1.0), angles=(0.0, 6.0, 20.0))
    return src, out


def _rot_x(deg):
    t = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])


def test_the_default_avatar_has_no_jaw_and_the_option_adds_one(tmp_path):
    doc, _ = read_container(build_avatar(tmp_path / "plain.glb"))
    assert [doc["nodes"][j]["name"] for j in doc["skins"][0]["joints"]] == list(AVATAR_JOINTS)
    assert blendrig.load(tmp_path / "plain.glb").skin is None
    doc, _ = read_container(build_avatar(tmp_path / "jaw.glb", jaw_bone=True))
    names = [doc["nodes"][j]["name"] for j in doc["skins"][0]["joints"]]
    assert names == [*AVATAR_JOINTS, JAW_JOINT]
    # a bone without a driver is plain glTF: blendrig reads no skin from it
    assert blendrig.load(tmp_path / "jaw.glb").skin is None


def test_read_jaw_is_the_files_own_skin_and_driver(jaw_glb):
    _, hybrid = jaw_glb
    rig = blendrig.load(hybrid)
    (jaw,) = rig.skin.joints
    assert (jaw.name, jaw.target, jaw.knots, jaw.degrees) == ("Jaw", "jawOpen", (0.0, 0.5, 1.0), (0.0, 6.0, 20.0))
    np.testing.assert_allclose(jaw.pivot, JAW_PIVOT, atol=1e-6)
    np.testing.assert_allclose(jaw.axis, [1, 0, 0], atol=1e-7)
    # the skin weight on the jaw is the Head weight's share that the builder gave it
    head_w = np.clip((rig.neutral[:, 1] - 1.6) / 0.04, 0, 1)
    np.testing.assert_allclose(rig.skin.weights[:, 0], head_w * jaw_share(rig.neutral), atol=1e-6)
    assert 20 < np.count_nonzero(rig.skin.weights[:, 0]) < rig.V / 2
    # posed: the blendshapes, then the chin turned 13° (halfway between 6° at 0.5 and 20° at 1)
    w = np.zeros(rig.K)
    w[rig.index("jawOpen")], w[rig.index("mouthSmile_L")] = 0.75, 0.4
    q = blendrig.evaluate(rig.replace(skin=None), w)
    s = rig.skin.weights[:, :1]
    c = np.asarray(JAW_PIVOT)
    want = (1 - s) * q + s * ((q - c) @ _rot_x(13.0).T + c)
    np.testing.assert_allclose(blendrig.evaluate(rig, w), want, atol=1e-6)
    # the teeth: the lower half rides on the jaw, rigidly (weight 1)
    teeth = blendrig.load(hybrid, mesh="Teeth")
    assert set(np.unique(teeth.skin.weights)) == {0.0, 1.0}


def test_solve_recovers_planted_weights_through_the_avatars_jaw(jaw_glb):
    rig = blendrig.load(jaw_glb[1])
    W = np.random.default_rng(0).uniform(0.05, 0.95, size=(6, rig.K))
    frames = blendrig.evaluate(rig, W)
    res = blendrig.solve_weights(rig, frames)
    np.testing.assert_allclose(res.weights, W, atol=1e-6)
    assert np.abs(blendrig.solve_weights(rig.replace(skin=None), frames).weights - W).max() > 0.01


def test_write_gltf_round_trip_keeps_the_skin_and_the_mapping(tmp_path, jaw_glb):
    rig = blendrig.load(jaw_glb[1])
    out = blendrig.save(rig, tmp_path / "again.glb")
    back = blendrig.load(out)
    assert [j.as_dict() | {"pivot": None} for j in back.skin.joints] == [j.as_dict() | {"pivot": None} for j in rig.skin.joints]
    np.testing.assert_allclose(back.skin.joints[0].pivot, rig.skin.joints[0].pivot, atol=1e-6)
    np.testing.assert_allclose(back.skin.weights, rig.skin.weights, atol=1e-7)
    w = np.full(rig.K, 0.6)
    np.testing.assert_allclose(blendrig.evaluate(back, w), blendrig.evaluate(rig, w), atol=1e-6)
    # the file's skin: a root joint holding what the driven joints leave, weights summing to 1
    doc, bufs = read_container(out)
    (skin,) = doc["skins"]
    assert [doc["nodes"][j]["name"] for j in skin["joints"]] == ["blendrig_root", "Jaw"]
    prim = doc["meshes"][0]["primitives"][0]
    total = read_accessor(doc, bufs, prim["attributes"]["WEIGHTS_0"]).sum(axis=1)
    np.testing.assert_allclose(total, 1.0, atol=1e-6)
    assert doc["nodes"][skin["joints"][1]]["extras"]["blendrig"]["driver"]["target"] == "jawOpen"
    # npz keeps it too
    npz = blendrig.load(blendrig.save(back, tmp_path / "hybrid.npz"))
    np.testing.assert_allclose(blendrig.evaluate(npz, w), blendrig.evaluate(back, w), atol=1e-12)


def _two_joint_rig():
    from blendrig.rig import Part

    rng = np.random.default_rng(1)
    V = 40
    neutral = rng.normal(size=(V, 3))
    faces = np.array([(i, i + 1, i + 2) for i in range(0, V - 2, 2)])
    parts = (Part("a", 0, 20, 0, 10), Part("b", 20, 40, 10, len(faces)))
    s = np.zeros((V, 2))
    s[:25, 0] = rng.uniform(0, 0.6, 25)
    s[15:, 1] = rng.uniform(0, 0.4, 25)
    skin = Skin((Joint("Jaw", "jawOpen", (0, 10, -2), (1, 0, 0), (0, 1), (0, 25)),
                 Joint("Chin", "jawLeft", (0, 5, 3), (0, 1, 0), (0, 1), (0, -12), parent="Jaw")), s)
    return blendrig.Rig(neutral * 10, rng.normal(size=(2, V, 3)), ("jawOpen", "jawLeft"), faces, parts=parts,
                        units="cm", skin=skin)


def test_two_joints_parts_and_units_round_trip(tmp_path):
    rig = _two_joint_rig()
    rng = np.random.default_rng(2)
    back = blendrig.load(blendrig.save(rig, tmp_path / "two.glb"))
    assert back.units == "cm" and back.skin.names == ("Jaw", "Chin") and back.skin.joints[1].parent == "Jaw"
    W = rng.uniform(0, 1, (4, 2))
    np.testing.assert_allclose(blendrig.evaluate(back, W), blendrig.evaluate(rig, W), atol=1e-4)


def test_a_take_turns_the_jaw_in_the_written_file(tmp_path, jaw_glb):
    from blendrig.io.gltf.edit import update_gltf

    t = np.arange(8) / 8
    take = Animation(t, np.stack([t, 0.5 * t], axis=1), ("jawOpen", "mouthSmile_L"))
    from blendrig.io.gltf.write import write_gltf

    update_gltf(jaw_glb[1], tmp_path / "take.glb", animation=take)
    write_gltf(blendrig.load(jaw_glb[1]), tmp_path / "fresh.glb", animation=take)
    for out in (tmp_path / "take.glb", tmp_path / "fresh.glb"):
        doc, bufs = read_container(out)
        jaw = next(i for i, n in enumerate(doc["nodes"]) if n.get("name") == "Jaw")
        chans = [(a, c) for a in doc["animations"] for c in a["channels"]
                 if c["target"] == {"node": jaw, "path": "rotation"}]
        assert len(chans) == 1, out
        a, c = chans[0]
        times = read_accessor(doc, bufs, a["samplers"][c["sampler"]]["input"])
        q = read_accessor(doc, bufs, a["samplers"][c["sampler"]]["output"])
        deg = np.degrees(2 * np.arctan2(q[:, 0], q[:, 3]))   # a turn about +x
        np.testing.assert_allclose(deg, np.interp(times, [0, 0.5, 1], [0, 6, 20]), atol=1e-3)
    # the edited file still reads as the same hybrid rig
    assert blendrig.load(tmp_path / "take.glb").skin.joints[0].degrees == (0.0, 6.0, 20.0)


def test_the_in_place_editor_keeps_the_skin_and_the_driver(tmp_path, jaw_glb):
    from blendrig.io.gltf.edit import write_rig_onto

    rig = blendrig.load(jaw_glb[1])
    edited = rig.with_target("jawOpen", rig.deltas[rig.index("jawOpen")] * 0.5)
    out = write_rig_onto(jaw_glb[1], edited, tmp_path / "edited.glb")
    back = blendrig.load(out)
    assert back.skin.joints[0].as_dict() == rig.skin.joints[0].as_dict()
    np.testing.assert_allclose(back.skin.weights, rig.skin.weights)


def test_blendrig_jaw_command(cli, tmp_path, jaw_glb):
    src, _ = jaw_glb
    out = tmp_path / "cli.glb"
    code, stdout, err = cli("jaw", src, "--bone", "Jaw", "--driver", "jawOpen", "--axis", "x",
                            "--degrees", "25", "-o", out, "--json")
    assert code == 0, err
    info = json.loads(stdout.strip().splitlines()[-1])
    assert info["output"] == str(out) and info["degrees"] == [0.0, 25.0] and info["vertices"] > 20
    assert blendrig.load(out).skin.joints[0].degrees_per_unit == pytest.approx(25.0)
    code, stdout, _ = cli("info", out, "--json")
    (joint,) = json.loads(stdout.strip().splitlines()[-1])["skin"]
    assert code == 0 and joint["joint"] == "Jaw" and joint["target"] == "jawOpen" and joint["vertices"] > 20
    code, stdout, _ = cli("info", src, "--json")
    assert json.loads(stdout.strip().splitlines()[-1])["skin"] is None  # a bone without a driver
    for argv, match in [
        (("--bone", "Jawz", "--driver", "jawOpen", "--degrees", "5"), "bone 'Jawz' is no node of the file; joints are"),
        (("--bone", "Jaw", "--driver", "jawOpn", "--degrees", "5"), "target 'jawOpn' is not a morph target"),
        (("--bone", "Jaw", "--driver", "jawOpen"), "give --degrees"),
        (("--bone", "Jaw", "--driver", "jawOpen", "--curve", "0:0,1"), "--curve must be"),
        (("--bone", "Jaw", "--driver", "jawOpen", "--degrees", "5", "--axis", "w"), "axis must be x, y, z"),
        (("--bone", "Jaw", "--driver", "jawOpen", "--curve", "0:0,0:5"), "knots must be finite and increasing"),
    ]:
        bad = tmp_path / "bad.glb"
        code, _, err = cli("jaw", src, *argv, "-o", bad)
        assert code == 2 and len(err.strip().splitlines()) == 1 and match in err, (argv, err)
        assert not bad.exists()
    code, out_help, _ = cli("jaw", "--help")
    assert code == 0 and "blendrig jaw avatar.glb --bone Jaw --driver jawOpen" in out_help


def test_a_driven_joint_that_is_no_skin_joint_is_a_format_error(tmp_path, jaw_glb):
    from blendrig.errors import FormatError
    from blendrig.io.gltf.container import write_glb

    doc, bufs = read_container(jaw_glb[1])
    cam = next(n for n in doc["nodes"] if n.get("name") == "FrontCamera")
    cam["extras"] = {"blendrig": {"driver": {"target": "jawOpen", "axis": [1, 0, 0], "degrees": [0, 5]}}}
    write_glb(tmp_path / "odd.glb", doc, bufs[0])
    with pytest.raises(FormatError, match="FrontCamera carry a blendrig driver but are no skin's joint"):
        blendrig.load(tmp_path / "odd.glb")


@pytest.mark.slow
def test_the_hybrid_avatar_passes_the_khronos_validator(tmp_path, jaw_glb, gltf_validator):
    gltf_validator(jaw_glb[0])
    gltf_validator(jaw_glb[1])
    gltf_validator(blendrig.save(blendrig.load(jaw_glb[1]), tmp_path / "again.glb"))
    rig = _two_joint_rig()  # two parts, a parent chain, a take turning both joints
    t = np.arange(5) / 5
    report = gltf_validator(blendrig.save(rig, tmp_path / "two.glb", animation=Animation(t, np.stack([t, t], 1), rig.names)))
    assert report["issues"]["numWarnings"] == 0
    doc, _ = read_container(tmp_path / "two.glb")
    paths = sorted((doc["nodes"][c["target"]["node"]]["name"], c["target"]["path"]) for c in doc["animations"][0]["channels"])
    assert paths == [("Chin", "rotation"), ("Jaw", "rotation"), ("a", "weights"), ("b", "weights")]


def test_the_in_place_editor_writes_the_rigs_driver_and_follows_renames(tmp_path, jaw_glb):
    from blendrig.io.gltf.edit import update_gltf, write_rig_onto

    rig = blendrig.load(jaw_glb[1])
    j = rig.skin.joints[0]
    steeper = rig.replace(skin=rig.skin.replaced(joints=(j.replaced(degrees=(0.0, 10.0, 30.0)),)))
    back = blendrig.load(write_rig_onto(jaw_glb[1], steeper, tmp_path / "steeper.glb"))
    assert back.skin.joints[0].degrees == (0.0, 10.0, 30.0)
    assert blendrig.load(write_rig_onto(jaw_glb[1], rig.replace(skin=None), tmp_path / "none.glb")).skin is None
    renamed = update_gltf(jaw_glb[1], tmp_path / "renamed.glb", renames={"jawOpen": "JawOpen"})
    assert blendrig.load(renamed).skin.joints[0].target == "JawOpen"


def test_eval_and_solve_commands_go_through_the_jaw(cli, tmp_path, jaw_glb):
    t = np.arange(10) / 10
    take = Animation(t, np.stack([0.5 + 0.4 * np.sin(3 * t), 0.3 * t, 0.2 + 0 * t], axis=1),
                     ("jawOpen", "mouthSmile_L", "eyeBlink_L"))
    blendrig.save_weights(take, tmp_path / "take.csv")
    code, _, err = cli("eval", jaw_glb[1], tmp_path / "take.csv", "-o", tmp_path / "frames.npz")
    assert code == 0, err
    from blendrig.io.sequence import load_sequence

    rig = blendrig.load(jaw_glb[1])
    W = take.select(rig.names).weights
    np.testing.assert_allclose(load_sequence(tmp_path / "frames.npz").frames, blendrig.evaluate(rig, W), atol=1e-6)
    code, _, err = cli("solve", jaw_glb[1], tmp_path / "frames.npz", "-o", tmp_path / "solved.csv")
    assert code == 0, err
    np.testing.assert_allclose(blendrig.load_weights(tmp_path / "solved.csv").select(rig.names).weights, W, atol=1e-5)
