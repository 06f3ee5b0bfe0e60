"""The VRM files blendrig writes, in a real VRM client: @pixiv/three-vrm 3.5.5 (tools/node,
bundled with three.js by tools/node/vrm-bundle.mjs) in headless Chromium loads the written
.vrm (1.0 and 0.x) of the synthetic web avatar and of the three.js facecap head; each
expression set to 1 poses the mesh as ``blendrig.evaluate`` poses the rig blendrig reads from
the same file (vertex positions read back from the page: morph targets, skinning and node
transforms applied by three.js); its look-at turns the eyes by the mapped angle, to the
avatar's own left for a positive yaw. The Khronos validator passes each written file.
"""

from __future__ import annotations

import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

import blendrig
from blendrig.testing.avatar import build_avatar
from blendrig.io.gltf.motion import _rigid_turn
from blendrig.io.gltf.vrm import LOOK_DEGREES, write_vrm

pytestmark = pytest.mark.slow

NODE = Path(__file__).resolve().parents[2] / "tools" / "node"
ORIGIN = "http://vrm.test"
PAGE = """<!doctype html><meta charset="utf-8"><body><script type="module">
import { THREE, GLTFLoader, VRMLoaderPlugin } from "./vrm.bundle.js";
const v = new THREE.Vector3();
window.vrmTest = {
  async load(url) {
    const loader = new GLTFLoader();
    loader.register((parser) => new VRMLoaderPlugin(parser));
    this.gltf = await loader.loadAsync(url);
    this.vrm = this.gltf.userData.vrm;
    this.vrm.scene.updateMatrixWorld(true);
    return { expressions: this.vrm.expressionManager.expressions.map((e) => e.expressionName),
             metaVersion: this.vrm.meta.metaVersion, lookAt: this.vrm.lookAt.applier.constructor.type };
  },
  positions() {
    const out = [];
    this.vrm.scene.updateMatrixWorld(true);
    this.vrm.scene.traverse((o) => {
      if (!o.isMesh) return;
      const p = o.geometry.attributes.position, a = new Array(3 * p.count);
      for (let i = 0; i < p.count; i++) {
        o.getVertexPosition(i, v).applyMatrix4(o.matrixWorld);
        a[3 * i] = v.x; a[3 * i + 1] = v.y; a[3 * i + 2] = v.z;
      }
      const as = this.gltf.parser.associations.get(o) || {};
      out.push({ mesh: as.meshes, count: p.count, pos: a });
    });
    return out;
  },
  pose(name) {
    const m = this.vrm.expressionManager;
    for (const e of m.expressions) m.setValue(e.expressionName, 0);
    if (name) m.setValue(name, 1.0);
    m.update();
    return this.positions();
  },
  look(yaw, pitch) {
    this.vrm.lookAt.yaw = yaw; this.vrm.lookAt.pitch = pitch;
    this.vrm.lookAt.update(0);
    this.vrm.expressionManager.update();  // an expression look-at sets lookUp/Down/Left/Right
    return this.positions();
  },
};
window.vrmReady = true;
</script>"""


