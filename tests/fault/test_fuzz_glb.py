"""Mutated glb files (the real facecap head) through the public reader and ``blendrig info``.

The glTF readers belong to another part of the code base; these cases go through
``blendrig.load`` and the command line only, so every fix there is exercised. The property:
a BlendrigError whose message names the file (the CLI: exit 2, one line), or a rig that reads
back (written as .npz and read again, the same sizes, finite values).
"""

from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import blendrig
from blendrig.errors import BlendrigError


def fuzz(examples: int):
    return settings(deadline=None, suppress_health_check=list(HealthCheck), max_examples=examples)


def split_glb(raw: bytes) -> tuple[dict, bytes]:
    (jlen,) = struct.unpack_from("<I", raw, 12)
    doc = json.loads(raw[20:20 + jlen])
    rest = raw[20 + jlen:]
    (blen,) = struct.unpack_from("<I", rest, 0)
    return doc, rest[8:8 + blen]


def join_glb(doc: dict, binary: bytes) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def _api_case(raw: bytes, work, tally, cls: str) -> None:
    path = work / "mutated.glb"
    path.write_bytes(raw)
    tally(cls, "cases")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rig = blendrig.load(path)
    except BlendrigError as exc:
        tally(cls, "exit2")
        if path.name not in str(exc):
            tally(cls, "unnamed")
        assert path.name in str(exc), exc
        return
    except Exception:
        tally(cls, "tracebacks")
        raise
    tally(cls, "exit0")
    back = blendrig.load(blendrig.save(rig, work / "back.npz"))
    assert (back.V, back.K, back.M) == (rig.V, rig.K, rig.M)
    assert np.isfinite(back.neutral).all() and np.isfinite(back.deltas).all()


@pytest.fixture(scope="module")
def glb_parts(bases):
    return split_glb(bases["glb"])


@fuzz(20)
@given(data=st.data())
def test_glb_bytes_through_load(data, bases, tmp_path_factory, tally, mutate):
    raw = mutate(data, bases["glb"], text=False)
    _api_case(raw, tmp_path_factory.mktemp("glb", numbered=True), tally, "fuzz bytes glb (load)")


@fuzz(20)
@given(data=st.data())
def test_glb_json_through_load(data, glb_parts, tmp_path_factory, tally, mutate_doc):
    doc, binary = glb_parts
    raw = join_glb(mutate_doc(data, doc), binary)
    _api_case(raw, tmp_path_factory.mktemp("glb", numbered=True), tally, "fuzz json glb (load)")


@fuzz(10)
@given(data=st.data())
def test_glb_through_info(data, bases, glb_parts, tmp_path_factory, contract, cli_run, mutate, mutate_doc):
    if data.draw(st.booleans(), label="json"):
        doc, binary = glb_parts
        raw = join_glb(mutate_doc(data, doc), binary)
    else:
        raw = mutate(data, bases["glb"], text=False)
    path = tmp_path_factory.mktemp("glb", numbered=True) / "mutated.glb"
    path.write_bytes(raw)
    code, out, err = cli_run("info", path, "--json")
    contract("fuzz glb (info)", code, out, err, named=path)
    if code == 0:
        assert json.loads(out.strip().splitlines()[-1])["vertices"] > 0


@pytest.mark.slow
@fuzz(150)
@given(data=st.data())
def test_glb_deep(data, bases, glb_parts, tmp_path_factory, tally, mutate, mutate_doc):
    doc, binary = glb_parts
    if data.draw(st.booleans(), label="json"):
        raw = join_glb(mutate_doc(data, doc, max_edits=5), binary)
    else:
        raw = mutate(data, bases["glb"], text=False, max_edits=6)
    _api_case(raw, tmp_path_factory.mktemp("glb", numbered=True), tally, "fuzz deep glb (load)")
