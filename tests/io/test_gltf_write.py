"""glTF writer and in-place editor: layout, sparse accessors, normals, animation, atomic writes,
round trips through the reader, and the Khronos validator on written files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from blendrig import Rig
from blendrig.animation.curves import Animation
from blendrig.errors import BlendrigError
from blendrig.evaluate import basis, evaluate, expand_weights, expanded_names
from blendrig.geometry import triangulate, vertex_normals
from blendrig.io.gltf.container import read_container
from blendrig.io.gltf.edit import update_gltf
from blendrig.io.gltf.write import split_at_seams, write_gltf
from blendrig.rig import Combination, Inbetween, Part

COMP = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}
NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


# --------------------------------------------------------------------------- helpers
def grid(nx, ny, seed, K=4):
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(-1, 1, ny))
    neutral = np.stack([X.ravel(), Y.ravel(), 0.1 * np.cos(2 * X.ravel()) * np.cos(Y.ravel())], axis=1)
    quads = [(j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i) for j in range(ny - 1) for i in range(nx - 1)]
    faces, poly = triangulate(quads)
    return neutral, rng.normal(scale=0.1, size=(K, len(neutral), 3)), faces, poly


def planted_rig(uvs: bool = True) -> Rig:
    """Two parts, uvs with a seam, in-betweens, combinations, limits, masks, muted, metadata."""
    n1, d1, f1, p1 = grid(7, 6, 1)
    n2, d2, f2, p2 = grid(4, 3, 2)
    neutral = np.concatenate([n1, n2 + [3.0, 0, 0]])
    deltas = np.concatenate([d1, d2], axis=1)
    deltas[2, 10:] = 0.0  # a mostly-zero target: stored sparse
    faces = np.concatenate([f1, f2 + len(n1)])
    V, M = len(neutral), len(faces)
    uv = None
    if uvs:
        uv = neutral[faces][..., :2] * 0.3 + 0.5
        uv[neutral[faces].mean(1)[:, 0] > 0.3, :, 0] += 0.25  # a seam through the first grid
    rng = np.random.default_rng(5)
    return Rig(
        neutral, deltas, ("jawOpen", "smile_L", "smile_R", "blink"), faces, uvs=uv,
        parts=(Part("head", 0, len(n1), 0, len(f1)), Part("eyes", len(n1), V, len(f1), M)),
        limits=[[0, 1], [-1, 1], [0, 1], [0, 2]], muted=[False, False, False, True],
        masks=(None, np.clip(neutral[:, 0] + 0.5, 0, 1), None, None),
        inbetweens=(Inbetween("jawOpen", 0.5, rng.normal(size=(V, 3)) * 0.05),
                    Inbetween("smile_L", 0.3, rng.normal(size=(V, 3)) * 0.05)),
        combinations=(Combination(("jawOpen", "smile_L"), rng.normal(size=(V, 3)) * 0.02),
                      Combination(("smile_L", "smile_R", "jawOpen"), rng.normal(size=(V, 3)) * 0.02, "min")),
        default_weights=[0.2, 0, 0.1, 0], units="cm",
        polygon_ids=np.concatenate([p1, p2 + p1.max() + 1]),
        metadata={"flags": {"smile_L": ["augmented"]}, "source": "planted"},
    )


def accessor(doc, bufs, i) -> np.ndarray:
    """An independent decoder for the plain (float / uint) accessors the writer produces."""
    a = doc["accessors"][i]
    dt, c, n = COMP[a["componentType"]], NCOMP[a["type"]], a["count"]
    if "bufferView" in a:
        bv = doc["bufferViews"][a["bufferView"]]
        start = bv.get("byteOffset", 0) + a.get("byteOffset", 0)
        out = np.frombuffer(bufs[bv["buffer"]], dt, n * c, start).reshape(n, c).copy()
    else:
        out = np.zeros((n, c), dt)
    if "sparse" in a:
        s = a["sparse"]
        iv, vv = doc["bufferViews"][s["indices"]["bufferView"]], doc["bufferViews"][s["values"]["bufferView"]]
        idx = np.frombuffer(bufs[iv["buffer"]], COMP[s["indices"]["componentType"]], s["count"], iv.get("byteOffset", 0))
        assert np.all(np.diff(idx.astype(np.int64)) > 0), "sparse indices must ascend"
        out[idx] = np.frombuffer(bufs[vv["buffer"]], dt, s["count"] * c, vv.get("byteOffset", 0)).reshape(-1, c)
    return out[:, 0] if c == 1 else out


def reader():
    import blendrig.io.gltf.read as gltf

    return gltf


# --------------------------------------------------------------------------- layout
def test_layout_targets_extras_and_vertex_map(tmp_path):
    rig = planted_rig()
    path = write_gltf(rig, tmp_path / "r.glb")
    doc, bufs = read_container(path)
    assert [m["name"] for m in doc["meshes"]] == ["head", "eyes"]
    assert [n["mesh"] for n in doc["nodes"]] == [0, 1]
    for part, mesh in zip(rig.parts, doc["meshes"]):
        sub = rig.part(part.name)
        prim, ex = mesh["primitives"][0], mesh["extras"]["blendrig"]
        assert mesh["extras"]["targetNames"] == list(expanded_names(rig))
        assert ex["targets"] == list(rig.names) and ex["part"] == part.name
        assert [(x["target"], x["weight"], x["index"]) for x in ex["inbetweens"]] == [("jawOpen", 0.5, 4), ("smile_L", 0.3, 5)]
        assert [(x["members"], x["method"], x["index"]) for x in ex["combinations"]] == [
            (["jawOpen", "smile_L"], "product", 6), (["smile_L", "smile_R", "jawOpen"], "min", 7)]
        assert ex["limits"] == {"smile_L": [-1.0, 1.0], "blink": [0.0, 2.0]}
        assert ex["muted"] == ["blink"] and ex["units"] == "cm" and ex["source_vertices"] == sub.V
        assert ex["metadata"] == {"flags": {"smile_L": ["augmented"]}, "source": "planted"}
        vmap = accessor(doc, bufs, ex["vertex_map"]).astype(np.int64)
        pos = accessor(doc, bufs, prim["attributes"]["POSITION"])
        # one glb vertex per distinct (vertex, uv) pair; positions come from the mapped vertex
        pairs = {(int(v), tuple(uv)) for v, uv in zip(sub.faces.ravel(), sub.uvs.reshape(-1, 2))}
        assert len(vmap) == len(pairs) > sub.V if part.name == "head" else len(vmap) == sub.V
        np.testing.assert_array_equal(pos, sub.in_units("m").neutral[vmap].astype(np.float32))
        tri = accessor(doc, bufs, prim["indices"]).reshape(-1, 3)
        np.testing.assert_array_equal(vmap[tri], sub.faces)
        uv = accessor(doc, bufs, prim["attributes"]["TEXCOORD_0"])
        np.testing.assert_allclose(uv[tri], np.stack([sub.uvs[..., 0], 1 - sub.uvs[..., 1]], -1), atol=1e-7)
        np.testing.assert_array_equal(accessor(doc, bufs, ex["polygon_ids"]), sub.polygon_ids)
        np.testing.assert_allclose(accessor(doc, bufs, ex["masks"]["smile_L"]), sub.masks[1][vmap], atol=1e-7)
        assert set(ex["masks"]) == {"smile_L"}
        # stored deltas are the masked ones (evaluate's basis), POSITION min/max exact
        D = basis(sub.in_units("m"))[1:].reshape(-1, sub.V, 3)
        for k, t in enumerate(prim["targets"]):
            d = accessor(doc, bufs, t["POSITION"])
            np.testing.assert_array_equal(d, D[k][vmap].astype(np.float32))
            a = doc["accessors"][t["POSITION"]]
            assert a["min"] == d.min(0).tolist() and a["max"] == d.max(0).tolist()
        np.testing.assert_allclose(mesh["weights"], expand_weights(rig, rig.default_weights))
    assert mesh["weights"][0] == 0.0 and mesh["weights"][4] == pytest.approx(0.4)  # 0.2 on the 0.5 knot


def test_normals_and_normal_deltas():
    rig = planted_rig(uvs=False)
    sub = rig.part("head")
    from blendrig.io.gltf.write import target_normals

    D = basis(sub)[1:].reshape(-1, sub.V, 3)
    n0, nd = target_normals(sub.neutral, D, sub.faces)
    np.testing.assert_allclose(n0, vertex_normals(sub.neutral, sub.faces), atol=1e-12)
    np.testing.assert_allclose(n0[None] + nd, vertex_normals(sub.neutral[None] + D, sub.faces), atol=1e-12)
    # seam copies (same position and deltas) are welded: both copies get the smooth normal
    p = np.concatenate([sub.neutral, sub.neutral[:1]])
    f = np.array(sub.faces)
    f[f == 0] = sub.V  # face corners of vertex 0 now use its copy, except none use vertex 0
    f[0, 0] = 0
    Dp = np.concatenate([D, D[:, :1]], axis=1)
    m0, md = target_normals(p, Dp, f)
    np.testing.assert_allclose(m0[0], m0[-1])
    np.testing.assert_allclose(m0[:-1], n0, atol=1e-12)
    # a vertex on no face: unit default normal, zero delta (the validator wants unit NORMALs)
    q0, qd = target_normals(np.concatenate([sub.neutral, [[9.0, 9, 9]]]), np.concatenate([D, np.ones((len(D), 1, 3))], 1), sub.faces)
    np.testing.assert_array_equal(q0[-1], [0, 0, 1])
    np.testing.assert_array_equal(qd[:, -1], 0)


def test_no_uvs_no_split_and_no_normals(tmp_path):
    rig = planted_rig(uvs=False)
    doc, bufs = read_container(write_gltf(rig, tmp_path / "r.glb", normals=False))
    prim = doc["meshes"][0]["primitives"][0]
    assert set(prim["attributes"]) == {"POSITION"} and all(set(t) == {"POSITION"} for t in prim["targets"])
    np.testing.assert_array_equal(accessor(doc, bufs, doc["meshes"][0]["extras"]["blendrig"]["vertex_map"]), np.arange(rig.part("head").V))


def test_split_keeps_vertices_on_no_face():
    faces = np.array([[0, 1, 2]])
    uvs = np.array([[[0, 0], [1, 0], [0, 1.0]]])
    vmap, f, uv = split_at_seams(faces, uvs, 4)
    assert vmap.tolist() == [0, 1, 2, 3] and uv[3].tolist() == [0, 0]
    # -0.0 and 0.0 are the same uv
    vmap, f, uv = split_at_seams(np.array([[0, 1, 2], [0, 2, 1]]), np.array([[[0.0, 0], [1, 0], [0, 1]], [[-0.0, 0], [0, 1], [1, 0]]]), 3)
    assert vmap.tolist() == [0, 1, 2]


@pytest.mark.parametrize("mode, expect", [(True, "all"), (False, "none"), ("auto", "some")])
def test_sparse_modes(tmp_path, mode, expect):
    rig = planted_rig()
    zero = rig.with_target("zero", np.zeros((rig.V, 3)))
    doc, bufs = read_container(write_gltf(zero, tmp_path / "r.glb", sparse=mode))
    prim = doc["meshes"][0]["primitives"][0]
    accs = [doc["accessors"][t["POSITION"]] for t in prim["targets"]]
    n_sparse = sum("sparse" in a for a in accs)
    names = doc["meshes"][0]["extras"]["targetNames"]
    z = accs[names.index("zero")]
    if expect == "none":
        assert n_sparse == 0 and "bufferView" in z
    else:
        assert "bufferView" not in z and "sparse" not in z and z["min"] == [0, 0, 0]  # all zeros: no data
    sub = zero.part("head")
    vmap = accessor(doc, bufs, doc["meshes"][0]["extras"]["blendrig"]["vertex_map"]).astype(int)
    D = basis(sub.in_units("m"))[1:].reshape(-1, sub.V, 3)
    moving = np.array([np.any(D[k][vmap] != 0, axis=1).sum() for k in range(len(D))])
    if expect == "all":
        assert n_sparse == len(accs) - 1
    elif expect == "some":  # sparse exactly where indices + values take fewer bytes than the dense array
        want = [0 < n and n * (2 + 12) + 8 < len(vmap) * 12 for n in moving]
        assert ["sparse" in a for a in accs] == want and 0 < sum(want) < len(accs) - 1
    for k, t in enumerate(prim["targets"]):
        np.testing.assert_array_equal(accessor(doc, bufs, t["POSITION"]), D[k][vmap].astype(np.float32))


def test_gltf_json_has_the_same_data(tmp_path):
    rig = planted_rig()
    a, ba = read_container(write_gltf(rig, tmp_path / "r.glb"))
    b, bb = read_container(write_gltf(rig, tmp_path / "r.gltf"))
    assert b["buffers"][0]["uri"].startswith("data:application/octet-stream;base64,")
    assert ba == bb and a["meshes"] == b["meshes"] and a["accessors"] == b["accessors"]


# --------------------------------------------------------------------------- animation
def test_animation_outputs_are_derived_weights(tmp_path):
    rig = planted_rig()
    w = np.random.default_rng(0).uniform(0, 1, (12, 3))
    anim = Animation(np.arange(12) / 30, w, ("jawOpen", "smile_L", "blink"), channels={"HeadYaw": np.zeros(12)})
    doc, bufs = read_container(write_gltf(rig, tmp_path / "r.glb", animation=anim))
    (a,) = doc["animations"]
    assert [c["target"] for c in a["channels"]] == [{"node": 0, "path": "weights"}, {"node": 1, "path": "weights"}]
    s = a["samplers"][0]
    assert s["interpolation"] == "LINEAR"
    times = accessor(doc, bufs, s["input"])
    keys = np.isin(times, anim.times.astype(np.float32))
    assert keys.sum() == 12  # the animation's own keys, all kept (keys are added between them)
    out = accessor(doc, bufs, s["output"]).reshape(len(times), -1)
    want = expand_weights(rig, anim.select(rig.names).weights)
    np.testing.assert_allclose(out[keys], want, atol=1e-7)
    assert np.all(out[:, 3] == 0)  # blink is muted


def test_cubicspline_kept_without_extras_else_linear(tmp_path):
    rig = planted_rig(uvs=False)
    plain = Rig(rig.neutral, rig.deltas, rig.names, rig.faces, parts=rig.parts)
    rng = np.random.default_rng(1)
    T = 5
    anim = Animation(np.arange(T) * 0.1, rng.uniform(size=(T, 4)), plain.names, interpolation="cubicspline",
                     in_tangents=rng.normal(size=(T, 4)), out_tangents=rng.normal(size=(T, 4)))
    doc, bufs = read_container(write_gltf(plain, tmp_path / "c.glb", animation=anim))
    s = doc["animations"][0]["samplers"][0]
    assert s["interpolation"] == "CUBICSPLINE"
    out = accessor(doc, bufs, s["output"]).reshape(T, 3, 4)
    np.testing.assert_allclose(out[:, 0], anim.in_tangents, atol=1e-6)
    np.testing.assert_allclose(out[:, 1], anim.weights, atol=1e-7)
    np.testing.assert_allclose(out[:, 2], anim.out_tangents, atol=1e-6)
    doc, bufs = read_container(write_gltf(rig, tmp_path / "l.glb", animation=anim))
    s = doc["animations"][0]["samplers"][0]
    assert s["interpolation"] == "LINEAR"
    times = accessor(doc, bufs, s["input"])
    keys = np.isin(times, anim.times.astype(np.float32))
    assert keys.sum() == T and len(times) > T  # the cubic is linearized between the keys
    out = accessor(doc, bufs, s["output"]).reshape(len(times), -1)
    np.testing.assert_allclose(out[keys], expand_weights(rig, anim.weights), atol=1e-7)


def test_animation_round_trip_with_inbetweens(tmp_path):
    """Derived weights are written; the reader turns them back into slider weights."""
    gltf = reader()
    rig = planted_rig()
    T = 9
    w = np.random.default_rng(7).uniform(-0.2, 1.3, (T, 3))
    anim = Animation(np.arange(T) / 24, w, ("jawOpen", "smile_L", "smile_R"))
    back = gltf.read_animation(write_gltf(rig, tmp_path / "a.glb", animation=anim))
    keys = np.isin(back.times.astype(np.float32), anim.times.astype(np.float32))
    assert keys.sum() == T  # the animation's keys, plus keys where a slider crosses a knot
    np.testing.assert_allclose(back.select(anim.names).weights[keys], w, atol=1e-6)
    tau = np.linspace(0, anim.times[-1], 200)  # the added keys lie on the sliders' own lines
    np.testing.assert_allclose(back.select(anim.names).sample(tau), anim.sample(tau), atol=1e-5)
    assert np.all(back.select(["blink"]).weights == 0)  # muted: a plain player must not show it


@pytest.mark.parametrize("interp", ["step", "linear", "cubicspline"])
def test_animation_round_trip(tmp_path, interp):
    gltf = reader()
    rig = planted_rig(uvs=False)
    plain = Rig(rig.neutral, rig.deltas, rig.names, rig.faces, parts=rig.parts)
    rng = np.random.default_rng(2)
    T = 7
    kw = {"in_tangents": rng.normal(size=(T, 4)), "out_tangents": rng.normal(size=(T, 4))} if interp == "cubicspline" else {}
    anim = Animation(np.sort(rng.uniform(0, 2, T)), rng.uniform(size=(T, 4)), plain.names, interpolation=interp, **kw)
    back = gltf.read_animation(write_gltf(plain, tmp_path / "a.glb", animation=anim))
    assert back.interpolation == interp and back.names == plain.names
    np.testing.assert_allclose(back.times, anim.times, rtol=1e-7)
    np.testing.assert_allclose(back.weights, anim.weights, atol=1e-6)
    if kw:
        np.testing.assert_allclose(back.in_tangents, anim.in_tangents, atol=1e-6)
        np.testing.assert_allclose(back.out_tangents, anim.out_tangents, atol=1e-6)


# --------------------------------------------------------------------------- errors, atomic
def test_bad_input(tmp_path):
    rig = planted_rig()
    with pytest.raises(BlendrigError, match="needs a .glb or .gltf"):
        write_gltf(rig, tmp_path / "r.obj")
    with pytest.raises(BlendrigError, match="sparse must be"):
        write_gltf(rig, tmp_path / "r.glb", sparse="yes")
    with pytest.raises(BlendrigError, match="rig must be a Rig"):
        write_gltf("rig", tmp_path / "r.glb")
    with pytest.raises(BlendrigError, match="not targets of the rig"):
        write_gltf(rig, tmp_path / "r.glb", animation=Animation([0.0], [[1.0]], ("nope",)))
    with pytest.raises(BlendrigError, match="strictly increasing"):
        write_gltf(rig, tmp_path / "r.glb", animation=Animation([0.0, 0.0], [[1.0], [0.0]], ("jawOpen",)))
    with pytest.raises(BlendrigError, match="JSON-serializable"):
        write_gltf(rig.with_metadata(bad=object()), tmp_path / "r.glb")
    with pytest.raises(BlendrigError, match="nothing to update"):
        update_gltf(tmp_path / "r.glb", tmp_path / "s.glb")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("where", ["build", "write"])
def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch, where):
    path = tmp_path / "r.glb"
    path.write_bytes(b"old content")
    if where == "build":  # fails while the buffers are being built
        import blendrig.io.gltf.write as gw

        def boom(*a, **k):
            raise RuntimeError("disk on fire")
        monkeypatch.setattr(gw, "target_normals", boom)
    else:  # fails half-way through writing the bytes
        real = Path.write_bytes

        def half(self, data):
            real(self, data[: len(data) // 2])
            raise OSError("disk full")
        monkeypatch.setattr(Path, "write_bytes", half)
    with pytest.raises((RuntimeError, OSError)):
        write_gltf(planted_rig(), path)
    assert path.read_bytes() == b"old content"
    assert [p.name for p in tmp_path.iterdir()] == ["r.glb"]


# --------------------------------------------------------------------------- round trips
def test_planted_round_trip(tmp_path):
    gltf = reader()
    rig = planted_rig()
    for suffix in (".glb", ".gltf"):
        back = gltf.read_gltf(write_gltf(rig, tmp_path / f"r{suffix}"))
        assert back.names == rig.names and [(p.name, p.vertex_start, p.vertex_stop, p.face_start, p.face_stop) for p in back.parts] == \
            [(p.name, p.vertex_start, p.vertex_stop, p.face_start, p.face_stop) for p in rig.parts]
        np.testing.assert_allclose(back.neutral, rig.neutral, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(back.faces, rig.faces)
        np.testing.assert_allclose(back.uvs, rig.uvs, atol=1e-7)
        np.testing.assert_array_equal(back.polygon_ids, rig.polygon_ids)
        np.testing.assert_array_equal(back.limits, rig.limits)
        np.testing.assert_array_equal(back.muted, rig.muted)
        np.testing.assert_allclose(back.default_weights, rig.default_weights, atol=1e-7)
        assert back.units == "cm" and dict(back.metadata) == dict(rig.metadata)
        assert [(b.target, b.weight) for b in back.inbetweens] == [(b.target, b.weight) for b in rig.inbetweens]
        assert [(c.members, c.method) for c in back.combinations] == [(c.members, c.method) for c in rig.combinations]
        assert [m is None for m in back.masks] == [m is None for m in rig.masks]
        np.testing.assert_allclose(back.masks[1], rig.masks[1], atol=1e-7)
        # the file stores masked deltas; what the rig shows must be the same
        np.testing.assert_allclose(basis(back), basis(rig), atol=1e-6)
        for c0, c1 in zip(back.combinations, rig.combinations):
            np.testing.assert_allclose(c0.delta, c1.delta, atol=1e-7)
        w = np.random.default_rng(3).uniform(-0.2, 1.2, (9, rig.K))
        np.testing.assert_allclose(evaluate(back, w), evaluate(rig, w), atol=1e-5)


@pytest.fixture(scope="module")
def ict_glb(ict_rig, tmp_path_factory):
    return ict_rig, write_gltf(ict_rig, tmp_path_factory.mktemp("ict") / "ict.glb")


@pytest.mark.slow
def test_ict_round_trip(ict_glb):
    gltf = reader()
    ict_rig, path = ict_glb
    doc, bufs = read_container(path)
    prim = doc["meshes"][0]["primitives"][0]
    # split at uv seams: one glb vertex per distinct (vertex, uv) pair (ICT's 28,911 (v, vt)
    # pairs hold 28,716 distinct ones: some vt entries repeat the same uv)
    pairs = np.unique(np.column_stack([ict_rig.faces.ravel(), ict_rig.uvs.reshape(-1, 2)]), axis=0)
    assert doc["accessors"][prim["attributes"]["POSITION"]]["count"] == len(pairs) > ict_rig.V
    back = gltf.read_gltf(path)
    assert back.V == ict_rig.V == 26719 and back.names == ict_rig.names
    np.testing.assert_allclose(back.neutral, ict_rig.neutral, rtol=1e-6, atol=1e-6)  # cm → m → cm
    np.testing.assert_array_equal(back.faces, ict_rig.faces)
    np.testing.assert_allclose(back.uvs, ict_rig.uvs, atol=1e-7)
    np.testing.assert_allclose(back.deltas, ict_rig.deltas.astype(np.float32), rtol=0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.node
def test_validator_ict(ict_glb, gltf_validator):
    gltf_validator(ict_glb[1])


# --------------------------------------------------------------------------- validator
@pytest.mark.node
def test_validator_planted(tmp_path, gltf_validator):
    rig = planted_rig()
    anim = Animation(np.arange(6) / 30, np.random.default_rng(0).uniform(size=(6, 4)), rig.names, interpolation="step")
    for suffix in (".glb", ".gltf"):
        report = gltf_validator(write_gltf(rig, tmp_path / f"r{suffix}", animation=anim))
        assert report["issues"]["numWarnings"] == 0


# --------------------------------------------------------------------------- in-place editing
@pytest.mark.node
def test_update_own_file_in_place(tmp_path, gltf_validator):
    gltf = reader()
    rig = planted_rig()
    path = write_gltf(rig, tmp_path / "r.glb")
    doc0, bufs0 = read_container(path)
    back = gltf.read_gltf(path)
    new = np.random.default_rng(9).normal(size=(rig.V, 3)) * 0.01
    edited = back.with_target("jawOpen", back.deltas[0] + 0.01).with_target("pucker", new)
    update_gltf(path, path, rig=edited)
    again = gltf.read_gltf(path)
    assert again.names == rig.names + ("pucker",)
    np.testing.assert_allclose(again.deltas[0], back.deltas[0] + 0.01, atol=1e-6)
    np.testing.assert_allclose(again.deltas[-1], new, atol=1e-7)
    w = np.random.default_rng(1).uniform(size=(4, again.K))
    np.testing.assert_allclose(evaluate(again, w), evaluate(edited, w), atol=1e-5)
    doc1, bufs1 = read_container(path)
    assert bufs1[0][: len(bufs0[0])] == bufs0[0]  # only appended
    # unchanged targets keep their accessors
    t0, t1 = doc0["meshes"][0]["primitives"][0]["targets"], doc1["meshes"][0]["primitives"][0]["targets"]
    assert t1[1] == t0[1] and t1[0] != t0[0]
    assert doc1["meshes"][0]["extras"]["targetNames"][:5] == list(rig.names) + ["pucker"]
    gltf_validator(path)


def test_update_errors(tmp_path):
    rig = planted_rig()
    path = write_gltf(rig, tmp_path / "r.glb")
    small = Rig(rig.neutral[:10], rig.deltas[:, :10], rig.names, rig.faces[:2], parts=(Part("head", 0, 10, 0, 2),))
    before = path.read_bytes()
    with pytest.raises(BlendrigError, match="has 10 vertices but meshes"):
        update_gltf(path, path, rig=small)
    with pytest.raises(BlendrigError, match="no mesh of the file matches"):
        update_gltf(path, path, rig=small.replace(parts=(Part("nose", 0, 10, 0, 2),)), mesh=None)
    with pytest.raises(BlendrigError, match="mesh 'nose' not found"):
        update_gltf(path, path, rig=small, mesh="nose")
    assert path.read_bytes() == before


@pytest.fixture(scope="module")
def edited_facecap(facecap_glb, tmp_path_factory):
    """facecap.glb with jawOpen moved 1 cm down, a new target and a new weight animation."""
    gltf = reader()
    src = tmp_path_factory.mktemp("facecap") / "facecap.glb"
    shutil.copy(facecap_glb, src)
    with pytest.warns(UserWarning, match="KHR_texture_basisu"):
        rig = gltf.read_gltf(src)
    k = rig.index("jawOpen")
    d = np.array(rig.deltas)
    d[k] += [0.0, -0.01, 0.0]  # the rig is in metres
    new = np.zeros((rig.V, 3))
    new[:, 2] = 0.005 * np.linspace(0, 1, rig.V)
    edited = rig.replace(deltas=d).with_target("blendrigTest", new)
    anim = Animation(np.arange(20) / 10, np.random.default_rng(0).uniform(size=(20, 2)), ("jawOpen", "blendrigTest"))
    dst = src.with_name("edited.glb")
    update_gltf(src, dst, rig=edited, animation=anim)
    return src, dst, rig, edited, anim


def test_update_facecap(edited_facecap):
    gltf = reader()
    src, dst, rig, edited, anim = edited_facecap
    doc0, bufs0 = read_container(src)
    doc1, bufs1 = read_container(dst)
    with pytest.warns(UserWarning):
        again = gltf.read_gltf(dst)
    k = rig.index("jawOpen")
    assert again.names == rig.names + ("blendrigTest",)
    np.testing.assert_allclose(again.deltas, edited.deltas, atol=1e-6)
    others = [i for i in range(rig.K) if i != k]
    np.testing.assert_array_equal(again.deltas[others], rig.deltas[others])  # untouched targets, bit for bit
    np.testing.assert_array_equal(again.neutral, rig.neutral)
    with pytest.warns(UserWarning):
        back = gltf.read_animation(dst)
    sel = back.select(["jawOpen", "blendrigTest"])
    np.testing.assert_allclose(sel.times, anim.times, rtol=1e-6)
    np.testing.assert_allclose(sel.weights, anim.weights, atol=1e-6)
    assert np.all(back.weights[:, others] == 0)
    # everything else is unchanged: other JSON entries, untouched meshes, buffer bytes, extensions
    for key in doc0:
        if key not in ("meshes", "accessors", "bufferViews", "buffers", "animations"):
            assert json.dumps(doc1[key], sort_keys=True) == json.dumps(doc0[key], sort_keys=True), key
    assert "EXT_meshopt_compression" in doc1["extensionsRequired"]
    hm = next(mi for mi, m in enumerate(doc0["meshes"]) if m["primitives"][0].get("targets"))
    for mi, m in enumerate(doc0["meshes"]):
        if mi != hm:
            assert json.dumps(doc1["meshes"][mi], sort_keys=True) == json.dumps(m, sort_keys=True)
    assert doc1["accessors"][: len(doc0["accessors"])] == doc0["accessors"]
    assert doc1["bufferViews"][: len(doc0["bufferViews"])] == doc0["bufferViews"]
    assert doc1["buffers"][1] == doc0["buffers"][1]
    assert bufs1[0][: len(bufs0[0])] == bufs0[0]
    assert doc1["animations"][1:] == doc0["animations"][1:]  # eye and head animations
    a0, a1 = doc0["animations"][0], doc1["animations"][0]
    assert a1["channels"] == a0["channels"] and a1["name"] == a0["name"]
    t0 = doc0["meshes"][hm]["primitives"][0]["targets"]
    t1 = doc1["meshes"][hm]["primitives"][0]["targets"]
    assert [t1[i] == t0[i] for i in range(len(t0))] == [i != k for i in range(len(t0))]
    m1 = doc1["meshes"][hm]
    assert m1["extras"]["targetNames"] == list(rig.names) + ["blendrigTest"] and len(m1["weights"]) == rig.K + 1
    assert m1["primitives"][0]["attributes"] == doc0["meshes"][hm]["primitives"][0]["attributes"]
    assert m1["primitives"][0]["material"] == doc0["meshes"][hm]["primitives"][0]["material"]


@pytest.mark.slow
@pytest.mark.node
def test_update_facecap_keeps_the_old_animation(edited_facecap, tmp_path, gltf_validator):
    """Adding a target without animation= pads the file's own weight channel with a zero column."""
    gltf = reader()
    src, _, rig, edited, _ = edited_facecap
    dst = update_gltf(src, tmp_path / "e.gltf", rig=edited)
    with pytest.warns(UserWarning):
        a0, a1 = gltf.read_animation(src), gltf.read_animation(dst)
    assert a1.names == a0.names + ("blendrigTest",) and a1.interpolation == a0.interpolation
    np.testing.assert_allclose(a1.weights[:, :-1], a0.weights, atol=1e-7)
    assert np.all(a1.weights[:, -1] == 0)
    gltf_validator(dst)


