"""A small input cannot ask for unbounded memory: requests are sized before anything is
allocated and refused above the limit (``BLENDRIG_MAX_MEMORY``, ``--max-memory``,
:func:`blendrig.validate.memory_limit`)."""

from __future__ import annotations

import os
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
