"""Transfer from a hybrid rig (a driven jaw joint): the joints hinge on the source's face, so they
are not carried, and the one stderr line says so by name (not silently)."""

from __future__ import annotations

import numpy as np

import blendrig
from blendrig.io.gltf.jaw import set_joint_driver
from blendrig.testing.avatar import build_avatar
from blendrig.io.obj import write_obj


def test_the_driven_jaw_is_named_once(cli, tmp_path):
    build_avatar(tmp_path / "jaw.glb", jaw_bone=True)
    set_joint_driver(tmp_path / "jaw.glb", tmp_path / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x", degrees=25)
    rig = blendrig.load(tmp_path / "hybrid.glb")
    blendrig.save(rig, tmp_path / "hybrid.npz")
    other = rig.neutral * [1.1, 0.95, 1.0]
    write_obj(tmp_path / "other.obj", other, rig.faces)
    for src in ("hybrid.npz", "hybrid.glb"):
        code, out, err = cli("transfer", "--source", tmp_path / src, "--target-neutral", tmp_path / "other.obj",
                             "-o", tmp_path / f"new-{src}.npz")
        assert code == 0, err
        lines = [ln for ln in err.splitlines() if "Jaw (by jawOpen)" in ln]
        assert len(lines) == 1 and "not transferred" in lines[0], err
        assert lines[0].startswith("note: ")
        new = blendrig.load(tmp_path / f"new-{src}.npz")
        assert new.skin is None and np.allclose(new.neutral, other)
