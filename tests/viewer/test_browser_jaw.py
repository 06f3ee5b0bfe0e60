"""The viewer poses a hybrid rig (paper 001 §3.4): the synthetic avatar's jaw bone driven by
jawOpen, skinned after the blendshapes by the page (rigmath.js jointMotions / skinPose), in
Node and in headless Chromium, equal to blendrig.evaluate."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

import blendrig
from blendrig.testing.avatar import build_avatar
from blendrig.io.gltf.jaw import set_joint_driver
from blendrig.skinning import Joint, Skin
from blendrig.viewer.session import Session

from .test_browser import _open, _slider
from .test_session import STATIC


@pytest.fixture(scope="module")
def hybrid(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("jaw_view")
    src = build_avatar(tmp / "avatar.glb", jaw_bone=True)
    out = set_joint_driver(src, tmp / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x",
                           knots=(0.0, 0.5, 1.0), angles=(0.0, 8.0, 22.0))["output"]
    return blendrig.load(out)


def _two_joint_rig(rig):
    """The avatar's jaw plus a chin joint under it turned by mouthSmile_L (a parent chain)."""
    s = np.zeros((rig.V, 2))
    s[:, 0] = rig.skin.weights[:, 0]
    chin = (rig.neutral[:, 1] < 1.64) & (rig.neutral[:, 2] > 0.05)
    s[chin, 1] = 0.3
    s[chin, 0] = np.minimum(s[chin, 0], 0.7)
    j = rig.skin.joints[0]
    return rig.replace(skin=Skin((j, Joint("Chin", "mouthSmile_L", (0.0, 1.62, 0.06), (0.2, 1.0, 0.0), (0, 1), (0, -14),
                                           parent="Jaw")), s))


