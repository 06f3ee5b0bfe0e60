"""``blendrig corrective add|bake`` on the embedded sample rig (ARKit targets of a real face) with
a planted sculpt: the rig gives the sculpt at its pose, files keep the corrective, the bake's
error is what an independent measurement finds, user errors are one line and exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from blendrig import evaluate
from blendrig.data import sample_rig
from blendrig.io import load, save
from blendrig.io.obj import write_obj

POSE = {"jawOpen": 1.0, "mouthSmile_L": 0.5}


@pytest.fixture(scope="module")
def sculpted(tmp_path_factory):
    """(rig, its .npz, a sculpt .obj at POSE, the sculpt): a smooth bump at the smile's corner,
    up to 2 % of the face size, on top of the rig's face at the pose."""
    rig = sample_rig()
    folder = tmp_path_factory.mktemp("corrective")
    w = np.zeros(rig.K)
    for n, v in POSE.items():
        w[rig.index(n)] = v
    face = evaluate(rig, w)
    corner = face[np.argmax(np.abs(rig.deltas[rig.index("mouthSmile_L")]).sum(axis=1))]
    size = float(np.ptp(rig.neutral, axis=0).max())
    bump = np.exp(-((face - corner) ** 2).sum(axis=1) / (0.08 * size) ** 2)[:, None] * [0, 0.02 * size, 0.01 * size]
    sculpt = face + bump
    write_obj(folder / "sculpt.obj", sculpt, rig.faces)
    return rig, save(rig, folder / "face.npz"), folder / "sculpt.obj", sculpt, w


def _last_json(out):
    return json.loads(out.strip().splitlines()[-1])


def test_add_keys_the_sculpt_and_glb_keeps_it(cli, sculpted, tmp_path):
    rig, face, sculpt_obj, sculpt, w = sculpted
    code, out, err = cli("corrective", "add", face, "--pose", "jawOpen=1,mouthSmile_L=0.5", "--sculpt",
                         sculpt_obj, "-o", tmp_path / "out.glb", "--json")
    assert code == 0, err
    res = _last_json(out)
    assert res["drivers"] == ["jawOpen", "mouthSmile_L"] and res["kernel"] == "gaussian"
    assert res["poses"] == [[0, 0], [1, 0], [0, 0.5], [1, 0.5]] and res["bake"] is None
    back = load(tmp_path / "out.glb")
    assert [c.name for c in back.correctives] == ["jawOpen+mouthSmile_L"]
    size = float(np.ptp(rig.neutral, axis=0).max())
    np.testing.assert_allclose(evaluate(back, w), sculpt, atol=1e-5 * size)  # float32 file
    # the rest face and each target alone are untouched (the anchors)
    np.testing.assert_allclose(evaluate(back, np.zeros(rig.K)), rig.neutral, atol=1e-5 * size)
    alone = np.zeros(rig.K)
    alone[rig.index("jawOpen")] = 1.0
    np.testing.assert_allclose(evaluate(back, alone), evaluate(rig, alone), atol=1e-5 * size)
    # a second key of the same corrective
    code, out, err = cli("corrective", "add", tmp_path / "out.glb", "--pose", "jawOpen=0.5,mouthSmile_L=1",
                         "--sculpt", sculpt_obj, "--name", "jawOpen+mouthSmile_L", "-o", tmp_path / "two.npz",
                         "--json")
    assert code == 0, err
    two = load(tmp_path / "two.npz")
    assert len(two.correctives) == 1 and two.correctives[0].poses.shape == (5, 2)


def test_bake_reports_the_error_it_makes(cli, sculpted, tmp_path):
    rig, face, sculpt_obj, sculpt, w = sculpted
    code, out, err = cli("corrective", "add", face, "--pose", "jawOpen=1,mouthSmile_L=0.5", "--sculpt",
                         sculpt_obj, "--kernel", "thin_plate", "-o", tmp_path / "rbf.npz")
    assert code == 0, err
    code, out, err = cli("corrective", "bake", tmp_path / "rbf.npz", "-o", tmp_path / "baked.npz", "--json")
    assert code == 0, err
    rep = _last_json(out)["bake"]["correctives"][0]
    assert rep["combinations"] == ["jawOpen*mouthSmile_L"]
    rbf, baked = load(tmp_path / "rbf.npz"), load(tmp_path / "baked.npz")
    assert not baked.correctives
    assert [w_ for w_, _ in baked.combinations[0].inbetweens] == [0.5]  # s = 1 * 0.5 of the key
    # an independent measurement over other poses in the keys' box agrees with the report
    X = np.random.default_rng(9).uniform(0, [1.0, 0.5], size=(64, 2))
    W = np.zeros((64, rig.K))
    W[:, [rig.index("jawOpen"), rig.index("mouthSmile_L")]] = X
    diff = np.sqrt(((evaluate(baked, W) - evaluate(rbf, W)) ** 2).sum(axis=2)).max()
    size = float(np.ptp(rig.neutral, axis=0).max())
    assert diff <= rep["max_error"] * 1.5 + 1e-5 * size
    assert rep["relative_error"] < 0.1  # thin plate: close to multilinear over the box
    np.testing.assert_allclose(evaluate(baked, w), sculpt, atol=max(rep["key_error"] * 2, 1e-5 * size))


def test_user_errors_are_one_line_exit_2(cli, sculpted, tmp_path):
    rig, face, sculpt_obj, sculpt, w = sculpted
    cases = [
        (["--pose", "jawOpn=1"], "did you mean jawOpen"),
        (["--pose", "jawOpen"], "NAME=WEIGHT"),
        (["--pose", "jawOpen=x"], "must be a number"),
        (["--pose", "jawOpen=1", "-o", tmp_path / "x.usda"], "--bake"),
        (["--pose", "jawOpen=1", "--bake"], "one driver"),
        (["--pose", "jawOpen=1,mouthSmile_L=1", "--width", "0"], "--width"),
    ]
    for extra, words in cases:
        argv = ["corrective", "add", face, "--sculpt", sculpt_obj, *extra]
        if "-o" not in extra:
            argv += ["-o", tmp_path / "x.glb"]
        code, out, err = cli(*argv)
        assert code == 2 and len(err.strip().splitlines()) == 1 and words in err, (extra, err)
    small = tmp_path / "small.obj"
    write_obj(small, sculpt[:10], np.array([[0, 1, 2]]))
    code, _, err = cli("corrective", "add", face, "--pose", "jawOpen=1", "--sculpt", small, "-o", tmp_path / "x.glb")
    assert code == 2 and "vertices" in err
    code, _, err = cli("corrective", "bake", face, "-o", tmp_path / "y.glb")
    assert code == 2 and "no pose correctives" in err
    code, _, err = cli("corrective")
    assert code == 2 and "subcommand" in err
    assert not (tmp_path / "x.glb").exists()
