"""Personalizing a hybrid template (a jaw turned by jawOpen with skinning, paper 001 §3.4): the
blendshapes are fitted in the bind pose, so the personal rig (which keeps the skin) reproduces
the person's faces instead of turning the jaw twice."""

from __future__ import annotations

import numpy as np

import blendrig
from blendrig.io.gltf.jaw import set_joint_driver
from blendrig.testing.avatar import build_avatar
import pytest

from blendrig.batch import fit_lr_chunked
from blendrig.errors import BlendrigError
from blendrig.personalize import personalize, personalize_session
from blendrig.skinning import unskin


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """A hybrid template and a planted person (the template's shapes, each changed by a smooth
    field, the same jaw), posed at random weights."""
    tmp = tmp_path_factory.mktemp("hybrid")
    build_avatar(tmp / "jaw.glb", jaw_bone=True)
    set_joint_driver(tmp / "jaw.glb", tmp / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x", degrees=25)
    template = blendrig.load(tmp / "hybrid.glb")
    assert template.skin is not None
    rng = np.random.default_rng(7)
    size = float(np.ptp(template.neutral, axis=0).max())
    person = template.replace(deltas=template.deltas * 1.2 + 0.01 * size * np.sin(
        template.neutral[None] * rng.uniform(5, 9, size=(template.K, 1, 3)) / size))
    W = rng.uniform(0, 1, size=(60, template.K))
    return template, W, blendrig.evaluate(person, W), size


def _worst(rig, W, frames):
    return np.sqrt(((blendrig.evaluate(rig, W) - frames) ** 2).sum(axis=-1)).max()


def test_a_hybrid_template_is_personalized_in_the_bind_pose(planted):
    template, W, frames, size = planted
    res = personalize_session(template, frames, W, names=template.names, max_targets=0)
    assert res.rig.skin is not None and res.rig.skin.joints[0].target == "jawOpen"
    err, before = _worst(res.rig, W, frames), _worst(template, W, frames)
    assert err < 1e-4 * size and err < 0.01 * before, (err, before)


def test_the_lower_level_fits_undo_the_skin_too(planted):
    """personalize() and the chunked LR of blendrig.batch take posed faces as the session does
    (they used to fit the jaw's turn into the blendshapes, then turn it again)."""
    template, W, frames, size = planted
    before = _worst(template, W, frames)
    res = personalize(template, frames, W, exclude="none")
    assert res.rig.skin is not None
    err = _worst(res.rig, W, frames)
    assert err < 1e-4 * size and err < 0.01 * before, (err, before)
    bind = unskin(template.skin, template.names, template.muted, W, frames)
    same = personalize(template, bind, W, exclude="none", bind_pose=True)
    np.testing.assert_allclose(same.rig.deltas, res.rig.deltas, atol=1e-9 * size)
    fit = fit_lr_chunked(template, frames.astype(np.float64), W, ridge=res.fit.ridge, tie=res.fit.tie,
                         chunk_frames=7)
    chunked = fit.rig(template)
    assert chunked.skin is not None
    np.testing.assert_allclose(chunked.deltas, res.rig.deltas, atol=1e-7 * size)
    with pytest.raises(BlendrigError, match="bind_pose must be True or False"):
        personalize(template, frames, W, bind_pose="yes")


def test_unskin_undoes_the_skin(tmp_path):
    build_avatar(tmp_path / "jaw.glb", jaw_bone=True)
    set_joint_driver(tmp_path / "jaw.glb", tmp_path / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x", degrees=25)
    rig = blendrig.load(tmp_path / "hybrid.glb")
    W = np.random.default_rng(1).uniform(0, 1, size=(4, rig.K))
    posed = blendrig.evaluate(rig, W)
    bind = blendrig.evaluate(rig.replace(skin=None), W)
    assert np.abs(posed - bind).max() > 1e-3  # the jaw did turn
    np.testing.assert_allclose(unskin(rig.skin, rig.names, rig.muted, W, posed), bind, atol=1e-12)
