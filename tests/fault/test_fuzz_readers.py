"""Mutated real files through every reader, as the command line runs them.

The property, for each mutation: the command exits 2 with exactly one stderr line naming the
file, or exits 0 with a result that reads back. Never a traceback, never exit 1. Mutations are
byte flips, truncations, duplications, hostile tokens and lines (text formats), and array
edits (npz: a key dropped, a wrong dtype, shape or value, pickled objects).
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import blendrig

def fuzz(examples: int):
    """Bounded, seeded under CI (the profile tests/conftest.py loads there)."""
    return settings(deadline=None, suppress_health_check=list(HealthCheck), max_examples=examples)


def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def _info(path, work, rig):
    return ["info", path, "--json"]


def _eval(path, work, rig):
    return ["eval", rig, path, "-o", work / "out.npz", "--json"]


def _solve(path, work, rig):
    return ["solve", rig, path, "-o", work / "w.csv", "--json"]


# reader -> (base file, suffix, text?, command)
READERS = {
    "obj": ("obj", ".obj", True, _info),
    "ply-binary": ("ply", ".ply", False, _info),
    "ply-ascii": ("ply_ascii", ".ply", True, _info),
    "csv-plain": ("csv_plain", ".csv", True, _eval),
    "csv-livelink": ("csv_livelink", ".csv", True, _eval),
    "npz-rig": ("rig_npz", ".npz", False, _info),
    "npz-animation": ("anim_npz", ".npz", False, _eval),
    "npz-sequence": ("seq_npz", ".npz", False, _solve),
}


def _reads_back(command, path, work, out: str) -> None:
    """A command that succeeded on a mutated file: what it reported and wrote reads back."""
    from blendrig.io.sequence import load_sequence

    r = last_json(out)
    if command is _info:
        rig = blendrig.load(path)
        assert r["vertices"] == rig.V and len(r["targets"]) == rig.K
        assert np.isfinite(rig.neutral).all() and np.isfinite(rig.deltas).all()
    elif command is _eval:
        seq = load_sequence(work / "out.npz")
        assert seq.T == r["frames"] and np.isfinite(seq.frames).all()
    else:
        anim = blendrig.load_weights(work / "w.csv")
        assert anim.T == r["frames"] - len(r["skipped"]) and np.isfinite(anim.weights).all()


def _run_case(reader, raw: bytes, bases, tmp_path_factory, contract, cli_run, cls):
    _, suffix, _, command = READERS[reader]
    work = tmp_path_factory.mktemp("fz", numbered=True)
    path = work / f"mutated{suffix}"
    path.write_bytes(raw)
    code, out, err = cli_run(*command(path, work, bases["rig_path"]))
    contract(cls, code, out, err, named=path)
    if code == 0:
        _reads_back(command, path, work, out)


@pytest.mark.parametrize("reader", sorted(READERS))
@fuzz(25)
@given(data=st.data())
def test_mutated_bytes(reader, data, bases, tmp_path_factory, contract, cli_run, mutate):
    key, _, text, _ = READERS[reader]
    raw = mutate(data, bases[key], text=text)
    _run_case(reader, raw, bases, tmp_path_factory, contract, cli_run, f"fuzz bytes {reader}")


# ---------------------------------------------------------------------------- npz arrays
def _evil_arrays(arr: np.ndarray) -> list:
    shapes = [arr[:1], arr.T, arr.reshape(-1), np.zeros((0,) + arr.shape[1:], arr.dtype)] if arr.ndim else []
    vals = [np.array("x"), np.array(1.5), np.array([1, 2]), np.array(["a", "b"]), np.array(99),
            np.array("[1, 2]"), np.array("{bad json"), np.array(5), np.array(b"bytes")]
    if arr.dtype.kind in "fiu" and arr.size:
        vals += [np.full(arr.shape, np.nan), arr * 1e300 + 1e300, arr.astype(np.float32),
                 -arr - 1, arr + 0.5, arr.astype(str), arr.astype(np.int8), np.full(arr.shape, 2**40)]
    if arr.dtype.kind in "US":
        vals += [arr.reshape(-1)[:0], np.array([str(s) * 2 for s in arr.reshape(-1)]), arr.astype(object)]
    return shapes + vals


def mutate_npz(data, raw: bytes) -> bytes:
    with np.load(io.BytesIO(raw), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for _ in range(data.draw(st.integers(1, 3), label="array edits")):
        key = data.draw(st.sampled_from(sorted(arrays) + ["kind", "format_version", "metadata", "extra"]))
        how = data.draw(st.sampled_from(["drop", "replace"]))
        if how == "drop":
            arrays.pop(key, None)
        else:
            base = arrays.get(key, np.array(1.0))
            arrays[key] = data.draw(st.sampled_from(_evil_arrays(np.asarray(base))), label=f"{key} value")
    buf = io.BytesIO()
    (np.savez_compressed if data.draw(st.booleans(), label="compressed") else np.savez)(buf, **arrays)
    return buf.getvalue()


@pytest.mark.parametrize("reader", ["npz-rig", "npz-animation", "npz-sequence"])
@fuzz(25)
@given(data=st.data())
def test_mutated_npz_arrays(reader, data, bases, tmp_path_factory, contract, cli_run, mutate):
    key = READERS[reader][0]
    raw = mutate_npz(data, bases[key])
    if data.draw(st.integers(0, 3), label="then bytes") == 0:
        raw = mutate(data, raw, text=False, max_edits=1)
    _run_case(reader, raw, bases, tmp_path_factory, contract, cli_run, f"fuzz arrays {reader}")


@pytest.mark.slow
@pytest.mark.parametrize("reader", sorted(READERS))
@fuzz(150)
@given(data=st.data())
def test_mutated_bytes_deep(reader, data, bases, tmp_path_factory, contract, cli_run, mutate):
    key, _, text, _ = READERS[reader]
    raw = mutate(data, bases[key], text=text, max_edits=6)
    _run_case(reader, raw, bases, tmp_path_factory, contract, cli_run, f"fuzz deep {reader}")


# ---------------------------------------------------------------------------- the named classes
NPZ_CASES = {
    "format_version not an int": lambda a: {**a, "format_version": np.array("one")},
    "format_version a list": lambda a: {**a, "format_version": np.array([1, 2])},
    "metadata a JSON list": lambda a: {**a, "metadata": np.array("[1, 2]")},
    "metadata a number array": lambda a: {**a, "metadata": np.arange(3.0)},
    "metadata not JSON": lambda a: {**a, "metadata": np.array("{oops")},
    "kind not a string": lambda a: {**a, "kind": np.arange(2)},
    "faces as fractions": lambda a: {**a, "faces": a["faces"] + 0.5},
    "pickled names": lambda a: {**a, "names": a["names"].astype(object)},
    "units unknown": lambda a: {**a, "units": np.array("furlong")},
}


@pytest.mark.parametrize("case", sorted(NPZ_CASES))
def test_malformed_rig_npz_is_one_line_naming_the_file(case, bases, tmp_path, contract, cli_run):
    with np.load(io.BytesIO(bases["rig_npz"]), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    path = tmp_path / "rig.npz"
    np.savez(path, **NPZ_CASES[case](arrays))
    code, out, err = cli_run("info", path)
    assert contract("named npz", code, out, err, named=path) == 2


def _zip_member_offsets(raw: bytes):
    import zipfile

    zf = zipfile.ZipFile(io.BytesIO(raw))
    return zf, zf.infolist()


@pytest.mark.parametrize("case", ["npy renamed", "corrupted zlib", "bad crc", "truncated", "empty",
                                  "a folder", "huge header shape"])
def test_broken_npz_containers_are_one_line(case, bases, tmp_path, contract, cli_run):
    raw = bases["seq_npz"]
    path = tmp_path / "s.npz"
    if case == "npy renamed":
        buf = io.BytesIO()
        np.save(buf, np.zeros((3, 4, 3)))
        path.write_bytes(buf.getvalue())
    elif case in ("corrupted zlib", "bad crc"):
        buf = io.BytesIO()
        with np.load(io.BytesIO(raw)) as z:
            (np.savez_compressed if case == "corrupted zlib" else np.savez)(buf, **{k: z[k] for k in z.files})
        b = bytearray(buf.getvalue())
        zf, infos = _zip_member_offsets(bytes(b))
        info = max(infos, key=lambda i: i.compress_size)
        start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
        for j in range(start + 200, start + 260):  # inside the data: zlib fails, or the CRC does
            b[j] ^= 0x55
        path.write_bytes(bytes(b))
    elif case == "truncated":
        path.write_bytes(raw[: len(raw) * 2 // 3])
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "a folder":
        path.mkdir()
    else:  # a stored member whose .npy header claims 2.4 PB: refused before any allocation
        buf = io.BytesIO()
        with np.load(io.BytesIO(raw)) as z:
            np.savez(buf, **{k: z[k] for k in z.files})
            shape = repr(tuple(z["frames"].shape)).encode()
        b = buf.getvalue()
        at = b.index(b"'shape': " + shape) + len(b"'shape': ")
        huge = b"(99999999999, 1000000, 3)"
        pad = len(huge) - len(shape)  # taken from the header's space padding
        end = at + len(shape) + 3  # past ", }"
        assert b[end:end + pad] == b" " * pad
        path.write_bytes(b[:at] + huge + b[at + len(shape):end] + b[end + pad:])
    code, out, err = cli_run("solve", bases["rig_path"], path, "-o", tmp_path / "w.csv")
    assert contract("named npz container", code, out, err, named=path) == 2
    assert not (tmp_path / "w.csv").exists()
