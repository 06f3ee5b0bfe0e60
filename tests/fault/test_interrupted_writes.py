"""Writers killed at random points (seeded): the old output stays whole, nothing is left behind.

A child process runs ``blendrig convert`` over and over, alternating two rigs A and B into one
.npz file and one OBJ folder. It is killed with SIGKILL or SIGTERM after a random delay. Then:
the file and the folder each read back as A or B exactly (never a mix, never missing); after
SIGTERM no temporary name is left; after SIGKILL the next write removes what was left.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import blendrig
from blendrig.atomic import temp_names

WRITER = r"""
import sys
from blendrig.cli import main
a, b, out_file, out_dir = sys.argv[1:5]
print("ready", flush=True)
i = 0
while True:
    for out in (out_file, out_dir):
        code = main(["convert", (a, b)[i % 2], out, "-q"])
        if code != 0:
            sys.exit(code)
    i += 1
"""


@pytest.fixture(scope="module")
def versions(tmp_path_factory):
    """Rigs A and B (same sizes, different values), big enough that a write takes a while."""
    from blendrig import Rig

    d = tmp_path_factory.mktemp("versions")
    rng = np.random.default_rng(3)
    V, K = 3000, 10
    neutral = rng.normal(size=(V, 3))
    faces = np.stack([np.arange(V - 2), np.arange(1, V - 1), np.arange(2, V)], axis=1)
    out = {}
    for name in "AB":
        rig = Rig(neutral + (name == "B"), rng.normal(size=(K, V, 3)), tuple(f"t{k}" for k in range(K)), faces)
        # as each output reads it back (an OBJ folder holds whole shapes: deltas differ in the
        # last bit), to compare bit for bit
        path = blendrig.save(rig, d / f"{name}.npz")
        out[name] = (path, {"npz": rig, "folder": blendrig.load(blendrig.save(rig, d / f"{name}-obj"))})
    return out


def _which(rig, versions, kind: str) -> str | None:
    for name, (_, refs) in versions.items():
        ref = refs[kind]
        if rig.V == ref.V and np.array_equal(rig.neutral, ref.neutral) and np.array_equal(rig.deltas, ref.deltas):
            return name
    return None


def _kill_once(sig, delay: float, versions, work, tally) -> None:
    """One kill; ``work`` holds the old outputs (A), and holds A again afterwards."""
    from blendrig.cli import main

    out_file, out_dir = work / "out.npz", work / "out"
    a, b = versions["A"][0], versions["B"][0]
    if not out_file.exists():
        for out in (out_file, out_dir):  # the old output
            assert main(["convert", str(a), str(out), "-q"]) == 0
    cls = f"interrupt {signal.Signals(sig).name}"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(a), str(b), str(out_file), str(out_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"ready"
    time.sleep(delay)
    proc.send_signal(sig)
    code = proc.wait(timeout=60)
    err = proc.stderr.read().decode()
    proc.stdout.close()
    proc.stderr.close()
    tally(cls, "cases")
    assert "Traceback" not in err, err
    for out, kind in ((out_file, "npz"), (out_dir, "folder")):
        got = _which(blendrig.load(out), versions, kind)  # whole and readable, A or B
        if got is None:
            tally(cls, "overwritten")
        assert got in ("A", "B"), out
    left = temp_names(out_file) + temp_names(out_dir)
    # killed inside a write: SIGKILL leaves its temporary names; SIGTERM ends the command (143)
    if left or code == 143:
        tally(cls, "mid-write")
    if sig == signal.SIGTERM:
        # the CLI turned SIGTERM into an exception: every temporary name removed on the way out
        if left:
            tally(cls, "debris")
        assert not left, left
    for out, kind in ((out_file, "npz"), (out_dir, "folder")):  # the next write cleans up
        assert main(["convert", str(a), str(out), "-q"]) == 0
        assert _which(blendrig.load(out), versions, kind) == "A"
    after = temp_names(out_file) + temp_names(out_dir)
    if after:
        tally(cls, "debris")
    assert not after, after


def _delays(seed: int, n: int) -> list[float]:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.05, 1.2, n).tolist()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killed_writer_leaves_the_old_output_whole(sig, versions, tmp_path, tally):
    for delay in _delays(int(sig), 2):
        _kill_once(sig, delay, versions, tmp_path, tally)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killed_writer_many_times(sig, versions, tmp_path, tally):
    for delay in _delays(100 + int(sig), 18):
        _kill_once(sig, delay, versions, tmp_path, tally)
