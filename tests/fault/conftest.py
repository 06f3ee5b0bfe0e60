"""The fault suite's shared pieces: real base files for every reader, the in-process command
line, the contract check ("exit 2 and one line, or a result that reads back"), mutation
strategies, and the tally of what the suite ran (printed at the end of the run; also written as
JSON to ``$BLENDRIG_FAULT_COUNTS`` when that is set).
"""

from __future__ import annotations

import io
import json
import os
import random
from collections import Counter, defaultdict
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from hypothesis import strategies as st

# class -> outcome -> count, over the whole session
TALLY: dict[str, Counter] = defaultdict(Counter)


def pytest_terminal_summary(terminalreporter):
    if not TALLY:
        return
    tr = terminalreporter
    tr.section("fault suite: what ran")
    keys = ("cases", "exit0", "exit2", "tracebacks", "exit1", "multi-line", "unnamed", "overwritten",
            "debris", "mid-write", "refused", "exit130")
    for cls in sorted(TALLY):
        c = TALLY[cls]
        tr.write_line(f"{cls:<28} " + "  ".join(f"{k} {c[k]}" for k in keys if c[k] or k == "cases"))
    total = sum((TALLY[c] for c in TALLY), Counter())
    tr.write_line(f"{'total':<28} " + "  ".join(f"{k} {total[k]}" for k in keys))
    out = os.environ.get("BLENDRIG_FAULT_COUNTS")
    if out:
        Path(out).write_text(json.dumps({c: dict(v) for c, v in TALLY.items()}, indent=1))


def pytest_sessionfinish(session):
    # a pytest-xdist worker hands its tally to the controller, which prints the sum
    # (tests/conftest.py: pytest_testnodedown)
    output = getattr(session.config, "workeroutput", None)
    if output is not None and TALLY:
        output["fault_tally"] = {c: dict(v) for c, v in TALLY.items()}


@pytest.fixture(scope="session")
def tally():
    """``tally(cls, outcome, n=1)``: count one case of fault class ``cls``."""
    def add(cls: str, outcome: str, n: int = 1) -> None:
        TALLY[cls][outcome] += n

    return add


# ---------------------------------------------------------------------------- the CLI
def run_cli(*argv) -> tuple[int, str, str]:
    """``blendrig ARGV`` in this process: (exit status, stdout, stderr)."""
    from blendrig.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="session")
def cli_run():
    return run_cli


@pytest.fixture(scope="session")
def contract(tally):
    """``contract(cls, code, out, err, named=path)``: count the outcome and assert the CLI's
    contract: no traceback, never exit 1, and on exit 2 exactly one stderr line (naming
    ``named`` when given). Returns the exit status."""
    def check(cls: str, code: int, out: str, err: str, named: Path | None = None) -> int:
        tally(cls, "cases")
        lines = err.strip().splitlines()
        if "Traceback" in err or "Traceback" in out:
            tally(cls, "tracebacks")
        if code == 1:
            tally(cls, "exit1")
        if code == 2 and len(lines) != 1:
            tally(cls, "multi-line")
        unnamed = code == 2 and named is not None and named.name not in err
        if unnamed:
            tally(cls, "unnamed")
        if code in (0, 2):
            tally(cls, f"exit{code}")
        assert "Traceback" not in err + out, err
        assert code in (0, 2), f"exit {code}: {err}"
        if code == 2:
            assert len(lines) == 1 and lines[0].startswith("blendrig ") and ": error: " in lines[0], err
            assert not unnamed, f"the error does not name {named.name}: {err}"
        return code

    return check


# ---------------------------------------------------------------------------- mutations
EVIL = [b"nan", b"inf", b"-inf", b"-1", b"0", b"1e39", b"1e308", b"1e300", b"-1e300", b"1.5",
        b"99999999999999999999", b"", b"x", b"-0", b"1/2/3", b"//", b"\xff\xfe", b",", b"\t",
        b"\r", b"\n", b"0x10", b"1e-320", b"+", b"\x00"]


