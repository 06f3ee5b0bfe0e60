"""`blendrig batch` with bad input: one line on stderr, exit 2, naming what is wrong — a manifest
with missing columns, duplicate outputs, an output inside an input folder, missing output folders
(all named in the one line), a bad option of a take,
an unknown command, and an unreachable scheduler (said within 10 s, not a hang)."""

from __future__ import annotations

import io
import re
import time
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest

import blendrig


def batch(*argv) -> tuple[int, str, str]:
    """``blendrig batch ARGV`` in this process (the command's own entry point, so the test does
    not depend on its registration in blendrig.cli.COMMANDS)."""
    from blendrig.cli.batch import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def distributed(require):
    """Dask's distributed (the [batch] extra): skips locally without it, fails under CI=true."""
    import importlib.util

    require(importlib.util.find_spec("distributed") is not None,
            "the batch tests need Dask's distributed (the [batch] extra)")


@pytest.fixture
def d(tmp_path, make_rig):
    from blendrig.io.sequence import Sequence, save_sequence

    rig = make_rig(K=3)
    blendrig.save(rig, tmp_path / "face.npz")
    save_sequence(Sequence(np.repeat(rig.neutral[None], 3, axis=0)), tmp_path / "t0.npz")
    (tmp_path / "frames").mkdir()
    (tmp_path / "out").mkdir()
    return tmp_path


