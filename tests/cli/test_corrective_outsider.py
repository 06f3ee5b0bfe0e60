"""``blendrig corrective add`` as an outsider runs it: the fixed rig written beside its sculpt
(and written again), and poses a slider cannot reach refused in one line."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import evaluate
from blendrig.correctives import add_corrective
from blendrig.data import sample_rig
from blendrig.errors import BlendrigError
from blendrig.io import load, save
from blendrig.io.obj import write_obj


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    rig = sample_rig()
    d = tmp_path_factory.mktemp("corr")
    w = np.zeros(rig.K)
    w[rig.index("jawOpen")] = 1.0
    sculpt = evaluate(rig, w)
    sculpt[:, 1] += 0.01 * np.ptp(rig.neutral[:, 1])
    write_obj(d / "sculpt.obj", sculpt, rig.faces)
    save(rig, d / "face.npz")
    return rig, d, sculpt, w


def test_output_beside_the_sculpt_is_written_and_rewritten(cli, folder):
    rig, d, sculpt, w = folder
    for _ in range(2):  # the second run replaces fixed.npz, which the sculpt never read
        code, out, err = cli("corrective", "add", d / "face.npz", "--pose", "jawOpen=1", "--sculpt",
                             d / "sculpt.obj", "-o", d / "fixed.npz")
        assert code == 0, err
    np.testing.assert_allclose(evaluate(load(d / "fixed.npz"), w), sculpt, atol=1e-9)
    # the sculpt itself is still protected
    code, out, err = cli("corrective", "add", d / "face.npz", "--pose", "jawOpen=1", "--sculpt",
                         d / "sculpt.obj", "-o", d / "sculpt.obj")
    assert code == 2 and "same file" in err


@pytest.mark.parametrize("pose, match", [
    ("jawOpen=1.5", "outside the target's limits [0, 1]"),
    ("jawOpen=-0.2", "outside the target's limits [0, 1]"),
    ("jawOpen=nan", "must be a finite weight"),
    ("jawOpen=inf", "must be a finite weight"),
    ("jawOpen=0,mouthSmile_L=0", "is the neutral"),
])
def test_unreachable_poses_are_one_line(cli, folder, tmp_path, pose, match):
    rig, d, sculpt, w = folder
    code, out, err = cli("corrective", "add", d / "face.npz", "--pose", pose, "--sculpt", d / "sculpt.obj",
                         "-o", tmp_path / "x.npz")
    assert code == 2 and len(err.strip().splitlines()) == 1 and match in err, err
    assert not (tmp_path / "x.npz").exists()


def test_library_names_the_pose():
    rig = sample_rig()
    with pytest.raises(BlendrigError, match=r"pose\['jawOpen'\] = 2 is outside"):
        add_corrective(rig, {"jawOpen": 2.0}, rig.neutral)
    with pytest.raises(BlendrigError, match=r"pose\['jawOpen'\] must be a number"):
        add_corrective(rig, {"jawOpen": "wide"}, rig.neutral)


def test_an_avatar_glb_names_what_the_rebuilt_output_leaves_out(cli, tmp_path):
    from blendrig.testing.avatar import build_avatar

    avatar = build_avatar(tmp_path / "avatar.glb")
    rig = load(avatar)
    w = np.zeros(rig.K)
    w[rig.index("jawOpen")] = 1.0
    write_obj(tmp_path / "s.obj", evaluate(rig, w) + [0, 0.001, 0], rig.faces)
    code, out, err = cli("corrective", "add", avatar, "--pose", "jawOpen=1", "--sculpt", tmp_path / "s.obj",
                         "-o", tmp_path / "fixed.glb")
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if "not written from avatar.glb" in ln]
    assert len(lines) == 1 and "EyeLeft" in lines[0] and "animation" in lines[0], err
    assert [c.name for c in load(tmp_path / "fixed.glb").correctives] == ["jawOpen"]
