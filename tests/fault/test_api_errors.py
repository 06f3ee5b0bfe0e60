"""The library's contract on bad calls and a hostile environment: a BlendrigError that names the
argument or the file (never a bare TypeError or OSError), and the command line's one line.

Read-only folders and full disks are made by failing blendrig's own temporary-name creation
(the tests may run as root, for whom chmod does not make a folder read-only).
"""

from __future__ import annotations

import errno
import os

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.errors import BlendrigError, FormatError
from blendrig.atomic import WriteError, atomic_dir, atomic_path, temp_names


@pytest.fixture
def rig(make_rig):
    return make_rig(nx=5, ny=4, K=3, seed=2, units="cm")


@pytest.fixture
def anim(rig):
    t = np.arange(5) / 30
    return Animation(t, np.random.default_rng(1).uniform(0, 1, (5, rig.K)), rig.names)


# ---------------------------------------------------------------------------- argument types
@pytest.mark.parametrize("call", ["load", "save", "load_weights", "save_weights", "load_sequence"])
def test_a_path_that_is_no_path_names_the_argument(call, rig, anim):
    from blendrig.io.sequence import load_sequence

    f = {"load": lambda: blendrig.load(123), "save": lambda: blendrig.save(rig, 123),
         "load_weights": lambda: blendrig.load_weights(123),
         "save_weights": lambda: blendrig.save_weights(anim, 123),
         "load_sequence": lambda: load_sequence(123)}[call]
    with pytest.raises(BlendrigError, match=r"path must be a file or folder path \(str or os.PathLike\); got int 123"):
        f()


def test_unknown_options_one_behaviour_for_reading_and_writing(rig, anim, tmp_path):
    with pytest.raises(BlendrigError, match=r"unknown option\(s\) 'bogus' for writing a rig .npz; allowed: compressed, dtype"):
        blendrig.save(rig, tmp_path / "r.npz", bogus=1)
    assert not (tmp_path / "r.npz").exists()
    blendrig.save(rig, tmp_path / "r.npz")
    with pytest.raises(BlendrigError, match=r"unknown option\(s\) 'bogus' for reading a rig .npz; allowed: units"):
        blendrig.load(tmp_path / "r.npz", bogus=1)
    with pytest.raises(BlendrigError, match=r"unknown option\(s\) 'bogus' for writing a weights CSV; allowed: style, timecode_fps"):
        blendrig.save_weights(anim, tmp_path / "w.csv", bogus=1)
    with pytest.raises(BlendrigError, match=r"unknown option\(s\) 'bogus' for writing an OBJ rig; allowed: overwrite"):
        blendrig.save(rig, tmp_path / "folder", bogus=1)
    with pytest.raises(BlendrigError, match=r"unknown option\(s\) 'bogus' for writing glTF"):
        blendrig.save(rig, tmp_path / "r.glb", bogus=1)


@pytest.mark.parametrize("rigid,match", [
    ({"bogus": 1}, "rigid options must be among"),
    ({"scale": "yes"}, r"rigid\['scale'\] must be True or False; got 'yes'"),
    ({"trim": "a"}, r"rigid\['trim'\] must be in \[0, 0.9\]; got 'a'"),
    ({"tol": -1.0}, r"rigid\['tol'\] must be a finite number > 0"),
    ({"max_iter": 2.5}, r"rigid\['max_iter'\] must be a positive integer"),
    ({"vertex_ids": [1e300, 1, 2]}, r"rigid\['vertex_ids'\]: entries 0 hold vertex ids 1e\+300, outside 0..19"),
    ({"vertex_ids": "abc"}, r"rigid\['vertex_ids'\] must be an \(L,\) array of at least 3 integer vertex ids"),
])
def test_rigid_options_are_checked(rigid, match, rig):
    from blendrig.evaluate import evaluate
    from blendrig.solve import solve_weights

    with pytest.raises(BlendrigError, match=match):
        solve_weights(rig, evaluate(rig, np.zeros((2, rig.K))), rigid=rigid)


def test_a_marker_id_of_1e300_is_reported_as_written():
    from blendrig.validate import vertex_ids

    with pytest.raises(BlendrigError, match=r"entries 1 hold vertex ids 1e\+300, outside 0..9") as info:
        vertex_ids(np.array([1.0, 1e300]), "vertex_ids", 10)
    assert "-9223372036854775808" not in str(info.value)
    np.testing.assert_array_equal(vertex_ids(np.array([1.0, 3.0]), "vertex_ids", 10), [1, 3])


