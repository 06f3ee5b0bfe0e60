"""A glb's meshes that are not the rig's (facecap's eyes and teeth have no morph targets) go to
the page with the rig, placed by the file's scene in the rig's frame and units; rigs from other
formats get none; a scene that does not put the rig where it is is said, not drawn wrong."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

import blendrig
from blendrig.viewer import Session
from blendrig.viewer.props import scene_props


def _props(session, i=0):
    """{name: (positions (V, 3), faces (M, 3))} from the bytes the page gets."""
    view = session.rigs[i]
    data = view.props.data()
    out = {}
    for p in view.describe(i)["props"]:
        a = {k: np.frombuffer(data, "<u4" if kind == "uint32" else "<f4", size, off)
             for k, (off, size, kind) in p["layout"].items()}
        assert a["positions"].size == 3 * p["V"] and a["faces"].size == 3 * p["M"]
        normals = a["normals"].reshape(-1, 3)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-4)
        out[p["name"]] = (a["positions"].reshape(-1, 3), a["faces"].reshape(-1, 3))
    return out


@pytest.fixture(scope="module")
def facecap(facecap_glb):
    with pytest.warns(UserWarning, match="KHR_texture_basisu"):
        return blendrig.load(facecap_glb), facecap_glb


def test_facecap_eyes_and_teeth_are_sent_in_place(facecap):
    rig, path = facecap
    s = Session(rig, "facecap", path=path)
    desc = s.describe()["rigs"][0]
    assert [(p["name"], p["V"], p["M"], p["color"]) for p in desc["props"]] == [
        ("eyeLeft", 530, 960, None), ("eyeRight", 530, 960, None), ("teeth", 614, 1090, None)]
    assert [p["name"] for p in desc["parts"]] == ["head"] and not s.errors
    props = _props(s)
    lo, hi = rig.neutral.min(axis=0), rig.neutral.max(axis=0)
    mid = (lo + hi) / 2
    eyes = [props[n][0].mean(axis=0) for n in ("eyeLeft", "eyeRight")]
    for c in eyes + [props["teeth"][0].mean(axis=0)]:
        assert np.all(c > lo) and np.all(c < hi), c  # inside the head's box
    # one eye each side of the head's mid-plane, mirror images of each other (the file puts
    # them 6.6 cm apart at its scale), level, in the face's front half, above the teeth
    (l, r), width = eyes, hi[0] - lo[0]
    assert (l[0] - mid[0]) * (r[0] - mid[0]) < 0 and abs(l[0] - r[0]) > 0.25 * width
    assert abs((l[0] + r[0]) / 2 - mid[0]) < 0.05 * width and abs(l[1] - r[1]) < 0.05 * width
    teeth = props["teeth"][0].mean(axis=0)
    assert abs(teeth[0] - mid[0]) < 0.05 * width and teeth[1] < min(l[1], r[1])
    assert min(l[2], r[2], teeth[2]) > mid[2]
    # each eyeball sits in its socket: the head's vertices nearest its centre ring it closely
    for c, (p, _) in zip(eyes, (props["eyeLeft"], props["eyeRight"])):
        radius = np.linalg.norm(p - c, axis=1).max()
        nearest = np.sort(np.linalg.norm(rig.neutral - c, axis=1))[:20]
        assert nearest.max() < 1.3 * radius, (nearest.max(), radius)


def test_other_formats_and_compare_rigs(facecap, tmp_path):
    rig, path = facecap
    small = rig.in_units("cm")  # the same head in cm, from an npz: no other meshes in it
    blendrig.save(small, tmp_path / "small.npz")
    assert scene_props(tmp_path / "small.npz", small) is None  # only a glb has other meshes
    s = Session(small, "small", path=tmp_path / "small.npz",
                compare=[("facecap.glb", rig, path), ("no path", rig)])
    d = s.describe()["rigs"]
    assert d[0]["props"] == [] and d[2]["props"] == []
    # the compare rig came into the main rig's cm: its eyes too, on its converted head
    assert s.compares[0].rig.units == "cm" and [p["name"] for p in d[1]["props"]] == ["eyeLeft", "eyeRight", "teeth"]
    eye = _props(s, 1)["eyeLeft"][0]
    want = scene_props(path, rig).positions[0] * 100
    np.testing.assert_allclose(eye, want, rtol=1e-6, atol=1e-5)
    assert not [e for e in s.errors if "other meshes" in e]


def test_a_misplaced_scene_is_said(facecap):
    rig, path = facecap
    moved = rig.replace(neutral=rig.neutral + [0.0, 0.1, 0.0])  # not the file's head any more
    s = Session(moved, "facecap", path=path)
    assert s.main.props is None and s.describe()["rigs"][0]["props"] == []
    assert any("drawn without the file's other meshes" in e and "head" in e for e in s.errors), s.errors
    with pytest.raises(blendrig.BlendrigError, match=r"places head 0\.1 m away"):
        scene_props(path, moved)


def test_props_over_http(facecap, aiohttp_module):
    import aiohttp

    from blendrig.viewer.server import serve_in_thread

    rig, path = facecap

    async def get(url):
        async with aiohttp.ClientSession() as c:
            async with c.get(url) as r:
                return r.status, await r.read()

    from concurrent.futures import ThreadPoolExecutor

    srv = serve_in_thread(Session(rig, "facecap", path=path, compare=[("again", rig)]))
    try:
        with ThreadPoolExecutor(1) as pool:  # a loop of its own (a Playwright page may hold this one's)
            ok, body = pool.submit(asyncio.run, get(srv.url + "api/rig/0/props.bin")).result()
            none = pool.submit(asyncio.run, get(srv.url + "api/rig/1/props.bin")).result()[0]
            past = pool.submit(asyncio.run, get(srv.url + "api/rig/2/props.bin")).result()[0]
    finally:
        srv.close()
    assert ok == 200 and len(body) == (530 * 2 + 614) * 24 + (960 * 2 + 1090) * 12
    assert none == 404 and past == 404
