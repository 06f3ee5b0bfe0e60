"""A .vrm through the commands an outsider tries first (info, convert, eval): a .vrm is a glb,
so it is described, copied and edited as one, never rebuilt from its rig with its other meshes
and its take lost."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import blendrig
from blendrig.io.gltf.container import read_container
from blendrig.io.gltf.read import read_animation_or_none
from blendrig.io.gltf.vrm import write_vrm
from blendrig.testing.avatar import build_avatar


@pytest.fixture(scope="module")
def vrm(tmp_path_factory):
    d = tmp_path_factory.mktemp("vrmcli")
    return write_vrm(build_avatar(d / "avatar.glb"), d / "avatar.vrm").path


def _json(out):
    return json.loads(out.strip().splitlines()[-1])


def test_info_of_a_vrm_describes_the_file_and_its_vrm(cli, vrm):
    code, out, err = cli("info", vrm, "--json")
    assert code == 0, err
    res = _json(out)
    assert res["vrm"]["version"] == "1.0" and "happy" in res["vrm"]["expressions"]
    assert res["vrm"]["humanoid"]["head"] == "Head"
    assert len(res["scene"]["meshes"]) == 6  # the eyes, teeth, outfit ... are the file's too
    assert res["animation"] is not None and res["animation"]["curves"] == 5  # the avatar's Talk take


def test_convert_vrm_to_glb_copies_the_file(cli, vrm, tmp_path):
    code, out, err = cli("convert", vrm, "-o", tmp_path / "a.glb", "--json")
    assert code == 0, err
    assert _json(out)["source_kept"] is True
    src, dst = read_container(vrm)[0], read_container(tmp_path / "a.glb")[0]
    assert len(dst["meshes"]) == len(src["meshes"]) and len(dst["animations"]) == len(src["animations"])
    assert "VRMC_vrm" in dst["extensions"]


def test_convert_vrm_renamed_keeps_expressions_out_of_the_morph_targets(cli, vrm, tmp_path):
    code, out, err = cli("convert", vrm, "-o", tmp_path / "a.glb", "--names", "livelink")
    assert code == 0, err
    src, dst = read_container(vrm)[0], read_container(tmp_path / "a.glb")[0]
    count = [[len(p.get("targets", [])) for p in m["primitives"]] for m in src["meshes"]]
    assert [[len(p.get("targets", [])) for p in m["primitives"]] for m in dst["meshes"]] == count


def test_convert_vrm_to_npz_names_what_it_drops(cli, vrm, tmp_path):
    code, out, err = cli("convert", vrm, "-o", tmp_path / "a.npz")
    assert code == 0, err
    drops = [ln for ln in err.splitlines() if "not written from avatar.vrm" in ln]
    assert len(drops) == 1 and "animation" in drops[0], err


def test_eval_onto_a_vrm_edits_a_copy_and_folds_expressions(cli, vrm, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig = blendrig.load(vrm)
    binds = {b["target"]: b["weight"] for b in rig.metadata["vrm"]["expressions"]["happy"]}
    take = tmp_path / "take.csv"
    take.write_text("time,happy\n0,0\n0.5,0.5\n1,1\n")
    code, out, err = cli("eval", vrm, take, "-o", tmp_path / "out.vrm", "--json")
    assert code == 0, err
    assert _json(out)["source_kept"] is True
    doc = read_container(tmp_path / "out.vrm")[0]
    assert "VRMC_vrm" in doc["extensions"] and len(doc["meshes"]) == 6
    anim = read_animation_or_none(tmp_path / "out.vrm")
    assert "happy" not in anim.names  # an expression is no morph target of the file
    for target, weight in binds.items():  # "happy" at s sets each bound morph target to s * weight
        np.testing.assert_allclose(anim.weights[:, anim.names.index(target)], [0, 0.5 * weight, weight], atol=1e-6)


def test_eval_a_glb_into_a_vrm_is_refused(cli, vrm, tmp_path):
    take = tmp_path / "take.csv"
    take.write_text("time,jawOpen\n0,0\n1,1\n")
    code, out, err = cli("eval", build_avatar(tmp_path / "plain.glb"), take, "-o", tmp_path / "out.vrm")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "blendrig convert" in err, err


def test_solve_with_a_vrm_rig_solves_its_morph_targets(cli, vrm, tmp_path):
    from blendrig.io.csv import read_weights_csv

    rig = blendrig.load(build_avatar(tmp_path / "plain.glb"))  # the morph targets alone
    rng = np.random.default_rng(3)
    truth = rng.uniform(0, 1, size=(6, rig.K))
    take = tmp_path / "take.csv"
    take.write_text("time," + ",".join(rig.names) + "\n"
                    + "\n".join(",".join(map(str, [i / 30, *w])) for i, w in enumerate(truth)) + "\n")
    code, out, err = cli("eval", vrm, take, "-o", tmp_path / "frames.npz")
    assert code == 0, err
    code, out, err = cli("solve", vrm, tmp_path / "frames.npz", "-o", tmp_path / "w.csv")
    assert code == 0, err
    assert "VRM expressions are sums of them" in err
    got = read_weights_csv(tmp_path / "w.csv")
    assert list(got.names) == list(rig.names)  # no "blink" beside eyeBlink_L sharing its weight
    np.testing.assert_allclose(got.weights, truth, atol=1e-5)


def test_retarget_onto_a_vrm_names_its_expressions_apart(cli, vrm, tmp_path):
    """A take of morph-target curves retargeted onto a .vrm: its expressions stay at 0 (they
    add morph targets the curves set directly), said as such, apart from plain undriven targets."""
    from blendrig.io.csv import read_weights_csv

    rig = blendrig.load(vrm)
    plain = blendrig.load(build_avatar(tmp_path / "plain.glb"))
    expressions = [n for n in rig.names if "vrm_expression" in rig.flags.get(n, ())]
    assert expressions
    rng = np.random.default_rng(4)
    curves = plain.names[1:]  # the first morph target undriven too
    take = tmp_path / "take.csv"
    take.write_text("time," + ",".join(curves) + "\n"
                    + "\n".join(",".join(map(str, [i / 30, *rng.uniform(0, 1, len(curves))])) for i in range(5)) + "\n")
    code, out, err = cli("retarget", take, "--to", vrm, "-o", tmp_path / "rt.csv")
    assert code == 0, err
    line = next(x for x in err.splitlines() if "VRM expression" in x)
    assert f"{len(expressions)} VRM expression(s) not driven (kept at 0; each adds morph targets" in line
    assert f"1 target(s) not driven (kept at 0): {plain.names[0]}" in line
    got = read_weights_csv(tmp_path / "rt.csv")
    assert np.all(got.weights[:, [got.names.index(n) for n in expressions]] == 0)


def test_jaw_on_a_vrm_stays_a_vrm(cli, tmp_path):
    jaw = write_vrm(build_avatar(tmp_path / "jaw.glb", jaw_bone=True), tmp_path / "jaw.vrm").path
    code, out, err = cli("jaw", jaw, "--bone", "Jaw", "--driver", "jawOpen", "--degrees", "20", "-o", tmp_path / "h.vrm")
    assert code == 0, err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig = blendrig.load(tmp_path / "h.vrm")
    assert rig.metadata["vrm"]["version"] == "1.0" and "happy" in rig.names
    assert rig.skin.joints[0].name == "Jaw" and rig.skin.joints[0].degrees == (0.0, 20.0)
    code, out, err = cli("jaw", tmp_path / "jaw.glb", "--bone", "Jaw", "--driver", "jawOpen", "--degrees", "20",
                         "-o", tmp_path / "g.vrm")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "needs a .vrm input" in err, err


def test_a_cm_rig_to_vrm_says_it_is_scaled(cli, tmp_path):
    from blendrig.data import sample_rig

    rig = sample_rig()
    blendrig.save(rig.in_units("cm") if rig.units == "m" else rig.replace(units="cm"), tmp_path / "face.npz")
    code, out, err = cli("convert", tmp_path / "face.npz", tmp_path / "face.vrm")
    assert code == 0, err
    assert sum("positions scaled from cm to m" in ln for ln in err.splitlines()) == 1, err
    back = blendrig.load(tmp_path / "face.vrm")
    assert back.units == "cm"
