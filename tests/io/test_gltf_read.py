"""The glTF reader: accessors, EXT_meshopt_compression, node transforms, parts, blendrig extras,
animations, and bad input (only BlendrigError may come out)."""

from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blendrig import Rig
from blendrig.animation.curves import Animation
from blendrig.errors import BlendrigError, FormatError, UnsupportedError
from blendrig.evaluate import evaluate
from blendrig.io import load, load_weights
from blendrig.io.gltf.container import read_accessor, read_container, write_glb
from blendrig.io.gltf.read import read_animation, read_animation_or_none, read_gltf
from blendrig.io.gltf.meshopt import decode_view
from blendrig.rig import Part

CTYPE = {np.int8: 5120, np.uint8: 5121, np.int16: 5122, np.uint16: 5123, np.uint32: 5125, np.float32: 5126}
TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}


class Glb:
    """A tiny glb builder for planted files."""

    def __init__(self):
        self.blob = bytearray()
        self.doc = {"asset": {"version": "2.0"}, "bufferViews": [], "accessors": [], "meshes": [], "nodes": []}

    def view(self, data: bytes, **kw) -> int:
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data), **kw})
        self.blob += data
        return len(self.doc["bufferViews"]) - 1

    def acc(self, arr, *, normalized=False, **kw) -> int:
        arr = np.ascontiguousarray(arr)
        width = 1 if arr.ndim == 1 else arr.shape[1]
        a = {"bufferView": self.view(arr.tobytes()), "componentType": CTYPE[arr.dtype.type],
             "count": arr.shape[0], "type": TYPES[width], **kw}
        if normalized:
            a["normalized"] = True
        self.doc["accessors"].append(a)
        return len(self.doc["accessors"]) - 1

    def mesh(self, positions, faces, deltas=(), names=None, name=None, weights=None, uv=None) -> int:
        prim = {"attributes": {"POSITION": self.acc(np.asarray(positions, np.float32))},
                "indices": self.acc(np.asarray(faces, np.uint16).reshape(-1)), "mode": 4}
        if uv is not None:
            prim["attributes"]["TEXCOORD_0"] = self.acc(np.asarray(uv, np.float32))
        if len(deltas):
            prim["targets"] = [{"POSITION": self.acc(np.asarray(d, np.float32))} for d in deltas]
        m = {"primitives": [prim]}
        if name:
            m["name"] = name
        if names is not None:
            m["extras"] = {"targetNames": list(names)}
        if weights is not None:
            m["weights"] = list(weights)
        self.doc["meshes"].append(m)
        return len(self.doc["meshes"]) - 1

    def write(self, path):
        self.doc["buffers"] = [{"byteLength": len(self.blob)}]
        write_glb(path, self.doc, bytes(self.blob))
        return path


TRI = np.array([[0, 1, 2], [0, 2, 3]])
QUAD = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)


# --------------------------------------------------------------------------- facecap (real data)
@pytest.fixture(scope="module")
def facecap(facecap_glb):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_gltf(facecap_glb), read_animation(facecap_glb)


@pytest.fixture(scope="module")
def facecap_twin(facecap_decoded_glb):
    return read_gltf(facecap_decoded_glb), read_animation(facecap_decoded_glb)


def test_facecap_loads_with_a_texture_warning(facecap_glb):
    with pytest.warns(UserWarning, match="KHR_texture_basisu"):
        rig = load(facecap_glb)
    assert (rig.V, rig.K) == (2694, 52)
    assert [p.name for p in rig.parts] == ["head"]
    assert rig.units == "m" and rig.uvs.shape == (rig.M, 3, 2)
    assert {"eyeBlink_L", "eyeBlink_R", "jawOpen", "mouthSmile_L", "tongueOut"} <= set(rig.names)
    assert rig.default_weights[0] == pytest.approx(0.12167)


def test_every_compressed_accessor_equals_the_decoded_twin(facecap_glb, facecap_decoded_glb):
    dc, bc = read_container(facecap_glb)
    dd, bd = read_container(facecap_decoded_glb)
    assert bc[1] == b""  # the fallback buffer is a placeholder, never read
    assert len(dc["accessors"]) == len(dd["accessors"]) == 129
    cache = {}
    for i in range(len(dc["accessors"])):
        a = read_accessor(dc, bc, i, cache=cache)
        b = read_accessor(dd, bd, i)
        assert a.dtype == b.dtype and np.array_equal(a, b), f"accessor {i}"