# ---------------------------------------------------------------------------- what a path is
def test_a_folder_named_like_a_file_is_called_a_folder(tmp_path):
    from blendrig.io.sequence import load_sequence

    (tmp_path / "d.npz").mkdir()
    for f in (blendrig.load, blendrig.load_weights, load_sequence):
        with pytest.raises(FormatError, match=r"d.npz: is a folder, not a .npz file"):
            f(tmp_path / "d.npz")
    (tmp_path / "t.csv").mkdir()
    with pytest.raises(FormatError, match="is a folder, not a .csv file"):
        blendrig.load_weights(tmp_path / "t.csv")


def test_fifos_and_broken_links_are_refused_before_any_read(tmp_path, rig, cli):
    os.mkfifo(tmp_path / "pipe.npz")  # reading it would block forever
    os.symlink(tmp_path / "gone.npz", tmp_path / "link.npz")
    with pytest.raises(FormatError, match=r"pipe.npz: is a named pipe \(FIFO\), not a regular file"):
        blendrig.load(tmp_path / "pipe.npz")
    with pytest.raises(FormatError, match=r"link.npz: a broken symbolic link \(it points to .*gone.npz"):
        blendrig.load(tmp_path / "link.npz")
    code, _, err = cli("info", tmp_path / "pipe.npz")
    assert code == 2 and "named pipe (FIFO)" in err and len(err.strip().splitlines()) == 1
    code, _, err = cli("info", tmp_path / "link.npz")
    assert code == 2 and "broken symbolic link" in err
    blendrig.save(rig, tmp_path / "face.npz")
    for argv in (("convert", tmp_path / "face.npz", "/dev/null"),
                 ("eval", tmp_path / "face.npz", tmp_path / "face.npz", "-o", "/dev/null")):
        code, _, err = cli(*argv)
        assert code == 2 and "/dev/null: is a character device; blendrig writes regular files" in err


def test_entries_that_are_no_files_are_skipped_with_a_note(tmp_path, rig, cli):
    folder = blendrig.save(rig, tmp_path / "scans")
    (folder / "blendrig.json").unlink()  # the plain folder rule: every OBJ in expressions/
    (folder / "expressions" / "odd.obj").mkdir()
    os.symlink(tmp_path / "nowhere.obj", folder / "expressions" / "dangling.obj")
    with pytest.warns(UserWarning, match=r"skipped 2 entries that are not a readable file: "
                                         r"dangling.obj \(a broken symbolic link\), odd.obj \(a folder\)"):
        back = blendrig.load(folder)
    assert back.names == tuple(sorted(rig.names))
    code, out, err = cli("info", folder)
    assert code == 0 and "warning:" in err and "dangling.obj" in err


def test_unknown_units_are_refused(tmp_path, rig):
    folder = blendrig.save(rig, tmp_path / "scans")
    with pytest.raises(BlendrigError, match=r"units must be None or one of 'm', 'cm', 'mm'; got 'furlong'"):
        blendrig.load(folder, units="furlong")
    with pytest.raises(BlendrigError, match="units must be None or one of"):
        blendrig.load(blendrig.save(rig, tmp_path / "r.npz"), units="inch")


# ---------------------------------------------------------------------------- invalid input
@pytest.mark.parametrize("text,match", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/99 2 3\n", "line 5: texture coordinate index 99 is out of range"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1/1 2/1/1 3/1/1\n", "line 4: texture coordinate index 1 is out of range .the file has 0"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1//7 2//1 3//1\n", "line 4: normal index 7 is out of range"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2.0 3\n", "line 4: cannot read face '1 2.0 3' .bad number '2.0'"),
    ("v 0 0 0\nv 1 0 0\nv 0 1", "line 3: the file ends inside a 'v' record"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\n", "2 texture coordinates and 0 normals but no faces: it looks truncated"),
])
def test_obj_input_that_was_accepted_silently(tmp_path, text, match):
    from blendrig.io.obj import read_obj

    (tmp_path / "x.obj").write_text(text)
    with pytest.raises(FormatError, match=match):
        read_obj(tmp_path / "x.obj")


