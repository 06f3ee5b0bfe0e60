"""A small input cannot ask for unbounded memory: requests are sized before anything is
allocated and refused above the limit (``BLENDRIG_MAX_MEMORY``, ``--max-memory``,
:func:`blendrig.validate.memory_limit`)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.errors import BlendrigError
from blendrig.validate import MEMORY_ENV, memory_limit, parse_size

ENTRY = "import sys; from blendrig.cli import main; sys.exit(main())"


@pytest.mark.parametrize("text,value", [("8G", 8 << 30), ("512M", 512 << 20), ("1.5GiB", 3 << 29),
                                        ("100000", 100000), ("2 kb", 2048), ("1e6", 10**6)])
def test_sizes(text, value):
    assert parse_size(text) == value


@pytest.mark.parametrize("text", ["lots", "-1G", "0", "8X", "", "nan"])
def test_bad_sizes(text):
    with pytest.raises(BlendrigError, match="must be a"):
        parse_size(text, "--max-memory")


def test_resampling_is_sized_before_it_allocates():
    anim = Animation([0.0, 1.0], np.zeros((2, 4)), ("a", "b", "c", "d"))
    with pytest.raises(BlendrigError, match=r"resampling 1 s at 1e\+09 fps .* would need 224 GiB, above blendrig's memory limit"):
        anim.resample(1e9)
    far = Animation([0.0, 1e300], np.zeros((2, 1)), ("a",))  # used to fail inside numpy
    with pytest.raises(BlendrigError, match=r"resampling 1e\+300 s at 30 fps .* would need 2.62e\+291 TiB"):
        far.resample(30)
    with pytest.raises(BlendrigError, match="fps must be > 0 and finite; got inf"):
        anim.resample(float("inf"))
    # the limit is the user's: 10,001 keys need 2.3 MiB
    with memory_limit(1 << 20), pytest.raises(BlendrigError, match=r"limit of 1 MiB; .*BLENDRIG_MAX_MEMORY"):
        anim.resample(10_000)
    assert anim.resample(10_000).T == 10_001
    with memory_limit(1 << 20), pytest.raises(BlendrigError, match="sampling 4 curves at 100000 times"):
        anim.sample(np.linspace(0, 1, 100_000))


def test_reading_an_npz_is_sized_first(tmp_path):
    np.savez(tmp_path / "big.npz", frames=np.zeros((10, 100, 3)))
    from blendrig.io.sequence import load_sequence

    with memory_limit(1000), pytest.raises(BlendrigError, match=r"reading the arrays of .*big.npz would need 23.6 KiB"):
        load_sequence(tmp_path / "big.npz")
    assert load_sequence(tmp_path / "big.npz").T == 10


@pytest.fixture
def face(tmp_path, make_rig):
    return blendrig.save(make_rig(nx=5, ny=4, K=2), tmp_path / "face.npz")


@pytest.mark.parametrize("rows,argv", [
    ("0,0.1,0.2\n0.9666,0.3,0.1\n", ["--fps", "1e9"]),  # 24 GB before
    ("0,0.1,0.2\n10000000,0.3,0.1\n", ["--fps", "30"]),  # a span of 1e7 s: 114 GiB before
    ("0,0.1,0.2\n1e300,0.3,0.1\n", ["--fps", "30"]),  # a numpy failure before
    ("0,0.1,0.2\n100,0.3,0.1\n", ["--fps", "1000", "--max-memory", "1M"]),  # the user's limit
])
def test_eval_refuses_requests_over_the_limit(rows, argv, face, tmp_path, cli, tally):
    take = tmp_path / "take.csv"
    take.write_text("time,t0,t1\n" + rows)
    code, out, err = cli("eval", face, take, "-o", tmp_path / "out.npz", *argv)
    tally("memory limit", "cases")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "memory limit" in err, err
    tally("memory limit", "exit2")
    assert not (tmp_path / "out.npz").exists()


def test_the_limit_holds_in_a_process_that_cannot_allocate(face, tmp_path, tally):
    """With the address space capped at 3 GiB a request of 216 GiB must be refused by the
    check, not met by a MemoryError or the kernel's OOM killer."""
    import resource

    take = tmp_path / "take.csv"
    take.write_text("time,t0,t1\n0,0.1,0.2\n0.9666,0.3,0.1\n")

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    res = subprocess.run([sys.executable, "-c", ENTRY, "eval", str(face), str(take), "-o",
                          str(tmp_path / "o.npz"), "--fps", "1e9"], capture_output=True, timeout=120,
                         preexec_fn=cap)
    err = res.stderr.decode()
    tally("memory limit", "cases")
    assert res.returncode == 2 and "memory limit" in err and "Traceback" not in err, err
    tally("memory limit", "exit2")
    env = {**os.environ, MEMORY_ENV: "64K"}
    res = subprocess.run([sys.executable, "-c", ENTRY, "eval", str(face), str(take), "-o",
                          str(tmp_path / "o.npz"), "--fps", "1000"], capture_output=True, timeout=120, env=env)
    assert res.returncode == 2 and b"limit of 64 KiB" in res.stderr, res.stderr
    env = {**os.environ, MEMORY_ENV: "lots"}  # said, not ignored
    res = subprocess.run([sys.executable, "-c", ENTRY, "eval", str(face), str(take), "-o",
                          str(tmp_path / "o.npz"), "--fps", "10"], capture_output=True, timeout=120, env=env)
    assert res.returncode == 2 and b"BLENDRIG_MAX_MEMORY must be a size such as 8G" in res.stderr, res.stderr


