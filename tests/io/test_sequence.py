"""Frame sequences: the dataclass, .npz, OBJ/PLY folders (natural order), glb animations."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.errors import BlendrigError, FormatError, ShapeError
from blendrig.evaluate import evaluate
from blendrig.io.ply import write_ply
from blendrig.io.sequence import Sequence, load_sequence, natural_key, save_sequence


def _seq(T=4, V=30, K=2, seed=0):
    rng = np.random.default_rng(seed)
    return Sequence(rng.random((T, V, 3)), np.arange(T) / 30, rng.random((T, K)), tuple(f"w{k}" for k in range(K)))


def test_validation():
    with pytest.raises(ShapeError, match=r"frames must have shape \(\?, \?, 3\); got \(2, 3\)"):
        Sequence(np.zeros((2, 3)))
    with pytest.raises(ShapeError, match=r"times must have shape \(2,\); got \(3,\)"):
        Sequence(np.zeros((2, 3, 3)), times=np.arange(3))
    with pytest.raises(BlendrigError, match="non-decreasing"):
        Sequence(np.zeros((2, 3, 3)), times=[1, 0])
    with pytest.raises(BlendrigError, match="give both or neither"):
        Sequence(np.zeros((2, 3, 3)), weights=np.zeros((2, 1)))
    frames = np.zeros((3, 4, 3))
    frames[1, 2, 0] = np.inf
    with pytest.raises(ShapeError, match=r"frames contain inf in 1 frame\(s\) \(first: 1\)"):
        Sequence(frames)
    s = Sequence(np.zeros((2, 3, 3)))
    assert (s.T, s.V) == (2, 3) and not s.frames.flags.writeable


def test_npz_round_trip(tmp_path):
    s = _seq()
    b = load_sequence(save_sequence(s, tmp_path / "s.npz"))
    np.testing.assert_array_equal(b.frames, s.frames)
    np.testing.assert_array_equal(b.times, s.times)
    np.testing.assert_array_equal(b.weights, s.weights)
    assert b.names == s.names
    only = load_sequence(save_sequence(Sequence(s.frames), tmp_path / "o.npz"))
    assert only.times is None and only.weights is None


def test_obj_folder_round_trip_with_rig_faces(tmp_path, make_rig):
    rig = make_rig()
    s = _seq(T=3)
    out = save_sequence(s, tmp_path / "frames", rig=rig)
    assert sorted(p.name for p in out.iterdir())[:2] == ["frame_000000.obj", "frame_000001.obj"]
    assert (out / "frame_000000.obj").read_text().count("\nf ") == 20  # quads restored
    b = load_sequence(out, rig=rig)
    np.testing.assert_array_equal(b.frames, s.frames)
    np.testing.assert_array_equal(b.weights, s.weights)
    with pytest.raises(ShapeError, match="have 30 vertices; the rig has 12"):
        load_sequence(out, rig=make_rig(nx=4, ny=3))


def test_natural_order_and_topology(tmp_path, make_rig):
    rig = make_rig()
    for i in (10, 2, 1):
        write_ply(tmp_path / f"frame{i}.ply", rig.neutral + i, rig.faces)
    assert sorted(["frame10", "frame2"], key=natural_key) == ["frame2", "frame10"]
    s = load_sequence(tmp_path)
    np.testing.assert_allclose(s.frames[:, 0, 0] - rig.neutral[0, 0], [1, 2, 10])
    write_ply(tmp_path / "frame11.ply", rig.neutral, rig.faces[::-1])
    with pytest.raises(FormatError, match=r"frame11\.ply: frame faces differ"):
        load_sequence(tmp_path)


def test_obj_folder_frames_of_other_size(tmp_path, make_rig):
    save_sequence(Sequence(np.zeros((2, 5, 3))), tmp_path / "a")
    (tmp_path / "a" / "frame_000001.obj").write_text("v 0 0 0\n")
    with pytest.raises(FormatError, match=r"frame_000001\.obj: frame has 1 vertices; frame_000000\.obj has 5"):
        load_sequence(tmp_path / "a")


def test_bad_inputs(tmp_path, make_rig):
    with pytest.raises(FormatError, match="no .obj or .ply frames"):
        load_sequence(tmp_path)
    with pytest.raises(FormatError, match="no such file"):
        load_sequence(tmp_path / "nope.npz")
    np.savez(tmp_path / "r.npz", neutral=np.zeros((3, 3)), deltas=np.zeros((0, 3, 3)))
    with pytest.raises(FormatError, match=r"holds a rig.*expected a frame sequence"):
        load_sequence(tmp_path / "r.npz")
    with pytest.raises(BlendrigError, match="use .npz or a folder"):
        save_sequence(_seq(), tmp_path / "x.csv")
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "notes.txt").write_text("x")
    with pytest.raises(BlendrigError, match="other than OBJ frames"):
        save_sequence(_seq(), tmp_path / "keep")


def test_glb_animation_is_evaluated(facecap_decoded_glb):
    from blendrig.io.gltf.read import read_animation, read_gltf

    rig = read_gltf(facecap_decoded_glb)
    s = load_sequence(facecap_decoded_glb, rig=rig)
    anim = read_animation(facecap_decoded_glb)
    assert s.T == anim.T and s.names == rig.names
    np.testing.assert_allclose(s.frames[5], evaluate(rig, anim.select(rig.names).weights[5]), atol=1e-9)


def test_float32_frames_stay_float32_and_owned_arrays_are_not_copied(tmp_path):
    import numpy as np

    from blendrig.io.sequence import Sequence, load_sequence, save_sequence

    frames = np.random.default_rng(0).normal(size=(4, 5, 3)).astype(np.float32)
    kept = Sequence(frames)
    assert kept.frames.dtype == np.float32 and not np.shares_memory(kept.frames, frames)
    handed = Sequence(frames, copy=False)
    assert np.shares_memory(handed.frames, frames) and not handed.frames.flags.writeable
    assert frames.flags.writeable  # the caller's own array is never frozen
    save_sequence(kept, tmp_path / "s.npz")
    back = load_sequence(tmp_path / "s.npz")
    assert back.frames.dtype == np.float32
    np.testing.assert_array_equal(back.frames, frames)
    assert Sequence(frames.astype(np.float16)).frames.dtype == np.float64


def test_nan_marks_missing_end_to_end(tmp_path, make_rig):
    """Missing markers / dropped frames are NaN: kept by the Sequence, through .npz both ways,
    refused by OBJ frames (which cannot say it), skipped by the solver."""
    from blendrig.solve import solve_weights

    rig = make_rig(K=3)
    w = np.random.default_rng(3).uniform(size=(5, 3))
    frames = evaluate(rig, w)
    frames[1, 4] = np.nan    # one marker not seen
    frames[3] = np.nan       # a dropped frame
    s = Sequence(frames, np.arange(5) / 30)
    np.testing.assert_array_equal(s.missing, [False, True, False, True, False])
    back = load_sequence(save_sequence(s, tmp_path / "gaps.npz"), rig=rig)
    np.testing.assert_array_equal(back.frames, frames)  # NaN where it was, nowhere else
    np.testing.assert_array_equal(np.isnan(back.frames), np.isnan(frames))
    again = load_sequence(save_sequence(back, tmp_path / "again.npz"))
    np.testing.assert_array_equal(again.frames, frames)
    res = solve_weights(rig, back.frames)
    assert list(res.skipped) == [1, 3]
    np.testing.assert_allclose(res.weights[[0, 2, 4]], w[[0, 2, 4]], atol=1e-9)
    with pytest.raises(BlendrigError, match="frames 1, 3 hold NaN.*save the sequence as .npz"):
        save_sequence(s, tmp_path / "frames", rig=rig)
    # inf in a file is not a position
    bad = frames.copy()
    bad[2, 0, 0] = np.inf
    np.savez(tmp_path / "inf.npz", frames=bad)
    with pytest.raises(FormatError, match="1 inf values"):
        load_sequence(tmp_path / "inf.npz")


def test_large_uncompressed_frames_read_directly_equal_numpy(tmp_path):
    """A take written by np.savez (members stored, not compressed) above the direct-read size:
    the same arrays as numpy reads, NaN included; a compressed one the same."""
    rng = np.random.default_rng(4)
    frames = rng.normal(size=(40, 3000, 3))  # 2.9 MB
    frames[5, 17] = np.nan
    times = np.arange(40) / 30
    for save in (np.savez, np.savez_compressed):
        path = tmp_path / f"{save.__name__}.npz"
        save(path, frames=frames, times=times)
        seq = load_sequence(path)
        np.testing.assert_array_equal(seq.frames, frames)
        np.testing.assert_array_equal(seq.times, times)
    cut = tmp_path / "cut.npz"
    cut.write_bytes((tmp_path / "savez.npz").read_bytes()[:2_000_000])
    with pytest.raises(FormatError, match="not a readable .npz"):
        load_sequence(cut)


def test_a_frame_folder_skips_what_is_no_file_with_a_note(tmp_path):
    """A FIFO named like a frame (reading it would block forever), a folder named x.obj and a
    broken link are skipped with one warning naming them; a folder named like a file is called
    a folder."""
    import os

    from blendrig.io.obj import write_obj

    d = tmp_path / "frames"
    d.mkdir()
    pos = np.random.default_rng(0).normal(size=(4, 3))
    for i in range(3):
        write_obj(d / f"f{i}.obj", pos + i, np.array([[0, 1, 2]]))
    os.mkfifo(d / "f9.obj")
    (d / "f8.obj").mkdir()
    os.symlink(tmp_path / "gone.obj", d / "f7.obj")
    with pytest.warns(UserWarning, match=r"skipped 3 entries .*f7.obj \(a broken symbolic link\), "
                                         r"f8.obj \(a folder\), f9.obj \(not a regular file\)"):
        seq = load_sequence(d)
    assert seq.T == 3 and np.allclose(seq.frames[2], pos + 2)
    (tmp_path / "s.npz").mkdir()
    with pytest.raises(FormatError, match="s.npz: is a folder, not a .npz file"):
        load_sequence(tmp_path / "s.npz")


def test_saved_sequences_store_their_frames_uncompressed(tmp_path):
    # float frames barely compress while zlib slows writes and reads several-fold; stored
    # members are also what a batch reads chunk by chunk
    import zipfile

    from blendrig.io.sequence import Sequence, load_sequence, save_sequence

    F = np.random.default_rng(0).normal(size=(6, 50, 3)).astype(np.float32)
    F[2, 7] = np.nan
    save_sequence(Sequence(F, times=np.arange(6) / 30.0), tmp_path / "s.npz")
    with zipfile.ZipFile(tmp_path / "s.npz") as zf:
        assert zf.getinfo("frames.npy").compress_type == zipfile.ZIP_STORED
    back = load_sequence(tmp_path / "s.npz")
    np.testing.assert_array_equal(back.frames, F)
    assert back.missing.tolist() == [False, False, True, False, False, False]