def test_a_truncated_real_obj_is_refused(shared_data, tmp_path):
    """The MediaPipe face cut after its 100th vertex line, mid-line: it used to load as 100
    vertices and no faces."""
    from blendrig.io.obj import read_obj

    data = (shared_data / "mediapipe-canonical" / "canonical_face_model.obj").read_bytes()
    cut = data.index(b"\nv ", len(data) // 5) + 7
    (tmp_path / "cut.obj").write_bytes(data[:cut])
    with pytest.raises(FormatError, match="ends inside a 'v' record"):
        read_obj(tmp_path / "cut.obj")
    (tmp_path / "whole.obj").write_bytes(data[:cut].rsplit(b"\n", 1)[0] + b"\n")  # cut at a line end
    positions, faces, _, _ = read_obj(tmp_path / "whole.obj")  # a point cloud: a valid OBJ
    assert faces.shape == (0, 3) and len(positions) > 0


def test_ply_float_indices_are_refused(tmp_path):
    from blendrig.io.ply import read_ply

    (tmp_path / "f.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                    "property float z\nelement face 1\nproperty list uchar float vertex_indices\n"
                                    "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1.7 2\n")
    with pytest.raises(FormatError, match="list 'vertex_indices' has index type float; it must be an integer type"):
        read_ply(tmp_path / "f.ply")


def test_values_beyond_float32_are_refused_when_written_as_float32(tmp_path, rig):
    from blendrig.io.npz import write_rig
    from blendrig.io.ply import write_ply

    big = rig.replace(neutral=np.asarray(rig.neutral) * 1e39)
    with pytest.raises(BlendrigError, match="beyond float32's range"):
        write_rig(big, tmp_path / "b.npz", dtype=np.float32)
    with pytest.raises(BlendrigError, match="beyond float32's range"):
        write_ply(tmp_path / "b.ply", big.neutral, big.faces, dtype=np.float32)
    assert not list(tmp_path.iterdir())
    assert blendrig.load(write_rig(big, tmp_path / "b.npz")).neutral.max() > 1e38  # float64 holds it


# ---------------------------------------------------------------------------- a hostile disk
@pytest.fixture
def failing_disk(monkeypatch, tmp_path):
    """``failing_disk(errno)``: creating blendrig's temporary files and folders fails so (and, for
    EROFS, every folder in the test's own folder: the user's folder is read-only, not the machine)."""
    real_open, real_mkdir = os.open, os.mkdir
    user = os.fspath(tmp_path)

    def install(code: int):
        def fake_open(path, flags, *a, **kw):
            if ".blendrig-" in os.fspath(path) and flags & os.O_CREAT:
                raise OSError(code, os.strerror(code), os.fspath(path))
            return real_open(path, flags, *a, **kw)

        def fake_mkdir(path, *a, **kw):
            if ".blendrig-" in os.fspath(path) or (code == errno.EROFS and os.path.abspath(os.fspath(path)).startswith(user)):
                raise OSError(code, os.strerror(code), os.fspath(path))
            return real_mkdir(path, *a, **kw)

        monkeypatch.setattr(os, "open", fake_open)
        monkeypatch.setattr(os, "mkdir", fake_mkdir)

    return install


@pytest.mark.parametrize("code,reason", [(errno.EROFS, "the file system is read-only"),
                                         (errno.EACCES, "permission denied"),
                                         (errno.ENOSPC, "no space left on the device")])
def test_a_write_the_disk_refuses_is_a_write_error_naming_the_folder(code, reason, tmp_path, rig, failing_disk):
    old = blendrig.save(rig, tmp_path / "r.npz").read_bytes()
    failing_disk(code)
    with pytest.raises(WriteError, match=rf"cannot write .*r.npz: in folder {tmp_path}: {reason}; the existing one is unchanged"):
        blendrig.save(rig, tmp_path / "r.npz")
    with pytest.raises(WriteError, match=rf"cannot write .*folder: in folder {tmp_path}: {reason}"):
        blendrig.save(rig, tmp_path / "folder")
    assert (tmp_path / "r.npz").read_bytes() == old and not temp_names(tmp_path / "r.npz")
    assert isinstance(WriteError(tmp_path, "x"), BlendrigError)


def test_a_disk_that_fills_while_writing(tmp_path):
    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    with pytest.raises(WriteError, match="a.bin: no space left on the device; the existing one is unchanged"):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(WriteError, match="d: no space left on the device"):
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "f").write_bytes(b"half")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]


