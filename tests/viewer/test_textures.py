"""A glb's base-colour textures reach the page: each part's image with a coordinate per vertex,
the other meshes' images with theirs (v turned up for three.js), PNGs served by index; rigs
without them (another format, welded seams) get none; in the browser the avatar's irises and
lips show in their texture's colours, and a heat map hands the texture back when it goes."""

from __future__ import annotations

import asyncio
import io

import numpy as np
import pytest
from PIL import Image

import blendrig
from blendrig.testing.avatar import build_avatar
from blendrig.io.gltf.scene import load_scene
from blendrig.viewer import Session
from blendrig.viewer.textures import part_textures, vertex_uvs

IRIS = np.array([40, 90, 200])
LIPS = np.array([170, 40, 50])


@pytest.fixture(scope="module")
def avatar(tmp_path_factory):
    path = build_avatar(tmp_path_factory.mktemp("textured") / "avatar.glb")
    return blendrig.load(path), path


def _arrays(data: bytes, layout: dict) -> dict:
    return {k: np.frombuffer(data, "<u4" if kind == "uint32" else "<f4", size, off)
            for k, (off, size, kind) in layout.items()}


def _png(body: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(body)).convert("RGBA"))


def test_parts_and_other_meshes_get_their_images_and_coordinates(avatar):
    rig, path = avatar
    scene = load_scene(path)
    s = Session(rig, "avatar", path=path).prepare()
    desc = s.describe()["rigs"][0]
    assert [(p["name"], p["texture"], p["color"]) for p in desc["parts"]] == [("Head", 0, [1.0, 1.0, 1.0])]
    head = next(pr for pr in scene.primitives if pr.name == "Head")
    skin = scene.images[scene.materials[head.material].texture]
    np.testing.assert_array_equal(_png(s.main.textures.png(0)), skin)
    # one coordinate per vertex, the rig's corners' (v up)
    uv = _arrays(s.main.mesh_bytes(), desc["layout"])["uv"].reshape(-1, 2)
    assert uv.shape == (rig.V, 2)
    np.testing.assert_allclose(uv[rig.faces], rig.uvs, atol=1e-6)
    # the eyes (no targets: drawn still) carry the iris image; the untextured meshes none
    props = {p["name"]: p for p in desc["props"]}
    assert {n: p["texture"] for n, p in props.items()} == {
        "Teeth": -1, "EyeLeft": 0, "EyeRight": 0, "Body": -1, "Hair": -1}
    assert all("uv" not in p["layout"] for n, p in props.items() if p["texture"] < 0)
    eye = next(pr for pr in scene.primitives if pr.name == "EyeLeft")
    np.testing.assert_array_equal(_png(s.main.props.png(0)), scene.images[scene.materials[eye.material].texture])
    got = _arrays(s.main.props.data(), props["EyeLeft"]["layout"])["uv"].reshape(-1, 2)
    np.testing.assert_allclose(got, np.stack([eye.uvs[:, 0], 1 - eye.uvs[:, 1]], axis=1), atol=1e-6)
    assert not s.errors


def test_no_textures_without_a_glb_or_with_welded_seams(avatar, tmp_path):
    rig, path = avatar
    npz = blendrig.save(rig, tmp_path / "avatar.npz")
    assert part_textures(npz, rig) is None  # not a glTF file: nothing to read them from
    assert Session(rig, "npz").main.textures is None  # no file at all
    assert "uv" not in Session(rig, "npz").describe()["rigs"][0]["layout"]
    # a vertex whose corners disagree (a seam welded into one vertex) has no one coordinate
    seam = rig.uvs.copy()
    shared = np.bincount(rig.faces.ravel()).argmax()  # a vertex of several faces
    f, c = np.argwhere(rig.faces == shared)[0]
    seam[f, c] += 0.25
    assert vertex_uvs(rig.replace(uvs=seam)) is None
    assert part_textures(path, rig.replace(uvs=seam)) is None
    assert vertex_uvs(rig.replace(uvs=None)) is None  # no coordinates at all


def test_server_serves_each_image_by_index_and_nothing_else(avatar, aiohttp_module, make_rig):
    from blendrig.viewer.server import serve_in_thread

    rig, path = avatar

    async def get(url):
        import aiohttp

        async with aiohttp.ClientSession() as c:
            async with c.get(url) as r:
                return r.status, await r.read(), r.headers.get("Content-Type")

    def run(coro):
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(1) as pool:
            return pool.submit(asyncio.run, coro).result()

    with serve_in_thread(Session(rig, "avatar", path=path)) as srv:
        status, body, kind = run(get(srv.url + "api/rig/0/texture/0.png"))
        assert status == 200 and kind == "image/png" and _png(body).shape[2] == 4
        status, body, kind = run(get(srv.url + "api/rig/0/props/texture/0.png"))
        assert status == 200 and kind == "image/png"
        for bad in ("api/rig/0/texture/1.png", "api/rig/0/texture/x.png", "api/rig/0/texture/-1.png",
                    "api/rig/1/texture/0.png", "api/rig/0/props/texture/3.png"):
            assert run(get(srv.url + bad))[0] == 404, bad
    with serve_in_thread(Session(make_rig(nx=4, ny=3, K=2))) as srv:
        assert run(get(srv.url + "api/rig/0/texture/0.png"))[0] == 404  # a rig without textures
        assert run(get(srv.url + "api/rig/0/props/texture/0.png"))[0] == 404


def _near(img, color, tol=0.06) -> int:
    """Pixels of ``color``'s hue (brightness divided out: the page shades them)."""
    px = img.reshape(-1, 3).astype(float)
    keep = px.sum(1) > 40
    ratio = px[keep] / px[keep].sum(1, keepdims=True)
    return int(np.count_nonzero(np.abs(ratio - color / color.sum()).max(1) < tol))


@pytest.mark.slow
def test_the_page_draws_the_textures_and_a_heat_map_hands_them_back(browser, avatar, tmp_path):
    from .test_browser import _open

    rig, path = avatar
    for opened in _open(browser, Session(rig, "avatar", path=path)):
        page = opened["page"]
        page.wait_for_function("() => blendrig.stage.meshes.every((m) => m.material.every("
                               "(mat) => !mat.map || mat.map.image))", timeout=30_000)
        page.evaluate("blendrig.stage.render(); blendrig.stage.finish()")

        def shot(name):
            out = tmp_path / name
            page.locator("#canvas").screenshot(path=str(out))
            return np.asarray(Image.open(out).convert("RGB"))

        textured = shot("avatar.png")
        assert _near(textured, IRIS) > 40, _near(textured, IRIS)   # the eyes' image (drawn still)
        assert _near(textured, LIPS) > 20, _near(textured, LIPS)   # the head's image: its lips
        page.evaluate("(V) => blendrig.stage.setHeat(0, new Float32Array(V).fill(0.5), 1)", rig.V)
        heat = shot("avatar_heat.png")
        assert _near(heat, LIPS) < _near(textured, LIPS) // 4  # the errors' colours alone
        page.evaluate("blendrig.stage.setHeat(0, null, 0)")
        assert np.abs(shot("avatar_again.png").astype(int) - textured).max() == 0
        # a slider's partial redraw draws the textured faces as a whole frame does
        page.evaluate("blendrig.stage.tolerance = 0")
        page.locator(f'#sliders input[type=range][data-k="{rig.index("jawOpen")}"]').evaluate(
            "(el) => { el.value = 0.7; el.dispatchEvent(new Event('input')); }")
        assert page.evaluate("blendrig.redrawDiff()") == {"partial": True, "diff": 0}
        assert not opened["errors"]
