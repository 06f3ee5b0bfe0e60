"""Renders show the character (issue 11): every mesh, base-colour textures and material colours,
skinned meshes posed by the skeleton, the face framed, the up axis, head and eye motion, JPEG."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

import blendrig
from blendrig import Animation
from blendrig.errors import BlendrigError
from blendrig.io.gltf.container import read_container, write_glb
from blendrig.testing.avatar import build_avatar
from blendrig.io.gltf.scene import load_scene, pose_scene
from blendrig.render.camera import Camera
from blendrig.render.scene import assemble, render_scene, up_rotation

IRIS = np.array([40, 90, 200])
HAIR = np.array([0.3, 0.18, 0.08]) * 255
OUTFIT = np.array([0.15, 0.3, 0.75]) * 255


@pytest.fixture(scope="module")
def avatar(tmp_path_factory):
    return build_avatar(tmp_path_factory.mktemp("avatar") / "avatar.glb")


def _near(img, color, tol) -> int:
    """Pixels within ``tol`` of ``color`` once shading is divided out (hue, not brightness)."""
    px = img.reshape(-1, 3).astype(float)
    c = np.asarray(color, float)
    keep = px.sum(1) > 30
    ratio = px[keep] / px[keep].sum(1, keepdims=True)
    return int(np.count_nonzero(np.abs(ratio - c / c.sum()).max(1) < tol))


def test_every_mesh_texture_and_colour_shows(avatar):
    scene = load_scene(avatar)
    assert [p.name for p in scene.primitives] == ["Head", "Teeth", "EyeLeft", "EyeRight", "Body", "Hair"]
    assert all(img is not None for img in scene.images) and scene.undecoded == []
    img = render_scene(scene, size=(256, 256))
    assert _near(img, IRIS, 0.04) > 20          # the eyes' PNG texture (not blank white)
    assert _near(img, HAIR, 0.03) > 500         # the hair: a mesh without targets, not skinned
    assert _near(img, OUTFIT, 0.03) > 100       # the body: skinned, no targets
    assert _near(img, (224, 172, 140), 0.02) > 3000  # the skin JPEG
    # the camera frames the face: the head fills most of the frame, the body is cut
    a = assemble(scene, pose_scene(scene))
    cam = Camera.fit(a["positions"][a["focus"]], "front", margin=0.12)
    sx, sy, *_ = cam.project(a["positions"], 256, 256)
    assert (sy > 256).any() and (sy[a["focus"]] < 256).all()


def test_skinned_meshes_follow_the_skeletons_rest_pose(avatar, tmp_path):
    """Move the Head joint's rest translation: the skinned head and eyes and the hair (a child of
    the joint) move with it; the body (skinned to the spine) stays."""
    doc, bufs = read_container(avatar)
    head = next(i for i, n in enumerate(doc["nodes"]) if n.get("name") == "Head")
    doc["nodes"][head]["translation"][0] += 0.05
    write_glb(tmp_path / "moved.glb", doc, bufs[0])
    rest = {p.name: pos for p, (pos, _) in zip(load_scene(avatar).primitives, pose_scene(load_scene(avatar)))}
    scene = load_scene(tmp_path / "moved.glb")
    moved = {p.name: pos for p, (pos, _) in zip(scene.primitives, pose_scene(scene))}
    for name in ("EyeLeft", "Hair", "Teeth"):
        np.testing.assert_allclose(moved[name] - rest[name], np.tile([0.05, 0, 0], (len(rest[name]), 1)), atol=1e-9)
    np.testing.assert_allclose(moved["Body"], rest["Body"])
    top = rest["Head"][:, 1] > 1.65  # weighted fully to the Head joint
    np.testing.assert_allclose(moved["Head"][top, 0] - rest["Head"][top, 0], 0.05, atol=1e-9)


def test_morph_weights_and_eye_motion_render(avatar):
    scene = load_scene(avatar)
    still = render_scene(scene, size=(128, 128))
    jaw = render_scene(scene, [{"jawOpen": 1.0}], size=(128, 128))
    assert np.abs(jaw.astype(int) - still).sum() > 1000
    from blendrig.io.gltf.motion import bind_parts, node_tracks, posed_nodes

    bound, unbound = bind_parts(scene.doc, ["LeftEye", "RightEye"])
    assert unbound == {}
    tracks = node_tracks(scene.doc, bound, {"LeftEyeYaw": np.array([0.0, 0.6]), "RightEyeYaw": np.array([0.0, 0.6])})
    p0, p1 = (pose_scene(scene, None, posed_nodes(scene.doc, tracks, i)) for i in (0, 1))
    k = [p.name for p in scene.primitives].index("EyeLeft")
    front = np.argmax(p0[k][0][:, 2])  # the iris pole
    assert p1[k][0][front, 0] < p0[k][0][front, 0] - 0.005  # a positive yaw looks to the subject's right


def test_up_axis_turns_a_z_up_model_upright(avatar):
    scene = load_scene(avatar)
    a = assemble(scene, pose_scene(scene))
    R = up_rotation("+z")
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 1, 0])
    np.testing.assert_allclose(R @ [0, -1, 0], [0, 0, 1])  # Blender's front (-y) faces the camera
    np.testing.assert_allclose(up_rotation("-y") @ [0, -1, 0], [0, 1, 0])
    with pytest.raises(BlendrigError, match="up must be one of"):
        up_rotation("w")
    z_up = [(pos @ np.linalg.inv(R).T, n) for pos, n in pose_scene(scene)]  # the avatar lying Z-up
    b = assemble(scene, z_up, up="+z")
    np.testing.assert_allclose(b["positions"], a["positions"], atol=1e-12)


def test_render_cli_avatar_sheet_jpeg_and_up(cli, avatar, tmp_path):
    t = np.arange(10) / 10
    take = blendrig.save_weights(Animation(t, np.stack([t, t], 1), ("jawOpen", "eyeBlink_L"),
                                           channels={"LeftEyeYaw": 0.5 * t}), tmp_path / "t.csv")
    code, out, err = cli("render", avatar, "--weights", take, "--frames", "0,9", "-o", tmp_path / "s.png", "--size", "128", "--json")
    assert code == 0, err
    sheet = np.asarray(Image.open(tmp_path / "s.png"))
    assert sheet.shape[1] > 2 * 128 and _near(sheet, IRIS, 0.04) > 10
    code, out, err = cli("render", avatar, "-o", tmp_path / "a.jpg", "--size", "96")
    assert code == 0, err
    with Image.open(tmp_path / "a.jpg") as im:
        assert im.format == "JPEG" and im.size == (96, 96)
    code, _, err = cli("render", avatar, "-o", tmp_path / "a.tiff")
    assert code == 2 and ".png, .jpg, .jpeg" in err and len(err.strip().splitlines()) == 1
    code, out, err = cli("render", avatar, "-o", tmp_path / "u.png", "--size", "64", "--up", "z", "--json")
    assert code == 0 and json.loads(out.strip().splitlines()[-1])["up"] == "+z"


@pytest.mark.slow
def test_facecap_ktx2_texture_warns_once_and_draws_the_colour(cli, facecap_glb, tmp_path):
    code, _, err = cli("render", facecap_glb, "-o", tmp_path / "f.png", "--size", "96", "-v")
    assert code == 0, err
    assert err.count("cannot be decoded here") == 1 and "KTX2" in err
    img = np.asarray(Image.open(tmp_path / "f.png"))
    assert (img.reshape(-1, 3).min(1) < 200).sum() > 1000  # the head is drawn (white material, shaded)


@pytest.mark.slow
def test_facecap_take_turns_the_head_in_render(cli, facecap_glb, tmp_path):
    """facecap's own take moves its nodes (grp_transform carries the head, the eyes turn): the
    frame rendered from the glb's take differs from the same weights without the node channels
    (a CSV of the weights alone), and only by the motion: frame 0 of each, where the head has
    barely moved, nearly agree."""
    with pytest.warns(UserWarning):
        take = blendrig.io.load_weights(facecap_glb)
    plain = blendrig.save_weights(Animation(take.times, take.weights, take.names), tmp_path / "plain.csv")
    imgs = {}
    for name, src in (("glb", facecap_glb), ("csv", plain)):
        for frame in (0, 200):
            out = tmp_path / f"{name}{frame}.png"
            code, _, err = cli("render", facecap_glb, "--weights", src, "--frames", str(frame), "-o", out, "--size", "128")
            assert code == 0, err
            imgs[name, frame] = np.asarray(Image.open(out).convert("L"), float)
    moved = np.abs(imgs["glb", 200] - imgs["csv", 200]) > 40
    still = np.abs(imgs["glb", 0] - imgs["csv", 0]) > 40
    assert moved.sum() > 300 and still.sum() < moved.sum() / 4, (moved.sum(), still.sum())