@pytest.mark.slow
@pytest.mark.node
def test_validator_edited_facecap(edited_facecap, gltf_validator):
    report = gltf_validator(edited_facecap[1])
    original = gltf_validator(edited_facecap[0])
    assert report["issues"]["numWarnings"] == original["issues"]["numWarnings"]  # the ktx2 image only


@pytest.mark.node
def test_update_animation_only(tmp_path, gltf_validator):
    gltf = reader()
    rig = planted_rig()
    path = write_gltf(rig, tmp_path / "r.glb", animation=Animation([0.0, 1.0], [[0.0], [1.0]], ("jawOpen",)))
    doc0, _ = read_container(path)
    w = np.random.default_rng(4).uniform(size=(8, 3))
    anim = Animation(np.arange(8) * 0.25, w, ("jawOpen", "smile_L", "smile_R"), interpolation="step")
    update_gltf(path, path, animation=anim)
    doc1, _ = read_container(path)
    assert [m["primitives"][0]["targets"] for m in doc1["meshes"]] == [m["primitives"][0]["targets"] for m in doc0["meshes"]]
    assert len(doc1["animations"]) == 1 and len(doc1["animations"][0]["channels"]) == 2
    back = gltf.read_animation(path)
    assert back.interpolation == "step"
    np.testing.assert_allclose(back.select(anim.names).weights, w, atol=1e-6)  # in-betweens inverted by the reader
    gltf_validator(path)