@pytest.fixture(scope="module")
def vrm_bundle(require, tmp_path_factory):
    require(shutil.which("node") is not None, "Node.js (`node`) is not on PATH: three-vrm cannot be bundled")
    require((NODE / "node_modules" / "@pixiv" / "three-vrm").is_dir,
            "@pixiv/three-vrm is not installed (`make test` runs `npm install` in tools/node)")
    out = tmp_path_factory.mktemp("vrm-bundle") / "vrm.bundle.js"
    res = subprocess.run(["node", str(NODE / "vrm-bundle.mjs"), str(out)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return out.read_bytes()


@pytest.fixture(scope="module")
def client(browser, vrm_bundle):
    files = {"/index.html": (PAGE.encode(), "text/html"), "/vrm.bundle.js": (vrm_bundle, "text/javascript")}
    page = browser.new_page(bypass_csp=True)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.route(f"{ORIGIN}/**", lambda route: route.fulfill(
        status=200 if route.request.url[len(ORIGIN):] in files else 404,
        body=files.get(route.request.url[len(ORIGIN):], (b"", "text/plain"))[0],
        content_type=files.get(route.request.url[len(ORIGIN):], (b"", "text/plain"))[1]))
    page.goto(f"{ORIGIN}/index.html")
    page.wait_for_function("() => window.vrmReady === true", timeout=60_000)

    def load(path: Path) -> dict:
        files["/" + path.name] = (path.read_bytes(), "application/octet-stream")
        return page.evaluate("(u) => window.vrmTest.load(u)", f"{ORIGIN}/{path.name}")

    yield page, load, errors
    page.close()


def _rest(rig) -> np.ndarray:
    """The rig as a VRM client shows it with every expression at 0 (the file's default weights
    of the morph targets no expression binds; read_vrm sets the bound ones to 0)."""
    return rig.neutral if rig.default_weights is None else blendrig.evaluate(rig, rig.default_weights)


def _parts(rig, meshes: list[dict], flip) -> list[tuple[slice, int]]:
    """Each rig part and the page mesh that draws it (same vertex count, at rest)."""
    out = []
    rest = _rest(rig)
    for part in rig.parts:
        sl = part.vertices
        hits = [i for i, m in enumerate(meshes) if m["count"] == part.vertex_stop - part.vertex_start
                and np.abs(np.reshape(m["pos"], (-1, 3)) - flip * rest[sl]).max() < 1e-4 * _size(rig)]
        assert len(hits) == 1, f"part {part.name}: no page mesh draws it at rest"
        out.append((sl, hits[0]))
    return out


def _size(rig) -> float:
    return float(np.ptp(rig.neutral, axis=0).max())


def _check_presets(page, rig, written, version: int = 1) -> float:
    """Every written preset at 1 on the page against evaluate; returns the largest error. A 0.x
    avatar faces -z on the page (three-vrm leaves it so); the rig blendrig reads faces +z."""
    flip = np.array([-1.0, 1.0, -1.0]) if version == 0 else np.ones(3)
    base = page.evaluate("() => window.vrmTest.pose(null)")
    parts = _parts(rig, base, flip)
    worst = 0.0
    for name in written:
        got = page.evaluate("(n) => window.vrmTest.pose(n)", name)
        # the client keeps the file's weights of the morph targets no expression binds
        w = np.zeros(rig.K) if rig.default_weights is None else np.array(rig.default_weights, dtype=float)
        w[rig.index(name)] = 1.0
        want = blendrig.evaluate(rig, w)
        moved = 0.0
        for sl, mi in parts:
            g = np.reshape(got[mi]["pos"], (-1, 3))
            worst = max(worst, float(np.abs(g - flip * want[sl]).max()))
            moved = max(moved, float(np.abs(want[sl] - _rest(rig)[sl]).max()))
        assert moved > 1e-3 * _size(rig), f"preset {name} does not move the mesh"
    page.evaluate("() => window.vrmTest.pose(null)")
    return worst


def _eye_turns(page, meshes: list[int], yaw: float, pitch: float, facing: float = 1.0) -> list[tuple[float, float]]:
    """(degrees turned, x movement of the front) of the glTF meshes ``meshes`` (the eyes) on
    the page for a look at (yaw, pitch) from the rest; the front faces z = ``facing``."""
    rest = page.evaluate("() => window.vrmTest.look(0, 0)")
    got = page.evaluate("([y, p]) => window.vrmTest.look(y, p)", [yaw, pitch])
    out = []
    for mi in meshes:
        i = next(k for k, m in enumerate(rest) if m["mesh"] == mi)
        P, Q = np.reshape(rest[i]["pos"], (-1, 3)), np.reshape(got[i]["pos"], (-1, 3))
        front = np.argmax(facing * P[:, 2])
        out.append((_rigid_turn(P, Q - P) or 0.0, float(Q[front, 0] - P[front, 0])))
    page.evaluate("() => window.vrmTest.look(0, 0)")
    return out


def _mesh_index(path, name: str) -> int:
    from blendrig.io.gltf.container import read_container

    doc, _ = read_container(path)
    return next(i for i, m in enumerate(doc["meshes"]) if m.get("name") == name)


@pytest.mark.parametrize("version", [1, 0])
def test_three_vrm_poses_the_avatar_as_evaluate(client, tmp_path, gltf_validator, version):
    page, load, errors = client
    src = build_avatar(tmp_path / "avatar.glb")
    out = write_vrm(src, tmp_path / f"avatar{version}.vrm", version=version)
    gltf_validator(out.path)
    info = load(out.path)
    assert not errors, errors
    assert info["metaVersion"] == str(version)
    assert set(out.presets) <= set(info["expressions"]) and len(out.presets) >= 10
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig = blendrig.load(out.path)
    worst = _check_presets(page, rig, out.presets, version)
    print(f"\navatar VRM {version}: {len(out.presets)} presets, largest |three-vrm - evaluate| {worst:.2e} m")
    assert worst < 2e-6, worst  # float32 on the page
    # look-at: the eye bones turn the eye meshes by the mapped angle (30° gaze -> 30° turn)
    assert info["lookAt"] == "bone" and out.look_at == "bone"
    eyes = [_mesh_index(src, "EyeLeft"), _mesh_index(src, "EyeRight")]
    turns = _eye_turns(page, eyes, 20.0, 0.0, 1.0 if version == 1 else -1.0)
    for deg, dx in turns:
        assert deg == pytest.approx(20.0 * LOOK_DEGREES / LOOK_DEGREES, abs=0.5)  # rangeMap 30° -> 30°
        assert dx > 0 if version == 1 else dx < 0  # to the avatar's own left: +x in 1.0, -x in 0.x (faces -z)
    up = _eye_turns(page, eyes, 0.0, 10.0)
    assert [d for d, _ in up] == pytest.approx([10.0, 10.0], abs=0.5)


@pytest.mark.parametrize("version", [1, 0])
def test_three_vrm_poses_facecap_as_evaluate(client, tmp_path, gltf_validator, facecap_decoded_glb, facecap_glb,
                                             version):
    page, load, errors = client
    out = write_vrm(facecap_decoded_glb, tmp_path / "facecap.vrm", version=version)
    gltf_validator(out.path)
    # the textured original (meshopt, KTX2) converts too; the validator passes it
    gltf_validator(write_vrm(facecap_glb, tmp_path / "facecap_tex.vrm", version=version).path)
    info = load(out.path)
    assert not errors, errors
    assert set(out.presets) == {"aa", "ih", "ou", "ee", "oh", "blink", "blinkLeft", "blinkRight", "lookUp", "lookDown",
                                "lookLeft", "lookRight", "happy", "angry", "sad", "surprised", "relaxed"}
    assert set(out.presets) <= set(info["expressions"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig = blendrig.load(out.path)
    worst = _check_presets(page, rig, out.presets, version)
    print(f"\nfacecap VRM {version}: {len(out.presets)} presets, largest |three-vrm - evaluate| {worst:.2e} "
          f"(face {_size(rig):.3f} across)")
    assert worst < 1e-5 * _size(rig), worst
    assert info["lookAt"] == "bone"  # grp_eyeLeft / grp_eyeRight, the subject's right and left
    # facecap's eye meshes turn with their nodes, to the subject's left
    turns = _eye_turns(page, [0, 1], 20.0, 0.0, 1.0 if version == 1 else -1.0)
    for deg, dx in turns:
        assert deg == pytest.approx(20.0, abs=0.5) and (dx > 0 if version == 1 else dx < 0)


def test_three_vrm_expression_look_at_turns_the_eyes_by_their_shapes(client, tmp_path, gltf_validator):
    """An avatar whose eye-look shapes turn its eye meshes gets an expression look-at: a 15° gaze
    to the left sets lookLeft to 15/30 = 0.5 on the page, which poses the face as evaluate does
    and turns the eyes by half their 20° shapes."""
    page, load, errors = client
    src = build_avatar(tmp_path / "avatar.glb", eye_look=20.0)
    out = write_vrm(src, tmp_path / "look.vrm")
    gltf_validator(out.path)
    info = load(out.path)
    assert not errors, errors
    assert info["lookAt"] == "expression" and out.look_at == "expression"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig = blendrig.load(out.path)
    eyes = [_mesh_index(src, "EyeLeft"), _mesh_index(src, "EyeRight")]
    for deg, dx in _eye_turns(page, eyes, 15.0, 0.0):
        assert deg == pytest.approx(10.0, abs=0.3) and dx > 0
    got = page.evaluate("() => window.vrmTest.look(15, 0)")
    w = np.zeros(rig.K)
    w[rig.index("lookLeft")] = 0.5
    want = blendrig.evaluate(rig, w)
    sl, mi = _parts(rig, page.evaluate("() => window.vrmTest.look(0, 0)"), np.ones(3))[0]
    assert np.abs(np.reshape(got[mi]["pos"], (-1, 3)) - want[sl]).max() < 2e-6
    page.evaluate("() => window.vrmTest.look(0, 0)")
