"""The viewer's server side without a browser: the page's data reproduces blendrig.evaluate,
drags are Manipulator's solves, bad messages are refused with a reason, exports read back."""

from __future__ import annotations

import json
import shutil
import subprocess
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

import blendrig
from blendrig.evaluate import expand_weights
from blendrig.solve.manipulate import Manipulator, default_l2
from blendrig.viewer.protocol import Client, handle
from blendrig.viewer.session import Session, region_of

STATIC = Path(__file__).resolve().parents[2] / "src" / "blendrig" / "viewer" / "static"


def _arrays(session, i=0):
    view = session.rigs[i]
    data = view.mesh_bytes()
    out = {}
    for key, (offset, size, kind) in view.describe(i)["layout"].items():
        out[key] = np.frombuffer(data, "<u4" if kind == "uint32" else "<f4", size, offset)
    return out


def _deltas(a, n, V):
    """(n, 3V) float32 deltas from the page's arrays, sent dense or as each term's moved vertices."""
    if "deltas" in a:
        return a["deltas"].reshape(n, 3 * V)
    D = np.zeros((n, V, 3), np.float32)
    starts = a["delta_starts"]
    for j in range(n):
        e = slice(starts[j], starts[j + 1])
        D[j, a["delta_ids"][e]] = a["delta_values"].reshape(-1, 3)[e]
    return D.reshape(n, 3 * V)


