"""OBJ meshes and OBJ-folder rigs: real ICT data, planted rigs, round trips, bad input, fuzz."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blendrig import Rig
from blendrig.errors import BlendrigError, FormatError
from blendrig.geometry import triangulate
from blendrig.io.obj import read_obj, read_obj_rig, write_obj, write_obj_rig

QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\n"


def _write(path, text):
    path.write_text(text)
    return path


def _naive(path):
    """A plain line-by-line OBJ reader to check the vectorised one against."""
    v, vt, polys, tpolys = [], [], [], []
    for line in path.read_text().splitlines():
        t = line.split()
        if not t:
            continue
        if t[0] == "v":
            v.append([float(x) for x in t[1:4]])
        elif t[0] == "vt":
            vt.append([float(x) for x in t[1:3]])
        elif t[0] == "f":
            polys.append([int(c.split("/")[0]) - 1 for c in t[1:]])
            tpolys.append([int(c.split("/")[1]) - 1 for c in t[1:]])
    faces, poly = triangulate(polys)
    tf, _ = triangulate(tpolys)
    return np.array(v), faces, np.array(vt)[tf], poly


# ---------------------------------------------------------------------- real data
def test_ict_rig_counts(ict_rig):
    r = ict_rig
    assert (r.V, r.K, r.M) == (26719, 57, 52220)
    assert r.polygon_ids.max() + 1 == 26384
    assert np.bincount(np.bincount(r.polygon_ids))[1:].tolist() == [548, 25836]  # tris, quads
    assert r.uvs.shape == (52220, 3, 2)
    assert list(r.names) == sorted(r.names)
    assert "jawOpen" in r.names and "identity000" not in r.names
    assert np.abs(r.deltas[r.index("jawOpen")]).max() > 1.0  # cm


def test_ict_neutral_matches_naive_reader(ict_dir):
    path = ict_dir / "generic_neutral_mesh.obj"
    positions, faces, uvs, poly = read_obj(path)
    want = _naive(path)
    np.testing.assert_array_equal(positions, want[0])
    np.testing.assert_array_equal(faces, want[1])
    np.testing.assert_array_equal(uvs, want[2])
    np.testing.assert_array_equal(poly, want[3])


def test_ict_target_deltas_match_files(ict_dir, ict_rig):
    p = ict_dir / "expressions" / "jawOpen.obj"
    np.testing.assert_array_equal(ict_rig.deltas[ict_rig.index("jawOpen")], read_obj(p)[0] - ict_rig.neutral)


@pytest.mark.slow
def test_ict_round_trip(ict_rig, tmp_path):
    out = write_obj_rig(ict_rig, tmp_path / "ict")
    back = read_obj_rig(out)
    assert back.names == ict_rig.names
    np.testing.assert_array_equal(back.neutral, ict_rig.neutral)
    np.testing.assert_allclose(back.deltas, ict_rig.deltas, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(back.faces, ict_rig.faces)
    np.testing.assert_array_equal(back.polygon_ids, ict_rig.polygon_ids)
    np.testing.assert_array_equal(back.uvs, ict_rig.uvs)
    text = (out / "neutral.obj").read_text()
    assert text.count("\nf ") == 26384  # the quads came back as quads


# ---------------------------------------------------------------------- syntax
def test_obj_syntax_variants(tmp_path):
    text = (
        "# comment\nmtllib x.mtl\no head\ng grp\nusemtl skin\ns 1\n"
        "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\n"  # vertex colours
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
        "f 1/1/1 2/2/1 3/3/1 4/4/1  # inline comment\n"
        "f -4/-4 -2/-2 -1/-1\n"  # relative indices, another corner format
    )
    pos, faces, uvs, poly = read_obj(_write(tmp_path / "a.obj", text))
    np.testing.assert_array_equal(pos[:, :2], [[0, 0], [1, 0], [1, 1], [0, 1]])
    assert faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 3]]
    assert poly.tolist() == [0, 0, 1]
    np.testing.assert_array_equal(uvs[1], [[0, 0], [1, 1], [0, 1]])


def test_obj_without_texcoords_and_v_slash_slash_vn(tmp_path):
    pos, faces, uvs, _ = read_obj(_write(tmp_path / "a.obj", QUAD + "vn 0 0 1\nf 1//1 2//1 3//1\r\nf 1//1 3//1 4//1\r\n"))
    assert uvs is None and faces.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_write_obj_round_trip_restores_polygons(tmp_path, make_rig):
    rig = make_rig(nx=4, ny=3)
    rng = np.random.default_rng(1)
    uvs = rng.random((rig.M, 3, 2))
    uvs[1::2, 0] = uvs[0::2, 0]  # fans of one quad share corners a and c
    uvs[1::2, 1] = uvs[0::2, 2]
    p = write_obj(tmp_path / "m.obj", rig.neutral, rig.faces, uvs, rig.polygon_ids)
    assert p.read_text().count("\nf ") == rig.M // 2
    pos, faces, back_uvs, poly = read_obj(p)
    np.testing.assert_array_equal(pos, rig.neutral)  # repr: exact float64 round trip
    np.testing.assert_array_equal(faces, rig.faces)
    np.testing.assert_array_equal(back_uvs, uvs)
    np.testing.assert_array_equal(poly, rig.polygon_ids)


def test_write_obj_splits_fans_that_do_not_continue(tmp_path):
    pos = np.eye(3).tolist() + [[1, 1, 1]]
    p = write_obj(tmp_path / "m.obj", pos, [[0, 1, 2], [1, 2, 3]], polygon_ids=[0, 0])
    assert read_obj(p)[1].tolist() == [[0, 1, 2], [1, 2, 3]]


# ---------------------------------------------------------------------- rigs
def _planted(make_rig):
    rig = make_rig(K=3).renamed({"t0": "jaw@open", "t1": "smile*L"})
    rng = np.random.default_rng(3)
    rig = rig.with_inbetween("jaw@open", 0.5, rng.normal(size=(rig.V, 3)))
    rig = rig.with_combination(("jaw@open", "smile*L"), rng.normal(size=(rig.V, 3)), "min")
    rig = rig.with_limits("t2", -1, 2).with_muted("smile*L").with_mask("t2", rng.random(rig.V))
    return rig.replace(units="cm", default_weights=[0.1, 0, 0.3]).with_flags("t2", "augmented")


def test_planted_rig_round_trip_with_sidecar(make_rig, tmp_path):
    rig = _planted(make_rig)
    out = write_obj_rig(rig, tmp_path / "rig")
    assert (out / "expressions" / "jaw~open.obj").is_file() and (out / "combinations" / "jaw~open+smile+L.obj").is_file()
    back = read_obj_rig(out)
    assert back.names == rig.names and back.units == "cm"
    np.testing.assert_array_equal(back.neutral, rig.neutral)
    np.testing.assert_allclose(back.deltas, rig.deltas, atol=1e-12)
    np.testing.assert_array_equal(back.limits, rig.limits)
    np.testing.assert_array_equal(back.muted, rig.muted)
    np.testing.assert_array_equal(back.default_weights, rig.default_weights)
    np.testing.assert_array_equal(back.masks[2], rig.masks[2])
    assert back.masks[0] is None
    (b,) = back.inbetweens
    assert (b.target, b.weight) == ("jaw@open", 0.5)
    np.testing.assert_allclose(b.delta, rig.inbetweens[0].delta, atol=1e-12)
    (c,) = back.combinations
    assert c.members == ("jaw@open", "smile*L") and c.method == "min"
    assert back.flags.get("t2") == ("augmented",)
    np.testing.assert_array_equal(back.polygon_ids, rig.polygon_ids)
    # read through the neutral file too, and without the sidecar: the plain folder rule
    assert read_obj_rig(out / "neutral.obj").names == rig.names
    (out / "blendrig.json").unlink()
    plain = read_obj_rig(out)
    assert plain.names == tuple(sorted(["jaw~open", "smile+L", "t2"])) and not plain.inbetweens


def test_units_option_and_triangle_rig_without_polygons(make_rig, tmp_path):
    rig = make_rig().replace(polygon_ids=None)
    back = read_obj_rig(write_obj_rig(rig, tmp_path / "r"), units="mm")
    assert back.units == "mm" and back.polygon_ids is None and back.uvs is None


def test_folder_rule_targets_beside_neutral_and_explicit_neutral(tmp_path):
    _write(tmp_path / "Head_NEUTRAL.obj", QUAD + "f 1 2 3 4\n")
    _write(tmp_path / "b.obj", QUAD.replace("v 2 0 0", "v 2 0 1") + "f 1 2 3 4\n")
    _write(tmp_path / "a.obj", QUAD + "f 1 2 3 4\n")
    rig = read_obj_rig(tmp_path)
    assert rig.names == ("a", "b") and rig.deltas[1, 4, 2] == 1
    assert read_obj_rig(tmp_path, neutral="a.obj").names == ("Head_NEUTRAL", "b")
    (tmp_path / "identities").mkdir()
    _write(tmp_path / "identities" / "x.obj", QUAD)
    assert read_obj_rig(tmp_path / "Head_NEUTRAL.obj").names == ("a", "b")  # not recursive
    (tmp_path / "shapes").mkdir()
    _write(tmp_path / "shapes" / "s.obj", QUAD + "f 1 2 3 4\n")
    assert read_obj_rig(tmp_path).names == ("s",)
    assert read_obj_rig(tmp_path, targets=[tmp_path / "a.obj"]).names == ("a",)


# ---------------------------------------------------------------------- bad input
@pytest.fixture
def small_folder(tmp_path):
    _write(tmp_path / "neutral.obj", QUAD + "f 1 2 3 4\n")
    (tmp_path / "expressions").mkdir()
    return tmp_path


def test_target_with_other_vertex_count(small_folder):
    _write(small_folder / "expressions" / "bad.obj", QUAD + "v 3 3 3\nf 1 2 3 4\n")
    with pytest.raises(FormatError, match=r"bad\.obj.*6 vertices; the neutral neutral\.obj has 5"):
        read_obj_rig(small_folder)


def test_target_with_other_topology(small_folder):
    _write(small_folder / "expressions" / "bad.obj", QUAD + "f 1 2 3 5\n")
    with pytest.raises(FormatError, match=r"bad\.obj.*faces differ"):
        read_obj_rig(small_folder)
    # the same faces written differently are accepted
    _write(small_folder / "expressions" / "bad.obj", QUAD + "f  1 2 3 -2\n")
    assert read_obj_rig(small_folder).names == ("bad",)


def test_nan_names_file_and_line(small_folder):
    _write(small_folder / "expressions" / "n.obj", QUAD.replace("v 1 1 0", "v 1 nan 0") + "f 1 2 3 4\n")
    with pytest.raises(FormatError, match=r"n\.obj: vertex 2 \(line 3\) is not finite"):
        read_obj_rig(small_folder)


def test_missing_neutral_and_empty_folder(tmp_path):
    with pytest.raises(FormatError, match="no .obj files"):
        read_obj_rig(tmp_path)
    _write(tmp_path / "a.obj", QUAD)
    with pytest.raises(FormatError, match="no neutral OBJ.*neutral="):
        read_obj_rig(tmp_path)
    _write(tmp_path / "neutral_1.obj", QUAD)
    _write(tmp_path / "neutral_2.obj", QUAD)
    with pytest.raises(FormatError, match="several"):
        read_obj_rig(tmp_path)
    with pytest.raises(FormatError, match="does not exist"):
        read_obj_rig(tmp_path, neutral="nope.obj")


@pytest.mark.parametrize(
    "text, match",
    [
        (QUAD + "f 1 2 9\n", r"line 6: vertex index 9 is out of range"),
        (QUAD + "f 1 2 0\n", r"vertex index 0 is out of range"),
        (QUAD + "f 1 2\n", r"line 6: a face needs at least 3 corners"),
        ("v 0 0\n", r"line 1: a vertex needs at least 3 numbers"),
        ("v 0 0 x\n", r"line 1: cannot read vertex"),
        (QUAD + "f 1/1/1/1 2 3\n", r"line 6: a face corner has more than v/vt/vn"),
        (QUAD + "vt 0 0\nf 1/1 2/2 3/1\n", r"line 7: texture coordinate index 2 is out of range"),
        (QUAD + "f 1.5 2 3\n", r"cannot read face"),
    ],
)
def test_bad_lines(tmp_path, text, match):
    with pytest.raises(FormatError, match=match):
        read_obj(_write(tmp_path / "x.obj", text))


def test_truncated_target(ict_dir, tmp_path):
    (tmp_path / "neutral.obj").write_bytes((ict_dir / "generic_neutral_mesh.obj").read_bytes())
    data = (ict_dir / "expressions" / "jawOpen.obj").read_bytes()
    (tmp_path / "expressions").mkdir()
    for name, cut in [("a", data.index(b"\nv ", 500_000) + 6), ("b", data.index(b"\nf ") + 40)]:
        (tmp_path / "expressions" / f"{name}.obj").write_bytes(data[:cut])
        with pytest.raises(FormatError, match=rf"{name}\.obj: (line \d+: (a vertex needs|the file ends inside a '[vf]' record)|target has \d+ (vertices|faces))"):
            read_obj_rig(tmp_path)
        (tmp_path / "expressions" / f"{name}.obj").unlink()


def test_write_refuses_foreign_folder(tmp_path, make_rig):
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(BlendrigError, match="did not write"):
        write_obj_rig(make_rig(), tmp_path)
    assert (tmp_path / "keep.txt").read_text() == "mine"


def test_sidecar_version_too_new(make_rig, tmp_path):
    out = write_obj_rig(make_rig(), tmp_path / "r")
    doc = json.loads((out / "blendrig.json").read_text())
    doc["format_version"] = 99
    (out / "blendrig.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="newer"):
        read_obj_rig(out)


# ---------------------------------------------------------------------- fuzz
@pytest.fixture(scope="module")
def obj_sample(ict_dir):
    """A small valid OBJ cut from a real ICT expression: the first 300 vertices and UVs, and
    the faces that use only them."""
    lines = (ict_dir / "expressions" / "jawOpen.obj").read_bytes().split(b"\n")
    v = [ln for ln in lines if ln.startswith(b"v ")][:300]
    vt = [ln for ln in lines if ln.startswith(b"vt ")][:300]
    f = []
    for ln in lines:
        if ln.startswith(b"f "):
            corners = [c.split(b"/") for c in ln.split()[1:]]
            if all(int(a) <= 300 and int(b) <= 300 for a, b in corners):
                f.append(ln)
    return b"\n".join(lines[:3] + v + vt + f) + b"\n"


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_obj_reader(obj_sample, tmp_path, data):
    buf = bytearray(obj_sample)
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["flip", "cut", "dup", "junk"]))
        i = data.draw(st.integers(0, max(len(buf) - 1, 0)))
        if op == "flip" and buf:
            buf[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del buf[i:]
        elif op == "dup":
            j = data.draw(st.integers(i, min(len(buf), i + 200)))
            buf[i:i] = buf[i:j]
        else:
            buf[i:i] = data.draw(st.sampled_from([b"f 1 2", b"\nf -999 1 2\n", b"v nan 1 2\n", b"//", b"\nvt\n", b"-", b"1e999"]))
    p = tmp_path / "fuzz.obj"
    p.write_bytes(bytes(buf))
    try:
        pos, faces, uvs, poly = read_obj(p)
    except BlendrigError:
        return
    assert np.isfinite(pos).all() and (faces.size == 0 or faces.max() < pos.shape[0])
    assert poly.shape == (faces.shape[0],)


# ---------------------------------------------------------------------- save(rig, "face.obj")
def test_save_to_an_obj_file_writes_one_mesh_or_says_why_not(tmp_path, make_rig):
    from blendrig import load, save

    rig = make_rig(nx=5, ny=4, K=3, seed=2)
    bare = Rig(rig.neutral, np.zeros((0, rig.V, 3)), (), rig.faces, polygon_ids=rig.polygon_ids)
    out = save(bare, tmp_path / "face.obj")
    assert out.is_file()  # one OBJ file, not a folder named face.obj
    positions, faces, _, poly = read_obj(out)
    np.testing.assert_array_equal(positions, rig.neutral)
    np.testing.assert_array_equal(faces, rig.faces)
    back = load(out)
    assert back.K == 0 and np.array_equal(back.neutral, rig.neutral)
    # a rig with targets: refused, with the folder path that would hold it; nothing written
    with pytest.raises(BlendrigError, match=r"rig\.obj: a \.obj file holds one mesh, and this rig has 3 target\(s\); "
                                            r"give a folder path \(e\.g\. .*rig/\) to write neutral\.obj and one OBJ per target"):
        save(rig, tmp_path / "rig.obj")
    assert not (tmp_path / "rig.obj").exists()
    with pytest.raises(BlendrigError, match="holds one mesh"):
        write_obj_rig(rig, tmp_path / "RIG.OBJ")
    # the advice works
    folder = save(rig, tmp_path / "rig")
    assert (folder / "neutral.obj").is_file() and load(folder).names == rig.names


def test_an_unrelated_obj_beside_a_neutral_is_named_with_the_folder_rule(tmp_path):
    """Every OBJ beside a neutral is one of its targets (the folder rule): one of another mesh
    is refused with its name and how to keep it out; targets in expressions/ get no such hint."""
    tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    quad = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
    (tmp_path / "head.obj").write_text(tri)
    (tmp_path / "other.obj").write_text(quad)
    with pytest.raises(FormatError, match=r"other\.obj: target has 4 vertices; the neutral head\.obj has 3 "
                                          r"\(every \.obj file beside a neutral is read as one of its targets: "
                                          r"move other\.obj out of the folder"):
        read_obj_rig(tmp_path / "head.obj")
    (tmp_path / "other.obj").unlink()
    (tmp_path / "expressions").mkdir()
    (tmp_path / "expressions" / "smile.obj").write_text(quad)
    with pytest.raises(FormatError) as err:
        read_obj_rig(tmp_path / "head.obj")
    assert "target has 4 vertices" in str(err.value) and "beside a neutral" not in str(err.value)