@pytest.mark.parametrize("argv", [
    ["convert", "{rig}", "{d}/out.glb"],
    ["convert", "{rig}", "{d}/out"],
    ["solve", "{rig}", "{frames}", "-o", "{d}/w.csv"],
    ["eval", "{rig}", "{take}", "-o", "{d}/frames.npz"],
    ["demo", "-o", "{d}/demo"],
])
def test_a_read_only_folder_is_exit_2_with_one_line(argv, tmp_path, rig, cli, failing_disk):
    from blendrig.evaluate import evaluate
    from blendrig.io.sequence import Sequence, save_sequence

    w = np.random.default_rng(0).uniform(0, 0.5, (6, rig.K))
    paths = {"rig": blendrig.save(rig, tmp_path / "face.npz"), "d": tmp_path,
             "take": blendrig.save_weights(Animation(np.arange(6) / 30, w, rig.names), tmp_path / "t.csv"),
             "frames": tmp_path / "f.npz"}
    save_sequence(Sequence(evaluate(rig, w)), paths["frames"])
    failing_disk(errno.EROFS)
    code, out, err = cli(*[a.format(**paths) for a in argv])
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and ("Read-only file system" in err or "read-only" in err), err
    assert "Traceback" not in err and "internal error" not in err


# ---------------------------------------------------------------------------- options
@pytest.mark.parametrize("argv,match", [
    (["render", "{rig}", "--weights", "{take}", "--frames", "0:10:0", "-o", "{d}/s.png"], "the step of '0:10:0' must be >= 1"),
    (["render", "{rig}", "--weights", "{take}", "--frames", "0:100000000:1", "-o", "{d}/s.png"], "lists 100,000,000 indices; at most 1,000,000"),
    (["select", "{frames}", "-o", "{d}/b.npz", "--rate", "nan"], "--rate: must be a finite number >= 0; got 'nan'"),
    (["select", "{frames}", "-o", "{d}/b.npz", "--overlap", "1.5"], r"--overlap: must be a number in \[0, 1\)"),
    (["select", "{frames}", "-o", "{d}/b.npz", "--report", "{take}"], "a file of that name exists; give a folder"),
    (["solve", "{rig}", "{frames}", "-o", "{d}/w.csv", "--per-frame", "{d}/missing/pf.csv"], "folder .*missing does not exist"),
    (["solve", "{rig}", "{frames}", "-o", "{d}/missing/w.csv"], "folder .*missing does not exist"),
    (["demo", "-o", "{d}/missing/demo"], "folder .*missing does not exist"),
    (["info", "{rig}", "--max-memory", "lots"], "--max-memory must be a size such as 8G"),
])
def test_bad_options_are_one_line(argv, match, tmp_path, rig, cli):
    import re

    from blendrig.evaluate import evaluate
    from blendrig.io.sequence import Sequence, save_sequence

    w = np.random.default_rng(0).uniform(0, 0.5, (6, rig.K))
    paths = {"rig": blendrig.save(rig, tmp_path / "face.npz"), "d": tmp_path,
             "take": blendrig.save_weights(Animation(np.arange(6) / 30, w, rig.names), tmp_path / "t.csv"),
             "frames": tmp_path / "f.npz"}
    save_sequence(Sequence(evaluate(rig, w)), paths["frames"])
    code, out, err = cli(*[a.format(**paths) for a in argv])
    assert code == 2 and len(err.strip().splitlines()) == 1 and re.search(match, err), err
    assert not (tmp_path / "missing").exists()


def test_warnings_before_an_error_are_held_back(facecap_glb, tmp_path, cli):
    """Reading the facecap glb warns (textures blendrig does not decode); the take then fails:
    one line, the error, saying what was held back; -v shows the warning too; on success the
    warning shows as always."""
    bad = tmp_path / "bad.csv"
    bad.write_text("time,jawOpen\n0,0.1\n0.1,oops\n")
    code, out, err = cli("eval", facecap_glb, bad, "-o", tmp_path / "x.npz")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "bad.csv" in err and "held back; -v shows them" in err
    code, out, err = cli("eval", facecap_glb, bad, "-o", tmp_path / "x.npz", "-v")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) >= 2 and "warning:" in lines[0] and "error:" in lines[-1], err
    code, out, err = cli("info", facecap_glb)
    assert code == 0 and "warning:" in err


def test_force_never_replaces_a_device(tmp_path, rig, cli):
    """--force writes over an input; it never turns /dev/null into a regular file."""
    face = blendrig.save(rig, tmp_path / "face.npz")
    code, _, err = cli("convert", face, "/dev/null", "--force")
    assert code == 2 and "/dev/null: is a character device" in err
    assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")
    with pytest.raises(WriteError, match="it is a device, FIFO or socket; blendrig replaces only regular files"):
        with atomic_path("/dev/null"):
            pass