def test_page_data_sums_to_evaluate(sent):
    """neutral + derived weights @ deltas, as the page sums them, is evaluate (float32), with
    the deltas sent dense or sparse (only exact zeros left out)."""
    planted, layout = sent
    s = Session(planted)
    a = _arrays(s)
    desc = s.describe()["rigs"][0]
    assert len(desc["terms"]) == planted.K + 1 + 2 and desc["muted"][-1]
    assert np.array_equal(a["faces"].reshape(-1, 3), planted.faces)
    assert ("deltas" in a) == (layout == "dense")
    if layout == "sparse":  # the base targets' unmoved half is left out, the rest is all there
        assert a["delta_ids"].size == planted.K * (planted.V // 2) + 3 * planted.V
    D = _deltas(a, len(desc["terms"]), planted.V)
    for w in np.random.default_rng(1).uniform(-0.2, 1.3, (4, planted.K)):
        f = a["neutral"] + (expand_weights(planted, w).astype(np.float32) @ D)
        ref = blendrig.evaluate(planted, w)
        np.testing.assert_allclose(f.reshape(-1, 3), ref, atol=1e-5)
    # the muted target moves nothing, the in-between knot moves the shape off the linear path
    assert np.allclose(blendrig.evaluate(planted, np.eye(planted.K)[-1]), planted.neutral)


def _rigmath(require, tmp_path, call: str, desc: dict, W: np.ndarray) -> np.ndarray:
    """``call`` (a JS expression of ``rig`` and one weight row ``w``) of static/rigmath.js, run
    in Node on every row of W."""
    node = shutil.which("node")
    require(node is not None, "Node.js (`node`) is not on PATH: rigmath.js cannot be checked")
    fn = call.split("(")[0]
    script = tmp_path / f"{fn}.mjs"
    script.write_text(
        f"import {{ {fn} }} from {json.dumps((STATIC / 'rigmath.js').as_uri())};\n"
        f"const rig = {json.dumps(desc)}; const W = {json.dumps(W.tolist())};\n"
        f"console.log(JSON.stringify(W.map((w) => Array.from({call}))));\n")
    res = subprocess.run([node, str(script)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return np.array(json.loads(res.stdout))


def test_rigmath_js_is_expand_weights(planted, require, tmp_path):
    """static/rigmath.js (what the page runs) against the library, in Node."""
    desc = Session(planted).describe()["rigs"][0]
    W = np.random.default_rng(2).uniform(-0.5, 1.5, (40, planted.K))
    W[:5, 0] = [0.0, 0.4, 1.0, -0.3, 1.7]  # on the knots and beyond both ends
    got = _rigmath(require, tmp_path, "expandWeights(rig, w)", desc, W)
    np.testing.assert_allclose(got, expand_weights(planted, W), atol=1e-12)


def test_rigmath_js_poses_as_evaluate(sent, require, tmp_path):
    """rigmath.js's Poser (the page's CPU pose: one slider at a time updates the sum, many at
    once start it again; deltas dense or sparse) and vertexNormals, in Node, against evaluate
    and vertex_normals."""
    from blendrig.geometry import vertex_normals

    planted, layout = sent
    node = shutil.which("node")
    require(node is not None, "Node.js (`node`) is not on PATH: rigmath.js cannot be checked")
    s = Session(planted)
    desc = s.describe()["rigs"][0]
    (tmp_path / "rig.bin").write_bytes(s.main.mesh_bytes())
    rng = np.random.default_rng(3)
    W = [rng.uniform(-0.2, 1.3, planted.K)]
    for k in (0, 1, 0, 2, 3):  # single sliders: the incremental path (k=0 crosses the knot)
        W.append(W[-1].copy())
        W[-1][k] = rng.uniform(-0.2, 1.3)
    W += [np.zeros(planted.K), rng.uniform(0, 1, planted.K)]  # back to the neutral, a new pose
    W = np.array(W)
    script = tmp_path / "pose.mjs"
    script.write_text(
        f"import {{ expandWeights, Normals, Poser, vertexNormals }} from {json.dumps((STATIC / 'rigmath.js').as_uri())};\n"
        "import { readFileSync } from 'node:fs';\n"
        f"const rig = {json.dumps(desc)}; const W = {json.dumps(W.tolist())};\n"
        f"const file = readFileSync({json.dumps(str(tmp_path / 'rig.bin'))});\n"
        "const buf = file.buffer.slice(file.byteOffset, file.byteOffset + file.byteLength);\n"
        "const L = rig.layout, f32 = ([o, n]) => new Float32Array(buf, o, n);\n"
        "const faces = new Uint32Array(buf, L.faces[0], L.faces[1]);\n"
        "const u32 = ([o, n]) => new Uint32Array(buf, o, n);\n"
        "const terms = L.deltas ? { deltas: f32(L.deltas) } : { starts: u32(L.delta_starts),"
        " ids: u32(L.delta_ids), values: f32(L.delta_values) };\n"
        f"if (!L.{'deltas' if layout == 'dense' else 'delta_ids'}) throw new Error('layout');\n"
        "const poser = new Poser(f32(L.neutral), terms, rig.terms.length);\n"
        "const out = new Float32Array(3 * rig.V), nrm = new Float32Array(3 * rig.V), P = [], N = [];\n"
        "const normals = new Normals(faces, rig.V), kept = normals.all(out, new Float32Array(3 * rig.V));\n"
        "let same = true, movedOk = true;\n"
        "for (const w of W) { const before = Float32Array.from(out), n = poser.set(expandWeights(rig, w), out);"
        " if (!n) throw new Error('no change');"
        " const ids = new Set(poser.moved.subarray(0, n));"  # exactly the vertices that changed
        " for (let v = 0; v < rig.V; v++) { const ch = [0, 1, 2].some((c) => out[3 * v + c] !== before[3 * v + c]);"
        " if (ch !== ids.has(v)) movedOk = false; }"
        " normals.update(out, poser.moved, n, kept);"  # kept up to date = made from scratch
        " const fresh = new Normals(faces, rig.V).all(out, new Float32Array(3 * rig.V));"
        " if (kept.some((x, i) => x !== fresh[i])) same = false;"
        " P.push(Array.from(out)); N.push(Array.from(vertexNormals(out, faces, nrm))); }\n"
        "const last = W[W.length - 1].slice(); last[rig.K - 1] += 0.5;  // the muted target\n"
        "const again = poser.set(expandWeights(rig, last), out);\n"
        "console.log(JSON.stringify({ P, N, again, same, movedOk }));\n")
    res = subprocess.run([node, str(script)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout)
    assert got["again"] == 0  # a muted target's slider changes no term: nothing to upload
    assert got["movedOk"] and got["same"]  # the moved vertices; updated normals = a full pass
    want = blendrig.evaluate(planted, W)
    np.testing.assert_allclose(np.array(got["P"]).reshape(want.shape), want, atol=2e-6)
    assert np.allclose(np.array(got["P"][-2]).reshape(-1, 3), planted.neutral.astype(np.float32), atol=0)
    np.testing.assert_allclose(np.array(got["N"]).reshape(want.shape), vertex_normals(want, planted.faces),
                               atol=1e-5)


def test_drag_is_manipulator(make_rig):
    rig = make_rig(nx=6, ny=5, K=4, seed=4)
    client = Client(Session(rig))
    w0 = [0.1, 0.0, 0.3, 0.0]
    [pinned] = handle(client, {"type": "pin", "seq": 1, "weights": w0, "vertex_ids": [3, 17], "l2_scale": 0.5})
    target = (np.array(pinned["positions"]) + [[0.05, -0.02, 0.1], [0, 0, 0]]).tolist()
    [ans] = handle(client, {"type": "drag", "seq": 2, "positions": target})
    m = Manipulator(rig, l2=0.5 * default_l2(rig), weights=w0).pin([3, 17])
    np.testing.assert_allclose(pinned["positions"], m.current_positions())
    np.testing.assert_allclose(ans["weights"], m.drag(target), atol=1e-12)
    assert ans["seq"] == 2 and not np.allclose(ans["weights"], w0)
    [rel] = handle(client, {"type": "release", "seq": 3})
    assert rel["weights"] == ans["weights"]


BAD = [
    ({"type": "frob"}, r"type must be one of"),
    ([1, 2], r"must be a JSON object"),
    ({"type": "pin", "weights": [0] * 4, "vertex_ids": [99], "l2_scale": 1}, r"vertex indices 0\.\.29"),
    ({"type": "pin", "weights": [0] * 3, "vertex_ids": [1]}, r"weights must be a list of 4 numbers; got 3"),
    ({"type": "pin", "weights": [0, 0, "x", 0], "vertex_ids": [1]}, r"non-number"),
    ({"type": "pin", "weights": [0] * 4, "vertex_ids": [1, 1]}, r"must not repeat"),
    ({"type": "pin", "weights": [0] * 4, "vertex_ids": list(range(65))}, r"1 to 64"),
    ({"type": "pin", "weights": [0] * 4, "vertex_ids": [1], "l2_scale": -1}, r"l2_scale must be a number in"),
    ({"type": "drag", "positions": [[0, 0, 0]]}, r"drag before pin"),
    ({"type": "heat", "rig": 0, "weights": [0] * 4}, r"must name a compare rig"),
    ({"type": "heat", "rig": 7, "weights": [0] * 4}, r"rig must be an index 0\.\.0"),
    ({"type": "new_target", "name": "a b<script>", "weights": [0] * 4}, r"name must be 1 to 64"),
    ({"type": "new_target", "name": "t0", "weights": [0] * 4}, r"already has a target named 't0'"),
    ({"type": "save"}, r"no --save path"),
    ({"type": "ping", "seq": -1}, r"seq must be an integer"),
]


@pytest.mark.parametrize("msg,match", BAD, ids=[b[1][:30] for b in BAD])
def test_bad_message_is_refused(msg, match, make_rig):
    client = Client(Session(make_rig(nx=6, ny=5, K=4)))
    with pytest.raises(blendrig.BlendrigError, match=match):
        handle(client, msg)


def test_positions_must_match_the_pins(make_rig):
    client = Client(Session(make_rig(nx=6, ny=5, K=4)))
    handle(client, {"type": "pin", "weights": [0] * 4, "vertex_ids": [1, 2]})
    for bad in ([[0, 0, 0]], [[0, 0, 0], [0, 0]], [[0, 0, 0], [0, 0, float("nan")]]):
        with pytest.raises(blendrig.BlendrigError, match=r"positions must be"):
            handle(client, {"type": "drag", "positions": bad})


def test_heat_and_compare_mapping(make_rig):
    rig = make_rig(nx=6, ny=5, K=3, seed=1)
    other = rig.replace(deltas=rig.deltas * 0.5).reordered(rig.names[::-1])
    s = Session(rig, compare=[("half", other), ("broken.glb", blendrig.FormatError("broken.glb", "not a glTF"))])
    assert len(s.rigs) == 2 and "broken.glb" in s.errors[0]
    w = [0.2, 0.7, 0.1]
    [msg] = handle(Client(s), {"type": "heat", "seq": 9, "rig": 1, "weights": w})
    kind, seq, index = struct.unpack("<3I", msg[:12])
    err = np.frombuffer(msg[12:], "<f4")
    want = np.linalg.norm(blendrig.evaluate(rig, w) - blendrig.evaluate(rig, np.array(w) * 0.5), axis=1)
    assert (kind, seq, index) == (1, 9, 1)
    np.testing.assert_allclose(err, want, rtol=1e-5, atol=1e-7)


def test_new_target_and_exports_read_back(planted, tmp_path):
    s = Session(planted, save_path=tmp_path / "saved.npz")
    w = [0.3, 0.8, 0.5, 0.0, 0.0]
    client = Client(s)
    [ans] = handle(client, {"type": "new_target", "seq": 4, "name": "mix1", "weights": w})
    assert ans["type"] == "rig_changed" and s.version == 1 and s.main.rig.names[-1] == "mix1"
    rig = s.main.rig
    np.testing.assert_allclose(blendrig.evaluate(rig, np.eye(rig.K)[-1]), blendrig.evaluate(planted, w), atol=1e-9)
    [saved] = handle(client, {"type": "save", "seq": 5})
    assert blendrig.load(saved["path"]).names == rig.names
    name, data = s.write("pose", "csv", [w + [1.0]])
    (tmp_path / name).write_bytes(data)
    anim = blendrig.load_weights(tmp_path / name)
    np.testing.assert_allclose(anim.weights[0], w + [1.0], atol=1e-6)
    name, data = s.write("session", "glb", [w + [0.0], [0.0] * 5 + [1.0]], fps=2.0)
    (tmp_path / name).write_bytes(data)
    back = blendrig.load(tmp_path / name)
    assert back.names == rig.names
    anim = blendrig.load_weights(tmp_path / name)
    # keys are added where a slider crosses an in-between knot; the poses stay at 0 s and 0.5 s
    np.testing.assert_allclose(anim.times[[0, -1]], [0, 0.5], atol=1e-6)
    np.testing.assert_allclose(anim.weights[[0, -1]], [w + [0.0], [0.0] * 5 + [1.0]], atol=1e-5)
    with pytest.raises(blendrig.BlendrigError, match=r"a pose export takes one pose"):
        s.write("pose", "glb", [w + [0], w + [0]])
    with pytest.raises(blendrig.BlendrigError, match=r"format"):
        s.write("pose", "obj", [w + [0]])


def test_regions():
    assert [region_of(n) for n in ("eyeBlink_L", "browDown_R", "jawOpen", "mouthSmile_L", "cheekSquint_L",
                                   "noseSneer_L", "tongueOut", "PupilDilate_L", "custom")] == \
        ["eyes", "brows", "jaw", "mouth", "cheeks", "nose", "tongue", "eyes", "other"]


def test_captured_sequence_beside_the_rig(make_rig):
    from blendrig.io.sequence import Sequence

    rig = make_rig(nx=6, ny=5, K=3, seed=1)
    W = np.random.default_rng(3).uniform(0, 1, (4, 3))
    frames = blendrig.evaluate(rig, W) + 0.01
    s = Session(rig, sequences=[("capture.npz", Sequence(frames, np.arange(4) / 10)),
                                ("short.npz", Sequence(frames[:, :5]))])
    assert "short.npz: 5 vertices per frame" in s.errors[0]
    desc = s.describe()
    assert desc["rigs"][1]["sequence"] == {"frames": 4} and desc["animation"]["weights"] is False
    assert desc["animation"]["times"] == [0, 0.1, 0.2, 0.3]
    client = Client(s)
    [msg] = handle(client, {"type": "frame", "seq": 3, "rig": 1, "frame": 9})  # past the end: the last
    assert struct.unpack("<3I", msg[:12]) == (2, 3, 1)
    np.testing.assert_allclose(np.frombuffer(msg[12:], "<f4").reshape(-1, 3), frames[3], atol=1e-6)
    [msg] = handle(client, {"type": "heat", "seq": 4, "rig": 1, "frame": 2, "weights": W[2].tolist()})
    np.testing.assert_allclose(np.frombuffer(msg[12:], "<f4"), np.full(rig.V, 0.01 * np.sqrt(3)), rtol=1e-4)
    with pytest.raises(blendrig.BlendrigError, match=r"frame must be an integer >= 0"):
        handle(client, {"type": "frame", "rig": 1, "frame": -1})
    with pytest.raises(blendrig.BlendrigError, match=r"is a rig, not a captured sequence"):
        handle(client, {"type": "frame", "rig": 0, "frame": 0})


def test_rigmath_js_drive_is_rig_drive(planted, require, tmp_path):
    """The page's driven sliders (rigmath.js driveWeights) follow rig.drive, limits included."""
    rig = planted.with_driver("t3", {"bias": 0.1, "linear": [["t1", 0.5]], "pairs": [["t0", "t2", 0.25]]})
    rig = rig.with_driver("t1", {"linear": [["t0", 2.0]]})  # t3 reads t1 as given, not driven
    assert rig.drivers["t3"].products == (("t0", "t2", 0.25),)  # rig files call them "pairs"
    desc = Session(rig).describe()["rigs"][0]
    W = np.random.default_rng(4).uniform(-0.5, 1.5, (20, rig.K))
    got = _rigmath(require, tmp_path, "driveWeights(rig, w.slice())", desc, W)
    np.testing.assert_allclose(got, rig.drive(W), atol=1e-12)
    assert (got[:, 1] == 1.0).any() and not np.allclose(got, W)  # clipped to the limit; driven


def test_pins_on_a_nonlinear_rig_solve_through_it(planted):
    """A rig with an in-between and combinations: pin and drag are the library's nonlinear fit
    (solve_weights on the pinned vertices, l2 toward the starting pose), which meets the pins
    better than the linear part's Manipulator does on the real face."""
    from blendrig.solve import SolveWarning, solve_weights

    client = Client(Session(planted))
    w0 = [0.3, 0.2, 0.0, 0.1, 0.0]
    ids = [4, 17, 23]
    [pinned] = handle(client, {"type": "pin", "seq": 1, "weights": w0, "vertex_ids": ids, "l2_scale": 0.01})
    np.testing.assert_allclose(pinned["positions"], blendrig.evaluate(planted, w0)[ids], atol=1e-12)
    y = np.array(pinned["positions"]) + [[0.0, -0.3, 0.1], [0.1, 0, 0], [0, 0, 0]]
    [ans] = handle(client, {"type": "drag", "seq": 2, "positions": y.tolist()})
    l2 = 0.01 * default_l2(Session(planted).linear_rig())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveWarning)  # a few pins may leave weights to l2
        want = solve_weights(planted, y, vertex_ids=ids, l2=l2, l2_target=w0).weights
    np.testing.assert_allclose(ans["weights"], want, atol=1e-8)
    err = np.linalg.norm(blendrig.evaluate(planted, ans["weights"])[ids] - y, axis=1)
    np.testing.assert_allclose(ans["pin_error"], err, atol=1e-12)
    lin = Session(planted).linear_rig()
    m = Manipulator(lin, l2=l2, weights=w0).pin(ids)
    err_lin = np.linalg.norm(blendrig.evaluate(planted, m.drag(y))[ids] - y, axis=1)
    assert err.sum() < err_lin.sum()
    [rel] = handle(client, {"type": "release", "seq": 3})
    np.testing.assert_allclose(rel["weights"], want, atol=1e-8)


def _drag_to(rig, truth, ids):
    """A DrivenPins drag from the rig's driven zero pose to the pins where ``truth`` has them:
    (session, weights, pin targets, start pose), the start checked and the drag converged."""
    from blendrig.viewer.pins import DrivenPins

    y = blendrig.evaluate(rig, truth)[ids]
    w0 = rig.drive(np.zeros(rig.K))
    m = DrivenPins(rig, l2=1e-10).set_weights(w0).pin(ids)
    np.testing.assert_allclose(m.current_positions(), blendrig.evaluate(rig, w0)[ids], atol=1e-12)
    w = m.drag(y)
    assert m.converged_
    return m, w, y, w0


DRIVER = {"bias": 0.1, "linear": [["t1", 0.5]], "pairs": [["t0", "t2", 0.25]]}


@pytest.mark.parametrize("kind", ["linear", "nonlinear"])
def test_pins_with_a_driver_solve_the_driven_face(kind, make_rig, planted):
    """Pins placed on a known pose of a rig with a driver (t3 follows t0, t1, t2): the drag
    recovers a pose whose driven face (evaluate after rig.drive, as the page draws it) meets
    the pins; the driven slider solved as a free one (the old way) misses them once driven."""

    base = make_rig(nx=6, ny=5, K=5, seed=3, units="cm") if kind == "linear" else planted
    rig = base.with_driver("t3", DRIVER)
    # t0 below the planted in-between's knot (0.4): the drag from 0 stays on that segment
    truth = rig.drive(np.array([0.3, 0.4, 0.6, 0.0, 0.0]))
    assert truth[3] == pytest.approx(0.1 + 0.2 + 0.25 * 0.18)
    ids = [1, 4, 9, 13, 17, 22, 26, 29]
    m, w, y, w0 = _drag_to(rig, truth, ids)
    np.testing.assert_allclose(w, truth, atol=1e-6)
    np.testing.assert_allclose(blendrig.evaluate(rig, w)[ids], y, atol=1e-7)
    np.testing.assert_array_equal(w, rig.drive(w))  # the driven slider is its driver's value
    # one pin (3 coordinates, 3 free sliders), through the page's messages: met by the driven
    # face; with t3 solved as a free slider and then driven by the page, missed
    errors = []
    for r in (rig, rig.with_driver("t3", None)):
        client = Client(Session(r))
        handle(client, {"type": "pin", "seq": 1, "weights": w0.tolist(), "vertex_ids": [13], "l2_scale": 1e-4})
        [ans] = handle(client, {"type": "drag", "seq": 2, "positions": y[3:4].tolist()})
        shown = rig.drive(np.array(ans["weights"]))  # what the page draws
        errors.append(np.linalg.norm(blendrig.evaluate(rig, shown)[13] - y[3]))
        if r is rig:
            np.testing.assert_allclose(ans["pin_error"], [errors[0]], atol=1e-12)
    assert errors[0] < 1e-4 and errors[1] > 100 * errors[0], errors


def test_driven_pins_follow_clipped_and_chained_drivers(make_rig):
    """A driver past its slider limit holds there (it reads nothing in the solve); a driver
    reading a driven target reads it as the drag's start has it (rig.drive's rule)."""
    from blendrig.viewer.pins import DrivenPins

    rig = make_rig(nx=6, ny=5, K=4, seed=6).with_driver("t3", {"linear": [["t0", 3.0]]}) \
        .with_driver("t2", {"bias": 0.2, "linear": [["t3", 0.5], ["t1", 0.5]]})
    w0 = np.array([0.0, 0.0, 0.0, 0.4])  # t2 reads t3 = 0.4 however t0 moves
    truth = rig.drive(np.array([0.6, 0.3, 0.0, 0.4]))
    assert truth[3] == 1.0 and truth[2] == pytest.approx(0.2 + 0.2 + 0.15)  # clipped; chained
    ids = list(range(0, 30, 3))
    y = blendrig.evaluate(rig, truth)[ids]
    m = DrivenPins(rig, l2=1e-10).set_weights(w0).pin(ids)
    w = m.drag(y)
    np.testing.assert_allclose(blendrig.evaluate(rig, w)[ids], y, atol=1e-7)
    assert w[3] == 1.0 and w[0] >= 1 / 3 - 1e-9 and w[1] == pytest.approx(0.3, abs=1e-7)
    m.commit()
    np.testing.assert_allclose(m.weights0_, w)
    with pytest.raises(blendrig.BlendrigError, match=r"positions must be 10 finite points"):
        m.drag(y[:3])
    with pytest.raises(blendrig.BlendrigError, match=r"needs a rig with drivers"):
        DrivenPins(make_rig(), l2=1.0)
    with pytest.raises(blendrig.BlendrigError, match=r"l2 must be a finite number > 0"):
        DrivenPins(rig, l2=0.0)


def test_warm_solver_loads_the_drag_kernel():
    """`blendrig view` loads the drags' compiled box-QP kernel while the rig loads (else the
    first drag of a session waited for it)."""
    import sys

    from blendrig.viewer.session import warm_solver

    thread = warm_solver()
    thread.join(120)
    kernel = sys.modules["blendrig.solve._active_set"]._batch_serial
    assert not thread.is_alive() and kernel.signatures


def test_compare_rigs_in_the_main_rigs_units_and_fitted(make_rig):
    """A compare rig in metres beside a face in cm is converted (its heat map against the same
    face is 0, not 99% of it); another mesh of another size is drawn fitted into the main
    rig's box, on its centre; the same mesh at its size is drawn as it is."""
    from blendrig.viewer.compare import display_fit

    rig = make_rig(nx=6, ny=5, K=3, seed=1, units="cm")
    metres = rig.in_units("m")
    other = make_rig(nx=4, ny=3, K=2, seed=2, units="cm").scaled(10.0, units="cm")
    other = other.replace(neutral=other.neutral + [30.0, 0, 0])
    s = Session(rig, compare=[("m.glb", metres), ("big", other), ("near", rig.scaled(1.5, units="cm"))])
    desc = s.describe()["rigs"]
    assert s.compares[0].rig.units == "cm" and "fit" not in desc[1] and "fit" not in desc[3]
    [msg] = handle(Client(s), {"type": "heat", "seq": 1, "rig": 1, "weights": [0.3, 0.5, 0.9]})
    assert np.abs(np.frombuffer(msg[12:], "<f4")).max() < 1e-5
    fit = desc[2]["fit"]
    placed = fit["scale"] * other.neutral + fit["offset"]
    lo, hi = rig.neutral.min(axis=0), rig.neutral.max(axis=0)
    assert fit["scale"] == pytest.approx(0.1, rel=0.05)
    # in the main rig's box, as large as fits, on its centre
    extent, main_extent = np.ptp(placed, axis=0)[:2], (hi - lo)[:2]
    assert np.all(extent <= main_extent + 1e-12) and np.isclose(extent / main_extent, 1).any()
    np.testing.assert_allclose((placed.min(axis=0) + placed.max(axis=0)) / 2, (lo + hi) / 2, atol=1e-12)
    assert display_fit(rig, rig.replace(neutral=rig.neutral * [1, 0, 1])) is None  # flat: kept
    # the same mesh 100 times larger, units unknown: drawn fitted, and said
    s = Session(rig, compare=[("unknown.obj", rig.replace(units=None).scaled(100.0))])
    assert s.describe()["rigs"][1]["fit"]["scale"] == pytest.approx(0.01)
    assert "unknown.obj: 100 times the size of rig, drawn scaled" in s.errors[0]


def test_glb_exports_edit_the_rigs_kept_glb(planted, tmp_path, monkeypatch):
    """The rig's glb is written whole once; a later pose or session glb is that file edited
    (update_gltf), and reads back as the file written whole would: the same targets, pose and
    animation. A new target makes a new rig: written whole again."""
    import blendrig.io

    written = []
    save = blendrig.io.save
    monkeypatch.setattr(blendrig.io, "save", lambda rig, path, **kw: written.append(path) or save(rig, path, **kw))
    s = Session(planted)
    w = [0.3, 0.8, 0.5, 0.0, 0.0]
    files = {}
    for kind, frames in (("pose", [w]), ("session", [w, [0.0] * 5, [1.0, 0.2, 0.0, 0.0, 0.0]]), ("rig", None)):
        name, data = s.write(kind, "glb", frames, fps=2.0)
        files[kind] = tmp_path / f"edited-{name}"
        files[kind].write_bytes(data)
    assert len(written) == 1  # the rig's glb, once
    monkeypatch.setattr(blendrig.io, "save", save)
    W = np.array([w, [0.0] * 5, [1.0, 0.2, 0.0, 0.0, 0.0]])
    whole = {"pose": save(planted.replace(default_weights=w), tmp_path / "pose.glb"),
             "session": save(planted, tmp_path / "session.glb",
                             animation=blendrig.Animation(np.arange(3) / 2.0, W, planted.names))}
    for kind, path in whole.items():
        a, b = blendrig.load(files[kind]), blendrig.load(path)
        assert a.names == b.names and len(a.inbetweens) == 1 and len(a.combinations) == 2
        np.testing.assert_allclose(a.deltas, b.deltas, atol=1e-6)
        np.testing.assert_allclose(blendrig.evaluate(a, W), blendrig.evaluate(b, W), atol=1e-5)
        np.testing.assert_allclose(np.nan_to_num(a.default_weights), np.nan_to_num(b.default_weights), atol=1e-6)
    np.testing.assert_allclose(blendrig.load(files["pose"]).default_weights, w, atol=1e-6)
    anim, want = blendrig.load_weights(files["session"]), blendrig.load_weights(whole["session"])
    np.testing.assert_allclose(anim.times, want.times, atol=1e-6)
    np.testing.assert_allclose(anim.weights, want.weights, atol=1e-6)
    s.add_target("mix", w)
    monkeypatch.setattr(blendrig.io, "save", lambda rig, path, **kw: written.append(path) or save(rig, path, **kw))
    (tmp_path / "mix.glb").write_bytes(s.write("pose", "glb", [w + [1.0]])[1])
    assert len(written) == 2 and blendrig.load(tmp_path / "mix.glb").names[-1] == "mix"


def test_driven_pins_solve_only_the_sliders_that_move_a_pin(make_rig):
    """Sliders that move no pinned vertex (directly, or through a driver that reads them) stay
    where the drag started, and the solve over the others is the solve over all of them."""
    from blendrig.viewer.pins import DrivenPins

    rig = make_rig(nx=6, ny=5, K=6, seed=8)
    d = rig.deltas.copy()
    ids = [3, 14, 25]
    d[4][ids] = 0  # t4 moves no pin; t5 neither, but it drives t3 (which does)
    d[5][ids] = 0
    rig = rig.replace(deltas=d).with_driver("t3", {"linear": [["t5", 0.5]], "pairs": [["t0", "t1", 1.0]]})
    w0 = rig.drive(np.array([0.1, 0.2, 0.3, 0.0, 0.6, 0.4]))
    m = DrivenPins(rig, l2=1e-3).set_weights(w0).pin(ids)
    assert list(m.free[m._act]) == [0, 1, 2, 5]
    y = m.targets_ + [[0.05, -0.1, 0.02], [0, 0, 0], [-0.03, 0, 0.04]]
    w = m.drag(y)
    full = DrivenPins(rig, l2=1e-3).set_weights(w0).pin(ids)
    full._act = np.arange(full.free.size)  # every free slider a variable
    np.testing.assert_allclose(w, full.drag(y), atol=1e-9)
    assert w[4] == w0[4] and w[5] != w0[5]


def test_driven_pins_on_a_hybrid_rig_pose_the_pins_by_their_joints(tmp_path):
    """A rig with a jaw joint turned by jawOpen and a driver (mouthSmile_L follows jawOpen):
    pins on the chin, placed where a known pose has them, are met by the drag's driven and
    skinned face (what the page draws); the jaw's turn is in the solve, not left out."""
    from blendrig.io.gltf.jaw import set_joint_driver
    from blendrig.testing.avatar import build_avatar

    build_avatar(tmp_path / "jaw.glb", jaw_bone=True)
    set_joint_driver(tmp_path / "jaw.glb", tmp_path / "hybrid.glb", bone="Jaw", target="jawOpen", axis="x",
                     degrees=25)
    rig = blendrig.load(tmp_path / "hybrid.glb").with_driver("mouthSmile_L", {"linear": [["jawOpen", 0.5]]})
    assert rig.skin is not None
    turned = np.flatnonzero(rig.skin.weights[:, 0] > 0.5)
    rest = np.flatnonzero(rig.skin.weights[:, 0] == 0)
    ids = np.concatenate([turned[:: max(1, len(turned) // 6)], rest[:: max(1, len(rest) // 6)]])
    truth = rig.drive(np.array([0.7, 0.0, 0.0, 0.0, 0.2]))  # the pins are on the mouth and chin
    m, w, y, _ = _drag_to(rig, truth, ids)
    np.testing.assert_array_equal(w, rig.drive(w))
    size = float(np.ptp(rig.neutral, axis=0).max())
    assert np.abs(blendrig.evaluate(rig, w)[ids] - y).max() < 1e-6 * size
    np.testing.assert_allclose(w, truth, atol=1e-5)
    # the Jacobian through the skin against central differences of the drawn pins
    x = w[m.free] * 0.8
    rows, _ = m._driver_rows(m._given(x))
    J = m._jacobian(m._pose(x), rows)
    h = 1e-6
    fd = np.stack([(m._pins_at(m._pose(x + h * e)) - m._pins_at(m._pose(x - h * e))) / (2 * h)
                   for e in np.eye(len(x))], axis=1)
    np.testing.assert_allclose(J, fd, atol=1e-6 * size)