def test_facecap_rig_and_animation_equal_the_twin(facecap, facecap_twin, facecap_glb):
    (rig, anim), (twin, tanim) = facecap, facecap_twin
    for key in ("neutral", "deltas", "faces", "default_weights"):
        assert np.array_equal(getattr(rig, key), getattr(twin, key)), key
    assert rig.names == twin.names
    # the twin lost its textures, hence the KHR_texture_transform that de-quantizes the uvs
    doc, _ = read_container(facecap_glb)
    tt = doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["extensions"]["KHR_texture_transform"]
    raw = np.stack([twin.uvs[..., 0], 1 - twin.uvs[..., 1]], -1)
    expect = raw * tt["scale"] + tt["offset"]
    assert np.allclose(rig.uvs, np.stack([expect[..., 0], 1 - expect[..., 1]], -1), atol=1e-9)
    assert 0 <= rig.uvs.min() and rig.uvs.max() <= 1
    assert anim.names == rig.names and anim.T == 335
    assert anim.duration == pytest.approx(11.13, abs=0.01)
    assert np.array_equal(anim.weights, tanim.weights) and sorted(anim.channels) == sorted(tanim.channels)
    assert all(np.array_equal(anim.channels[k], tanim.channels[k]) for k in anim.channels)


def test_facecap_node_transform_dequantizes(facecap, facecap_decoded_glb):
    rig, _ = facecap
    doc, buf = read_container(facecap_decoded_glb)
    q = read_accessor(doc, buf, 8).astype(float)  # the head's uint16 positions
    s, t = doc["nodes"][2]["scale"][0], np.array(doc["nodes"][2]["translation"])
    local = q * s + t
    # model space = the parents' similarity transform of the de-quantized positions
    A = np.column_stack([local, np.ones(len(local))])
    X, *_ = np.linalg.lstsq(A, rig.neutral, rcond=None)
    assert np.abs(A @ X - rig.neutral).max() < 1e-9
    assert np.allclose(np.linalg.svd(X[:3])[1], 0.1, rtol=1e-5)  # Empty (×10) · grp_scale (×0.01)


def test_facecap_animation_values(facecap, facecap_decoded_glb):
    _, anim = facecap
    assert anim.weights.min() >= 0 and anim.weights.max() <= 1  # normalized uint8 -> [0, 1]
    assert np.allclose(anim.weights * 255, np.round(anim.weights * 255), atol=1e-9)
    for node in ("grp_eyeLeft", "grp_eyeRight", "grp_transform"):
        q = np.stack([anim.channels[f"{node}.rotation.{c}"] for c in "xyzw"], 1)
        assert np.allclose(np.linalg.norm(q, axis=1), 1)
    assert "grp_transform.translation.x" in anim.channels
    assert np.array_equal(load_weights(facecap_decoded_glb).weights, anim.weights)
    with pytest.raises(BlendrigError, match="index must be an animation index in 0..3"):
        read_animation(facecap_decoded_glb, index=9)
    assert read_animation(facecap_decoded_glb, index=0).T == 335
    with pytest.raises(FormatError, match=r"animations\[1\] has no 'weights' channel"):
        read_animation(facecap_decoded_glb, index=1)


def test_facecap_mesh_selection(facecap_decoded_glb):
    assert read_gltf(facecap_decoded_glb, mesh="head").V == 2694
    with pytest.raises(BlendrigError, match="no mesh named 'nose'.*'head'"):
        read_gltf(facecap_decoded_glb, mesh="nose")
    with pytest.raises(BlendrigError, match="other morph targets"):
        read_gltf(facecap_decoded_glb, mesh=["head", "teeth"])
    eyes = read_gltf(facecap_decoded_glb, mesh="eyeLeft")  # a mesh without targets still reads
    assert eyes.K == 0 and eyes.V == 530
    with pytest.raises(BlendrigError, match="unknown option"):
        read_gltf(facecap_decoded_glb, meshes="head")


# --------------------------------------------------------------------------- accessors
def test_normalized_and_plain_component_types(tmp_path):
    g = Glb()
    vals = {np.int8: [-128, -127, 0, 127], np.uint8: [0, 1, 128, 255], np.int16: [-32768, -1, 0, 32767],
            np.uint16: [0, 1, 30000, 65535]}
    div = {np.int8: 127, np.uint8: 255, np.int16: 32767, np.uint16: 65535}
    idx = {t: g.acc(np.array(v, t), normalized=True) for t, v in vals.items()}
    plain = {t: g.acc(np.array([1, 2, 3], t)) for t in CTYPE}
    doc, buf = read_container(g.write(tmp_path / "n.glb"))
    for t, v in vals.items():
        got = read_accessor(doc, buf, idx[t])
        assert got.dtype == np.float64
        assert np.allclose(got, np.maximum(np.array(v) / div[t], -1.0))
    for t, i in plain.items():
        got = read_accessor(doc, buf, i)
        assert got.dtype == np.dtype(t) and got.tolist() == [1, 2, 3]


