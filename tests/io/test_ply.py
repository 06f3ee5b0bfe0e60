"""PLY meshes (ascii, binary both endians) and PLY-folder rigs; bad input; fuzz."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blendrig.errors import BlendrigError, FormatError
from blendrig.io.ply import read_ply, read_ply_rig, write_ply, write_ply_rig

SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)


def _binary(endian: str, vtype="f8", itype="u4") -> bytes:
    names = {"f8": "double", "f4": "float", "u4": "uint", "i4": "int"}
    hdr = (
        f"ply\nformat binary_{'big' if endian == '>' else 'little'}_endian 1.0\ncomment x\n"
        f"element vertex 5\nproperty {names[vtype]} x\nproperty {names[vtype]} y\nproperty {names[vtype]} z\n"
        f"element face 2\nproperty list uchar {names[itype]} vertex_indices\nend_header\n"
    ).encode()
    f = bytes([4]) + np.array([0, 1, 2, 3], endian + itype).tobytes() + bytes([3]) + np.array([1, 4, 2], endian + itype).tobytes()
    return hdr + SQUARE.astype(endian + vtype).tobytes() + f


@pytest.mark.parametrize("endian", ["<", ">"])
def test_binary_both_endians_mixed_polygons(tmp_path, endian):
    (tmp_path / "m.ply").write_bytes(_binary(endian))
    pos, faces, uvs, poly = read_ply(tmp_path / "m.ply")
    np.testing.assert_array_equal(pos, SQUARE)
    assert faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]] and poly.tolist() == [0, 0, 1] and uvs is None


def test_ascii_with_uvs_and_extra_element(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "property float s\nproperty float t\nelement face 1\nproperty list uchar int vertex_indices\n"
        "element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n"
        "0 0 0 0 0\n1 0 0 1 0\n1 1 0 1 1\n0 1 0 0 1\n4 0 1 2 3\n0 1\n"
    )
    (tmp_path / "a.ply").write_text(text)
    pos, faces, uvs, poly = read_ply(tmp_path / "a.ply")
    assert faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    np.testing.assert_array_equal(uvs[1], [[0, 0], [1, 1], [0, 1]])


def test_write_read_round_trip_restores_quads(tmp_path, make_rig):
    rig = make_rig()
    p = write_ply(tmp_path / "m.ply", rig.neutral, rig.faces, polygon_ids=rig.polygon_ids)
    assert b"element face 20\n" in p.read_bytes()[:400]
    pos, faces, _, poly = read_ply(p)
    np.testing.assert_array_equal(pos, rig.neutral)
    np.testing.assert_array_equal(faces, rig.faces)
    np.testing.assert_array_equal(poly, rig.polygon_ids)


def test_ply_rig_round_trip(tmp_path, make_rig):
    rig = make_rig(K=3).with_limits("t1", -1, 1).with_inbetween("t0", 0.5, np.ones((30, 3)))
    out = write_ply_rig(rig, tmp_path / "r")
    back = read_ply_rig(out)
    assert back.names == rig.names and len(back.inbetweens) == 1
    np.testing.assert_allclose(back.deltas, rig.deltas, atol=1e-12)
    np.testing.assert_array_equal(back.limits, rig.limits)
    (out / "blendrig.json").unlink()
    assert read_ply_rig(out).names == rig.names  # the folder rule: expressions/ beside neutral.ply


def test_ict_neutral_as_ply(ict_rig, tmp_path):
    p = write_ply(tmp_path / "ict.ply", ict_rig.neutral, ict_rig.faces, polygon_ids=ict_rig.polygon_ids)
    pos, faces, _, poly = read_ply(p)
    np.testing.assert_array_equal(pos, ict_rig.neutral)
    np.testing.assert_array_equal(faces, ict_rig.faces)
    np.testing.assert_array_equal(poly, ict_rig.polygon_ids)


def test_rig_target_of_other_topology(tmp_path):
    (tmp_path / "expressions").mkdir()
    write_ply(tmp_path / "neutral.ply", SQUARE, [[0, 1, 2], [0, 2, 3]])
    write_ply(tmp_path / "expressions" / "a.ply", SQUARE, [[0, 1, 2], [0, 2, 4]])
    with pytest.raises(FormatError, match=r"a\.ply: target faces differ"):
        read_ply_rig(tmp_path)
    write_ply(tmp_path / "expressions" / "a.ply", SQUARE[:4], [[0, 1, 2], [0, 2, 3]])
    with pytest.raises(FormatError, match=r"a\.ply: target has 4 vertices; the neutral neutral\.ply has 5"):
        read_ply_rig(tmp_path)


@pytest.mark.parametrize(
    "data, match",
    [
        (b"obj\n", "not a PLY file"),
        (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n", "no end_header"),
        (b"ply\nformat weird 1.0\nend_header\n", "unknown format"),
        (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n", "truncated"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 nan 0\n", "vertex 0 is not finite"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n", "lacks properties z"),
    ],
)
def test_bad_files(tmp_path, data, match):
    (tmp_path / "x.ply").write_bytes(data)
    with pytest.raises(FormatError, match=match):
        read_ply(tmp_path / "x.ply")


def test_truncated_binary(tmp_path):
    (tmp_path / "t.ply").write_bytes(_binary("<")[:-3])
    with pytest.raises(FormatError, match="truncated"):
        read_ply(tmp_path / "t.ply")


def test_write_validates(tmp_path):
    with pytest.raises(BlendrigError, match=r"faces must index vertices 0\.\.4"):
        write_ply(tmp_path / "x.ply", SQUARE, [[0, 1, 7]])


@pytest.fixture(scope="module")
def ply_samples(tmp_path_factory):
    d = tmp_path_factory.mktemp("plyfuzz")
    rng = np.random.default_rng(0)
    pos = rng.random((40, 3))
    faces = rng.integers(0, 40, size=(30, 3))
    binary = write_ply(d / "b.ply", pos, faces).read_bytes()
    lines = ["ply", "format ascii 1.0", "element vertex 40"] + [f"property float {c}" for c in "xyz"]
    lines += ["element face 30", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(map(repr, p)) for p in pos.tolist()] + ["3 " + " ".join(map(str, f)) for f in faces.tolist()]
    return [binary, ("\n".join(lines) + "\n").encode()]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_ply_reader(ply_samples, tmp_path, data):
    buf = bytearray(data.draw(st.sampled_from(ply_samples)))
    for _ in range(data.draw(st.integers(1, 5))):
        i = data.draw(st.integers(0, len(buf) - 1)) if buf else 0
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        if op == "flip" and buf:
            buf[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del buf[i:]
        else:
            buf[i:i] = data.draw(st.sampled_from([b"9", b" ", b"\n", b"nan", b"-1", b"\xff\xff\xff\x7f", b"element"]))
    (tmp_path / "f.ply").write_bytes(bytes(buf))
    try:
        pos, faces, _, poly = read_ply(tmp_path / "f.ply")
    except BlendrigError:
        return
    assert np.isfinite(pos).all() and (faces.size == 0 or faces.max() < pos.shape[0])


def test_save_to_a_ply_file_writes_one_mesh_or_says_why_not(tmp_path, make_rig):
    from blendrig import Inbetween, Rig, load, save

    rig = make_rig(nx=5, ny=4, K=2, seed=3)
    bare = Rig(rig.neutral, np.zeros((0, rig.V, 3)), (), rig.faces, polygon_ids=rig.polygon_ids)
    out = save(bare, tmp_path / "face.ply")
    assert out.is_file()
    positions, faces, _, _ = read_ply(out)
    np.testing.assert_array_equal(positions, rig.neutral)
    np.testing.assert_array_equal(faces, rig.faces)
    assert load(out).K == 0
    shaped = rig.replace(inbetweens=(Inbetween("t0", 0.5, np.zeros((rig.V, 3))),))
    with pytest.raises(BlendrigError, match=r"rig\.ply: a \.ply file holds one mesh, and this rig has 2 target\(s\) "
                                            r"and 1 in-between/combination shape\(s\); give a folder path"):
        save(shaped, tmp_path / "rig.ply")
    assert not (tmp_path / "rig.ply").exists()