CASES = [
    ("rig,output\nface.npz,out/a.csv\n", [], r"m\.csv: missing column\(s\) frames; a solve manifest needs columns rig, frames, output"),
    ("rig,frames,output\nface.npz,t0.npz,out/a.csv\nface.npz,t0.npz,out/a.csv\n", [],
     r"m\.csv line 3: duplicate output out/a\.csv \(also the output of m\.csv line 2\)"),
    ("rig,frames,output\nface.npz,frames,out/a.csv\nface.npz,t0.npz,frames/b.csv\n", [],
     r"m\.csv line 3: output .*frames/b\.csv is inside the input folder"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--l1 lots\n", [], r"m\.csv line 2: argument --l1: must be a number >= 0; got 'lots'"),
    ("rig,frames,output\nface.npz,t0.npz,out/a.csv\n", ["--scheduler", "localhost:8786"],
     r"--scheduler must be an address like tcp://HOST:PORT; got 'localhost:8786'"),
    ("rig,frames,output\n", [], r"m\.csv: no takes in the manifest"),
    ("rig,frames,output\nface.npz,t0.npz,out/a.csv\nface.npz,t0.npz,perf1/a.csv\nface.npz,t0.npz,perf2/a.csv\n"
     "face.npz,t0.npz,perf1/b.csv\n", [],
     r"m\.csv line 3: the output folder .*perf1 does not exist \(1 more missing: .*perf2\); create the "
     r"output folders first"),
    # the command's own advice (--force) is not the batch's: neither the batch's --force nor a take's
    ("rig,frames,output\nface.npz,t0.npz,t0.npz\n", ["--force"],
     r"m\.csv line 2: --output .*t0\.npz is the same file as the input FRAMES .*t0\.npz; writing it would "
     r"destroy the input: give another output path \(a batch never writes over an input\)$"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--force\n", [],
     r"m\.csv line 2: option --force: a batch never writes over its takes' inputs"),
    # issue 27: the manifest is read too, and so are files named in options
    ("rig,frames,output\nface.npz,t0.npz,out/a.csv\nface.npz,t0.npz,m.csv\n", [],
     r"m\.csv line 3: output .*m\.csv is the batch's manifest; writing it would destroy it"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--per-frame m.csv\n", [],
     r"m\.csv line 2: output .*m\.csv is the batch's manifest"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--per-frame face.npz\n", [],
     r"m\.csv line 2: (output|--per-frame) .*face\.npz is (an input|the same file as the input)"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,\nface.npz,t0.npz,out/b.csv,--per-frame t0.npz\n", [],
     r"m\.csv line 3: (output|--per-frame) .*t0\.npz is (an input|the same file as the input)"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--forc\n", [],
     r"m\.csv line 2: unrecognized arguments: --forc$"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--rig\n", [],
     r"m\.csv line 2: (unrecognized arguments: --rig|.*--rigid)"),
    ("rig,frames,output\nface.npz,t0\x00.npz,out/a.csv\n", [],
     r"m\.csv line 2: frames 't0\\x00\.npz' holds a NUL byte, which no path can hold"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--per-frame out/e\x00.csv\n", [],
     r"m\.csv line 2: options .* hold a NUL byte"),
]


@pytest.mark.parametrize("text,extra,match", CASES, ids=[c[2][:40] for c in CASES])
def test_bad_manifest_is_one_line(d, text, extra, match, contract):
    (d / "m.csv").write_text(text)
    code, out, err = batch("solve", d / "m.csv", "--workers", "1", *extra)
    assert contract("batch bad input", code, out, err) == 2
    assert re.search(match, err), err
    assert not list((d / "out").iterdir())
    assert (d / "m.csv").read_text() == text  # the manifest whole


JSON_CASES = [
    ('[{"rig": "face.npz", "frames": "t0.npz", "output": "out/a.csv", "Output": "out/b.csv"}]',
     r"m\.json take 1: keys 'output' and 'Output' name the same column"),
    ('{"takes": [{"rig": "face.npz", "frames": "t0.npz", "output": "out/a.csv", "RIG": "face.npz"}]}',
     r"m\.json take 1: keys 'rig' and 'RIG' name the same column"),
    ('[{"rig": "face.npz", "frames": "t0.npz", "output": "m.json"}]', r"m\.json take 1: output .*m\.json is the batch's manifest"),
    ('[{"rig": "face.npz", "frames": "t0.npz", "output": "out/a.csv", "options": ["--per-frame", "m.json"]}]',
     r"m\.json take 1: output .*m\.json is the batch's manifest"),
    ('[{"rig": "face.npz", "frames": "t0.npz", "output": "out/a\\u0000.csv"}]', r"m\.json take 1: output .* holds a NUL byte"),
    ('[{"rig": "face.npz", "frames": "t0.npz", "output": "out/a.csv", "options": "--forc"}]',
     r"m\.json take 1: unrecognized arguments: --forc"),
]


@pytest.mark.parametrize("text,match", JSON_CASES, ids=[c[1][:40] for c in JSON_CASES])
def test_bad_json_manifest_is_one_line(d, text, match, contract):
    (d / "m.json").write_text(text)
    code, out, err = batch("solve", d / "m.json", "--workers", "1")
    assert contract("batch bad input", code, out, err) == 2
    assert re.search(match, err), err
    assert not list((d / "out").iterdir())
    assert (d / "m.json").read_text() == text


def test_usage_errors(d, contract):
    (d / "m.csv").write_text("rig,frames,output\nface.npz,t0.npz,out/a.csv\n")
    for argv, match in ((["render", d / "m.csv"], r"invalid choice: 'render'"),
                        (["solve", d / "m.csv", "--workers", "0"], r"--workers: must be an integer >= 1"),
                        (["solve", d / "gone.csv"], r"gone\.csv: no such file or folder")):
        code, out, err = batch(*argv)
        assert contract("batch bad input", code, out, err) == 2
        assert re.search(match, err), err


def test_unreachable_scheduler_is_one_line_within_10_s(d, contract, distributed):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    (d / "m.csv").write_text("rig,frames,output\nface.npz,t0.npz,out/a.csv\n")
    t0 = time.monotonic()
    code, out, err = batch("solve", d / "m.csv", "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "3")
    elapsed = time.monotonic() - t0
    assert contract("batch bad input", code, out, err) == 2
    assert re.search(rf"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:{port} within 3 s", err), err
    assert elapsed < 10, elapsed  # the bound: a clear message, not a hang
    assert not (d / "out" / "a.csv").exists()


def test_strict_makes_a_failed_take_an_error(d, contract, distributed):
    (d / "bad.npz").write_bytes(b"not a zip")
    (d / "m.csv").write_text("rig,frames,output\nface.npz,bad.npz,out/a.csv\n")
    code, out, err = batch("solve", d / "m.csv", "--workers", "1", "--strict")
    assert contract("batch bad input", code, out, err) == 2
    assert re.search(r"1 of 1 take\(s\) failed \(first: m\.csv line 2: .*bad\.npz.*\); see .*report\.html", err), err


def test_a_scheduler_that_never_answers_is_one_line_within_10_s(d, contract, distributed):
    # 192.0.2.1 (TEST-NET-1) is never routed: the connection hangs instead of being refused
    (d / "m.csv").write_text("rig,frames,output\nface.npz,t0.npz,out/a.csv\n")
    t0 = time.monotonic()
    code, out, err = batch("solve", d / "m.csv", "--scheduler", "tcp://192.0.2.1:8786", "--connect-timeout", "2")
    assert contract("batch bad input", code, out, err) == 2
    assert re.search(r"cannot reach the Dask scheduler at tcp://192\.0\.2\.1:8786 within 2 s", err), err
    assert time.monotonic() - t0 < 10


MODE_CASES = [
    ("solve", "rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--rigid\n", ["--backend", "torch"],
     r"m\.csv line 2: --backend torch solves all vertices with the limits and --l2; this take uses --rigid"),
    ("solve", "rig,frames,output\nface.npz,t0.npz,out/a.csv\n", ["--lr-only"],
     r"--lr-only is for batch personalize; got batch solve"),
    ("solve", "rig,frames,output\nface.npz,t0.npz,out/a.csv\n", ["--device", "cuda"],
     r"--device cuda is for --backend torch"),
    ("personalize", "template,capture,output\nface.npz,t0.npy,out/me.npz\n", [],
     r"m\.csv line 2: a \.npy capture is read chunk by chunk by --lr-only only"),
    ("personalize", "template,capture,output,options\nface.npz,t0.npy,out/me.npz,--autoencoder 5\n", ["--lr-only"],
     r"m\.csv line 2: --autoencoder needs the full pipeline"),
    ("solve", "rig,frames,output\nface.npz,t0.npz,out/a.csv\n", ["--backend", "cuda"],
     r"argument --backend: invalid choice: 'cuda'"),
]


@pytest.mark.parametrize("kind,text,extra,match", MODE_CASES, ids=[c[3][:40] for c in MODE_CASES])
def test_modes_the_takes_cannot_run_are_one_line(d, kind, text, extra, match, contract):
    np.save(d / "t0.npy", np.zeros((4, 30, 3)))
    (d / "m.csv").write_text(text)
    code, out, err = batch(kind, d / "m.csv", "--workers", "1", *extra)
    assert contract("batch bad input", code, out, err) == 2
    assert re.search(match, err), err
    assert not list((d / "out").iterdir())


def test_a_json_manifest_missing_keys_is_one_line(d, contract):
    (d / "m.json").write_text('{"takes": [{"rig": "face.npz", "frames": "t0.npz", "output": "out/a.csv"}, '
                              '{"rig": "face.npz", "output": "out/b.csv"}]}')
    code, out, err = batch("solve", d / "m.json", "--workers", "1")
    assert contract("batch bad input", code, out, err) == 2
    assert re.search(r"m\.json take 2: missing frames; a solve manifest needs columns rig, frames, output", err), err


@pytest.mark.parametrize("address", ["foo://127.0.0.1:8786", "tcp://127.0.0.1:notaport", "tcp://", "ws://[::1",
                                     "tcp://127.0.0.1:99999", "http://127.0.0.1:8786"])
def test_a_malformed_scheduler_address_is_one_line_at_once(d, address, contract, distributed):
    """issue 27: said before any connection is tried (no 10 s wait, no traceback from Dask's
    Client.__del__ — run in a fresh process, where that traceback would land on stderr)."""
    import subprocess
    import sys

    (d / "m.csv").write_text("rig,frames,output\nface.npz,t0.npz,out/a.csv\n")
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-c", "import sys; from blendrig.cli import main; sys.exit(main())",
                          "batch", "solve", str(d / "m.csv"), "--scheduler", address, "--connect-timeout", "2"],
                         capture_output=True, text=True, timeout=60)
    elapsed = time.monotonic() - t0
    assert contract("batch bad input", res.returncode, res.stdout, res.stderr) == 2
    assert re.search(r"--scheduler must be an address like \w+://HOST:PORT", res.stderr), res.stderr
    assert elapsed < 8, elapsed  # a fresh interpreter's imports, not a connection's timeout