def test_strided_interleaved_accessors(tmp_path):
    g = Glb()
    pos = np.arange(12, dtype=np.float32).reshape(4, 3)
    uv = np.arange(8, dtype=np.int16).reshape(4, 2) * 1000
    rec = np.zeros(4, dtype=[("p", "<f4", 3), ("uv", "<i2", 2), ("pad", "<i2", 2)])
    rec["p"], rec["uv"] = pos, uv
    v = g.view(rec.tobytes(), byteStride=20)
    g.doc["accessors"] += [
        {"bufferView": v, "componentType": 5126, "count": 4, "type": "VEC3"},
        {"bufferView": v, "byteOffset": 12, "componentType": 5122, "count": 4, "type": "VEC2", "normalized": True},
        {"bufferView": v, "byteOffset": 12, "componentType": 5122, "count": 4, "type": "VEC2"},
    ]
    doc, buf = read_container(g.write(tmp_path / "s.glb"))
    assert np.array_equal(read_accessor(doc, buf, 0), pos)
    assert np.allclose(read_accessor(doc, buf, 1), uv / 32767)
    assert np.array_equal(read_accessor(doc, buf, 2), uv)


def test_sparse_accessors_on_zeros_and_on_a_view(tmp_path):
    g = Glb()
    base = g.acc(np.ones((6, 3), np.float32))
    iv = g.view(np.array([1, 4], np.uint16).tobytes())
    vv = g.view(np.array([[1, 2, 3], [4, 5, 6]], np.float32).tobytes())
    sparse = {"count": 2, "indices": {"bufferView": iv, "componentType": 5123}, "values": {"bufferView": vv}}
    g.doc["accessors"] += [
        {"componentType": 5126, "count": 6, "type": "VEC3", "sparse": sparse},
        {"bufferView": g.doc["accessors"][base]["bufferView"], "componentType": 5126, "count": 6, "type": "VEC3", "sparse": sparse},
        {"componentType": 5126, "count": 3, "type": "VEC3", "sparse": sparse},  # index 4 out of range
    ]
    doc, buf = read_container(g.write(tmp_path / "sp.glb"))
    on_zeros, on_view = read_accessor(doc, buf, 1), read_accessor(doc, buf, 2)
    expect = np.zeros((6, 3))
    expect[[1, 4]] = [[1, 2, 3], [4, 5, 6]]
    assert np.array_equal(on_zeros, expect)
    expect[[0, 2, 3, 5]] = 1
    assert np.array_equal(on_view, expect)
    with pytest.raises(FormatError, match=r"accessors\[3\]\.sparse\.indices must lie in 0\.\.2"):
        read_accessor(doc, buf, 3)


def test_out_of_range_accessor_names_file_accessor_and_field(tmp_path):
    g = Glb()
    i = g.acc(np.zeros((4, 3), np.float32))
    g.doc["accessors"].append(dict(g.doc["accessors"][i], count=5))
    g.doc["accessors"].append(dict(g.doc["accessors"][i], bufferView=7))
    g.doc["accessors"].append(dict(g.doc["accessors"][i], componentType=1234))
    g.doc["bufferViews"].append({"buffer": 0, "byteOffset": 40, "byteLength": 100})
    g.doc["accessors"].append(dict(g.doc["accessors"][i], bufferView=1))
    path = g.write(tmp_path / "bad.glb")
    doc, buf = read_container(path)
    with pytest.raises(FormatError, match=r"bad\.glb: accessors\[1\] \(byteOffset 0, count 5, stride 12\) needs 60 bytes of bufferViews\[0\], which holds 48"):
        read_accessor(doc, buf, 1, path=path)
    with pytest.raises(FormatError, match=r"refers to bufferViews\[7\]"):
        read_accessor(doc, buf, 2, path=path)
    with pytest.raises(FormatError, match=r"accessors\[3\]\.componentType must be one of"):
        read_accessor(doc, buf, 3, path=path)
    with pytest.raises(FormatError, match=r"bufferViews\[1\] spans bytes 40\.\.140"):
        read_accessor(doc, buf, 4, path=path)


# --------------------------------------------------------------------------- meshes, nodes, parts
def _rot(axis_angle):
    ax = np.asarray(axis_angle[:3], float)
    a = axis_angle[3]
    q = np.append(ax / np.linalg.norm(ax) * np.sin(a / 2), np.cos(a / 2))
    from scipy.spatial.transform import Rotation

    return q, Rotation.from_quat(q).as_matrix()