def test_rigmath_js_skins_as_evaluate(hybrid, require, tmp_path):
    node = shutil.which("node")
    require(node is not None, "Node.js (`node`) is not on PATH: rigmath.js cannot be checked")
    for rig in (hybrid, _two_joint_rig(hybrid)):
        s = Session(rig)
        desc = s.describe()["rigs"][0]
        assert desc["skin"]["joints"][0]["target"] == rig.index("jawOpen") and not desc["linear"]
        (tmp_path / "rig.bin").write_bytes(s.main.mesh_bytes())
        rng = np.random.default_rng(2)
        W = [rng.uniform(0, 1, rig.K)]
        for k, v in ((rig.index("jawOpen"), 0.3), (rig.index("jawOpen"), 1.2), (rig.index("mouthSmile_L"), 0.9)):
            W.append(W[-1].copy())
            W[-1][k] = v  # one slider at a time: the incremental sum, then the skin
        W = np.array(W + [np.zeros(rig.K)])
        script = tmp_path / "skin.mjs"
        script.write_text(
            f"import {{ expandWeights, Poser }} from {json.dumps((STATIC / 'rigmath.js').as_uri())};\n"
            "import { readFileSync } from 'node:fs';\n"
            f"const rig = {json.dumps(desc)}; const W = {json.dumps(W.tolist())};\n"
            f"const file = readFileSync({json.dumps(str(tmp_path / 'rig.bin'))});\n"
            "const buf = file.buffer.slice(file.byteOffset, file.byteOffset + file.byteLength);\n"
            "const L = rig.layout, f32 = ([o, n]) => new Float32Array(buf, o, n), u32 = ([o, n]) => new Uint32Array(buf, o, n);\n"
            "const terms = L.deltas ? { deltas: f32(L.deltas) } : { starts: u32(L.delta_starts), ids: u32(L.delta_ids), values: f32(L.delta_values) };\n"
            "const poser = new Poser(f32(L.neutral), terms, rig.terms.length, rig.skin);\n"
            "const out = Float32Array.from(f32(L.neutral)), P = []; let movedOk = true;\n"
            "for (const w of W) { const before = Float32Array.from(out), n = poser.set(expandWeights(rig, w), out, w, rig.muted);"
            " const ids = new Set(poser.moved.subarray(0, n));"
            " for (let v = 0; v < rig.V; v++) { const ch = [0, 1, 2].some((c) => out[3 * v + c] !== before[3 * v + c]);"
            " if (ch !== ids.has(v)) movedOk = false; }"
            " P.push(Array.from(out)); }\n"
            "console.log(JSON.stringify({ P, movedOk }));\n")
        res = subprocess.run([node, str(script)], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        got = json.loads(res.stdout)
        assert got["movedOk"]  # the moved list is exactly the vertices that changed
        want = blendrig.evaluate(rig, W)
        np.testing.assert_allclose(np.array(got["P"]).reshape(want.shape), want, atol=2e-6)
        # the skin matters: without it the page would be millimetres off
        assert np.abs(want - blendrig.evaluate(rig.replace(skin=None), W)).max() > 2e-3


@pytest.mark.slow
def test_the_page_poses_the_hybrid_jaw_as_evaluate(browser, hybrid):
    for view in _open(browser, Session(hybrid, "hybrid")):
        page = view["page"]
        assert page.evaluate("blendrig.posedOn()") == "cpu"
        # the harness reads positions back by drawing the mesh's points through its index: a
        # vertex on no face (the sphere's seam poles) is not drawn
        drawn = np.unique(hybrid.faces)
        for name, v in (("jawOpen", 0.35), ("mouthSmile_L", 0.6), ("jawOpen", 0.9)):
            _slider(page, hybrid.index(name), v)
            w = np.array(page.evaluate("blendrig.weights()"))
            got = np.array(page.evaluate("blendrig.positions(0)"), np.float32).reshape(-1, 3)
            want = blendrig.evaluate(hybrid, w, dtype=np.float32)
            np.testing.assert_allclose(got[drawn], want[drawn], atol=2e-6)
        assert w[hybrid.index("jawOpen")] == pytest.approx(0.9)
        assert np.abs(want - blendrig.evaluate(hybrid.replace(skin=None), w)).max() > 5e-3
        assert not view["errors"]


@pytest.mark.slow
def test_the_gpu_path_hands_a_hybrid_rig_to_the_cpu(browser, hybrid):
    for view in _open(browser, Session(hybrid, "hybrid"), query="?pose=gpu"):
        page = view["page"]
        assert page.evaluate("blendrig.posedOn()") == "cpu"  # three's morph path has no skin
        _slider(page, hybrid.index("jawOpen"), 0.7)
        w = np.array(page.evaluate("blendrig.weights()"))
        got = np.array(page.evaluate("blendrig.positions(0)"), np.float32).reshape(-1, 3)
        drawn = np.unique(hybrid.faces)
        np.testing.assert_allclose(got[drawn], blendrig.evaluate(hybrid, w, dtype=np.float32)[drawn], atol=2e-6)


def test_pins_on_a_hybrid_rig_solve_through_the_jaw(hybrid):
    """Pin-and-drag on the hybrid avatar is the nonlinear fit through the skin (solve_weights on
    the pinned vertices, l2 toward the start), and meets chin pins better than the
    blendshape-only Manipulator does on the face the page draws."""
    import warnings

    from blendrig.solve import SolveWarning, solve_weights
    from blendrig.solve.manipulate import Manipulator, default_l2
    from blendrig.viewer.protocol import Client, handle

    rig = hybrid
    client = Client(Session(rig))
    w0 = np.zeros(rig.K)
    ids = [int(v) for v in np.flatnonzero(rig.skin.weights[:, 0] > 0.5)[:4]]
    [pinned] = handle(client, {"type": "pin", "seq": 1, "weights": w0.tolist(), "vertex_ids": ids, "l2_scale": 0.01})
    truth = w0.copy()
    truth[rig.index("jawOpen")] = 0.7
    y = blendrig.evaluate(rig, truth)[ids]  # the chin where an open jaw puts it
    [ans] = handle(client, {"type": "drag", "seq": 2, "positions": y.tolist()})
    l2 = 0.01 * default_l2(Session(rig).linear_rig())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveWarning)
        want = solve_weights(rig, y, vertex_ids=ids, l2=l2, l2_target=w0).weights
    np.testing.assert_allclose(ans["weights"], want, atol=1e-8)
    err = np.linalg.norm(blendrig.evaluate(rig, ans["weights"])[ids] - y, axis=1)
    plain = Manipulator(rig.replace(skin=None), l2=l2, weights=w0).pin(ids)
    err_plain = np.linalg.norm(blendrig.evaluate(rig, plain.drag(y))[ids] - y, axis=1)
    assert err.max() < 0.2 * err_plain.max(), (err, err_plain)