# ---------------------------------------------------------------------------- readers (issue 27)
def _zero_glb(path, targets: int, count: int):
    """A glTF of one mesh whose POSITION and every target are accessors without a bufferView
    (zeros of ``count`` vertices): a few hundred bytes that claim count × 12 bytes each."""
    import json

    accs = [{"componentType": 5126, "type": "VEC3", "count": count, "min": [0, 0, 0], "max": [0, 0, 0]}
            for _ in range(targets + 1)]
    doc = {"asset": {"version": "2.0"}, "accessors": accs,
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0},
                                       "targets": [{"POSITION": i + 1} for i in range(targets)]}],
                       "extras": {"targetNames": [f"t{i}" for i in range(targets)]}}],
           "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 0}
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("targets,count,limit", [(8, 6_000_000, "1G"), (200, 6_000_000, "8G"), (1, 3 * 10**9, "8G")])
def test_a_glb_of_zero_filled_accessors_is_budgeted(targets, count, limit, tmp_path, cli, tally):
    """1 KB that claimed 3.7 GB (8 targets) or 25 GiB (200): refused before any accessor is
    read, against --max-memory or the default limit."""
    f = _zero_glb(tmp_path / "zeros.gltf", targets, count)
    assert f.stat().st_size < 30_000
    argv = ["info", f] + (["--max-memory", limit] if limit else [])
    code, out, err = cli(*argv)
    tally("memory limit", "cases")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert re.search(r"reading the accessors of zeros\.gltf \(\d+ without a bufferView, read as zeros\) "
                     r"would need .* above blendrig's memory limit", err), err
    tally("memory limit", "exit2")


def test_a_small_zero_filled_glb_still_reads(tmp_path):
    f = _zero_glb(tmp_path / "zeros.gltf", 2, 9)
    rig = blendrig.load(f)
    assert rig.V == 9 and rig.K == 2


def test_an_obj_is_budgeted_before_it_is_parsed(tmp_path, cli, tally):
    f = tmp_path / "big.obj"
    f.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 1000000000\n" * 200_000)
    code, out, err = cli("info", f, "--max-memory", "10M")
    tally("memory limit", "cases")
    assert code == 2 and re.search(r"reading big\.obj \(3,4\d\d,\d\d\d bytes of OBJ\) would need .* limit of 10 MiB", err), err
    tally("memory limit", "exit2")


def test_an_obj_names_a_bad_index_in_the_first_block(tmp_path, monkeypatch, tally):
    """The index is checked as each block of face lines is read: a bad one in the first
    block is named before the (unparseable) rest is looked at."""
    import blendrig.io.obj as obj

    monkeypatch.setattr(obj, "FACE_BLOCK", 1000)
    f = tmp_path / "bad.obj"
    f.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * 10 + b"f 1 2 1000000000\n"
                  + b"f 1 2 3\n" * 5000 + b"f 1 2 x\n")
    tally("obj bad index", "cases")
    with pytest.raises(blendrig.FormatError, match=r"line 14: vertex index 1000000000 is out of range \(the file has 3\)"):
        obj.read_obj(f)
    tally("obj bad index", "refused")


def test_blocks_read_as_one(shared_data, monkeypatch):
    """The block-wise face parse gives the same mesh as one block (MediaPipe's canonical face:
    v/vt corners)."""
    import blendrig.io.obj as obj

    path = shared_data / "mediapipe-canonical" / "canonical_face_model.obj"
    whole = obj.read_obj(path)
    monkeypatch.setattr(obj, "FACE_BLOCK", 7)
    parts = obj.read_obj(path)
    for a, b in zip(whole, parts):
        np.testing.assert_array_equal(a, b)
    assert whole[2] is not None  # its UVs, kept through the blocks