def test_node_transforms_positions_and_deltas(tmp_path):
    g = Glb()
    d = np.array([[0, 0, 1.0]] * 4)
    g.mesh(QUAD, TRI, [d], ["lift"], name="face")
    q, R = _rot([1, 2, 3, 0.7])
    child = np.eye(4)
    child[:3, :3] = np.diag([2.0, 2.0, 2.0])
    child[:3, 3] = [0, 0, 5]
    g.doc["nodes"] = [
        {"name": "root", "rotation": q.tolist(), "translation": [1, 2, 3], "scale": [3, 3, 3], "children": [1]},
        {"name": "child", "matrix": child.T.reshape(-1).tolist(), "mesh": 0},
    ]
    g.doc["scenes"], g.doc["scene"] = [{"nodes": [0]}], 0
    rig = read_gltf(g.write(tmp_path / "n.glb"))
    L = 3 * R @ child[:3, :3]
    t = 3 * R @ child[:3, 3] + [1, 2, 3]
    assert np.allclose(rig.neutral, QUAD @ L.T + t)
    assert np.allclose(rig.deltas[0], d @ L.T)
    raw = read_gltf(tmp_path / "n.glb", apply_transforms=False)
    assert np.allclose(raw.neutral, QUAD)


def test_parts_primitives_selection_names_weights(tmp_path):
    g = Glb()
    d = np.full((4, 3), 0.1)
    g.mesh(QUAD, TRI, [d, 2 * d], ["a", "b"], name="head", weights=[0.5, 0.25])
    g.mesh(QUAD + 5, TRI, [3 * d, 4 * d], ["b", "a"], name="lashes")  # same names, other order
    g.mesh(QUAD + 9, TRI, name="eyes")  # no targets: not a part
    g.mesh(QUAD, TRI, [d], None, name="other")  # other targets: not picked by default
    # a second primitive on "head"
    g.doc["meshes"][0]["primitives"].append(dict(g.doc["meshes"][1]["primitives"][0]))
    g.doc["nodes"] = [{"mesh": i} for i in range(4)]
    g.doc["nodes"][1]["weights"] = [0.0, 0.0]
    g.doc["nodes"][0]["weights"] = [0.9, 0.8]  # node weights override mesh weights
    path = g.write(tmp_path / "p.glb")
    rig = read_gltf(path)
    assert [p.name for p in rig.parts] == ["head/0", "head/1", "lashes"]
    assert rig.names == ("a", "b") and rig.V == 12 and rig.M == 6
    assert np.array_equal(rig.faces, np.concatenate([TRI, TRI + 4, TRI + 8]))
    assert np.allclose(rig.deltas[0, 8:], 4 * d) and np.allclose(rig.deltas[1, 8:], 3 * d)  # reordered
    assert np.allclose(rig.default_weights, [0.9, 0.8])
    other = read_gltf(path, mesh="other")
    assert other.names == ("target_0",) and other.parts[0].name == "other"


def test_uvs_per_corner_with_v_up(tmp_path):
    g = Glb()
    uv = np.array([[0, 0], [1, 0], [1, 0.25], [0, 1]], float)
    g.mesh(QUAD, TRI, [QUAD * 0.1], ["t"], uv=uv)
    g.doc["nodes"] = [{"mesh": 0}]
    rig = read_gltf(g.write(tmp_path / "uv.glb"))
    flipped = np.column_stack([uv[:, 0], 1 - uv[:, 1]])
    assert np.allclose(rig.uvs, flipped[TRI])
    assert rig.V == 4  # a foreign file keeps its vertices


def test_required_extensions(tmp_path):
    g = Glb()
    g.mesh(QUAD, TRI, [QUAD], ["t"])
    g.doc["extensionsRequired"] = ["KHR_mesh_quantization", "KHR_draco_mesh_compression"]
    with pytest.raises(UnsupportedError, match="KHR_draco_mesh_compression"):
        read_gltf(g.write(tmp_path / "e.glb"))
    g.doc["extensionsRequired"] = ["KHR_texture_basisu", "EXT_texture_webp"]
    with pytest.warns(UserWarning, match="KHR_texture_basisu, EXT_texture_webp"):
        assert read_gltf(g.write(tmp_path / "e.glb")).K == 1


