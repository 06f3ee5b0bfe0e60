"""Closed and full output streams, in fresh processes as a shell runs them.

``blendrig ... | true`` (the reader is gone): a quiet end, as Unix tools do, exit 0, nothing on
stderr (issue 26: every time, whether the reader left before the output or during it). ``blendrig ... > /dev/full``: exit 2 with one line saying stdout could not be written.
Either way no traceback, and the files the command wrote are whole.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import blendrig

ENTRY = "import sys; from blendrig.cli import main; sys.exit(main())"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from blendrig import Animation, Rig
    from blendrig.evaluate import evaluate
    from blendrig.io.sequence import Sequence, save_sequence

    d = tmp_path_factory.mktemp("streams")
    rng = np.random.default_rng(0)
    neutral = rng.normal(size=(30, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    rig = Rig(neutral, rng.normal(scale=0.1, size=(3, 30, 3)), ("a", "b", "c"), faces)
    blendrig.save(rig, d / "face.npz")
    w = rng.uniform(0, 1, (8, 3))
    save_sequence(Sequence(evaluate(rig, w), np.arange(8) / 30), d / "frames.npz")
    blendrig.save_weights(Animation(np.arange(8) / 30, w, rig.names), d / "take.csv")
    return d


CASES = {
    "info": ["info", "{d}/face.npz"],
    "info --json": ["info", "{d}/face.npz", "--json"],
    "solve": ["solve", "{d}/face.npz", "{d}/frames.npz", "-o", "{o}/w.csv"],
    "convert --json": ["convert", "{d}/face.npz", "{o}/out.glb", "--json"],
}
WROTE = {"solve": "w.csv", "convert --json": "out.glb"}


def _run(argv, inputs, out_dir: Path, stdout) -> subprocess.CompletedProcess:
    args = [a.format(d=inputs, o=out_dir) for a in argv]
    return subprocess.run([sys.executable, "-c", ENTRY, *args], stdout=stdout, stderr=subprocess.PIPE,
                          timeout=120)


def _wrote_whole(case: str, out_dir: Path) -> None:
    if case in WROTE:
        path = out_dir / WROTE[case]
        (blendrig.load_weights if path.suffix == ".csv" else blendrig.load)(path)


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_closed_pipe_ends_quietly(case, inputs, tmp_path, tally):
    read, write = os.pipe()
    os.close(read)  # the reader went away before the first write
    try:
        res = _run(CASES[case], inputs, tmp_path, write)
    finally:
        os.close(write)
    err = res.stderr.decode()
    tally("closed stdout", "cases")
    tally("closed stdout", "tracebacks", int("Traceback" in err))
    # nothing but the command's own notes (said as when the reader stays: the same every time)
    assert res.returncode == 0 and all(ln.startswith("note: ") for ln in err.splitlines()), (res.returncode, err)
    assert err == "" or case.startswith("convert"), err
    tally("closed stdout", "exit0")
    _wrote_whole(case, tmp_path)


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_full_stdout_is_one_line(case, inputs, tmp_path, tally, require):
    require(os.path.exists("/dev/full"), "no /dev/full on this system")
    with open("/dev/full", "w") as full:
        res = _run(CASES[case], inputs, tmp_path, full)
    err = res.stderr.decode()
    tally("full stdout (/dev/full)", "cases")
    tally("full stdout (/dev/full)", "tracebacks", int("Traceback" in err))
    lines = err.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, (res.returncode, err)
    assert "cannot write to standard output: No space left on device" in lines[0]
    tally("full stdout (/dev/full)", "exit2")
    _wrote_whole(case, tmp_path)


def test_a_full_stderr_still_exits_2(inputs, tmp_path, require):
    require(os.path.exists("/dev/full"), "no /dev/full on this system")
    with open("/dev/full", "w") as full:
        res = subprocess.run([sys.executable, "-c", ENTRY, "info", str(tmp_path / "missing.npz")],
                             stdout=subprocess.PIPE, stderr=full, timeout=120)
    assert res.returncode == 2 and b"Traceback" not in res.stdout


PIPES = {"info --json | head -c 10": ("info {glb} --json", "head -c 10"),
         "info f.glb | head -1": ("info {glb}", "head -1")}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(PIPES))
def test_a_reader_that_leaves_early_is_status_0_every_time(case, tmp_path, make_rig, tally, require):
    """50 runs of a real shell pipeline: the reader leaves after its bytes, at whatever point of
    the output that is (before it, during it, after it): status 0 and an empty stderr, each time."""
    import shlex
    import shutil

    require(shutil.which("sh") is not None and shutil.which("head") is not None, "no sh or head on PATH")
    base = make_rig(nx=6, ny=5, K=1)
    K = 300  # a table longer than head's line, shorter than a pipe's buffer: the race is real
    deltas = np.random.default_rng(0).normal(scale=0.01, size=(K, base.V, 3))
    names = tuple(f"a_long_target_name_{k:04d}" for k in range(K))
    glb = blendrig.save(blendrig.Rig(base.neutral, deltas, names, base.faces), tmp_path / "f.glb")
    producer, reader = PIPES[case]
    # the producer's own status (POSIX sh has no PIPESTATUS), written by a subshell
    wrapper = (f"( {shlex.quote(sys.executable)} -c {shlex.quote(ENTRY)} {producer.format(glb=shlex.quote(str(glb)))} "
               f"2>{shlex.quote(str(tmp_path / 'err'))}; echo $? >{shlex.quote(str(tmp_path / 'rc'))} ) | {reader} >/dev/null")
    for i in range(50):
        subprocess.run(["sh", "-c", wrapper], timeout=120, check=True)
        code = int((tmp_path / "rc").read_text())
        err = (tmp_path / "err").read_text()
        tally("closed stdout (50 runs)", "cases")
        tally("closed stdout (50 runs)", "tracebacks", int("Traceback" in err))
        assert code == 0 and err == "", (i, code, err)
        tally("closed stdout (50 runs)", "exit0")
