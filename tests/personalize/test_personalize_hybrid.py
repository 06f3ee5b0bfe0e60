"""Personalizing a hybrid template (a jaw turned by jawOpen with skinning, paper 001 §3.4): the
blendshapes are fitted in the bind pose, so the personal rig (which keeps the skin) reproduces
the person's faces instead of turning the jaw twice."""

from __future__ import annotations

import numpy as np

import blendrig
from blendrig.io.gltf.jaw import set_joint_driver
from blendrig.testing.avatar import build_avatar
from blendrig.personalize import personalize_session
from blendrig.skinning import unskin


def test_a_hybrid_template_is_personalized_in_the_bind_pose(tmp_path):
    build_avatar(tmp_path / "jaw.glb", jaw_bone=True)
    set_joint_driver(tmp_path / "jaw.glb", tmp_path / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x", degrees=25)
    template = blendrig.load(tmp_path / "hybrid.glb")
    assert template.skin is not None
    rng = np.random.default_rng(7)
    size = float(np.ptp(template.neutral, axis=0).max())
    # the person: the template's shapes, each changed by a smooth planted field, the same jaw
    person = template.replace(deltas=template.deltas * 1.2 + 0.01 * size * np.sin(
        template.neutral[None] * rng.uniform(5, 9, size=(template.K, 1, 3)) / size))
    W = rng.uniform(0, 1, size=(60, template.K))
    frames = blendrig.evaluate(person, W)
    res = personalize_session(template, frames, W, names=template.names, max_targets=0)
    assert res.rig.skin is not None and res.rig.skin.joints[0].target == "jawOpen"
    err = np.sqrt(((blendrig.evaluate(res.rig, W) - frames) ** 2).sum(axis=-1)).max()
    before = np.sqrt(((blendrig.evaluate(template, W) - frames) ** 2).sum(axis=-1)).max()
    assert err < 1e-4 * size and err < 0.01 * before, (err, before)


def test_unskin_undoes_the_skin(tmp_path):
    build_avatar(tmp_path / "jaw.glb", jaw_bone=True)
    set_joint_driver(tmp_path / "jaw.glb", tmp_path / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x", degrees=25)
    rig = blendrig.load(tmp_path / "hybrid.glb")
    W = np.random.default_rng(1).uniform(0, 1, size=(4, rig.K))
    posed = blendrig.evaluate(rig, W)
    bind = blendrig.evaluate(rig.replace(skin=None), W)
    assert np.abs(posed - bind).max() > 1e-3  # the jaw did turn
    np.testing.assert_allclose(unskin(rig.skin, rig.names, rig.muted, W, posed), bind, atol=1e-12)
