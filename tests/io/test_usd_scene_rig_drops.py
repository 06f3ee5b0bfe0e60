"""A glb's whole scene to USD keeps the blend shapes and joints but not what blendrig drives them
by (joint drivers, pose correctives, combination in-betweens): the one dropped line names them."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.correctives import add_corrective
from blendrig.io.gltf.jaw import set_joint_driver
from blendrig.testing.avatar import build_avatar

try:
    import pxr  # noqa: F401

    NO_PXR = None
except ImportError as exc:  # pragma: no cover - the [usd] extra
    NO_PXR = exc


@pytest.fixture(autouse=True)
def usd_core(require):
    require(NO_PXR is None, f"the USD tests need usd-core, the [usd] extra ({NO_PXR})")


def _dropped(cli, src, out):
    code, _, err = cli("convert", src, out)
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("not written to")]
    assert len(lines) == 1, err
    return lines[0]


def test_a_jaw_driver_is_named(cli, tmp_path):
    build_avatar(tmp_path / "jaw.glb", jaw_bone=True)
    set_joint_driver(tmp_path / "jaw.glb", tmp_path / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x", degrees=25)
    assert "joint Jaw's driver jawOpen" in _dropped(cli, tmp_path / "hybrid.glb", tmp_path / "h.usda")


def test_a_corrective_and_combination_inbetween_are_named(cli, tmp_path):
    rig = blendrig.load(build_avatar(tmp_path / "a.glb"))
    w = np.zeros(rig.K)
    w[rig.index("jawOpen")], w[rig.index("mouthSmile_L")] = 1.0, 0.5
    sculpt = blendrig.evaluate(rig, w) + [0, 0.002, 0]
    fixed = add_corrective(rig, {"jawOpen": 1.0, "mouthSmile_L": 0.5}, sculpt)
    bump = np.zeros((rig.V, 3))
    bump[:, 1] = 0.001
    fixed = fixed.with_combination(["eyeBlink_L", "eyeBlink_R"], bump)
    fixed = fixed.with_combination_inbetween(["eyeBlink_L", "eyeBlink_R"], 0.25, bump * 0.5)
    blendrig.save(fixed, tmp_path / "fixed.glb")
    line = _dropped(cli, tmp_path / "fixed.glb", tmp_path / "f.usda")
    assert "pose corrective jawOpen+mouthSmile_L" in line and "eyeBlink_L*eyeBlink_R@0.25" in line, line