# --------------------------------------------------------------------------- animations
def _anim_file(tmp_path, interp, values, times, extra=None):
    g = Glb()
    g.mesh(QUAD, TRI, [QUAD * 0.1, QUAD * 0.2], ["a", "b"])
    g.doc["nodes"] = [{"mesh": 0, "name": "face"}]
    s = {"input": g.acc(np.asarray(times, np.float32)), "output": g.acc(np.asarray(values).reshape(-1)), "interpolation": interp}
    anim = {"samplers": [s], "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}
    if extra is not None:
        anim["samplers"].append({"input": s["input"], "output": g.acc(np.asarray(extra, np.float32))})
        anim["channels"].append({"sampler": 1, "target": {"node": 0, "path": "translation"}})
    g.doc["animations"] = [{"samplers": [], "channels": []}, anim]
    return g.write(tmp_path / f"{interp}.glb")


def test_animation_step_linear_cubic(tmp_path):
    t = [0.0, 0.5, 1.0]
    w = np.array([[0, 1], [0.5, 0.25], [1, 0]], np.float32)
    a = read_animation(_anim_file(tmp_path, "STEP", w, t, extra=[[0, 0, 0], [1, 2, 3], [2, 4, 6]]))
    assert a.interpolation == "step" and a.names == ("a", "b") and np.allclose(a.weights, w)
    assert np.allclose(a.channels["face.translation.y"], [0, 2, 4])
    u8 = (w * 255).round().astype(np.uint8)
    g = _anim_file(tmp_path, "LINEAR", u8, t)
    doc, _ = read_container(g)
    doc["accessors"][-1]["normalized"] = True
    a = read_animation(_anim_file_with(doc, g))
    assert np.allclose(a.weights, u8 / 255)
    cubic = np.stack([w * 0 - 1, w, w * 0 + 2], axis=1)  # (T, 3, K): in-tangent, value, out-tangent
    a = read_animation(_anim_file(tmp_path, "CUBICSPLINE", cubic.astype(np.float32), t))
    assert a.interpolation == "cubicspline"
    assert np.allclose(a.weights, w) and np.allclose(a.in_tangents, -1) and np.allclose(a.out_tangents, 2)
    with pytest.raises(FormatError, match="weights output has 6 values; expected 3"):
        read_animation(_anim_file(tmp_path, "CUBICSPLINE", w, t))
    with pytest.raises(FormatError, match=r"animations\[0\] has no 'weights' channel"):
        read_animation(_anim_file(tmp_path, "LINEAR", w, t), index=0)


def _anim_file_with(doc, path):
    _, buf = read_container(path)
    write_glb(path, doc, buf[0])
    return path


def test_no_animation_is_an_error(tmp_path):
    g = Glb()
    g.mesh(QUAD, TRI, [QUAD], ["t"])
    path = g.write(tmp_path / "still.glb")
    with pytest.raises(FormatError, match="no animation with 'weights' channels"):
        read_animation(path)
    assert read_animation_or_none(path) is None


# --------------------------------------------------------------------------- blendrig extras
def _two_part_rig(make_rig):
    a, b = make_rig(nx=4, ny=3, K=3, seed=1), make_rig(nx=3, ny=3, K=3, seed=2)
    rng = np.random.default_rng(3)
    neutral = np.concatenate([a.neutral, b.neutral + [3, 0, 0]])
    faces = np.concatenate([a.faces, b.faces + a.V])
    rig = Rig(neutral, np.concatenate([a.deltas, b.deltas], 1), a.names, faces,
              uvs=rng.random((len(faces), 3, 2)), polygon_ids=np.concatenate([a.polygon_ids, b.polygon_ids + 100]),
              parts=(Part("skin", 0, a.V, 0, a.M), Part("lashes", a.V, rig_v := a.V + b.V, a.M, len(faces))),
              units="cm", metadata={"source": "test"})
    mask = rng.random(rig_v)
    mask[:2] = 0
    return (rig.with_inbetween("t0", 0.4, rng.normal(size=(rig_v, 3)))
            .with_combination(("t1", "t2"), rng.normal(size=(rig_v, 3)), "min")
            .with_limits("t2", -1, 2).with_muted("t1").with_mask("t0", mask))


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_blendrig_extras_restore_the_rig(tmp_path, make_rig, suffix):
    from blendrig.io.gltf.write import write_gltf

    rig = _two_part_rig(make_rig)
    anim = Animation(np.arange(4) / 30, np.random.default_rng(4).random((4, 3)), rig.names)
    path = write_gltf(rig, tmp_path / f"rt{suffix}", animation=anim)
    got = read_gltf(path)
    assert got.V == rig.V and [p.name for p in got.parts] == ["skin", "lashes"]  # seams merged back
    assert got.parts == rig.parts and got.names == rig.names
    assert np.array_equal(got.faces, rig.faces) and np.array_equal(got.polygon_ids, rig.polygon_ids)
    for key in ("neutral", "uvs", "limits", "default_weights"):
        assert np.allclose(getattr(got, key), getattr(rig, key), atol=1e-6), key
    assert got.muted.tolist() == rig.muted.tolist() and got.units == "cm" and dict(got.metadata) == {"source": "test"}
    assert np.allclose(got.masks[0], rig.masks[0], atol=1e-7) and got.masks[1] is None
    live = rig.masks[0] != 0  # stored deltas are masked: where the mask is 0 the delta is gone
    assert np.allclose(got.deltas[0][live], rig.deltas[0][live], atol=1e-5)
    assert np.allclose(got.deltas[1:], rig.deltas[1:], atol=1e-6)
    (ib,), (cb,) = got.inbetweens, got.combinations
    assert (ib.target, ib.weight, cb.members, cb.method) == ("t0", 0.4, ("t1", "t2"), "min")
    assert np.allclose(ib.delta[live], rig.inbetweens[0].delta[live], atol=1e-5)
    assert np.allclose(cb.delta, rig.combinations[0].delta, atol=1e-6)
    w = np.random.default_rng(5).random((3, 3))
    assert np.allclose(evaluate(got, w), evaluate(rig, w), atol=1e-5)
    back = read_animation(path)  # in-between hat weights fold back into the slider weight
    assert back.names == rig.names
    keys = np.isin(back.times.astype(np.float32), anim.times.astype(np.float32))
    assert keys.sum() == anim.T  # the writer adds keys between them (knot and member crossings)
    assert np.allclose(back.weights[keys][:, [0, 2]], anim.weights[:, [0, 2]], atol=1e-6)


def test_blendrig_extras_inconsistent_is_a_format_error(tmp_path):
    g = Glb()
    g.mesh(QUAD, TRI, [QUAD, QUAD], ["a", "a@0.50"])
    g.doc["meshes"][0]["extras"]["blendrig"] = {"format_version": 1, "targets": ["a"], "inbetweens": []}
    with pytest.raises(FormatError, match="describes 1 of the mesh's 2 morph targets"):
        read_gltf(g.write(tmp_path / "x.glb"))
    g.doc["meshes"][0]["extras"]["blendrig"] = {"format_version": 7}
    with pytest.raises(UnsupportedError, match="format_version is 7"):
        read_gltf(g.write(tmp_path / "x.glb"))


# --------------------------------------------------------------------------- meshopt codec
def _encode_attributes(elems: np.ndarray) -> bytes:
    """A plain encoder of mode ATTRIBUTES using only 0-bit and 8-bit groups (for tests)."""
    count, stride = elems.shape
    zig = lambda d: ((d << 1) ^ (d >> 7)).astype(np.uint8)  # noqa: E731 - int8 zigzag
    prev = np.vstack([elems[:1] * 0, elems[:-1]])
    deltas = zig((elems.astype(np.int16) - prev.astype(np.int16)).astype(np.int8).astype(np.int16))
    out = bytearray([0xA0])
    max_block = min((8192 // stride) & ~15, 256)
    for s in range(0, count, max_block):
        blk = deltas[s:s + max_block]
        n = blk.shape[0]
        groups = (n + 15) // 16
        pad = np.zeros((groups * 16, stride), np.uint8)
        pad[:n] = blk
        for k in range(stride):
            modes = [0 if not pad[16 * g:16 * g + 16, k].any() else 3 for g in range(groups)]
            hdr = bytearray((groups + 3) // 4)
            for g, m in enumerate(modes):
                hdr[g // 4] |= m << (2 * (g % 4))
            out += hdr
            for g, m in enumerate(modes):
                if m:
                    out += pad[16 * g:16 * g + 16, k].tobytes()
    out += bytes(max(stride, 32) - stride) + bytes(stride)  # tail: zero baseline
    return bytes(out)


def _varint(v: int) -> bytes:
    out = bytearray()
    while True:
        out.append((v & 0x7F) | (0x80 if v > 0x7F else 0))
        v >>= 7
        if not v:
            return bytes(out)


def test_meshopt_attributes_round_trip_and_errors():
    rng = np.random.default_rng(0)
    for count, stride in [(1, 4), (17, 8), (700, 12), (40, 256)]:
        elems = rng.integers(0, 256, (count, stride), dtype=np.uint8)
        if count > 9:
            elems[5:30] = elems[4]  # a run of equal elements: zero groups
        data = _encode_attributes(elems)
        assert np.array_equal(decode_view(data, count, stride, "ATTRIBUTES").reshape(count, stride), elems)
    with pytest.raises(FormatError, match="header must be 0xa0"):
        decode_view(b"\xa1" + data[1:], 40, 256, "ATTRIBUTES")
    with pytest.raises(FormatError, match="truncated|too short|unexpected"):
        decode_view(data[:-40], 40, 256, "ATTRIBUTES")
    with pytest.raises(FormatError, match="multiple of 4"):
        decode_view(data, 40, 6, "ATTRIBUTES")


def test_meshopt_indices_and_exponential():
    idx = [0, 1, 2, 2, 1, 3, 100000, 5]
    body, last = bytearray([0xD1]), 0
    for i in idx:  # baseline 0 only: v = zigzag(delta) << 1
        d = i - last
        last = i
        body += _varint(((d << 1) ^ (d >> 31)) << 1 & 0xFFFFFFFF)
    body += bytes(4)
    out = decode_view(bytes(body), len(idx), 4, "INDICES").view("<u4")
    assert out.tolist() == idx
    with pytest.raises(FormatError, match="varints"):
        decode_view(bytes(body[:-5]) + bytes(4), len(idx), 4, "INDICES")
    e, m = np.array([-3, 0, 5, -100]), np.array([5, -7, 123456, -1])
    raw = ((e.astype(np.int64) << 24) | (m & 0xFFFFFF)).astype(np.uint32)
    from blendrig.io.gltf.meshopt import apply_filter

    got = apply_filter(raw.view(np.uint8).reshape(4, 4), "EXPONENTIAL").view("<f4").reshape(-1)
    assert np.array_equal(got, (m * 2.0 ** e).astype(np.float32))


# --------------------------------------------------------------------------- bad input, fuzzing
def _glb_parts(raw: bytes):
    n = struct.unpack_from("<I", raw, 12)[0]
    return raw[20:20 + n], 20 + n


def test_truncated_and_corrupted_glb(tmp_path, facecap_glb):
    raw = facecap_glb.read_bytes()
    p = tmp_path / "t.glb"
    for cut in (0, 10, 19, 100, len(raw) // 2, len(raw) - 1):
        p.write_bytes(raw[:cut])
        with pytest.raises(FormatError, match="t.glb"):
            read_gltf(p)
    p.write_bytes(raw[:12] + b"\x10\0\0\0JSON{not json at all}" + raw[36:])
    with pytest.raises(FormatError, match="JSON"):
        read_gltf(p)
    js, end = _glb_parts(raw)
    doc = json.loads(js)
    doc["bufferViews"][1]["extensions"]["EXT_meshopt_compression"]["byteLength"] -= 50
    write_glb(p, doc, raw[end + 8:])
    with pytest.raises(FormatError, match=r"bufferViews\[1\]\.extensions\.EXT_meshopt_compression"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            read_gltf(p)
    doc["bufferViews"][1] = {"buffer": 1, "byteLength": 8}  # an uncompressed view on the fallback buffer
    write_glb(p, doc, raw[end + 8:])
    with pytest.raises(FormatError, match="holds no data"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            read_gltf(p)


def _read_quietly(p):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            read_gltf(p)
            read_animation_or_none(p)
        except BlendrigError:
            pass


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.mark.slow
@FUZZ
@given(st.lists(st.tuples(st.integers(0, 2**31), st.integers(0, 255)), min_size=1, max_size=8))
def test_fuzz_binary_bytes(tmp_path_factory, facecap_decoded_glb, flips):
    raw = bytearray(facecap_decoded_glb.read_bytes())
    for pos, val in flips:
        raw[pos % len(raw)] = val
    p = tmp_path_factory.mktemp("fz") / "f.glb"
    p.write_bytes(bytes(raw))
    _read_quietly(p)


@pytest.mark.slow
@FUZZ
@given(st.lists(st.tuples(st.integers(0, 2**31), st.sampled_from(b'0123456789-.,:[]{}"e ')), min_size=1, max_size=4))
def test_fuzz_json_chunk(tmp_path_factory, facecap_decoded_glb, flips):
    raw = facecap_decoded_glb.read_bytes()
    js, end = _glb_parts(raw)
    js = bytearray(js)
    for pos, val in flips:
        js[pos % len(js)] = val
    p = tmp_path_factory.mktemp("fz") / "j.glb"
    p.write_bytes(raw[:20] + bytes(js) + raw[end:])
    _read_quietly(p)


def _meshopt_streams(raw: bytes) -> list[tuple[range, dict]]:
    """Each EXT_meshopt_compression stream in the glb's BIN chunk (buffer 0): its file offsets,
    read from the view's extension entry, and that entry."""
    js, end = _glb_parts(raw)
    n, kind = struct.unpack_from("<I4s", raw, end)
    assert kind == b"BIN\0"
    streams = []
    for view in json.loads(js)["bufferViews"]:
        ext = view.get("extensions", {}).get("EXT_meshopt_compression")
        if ext is not None and ext["buffer"] == 0:
            first = end + 8 + ext.get("byteOffset", 0)
            streams.append((range(first, first + ext["byteLength"]), ext))
    assert streams and all(span.stop <= end + 8 + n for span, _ in streams)
    return streams


def test_meshopt_streams_are_where_the_file_says(facecap_glb):
    # the fuzz below flips bytes of these spans only: each must decode, as it lies, to its view
    raw = facecap_glb.read_bytes()
    streams = _meshopt_streams(raw)
    assert len(streams) == 9
    for span, ext in streams:
        out = decode_view(raw[span.start:span.stop], ext["count"], ext["byteStride"], ext["mode"],
                          ext.get("filter", "NONE"))
        assert out.size == ext["count"] * ext["byteStride"]


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, 2**31), st.integers(0, 255)), min_size=1, max_size=8))
def test_fuzz_meshopt_streams(tmp_path_factory, facecap_glb, flips):
    raw = bytearray(facecap_glb.read_bytes())
    # flip bytes of the compressed streams only (the offsets come from the file's JSON); each
    # stream is as likely to be hit as any other, the 205-byte one as the 123,794-byte one
    spans = [span for span, _ in _meshopt_streams(bytes(raw))]
    for pos, val in flips:
        span = spans[pos % len(spans)]
        raw[span[(pos // len(spans)) % len(span)]] = val
    p = tmp_path_factory.mktemp("fz") / "m.glb"
    p.write_bytes(bytes(raw))
    _read_quietly(p)


# --------------------------------------------------------------------------- issue 12: refused files
def _quad_glb(path, positions, *, used=None, extra_node=None):
    g = Glb()
    prim = {"attributes": {"POSITION": g.acc(positions)}, "indices": g.acc(np.asarray(TRI, np.uint16).reshape(-1)), "mode": 4}
    g.doc["meshes"].append({"primitives": [prim]})
    g.doc["nodes"].append({"mesh": 0})
    if extra_node is not None:
        g.doc["nodes"].append(extra_node)
    if used:
        g.doc["extensionsUsed"] = list(used)
    return g.write(path)


def test_integer_positions_need_khr_mesh_quantization(tmp_path):
    q = QUAD.astype(np.uint8)
    with pytest.raises(FormatError, match=r"u8\.glb: meshes\[0\]\.primitives\[0\]\.attributes\.POSITION \(accessors\[0\]\) "
                                          r"is UNSIGNED_BYTE; glTF allows FLOAT positions unless the file uses KHR_mesh_quantization"):
        read_gltf(_quad_glb(tmp_path / "u8.glb", q))
    rig = read_gltf(_quad_glb(tmp_path / "q.glb", q, used=["KHR_mesh_quantization"]))
    np.testing.assert_array_equal(rig.neutral, QUAD)  # the extension makes the same bytes valid


def test_a_node_pointing_at_a_missing_mesh_is_refused(tmp_path):
    path = _quad_glb(tmp_path / "n.glb", QUAD.astype(np.float32), extra_node={"mesh": 7})
    for call in (read_gltf, lambda p: __import__("blendrig.io.gltf.scene", fromlist=["x"]).load_scene(p)):
        with pytest.raises(FormatError, match=r"n\.glb: nodes\[1\]\.mesh is 7, but the file has 1 meshes") as exc:
            call(path)
        assert "\n" not in str(exc.value)


@pytest.mark.slow
def test_an_unknown_meshopt_filter_is_refused(tmp_path, facecap_glb):
    doc, bufs = read_container(facecap_glb)
    view = next(i for i, v in enumerate(doc["bufferViews"])
                if (v.get("extensions") or {}).get("EXT_meshopt_compression", {}).get("mode") == "ATTRIBUTES")
    doc["bufferViews"][view]["extensions"]["EXT_meshopt_compression"]["filter"] = "WAVELET"
    doc["buffers"][0].pop("uri", None)
    write_glb(tmp_path / "f.glb", doc, bufs[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(FormatError, match=rf"f\.glb: bufferViews\[{view}\]\.extensions\.EXT_meshopt_compression: "
                                              r"filter must be one of NONE, OCTAHEDRAL, QUATERNION, EXPONENTIAL; got 'WAVELET'"):
            read_gltf(tmp_path / "f.glb")