def test_failed_update_keeps_the_file(tmp_path, monkeypatch):
    rig = planted_rig()
    path = write_gltf(rig, tmp_path / "r.glb")
    before = path.read_bytes()
    real = Path.write_bytes

    def half(self, data):
        real(self, data[: len(data) // 2])
        raise OSError("disk full")
    monkeypatch.setattr(Path, "write_bytes", half)
    with pytest.raises(OSError, match="disk full"):
        update_gltf(path, path, rig=rig.with_target("extra", np.ones((rig.V, 3))))
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["r.glb"]


def test_save_dispatches_to_the_writer(tmp_path):
    from blendrig.io import save

    rig = planted_rig()
    doc, _ = read_container(save(rig, tmp_path / "r.glb", sparse=False))
    assert doc["asset"]["generator"] == "blendrig" and not any("sparse" in a for a in doc["accessors"])


def _foreign_two_primitives(tmp_path) -> Path:
    """A foreign-looking file: one mesh "face" with two primitives, a node transform, no blendrig extras."""
    rig = planted_rig(uvs=False)
    plain = Rig(rig.neutral, rig.deltas, rig.names, rig.faces, parts=rig.parts)
    doc, bufs = read_container(write_gltf(plain, tmp_path / "w.glb"))
    m0, m1 = doc["meshes"]
    for m in (m0, m1):
        del m["extras"]["blendrig"]
    doc["meshes"] = [{"name": "face", "primitives": m0["primitives"] + m1["primitives"], "weights": m0["weights"],
                      "extras": {"targetNames": m0["extras"]["targetNames"], "note": "keep me"}}, {"name": "static", "primitives": [
                          {"attributes": {"POSITION": m1["primitives"][0]["attributes"]["POSITION"]}, "indices": m1["primitives"][0]["indices"]}]}]
    doc["nodes"] = [{"name": "root", "scale": [2.0, 2.0, 2.0], "rotation": [0, 0, 0.6, 0.8], "children": [1, 2]},
                    {"mesh": 0, "translation": [1.0, 0, 0]}, {"mesh": 1, "name": "static"}]
    doc["scenes"] = [{"nodes": [0]}]
    from blendrig.io.gltf.container import write_glb

    path = tmp_path / "foreign.glb"
    write_glb(path, doc, bufs[0])
    return path


@pytest.mark.node
def test_update_foreign_mesh_with_two_primitives(tmp_path, gltf_validator):
    gltf = reader()
    path = _foreign_two_primitives(tmp_path)
    rig = gltf.read_gltf(path)
    assert [p.name for p in rig.parts] == ["face/0", "face/1"]
    new = np.random.default_rng(2).normal(size=(rig.V, 3)) * 0.01
    edited = rig.with_target("pucker", new).with_target("t0" if "t0" in rig.names else rig.names[0], rig.deltas[0] * 2)
    out = update_gltf(path, tmp_path / "out.glb", rig=edited)
    doc, _ = read_container(out)
    again = gltf.read_gltf(out)
    assert again.names == edited.names
    np.testing.assert_allclose(again.deltas, edited.deltas, atol=1e-6)  # node transform undone and re-applied
    assert doc["meshes"][0]["extras"]["note"] == "keep me" and "blendrig" not in doc["meshes"][0]["extras"]
    assert doc["meshes"][1] == read_container(path)[0]["meshes"][1]
    gltf_validator(out)
    # mesh= sends a one-part rig to a mesh; the other primitive gets zero targets
    one = edited.part("face/0")
    out2 = update_gltf(path, tmp_path / "out2.glb", rig=one.with_target("wide", np.ones((one.V, 3))), mesh="face")
    with pytest.raises(BlendrigError, match="has .* vertices but meshes"):
        small = edited.part("face/1")
        update_gltf(path, tmp_path / "out3.glb", rig=small.replace(parts=(Part("eyes", 0, small.V, 0, small.M),)), mesh=0)
    back = gltf.read_gltf(out2)
    w = back.deltas[back.index("wide")]
    np.testing.assert_allclose(w[back.parts[0].vertices], 1.0, atol=1e-6)
    assert np.all(w[back.parts[1].vertices] == 0)
    gltf_validator(out2)


def test_update_rejects_malformed_and_unsupported_files(tmp_path):
    from blendrig.errors import FormatError, UnsupportedError
    from blendrig.io.gltf.container import write_glb

    rig = planted_rig()
    doc, bufs = read_container(write_gltf(rig, tmp_path / "r.glb"))
    bad = json.loads(json.dumps(doc))
    bad["meshes"][0]["primitives"][0]["targets"] = "oops"
    write_glb(tmp_path / "bad.glb", bad, bufs[0])
    with pytest.raises(FormatError, match="bad.glb"):
        update_gltf(tmp_path / "bad.glb", tmp_path / "out.glb", rig=rig)
    draco = dict(doc, extensionsUsed=["KHR_draco_mesh_compression"], extensionsRequired=["KHR_draco_mesh_compression"])
    write_glb(tmp_path / "draco.glb", draco, bufs[0])
    with pytest.raises(UnsupportedError, match="KHR_draco_mesh_compression"):
        update_gltf(tmp_path / "draco.glb", tmp_path / "out.glb", rig=rig)
    assert not (tmp_path / "out.glb").exists()


# --------------------------------------------------------------------------- baked keys as a player plays them
def _played(doc, bufs, sampler, tau):
    """What a plain player shows at times ``tau``: each morph-target weight interpolated
    linearly between the keys (glTF LINEAR), held beyond the ends."""
    assert sampler["interpolation"] == "LINEAR"
    times = accessor(doc, bufs, sampler["input"]).astype(np.float64)
    out = accessor(doc, bufs, sampler["output"]).reshape(len(times), -1).astype(np.float64)
    return np.stack([np.interp(tau, times, col) for col in out.T], axis=1), times


def _between(times, n=9):
    """``n`` times strictly inside every key interval, and a dense even grid."""
    f = np.arange(1, n + 1) / (n + 1)
    inner = (times[:-1, None] + np.diff(times)[:, None] * f).ravel()
    return np.concatenate([inner, np.linspace(times[0], times[-1], 2001)])


def _swinging(T=15, seed=11):
    rng = np.random.default_rng(seed)
    w = np.column_stack([rng.uniform(-0.2, 1.2, T), rng.uniform(-1, 1, T), rng.uniform(0, 1, T)])
    return Animation(np.arange(T) / 10, w, ("jawOpen", "smile_L", "smile_R"))


def test_player_interpolation_equals_evaluate_between_keys(tmp_path):
    from blendrig.io.gltf.write import KEY_TOL

    rig = planted_rig()
    anim = _swinging()
    doc, bufs = read_container(write_gltf(rig, tmp_path / "p.glb", animation=anim))
    tau = _between(anim.times)
    got, times = _played(doc, bufs, doc["animations"][0]["samplers"][0], tau)
    want = expand_weights(rig, anim.select(rig.names).sample(tau))
    assert np.isin(anim.times.astype(np.float32), times.astype(np.float32)).all()  # every key kept
    assert len(times) > anim.T
    names = expanded_names(rig)
    product = names.index("jawOpen*smile_L")
    exact = [i for i in range(len(names)) if i != product]
    # base targets, in-betweens (keys at knot crossings) and the min combination (keys where
    # members cross): exact up to float32 storage
    np.testing.assert_allclose(got[:, exact], want[:, exact], atol=2e-5)
    # the product: within the documented bound
    assert np.abs(got[:, product] - want[:, product]).max() <= KEY_TOL + 1e-6
    # what keys at the animation's own times alone leave between them
    at_keys = expand_weights(rig, anim.select(rig.names).weights)
    old = np.stack([np.interp(tau, anim.times, col) for col in at_keys.T], axis=1)
    assert np.abs(old[:, exact] - want[:, exact]).max() > 0.05
    assert np.abs(old[:, product] - want[:, product]).max() > 10 * KEY_TOL


def test_key_tolerance_bounds_the_product_error_and_cubic_curves(tmp_path):
    from blendrig.io.gltf.write import animation_samples

    rig = planted_rig(uvs=False)
    anim = _swinging(seed=12)
    tau = _between(anim.times)
    want = expand_weights(rig, anim.select(rig.names).sample(tau))
    product = expanded_names(rig).index("jawOpen*smile_L")
    counts = []
    for tol in (1e-2, 1e-3, 1e-4):
        times, out, interp = animation_samples(rig, anim, tol=tol)
        vals = out.reshape(len(times), -1).astype(np.float64)
        got = np.interp(tau, times.astype(np.float64), vals[:, product])
        assert np.abs(got - want[:, product]).max() <= tol + 1e-6
        counts.append(len(times))
    assert counts[0] < counts[1] < counts[2]
    # cubic curves on a rig with in-betweens: written LINEAR, within the tolerance of the cubic
    rng = np.random.default_rng(3)
    T = 6
    cubic = Animation(np.arange(T) * 0.2, rng.uniform(0, 1, (T, 4)), rig.names, interpolation="cubicspline",
                      in_tangents=rng.normal(size=(T, 4)), out_tangents=rng.normal(size=(T, 4)))
    times, out, interp = animation_samples(rig, cubic, tol=1e-4)
    assert interp == "LINEAR" and len(times) > 3 * T
    vals = out.reshape(len(times), -1).astype(np.float64)
    tau = _between(cubic.times)
    got = np.stack([np.interp(tau, times.astype(np.float64), col) for col in vals.T], axis=1)
    want = expand_weights(rig, cubic.sample(tau))
    # sliders within 1e-4; an in-between weight within 1e-4 times its schedule's steepest slope
    assert np.abs(got - want).max() < 1e-4 / 0.3 + 1e-5
    with pytest.raises(BlendrigError, match=r"tol must be a positive number \(weight units\); got 0"):
        animation_samples(rig, anim, tol=0)


def test_linear_rig_keeps_its_keys_and_min_crossings_alone(tmp_path):
    """No in-betweens or combinations: nothing is added (the player is already exact)."""
    from blendrig.io.gltf.write import animation_samples

    rig = planted_rig(uvs=False)
    plain = Rig(rig.neutral, rig.deltas, rig.names, rig.faces, parts=rig.parts)
    anim = _swinging()
    times, out, interp = animation_samples(plain, anim)
    np.testing.assert_array_equal(times, anim.times.astype(np.float32))
    assert interp == "LINEAR"


# --------------------------------------------------------------------------- issue 11: metres, float32
def test_gltf_holds_metres_and_the_extras_the_rigs_units(tmp_path):
    from blendrig.io.gltf.container import write_glb

    gltf = reader()
    rig = planted_rig()  # cm
    doc, bufs = read_container(write_gltf(rig, tmp_path / "r.glb"))
    ex = doc["meshes"][0]["extras"]["blendrig"]
    assert ex["units"] == "cm" and ex["file_units"] == "m"
    vmap = accessor(doc, bufs, ex["vertex_map"]).astype(np.int64)
    pos = accessor(doc, bufs, doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"])
    np.testing.assert_array_equal(pos, rig.part("head").in_units("m").neutral[vmap].astype(np.float32))
    back = gltf.read_gltf(tmp_path / "r.glb")
    assert back.units == "cm"
    np.testing.assert_allclose(back.neutral, rig.neutral, rtol=1e-6)
    # a file written before glTF was scaled (no file_units) still reads as it was written
    doc["meshes"][0]["extras"]["blendrig"].pop("file_units")
    doc["meshes"][1]["extras"]["blendrig"].pop("file_units")
    write_glb(tmp_path / "old.glb", doc, bufs[0])
    old = gltf.read_gltf(tmp_path / "old.glb")
    assert old.units == "cm"
    np.testing.assert_allclose(old.neutral, rig.neutral / 100, rtol=1e-6)


def test_update_refuses_float32_overflow_before_writing(tmp_path):
    rig = planted_rig()
    path = write_gltf(rig, tmp_path / "r.glb")
    d = np.array(rig.deltas)
    d[1, 2, 0] = 1e308
    with pytest.raises(BlendrigError, match=r"rig.deltas\[1, 2, 0\] is 1e\+306, beyond the largest float32"):
        update_gltf(path, tmp_path / "e.glb", rig=rig.replace(deltas=d))  # 1e308 cm = 1e306 m
    assert not (tmp_path / "e.glb").exists()
    with pytest.raises(BlendrigError, match=r"animation channel 'LeftEyeYaw'\[0\] is 1e\+39"):
        update_gltf(path, tmp_path / "e.glb", animation=Animation([0.0], [[0.0]], ("jawOpen",), channels={"LeftEyeYaw": [1e39]}))