def mutate_bytes(data, base: bytes, *, text: bool, max_edits: int = 3) -> bytes:
    """Draw 1..max_edits edits of ``base``: byte flips, truncations, deletions, duplications,
    insertions of hostile tokens; for text, whole tokens and lines replaced, dropped or
    repeated."""
    b = bytearray(base)
    ops = ["flip", "byte", "truncate", "delete", "dup", "insert"] + (["token", "line"] * 2 if text else [])
    for _ in range(data.draw(st.integers(1, max_edits), label="edits")):
        op = data.draw(st.sampled_from(ops), label="op")
        n = len(b)
        i = data.draw(st.integers(0, max(n - 1, 0)), label="at")
        if op == "flip" and n:
            b[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "byte" and n:
            b[i] = data.draw(st.integers(0, 255))
        elif op == "truncate":
            del b[i:]
        elif op == "delete":
            del b[i:i + data.draw(st.integers(1, 64))]
        elif op == "dup":
            b[i:i] = b[i:i + data.draw(st.integers(1, 256))]
        elif op == "insert":
            b[i:i] = data.draw(st.sampled_from(EVIL))
        elif op == "token" and n:
            # the token around i, replaced by a hostile one
            lo = max(b.rfind(b" ", 0, i), b.rfind(b",", 0, i), b.rfind(b"\n", 0, i)) + 1
            hi = min([j for j in (b.find(b" ", i), b.find(b",", i), b.find(b"\n", i)) if j >= 0] or [n])
            b[lo:hi] = data.draw(st.sampled_from(EVIL))
        elif op == "line" and n:
            lines = bytes(b).split(b"\n")
            k = data.draw(st.integers(0, len(lines) - 1))
            how = data.draw(st.sampled_from(["drop", "repeat", "swap", "cut"]))
            if how == "drop":
                del lines[k]
            elif how == "repeat":
                lines.insert(k, lines[k])
            elif how == "swap" and len(lines) > 1:
                j = data.draw(st.integers(0, len(lines) - 1))
                lines[k], lines[j] = lines[j], lines[k]
            elif how == "cut":
                lines[k] = lines[k][:data.draw(st.integers(0, len(lines[k])))]
            b = bytearray(b"\n".join(lines))
    return bytes(b)


@pytest.fixture(scope="session")
def mutate():
    return mutate_bytes


EVIL_VALUES = [None, -1, 0, 1.5, 1e300, -1e300, 2**64, "x", "", [], {}, [1, 2], True, {"a": 1},
               [[1]], "NaN", -0.0, 10**30]


def mutate_json(data, doc, max_edits: int = 3):
    """Draw 1..max_edits edits of a JSON document: a value replaced by a hostile one, a key
    dropped, a list emptied or cut short."""
    doc = json.loads(json.dumps(doc))
    for _ in range(data.draw(st.integers(1, max_edits), label="json edits")):
        paths = []

        def walk(node, path):
            paths.append(path)
            if isinstance(node, dict):
                for k, v in node.items():
                    walk(v, path + (k,))
            elif isinstance(node, list):
                for i, v in enumerate(node[:20]):
                    walk(v, path + (i,))

        walk(doc, ())
        path = data.draw(st.sampled_from(paths[1:] or [()]), label="json path")
        if not path:
            continue
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        how = data.draw(st.sampled_from(["value", "drop", "cut"]), label="json op")
        if how == "drop" and isinstance(parent, dict):
            del parent[path[-1]]
        elif how == "cut" and isinstance(parent[path[-1]], list):
            parent[path[-1]] = parent[path[-1]][:data.draw(st.integers(0, 2))]
        else:
            parent[path[-1]] = data.draw(st.sampled_from(EVIL_VALUES), label="json value")
    return doc


@pytest.fixture(scope="session")
def mutate_doc():
    return mutate_json


# ---------------------------------------------------------------------------- base files
class _Bases(dict):
    def __repr__(self) -> str:  # hypothesis prints the arguments of a failing case
        return "<the fault suite's base files>"


@pytest.fixture(scope="session")
def bases(shared_data, tmp_path_factory):
    """Small real files for every reader (in a session folder): OBJ (MediaPipe's canonical
    face), PLY binary and ASCII of it, a Live Link CSV (the first rows of the MIT take), a plain
    CSV, rig / animation / sequence .npz (the facecap head's rig on 400 vertices, its own
    animation), the facecap glb."""
    import blendrig
    from blendrig.evaluate import evaluate
    from blendrig.io.ply import write_ply
    from blendrig.io.sequence import Sequence, save_sequence

    d = tmp_path_factory.mktemp("fault-bases")
    out = _Bases()
    obj = shared_data / "mediapipe-canonical" / "canonical_face_model.obj"
    out["obj"] = obj.read_bytes()
    from blendrig.io.obj import read_obj

    pos, faces, _, _ = read_obj(obj)
    write_ply(d / "m.ply", pos, faces)
    out["ply"] = (d / "m.ply").read_bytes()
    head = "ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\nproperty float y\nproperty float z\n" \
           "element face %d\nproperty list uchar int vertex_indices\nend_header\n" % (len(pos[:120]), 0)
    keep = faces[(faces < 120).all(axis=1)]
    head = head.replace("element face 0", f"element face {len(keep)}")
    body = "".join(f"{x:.6g} {y:.6g} {z:.6g}\n" for x, y, z in pos[:120])
    body += "".join(f"3 {a} {b} {c}\n" for a, b, c in keep)
    out["ply_ascii"] = (head + body).encode()
    live = (shared_data / "livelinkface" / "alex_rom_3.csv").read_bytes().split(b"\n")
    out["csv_livelink"] = b"\n".join(live[:41]) + b"\n"
    full = blendrig.load(shared_data / "facecap" / "facecap.glb")
    rig = full.subset(np.arange(400))
    blendrig.save(rig, d / "rig.npz")
    out["rig_npz"] = (d / "rig.npz").read_bytes()
    anim = blendrig.load_weights(shared_data / "facecap" / "facecap.glb")
    short = blendrig.Animation(anim.times[:30], anim.weights[:30], anim.names)
    blendrig.save_weights(short, d / "a.npz")
    out["anim_npz"] = (d / "a.npz").read_bytes()
    blendrig.save_weights(short, d / "a.csv")
    out["csv_plain"] = (d / "a.csv").read_bytes()
    w = short.select(rig.names).weights
    save_sequence(Sequence(evaluate(rig, w), short.times, w, rig.names), d / "s.npz")
    out["seq_npz"] = (d / "s.npz").read_bytes()
    out["glb"] = (shared_data / "facecap" / "facecap.glb").read_bytes()
    out["rig_path"] = d / "rig.npz"
    return out


@pytest.fixture
def seeded():
    """A random.Random seeded per test (the kill times of the interrupt tests)."""
    return random.Random(12)
