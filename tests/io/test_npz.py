"""Native .npz files: rigs, animations; wrong kinds; never unpickled."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import load, save
from blendrig.animation.curves import Animation
from blendrig.errors import BlendrigError, FormatError
from blendrig.io.npz import read_animation, read_rig, write_animation, write_rig


def _full_rig(make_rig):
    rng = np.random.default_rng(2)
    rig = make_rig(K=3).with_inbetween("t0", 0.4, rng.normal(size=(30, 3)))
    rig = rig.with_combination(("t0", "t1", "t2"), rng.normal(size=(30, 3)), "min").with_combination(("t1", "t2"), rng.normal(size=(30, 3)))
    rig = rig.with_limits("t1", -1, 2).with_muted("t2").with_mask("t0", rng.random(30))
    return rig.replace(units="cm", uvs=rng.random((rig.M, 3, 2)), default_weights=[0, 0.5, 0]).with_flags("t1", "augmented")


def test_rig_round_trip_everything(make_rig, tmp_path):
    rig = _full_rig(make_rig)
    back = read_rig(write_rig(rig, tmp_path / "r.npz"))
    for key in ("neutral", "deltas", "faces", "uvs", "limits", "muted", "default_weights", "polygon_ids"):
        np.testing.assert_array_equal(getattr(back, key), getattr(rig, key), err_msg=key)
    assert back.names == rig.names and back.units == "cm" and back.parts == rig.parts
    assert back.masks[1] is None
    np.testing.assert_array_equal(back.masks[0], rig.masks[0])
    assert [(b.target, b.weight) for b in back.inbetweens] == [("t0", 0.4)]
    assert [(c.members, c.method) for c in back.combinations] == [(("t0", "t1", "t2"), "min"), (("t1", "t2"), "product")]
    np.testing.assert_array_equal(back.combinations[1].delta, rig.combinations[1].delta)
    assert back.flags.get("t1") == ("augmented",)


def test_float32_option_and_dispatch(make_rig, tmp_path):
    rig = make_rig()
    save(rig, tmp_path / "r.npz", dtype=np.float32, compressed=False)
    back = load(tmp_path / "r.npz")
    assert back.neutral.dtype == np.float64
    np.testing.assert_allclose(back.deltas, rig.deltas, rtol=1e-6, atol=1e-7)
    assert not np.array_equal(back.deltas, rig.deltas)
    with pytest.raises(BlendrigError, match="float32 or float64"):
        write_rig(rig, tmp_path / "x.npz", dtype=np.int32)


def test_ict_rig_round_trip(ict_rig, tmp_path):
    back = read_rig(write_rig(ict_rig, tmp_path / "ict.npz"), units="cm")
    np.testing.assert_array_equal(back.deltas, ict_rig.deltas)
    np.testing.assert_array_equal(back.uvs, ict_rig.uvs)
    assert back.units == "cm"


def test_animation_round_trip(tmp_path):
    t = np.linspace(0, 1, 5)
    a = Animation(t, np.random.default_rng(0).random((5, 2)), ("a", "b"), {"HeadYaw": t * 2}, "cubicspline", np.ones((5, 2)), -np.ones((5, 2)))
    b = read_animation(write_animation(a, tmp_path / "a.npz"))
    assert b.names == a.names and b.interpolation == "cubicspline"
    np.testing.assert_array_equal(b.weights, a.weights)
    np.testing.assert_array_equal(b.out_tangents, a.out_tangents)
    np.testing.assert_array_equal(b.channels["HeadYaw"], a.channels["HeadYaw"])
    c = read_animation(write_animation(Animation(t, np.zeros((5, 1)), ("x",)), tmp_path / "c.npz"))
    assert c.interpolation == "linear" and c.in_tangents is None and not c.channels


def test_wrong_kind_says_what_the_file_holds(make_rig, tmp_path):
    np.savez(tmp_path / "seq.npz", frames=np.zeros((2, 3, 3)))
    with pytest.raises(FormatError, match=r"holds a frame sequence.*expected a rig.*load_sequence"):
        read_rig(tmp_path / "seq.npz")
    write_rig(make_rig(), tmp_path / "r.npz")
    with pytest.raises(FormatError, match=r"holds a rig.*expected an animation"):
        read_animation(tmp_path / "r.npz")
    np.savez(tmp_path / "other.npz", foo=np.zeros(2))
    with pytest.raises(FormatError, match=r"holds arrays foo; expected a rig"):
        read_rig(tmp_path / "other.npz")


def test_never_unpickles(tmp_path):
    np.savez(tmp_path / "p.npz", neutral=np.array([{"evil": 1}], dtype=object), deltas=np.zeros(1))
    with pytest.raises(FormatError, match="never unpickles"):
        read_rig(tmp_path / "p.npz")


def test_bad_contents(make_rig, tmp_path):
    rig = make_rig()
    ok = dict(np.load(write_rig(rig, tmp_path / "r.npz")))
    np.savez(tmp_path / "a.npz", **{**ok, "deltas": ok["deltas"][:, :5]})
    with pytest.raises(FormatError, match=r"'deltas' must have shape \(4, 30, 3\); got \(4, 5, 3\)"):
        read_rig(tmp_path / "a.npz")
    bad = ok["neutral"].copy()
    bad[3, 1] = np.nan
    np.savez(tmp_path / "b.npz", **{**ok, "neutral": bad})
    with pytest.raises(FormatError, match="'neutral' has 1 NaN"):
        read_rig(tmp_path / "b.npz")
    np.savez(tmp_path / "c.npz", **{**ok, "format_version": np.array(7)})
    with pytest.raises(FormatError, match="newer"):
        read_rig(tmp_path / "c.npz")
    np.savez(tmp_path / "d.npz", **{k: v for k, v in ok.items() if k != "faces"})
    with pytest.raises(FormatError, match="missing array 'faces'"):
        read_rig(tmp_path / "d.npz")
    data = (tmp_path / "r.npz").read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="not a readable .npz"):
        read_rig(tmp_path / "t.npz")
    (tmp_path / "e.npz").write_bytes(b"")
    with pytest.raises(FormatError):
        read_rig(tmp_path / "e.npz")


@pytest.mark.parametrize("compressed", [False, True])
@pytest.mark.parametrize("direct", [False, True])
def test_load_npz_reads_what_numpy_reads(tmp_path, compressed, direct, monkeypatch):
    """Our member reader (sized from each header before allocating) against np.load: dtypes,
    byte orders, Fortran order, 0-d, empty and string arrays, small and direct-read members."""
    import blendrig.io.npz as npz

    monkeypatch.setattr(npz, "DIRECT_BYTES", 64)  # every member past the header is "large"
    rng = np.random.default_rng(0)
    arrays = {"f8": rng.normal(size=(7, 5)), "be": rng.normal(size=(4, 3)).astype(">f4"),
              "fortran": np.asfortranarray(rng.normal(size=(6, 4))), "i": np.arange(10, dtype=np.int32),
              "scalar": np.array(3.5), "empty": np.zeros((0, 3)), "s": np.array(["a", "bcd"]),
              "b": np.array([True, False]), "u": np.array("hello")}
    path = tmp_path / "a.npz"
    (np.savez_compressed if compressed else np.savez)(path, **arrays)
    got = npz.load_npz(path, direct=direct)
    with np.load(path) as z:
        assert sorted(got) == sorted(z.files)
        for k in z.files:
            assert got[k].dtype == z[k].dtype and got[k].shape == z[k].shape, k
            np.testing.assert_array_equal(got[k], z[k])


def test_a_member_header_claiming_more_than_it_holds(tmp_path):
    from blendrig.io.npz import load_npz

    np.savez(tmp_path / "a.npz", frames=np.zeros((2, 500, 3)))  # more than zipfile reads ahead
    raw = (tmp_path / "a.npz").read_bytes()
    bad = raw.replace(b"'shape': (2, 500, 3), }   ", b"'shape': (2000, 500, 3), }")  # same length
    assert bad != raw
    (tmp_path / "b.npz").write_bytes(bad)
    with pytest.raises(FormatError, match=r"array 'frames': its header says shape \(2000, 500, 3\) of float64 "
                                          r"\(24000000 bytes\), but the member holds \d+ bytes"):
        load_npz(tmp_path / "b.npz")


@pytest.mark.parametrize("header", [b"'shape': (2, 500, 3,   ", b"'shape': [[[[[[[[[[[[["])
def test_a_member_header_numpy_cannot_parse(tmp_path, header):
    """An unbalanced header makes numpy's parser fall back on tokenize, which raises its own
    error: the reader and the frame opener name the file, as for any broken member."""
    from blendrig.batch.frames import open_frames
    from blendrig.io.npz import load_npz

    np.savez(tmp_path / "a.npz", frames=np.zeros((2, 500, 3)))
    raw = (tmp_path / "a.npz").read_bytes()
    good = b"'shape': (2, 500, 3), }   "
    bad = raw.replace(good, header.ljust(len(good)))
    assert bad != raw and len(bad) == len(raw)
    (tmp_path / "b.npz").write_bytes(bad)
    with pytest.raises(FormatError, match=r"b\.npz.*(cannot be parsed|header)"):
        load_npz(tmp_path / "b.npz")
    with pytest.raises(FormatError, match=r"b\.npz"):
        open_frames(tmp_path / "b.npz")
