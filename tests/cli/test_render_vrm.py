"""``blendrig render AVATAR.vrm`` draws the avatar's whole scene (face, eyes, teeth): an
expression at 1 gives the picture of its source glb with the expression's bound morph targets
set by hand, for VRM 1.0 and for 0.x (which faces -z and is turned to face the camera)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from PIL import Image

import blendrig
from blendrig.io.gltf.scene import load_scene, pose_scene
from blendrig.io.gltf.vrm import write_vrm
from blendrig.io.gltf.vrm_read import expression_binds, scene_morph_weights


@pytest.fixture(scope="module")
def avatars(facecap_glb, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("vrm-render")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {v: write_vrm(facecap_glb, tmp / f"facecap{v}.vrm", version=v).path for v in (1, 0)}


def _binds_by_name(path, expression):
    """The bind weights of ``expression`` by morph name, and the names of every bound morph."""
    scene = load_scene(path, images=False)
    _, table = expression_binds(scene.doc, path)
    names = {pr.mesh: pr.target_names for pr in scene.primitives}
    bound = {names[mi][k] for binds in table.values() for mi, k, _ in binds}
    return {names[mi][k]: w for mi, k, w in table[expression]}, bound


def _image(path):
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)


@pytest.mark.parametrize("version", [1, 0])
@pytest.mark.parametrize("expression", ["aa", "happy"])
def test_an_expression_draws_as_its_binds_on_the_source(cli, facecap_glb, avatars, tmp_path, version, expression):
    vrm = avatars[version]
    binds, bound = _binds_by_name(vrm, expression)
    assert binds and all(0 < w <= 1 for w in binds.values())
    code, _, err = cli("render", vrm, "--set", f"{expression}=1", "--size", "160", "-o", tmp_path / "vrm.png")
    assert code == 0, err
    # a VRM client's expressions set every morph they bind (0 unless bound by this one); the
    # glb keeps its file's default weights (facecap's are not all 0), so the glb gets them all
    sets = [a for n in sorted(bound) for a in ("--set", f"{n}={binds.get(n, 0.0)}")]
    code, _, err = cli("render", facecap_glb, *sets, "--size", "160", "-o", tmp_path / "glb.png")
    assert code == 0, err
    code, _, err = cli("render", vrm, "--size", "160", "-o", tmp_path / "rest.png")
    assert code == 0, err
    got, want, rest = (_image(tmp_path / f"{n}.png") for n in ("vrm", "glb", "rest"))
    # the same scene under the same morph weights (0.x turned back by 180°: round-off only)
    assert np.mean(np.abs(got - want) > 8) < 0.002
    assert np.mean(np.abs(got - rest) > 8) > 0.01  # and the expression did change the picture


def test_bound_morphs_of_meshes_outside_the_rig_move(facecap_glb, avatars):
    """aa binds jawOpen on the head; facecap's teeth mesh has no targets, so the eyes and teeth
    are drawn (they are in the scene) and only the head's bound morphs take the weights; the
    rig's own weight of a bound morph adds to the expression's."""
    vrm = avatars[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig = blendrig.load(vrm)
    scene = load_scene(vrm, images=False)
    assert {pr.name for pr in scene.primitives} >= {"head", "teeth", "eyeLeft", "eyeRight"}
    _, table = expression_binds(scene.doc, vrm)
    w = scene_morph_weights(rig, scene, {"aa": 0.5, "jawOpen": 0.25, "eyeBlink_L": 1.0})
    assert "aa" not in w and w["eyeBlink_L"] == 1.0
    for mi, k, bw in table["aa"]:
        name = next(pr.target_names for pr in scene.primitives if pr.mesh == mi)[k]
        assert w[mi, k] == pytest.approx(0.5 * bw + (0.25 if name == "jawOpen" else 0.0))
    posed = pose_scene(scene, w)
    rest = pose_scene(scene, {})
    moved = {pr.name for pr, (p, _), (q, _) in zip(scene.primitives, posed, rest) if np.abs(p - q).max() > 1e-6}
    assert moved == {"head"}
    with pytest.raises(blendrig.BlendrigError, match="weights must be a dict"):
        scene_morph_weights(rig, scene, [0.5])
