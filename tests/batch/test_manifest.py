"""Manifests: reading CSV and JSON, the checks that refuse a bad one (naming the line), and the
takes they become (the command's own parser, absolute paths, missing inputs fail alone)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig.batch.jobs import prepare
from blendrig.batch.manifest import read_manifest
from blendrig.errors import BlendrigError


@pytest.fixture
def folder(tmp_path, make_rig):
    rig = make_rig(K=3)
    blendrig.save(rig, tmp_path / "face.npz")
    from blendrig.io.sequence import Sequence, save_sequence

    for i in range(3):
        save_sequence(Sequence(np.repeat(rig.neutral[None], 4, axis=0)), tmp_path / f"t{i}.npz")
    (tmp_path / "out").mkdir()
    return tmp_path


def write(folder, text, name="m.csv"):
    p = folder / name
    p.write_text(text)
    return p


def test_csv_rows_become_the_commands_argv(folder):
    m = read_manifest(write(folder, "rig,frames,output,options,take\nface.npz,t0.npz,out/a.csv,--l2 0.5,first\n"
                                    "face.npz,t1.npz,out/b.csv,,\n"), "solve")
    assert [r.name for r in m.rows] == ["first", "b.csv"]
    takes = prepare(m)
    assert takes[0].argv == (str(folder / "face.npz"), str(folder / "t0.npz"), "-o", str(folder / "out/a.csv"),
                             "--l2", "0.5")
    assert takes[0].frames == 4 and takes[0].error is None
    assert set(takes[1].inputs) == {str(folder / "face.npz"), str(folder / "t1.npz")}


def test_json_manifest_with_common_options_and_relative_option_paths(folder):
    (folder / "ids.txt").write_text("0 1 2 3\n")
    p = write(folder, json.dumps({"options": "--l2 0.1", "takes": [
        {"rig": "face.npz", "frames": "t0.npz", "output": "out/a.npz", "options": ["--markers", "ids.txt"]},
        {"rig": "face.npz", "frames": "t1.npz", "output": "out/b.npz", "options": "--per-frame=out/b_err.csv"}]}),
        "m.json")
    takes = prepare(read_manifest(p, "solve"))
    assert takes[0].argv[-4:] == ("--l2", "0.1", "--markers", str(folder / "ids.txt"))
    assert str(folder / "ids.txt") in takes[0].inputs
    assert takes[1].outputs == (str(folder / "out/b.npz"), str(folder / "out/b_err.csv"))


@pytest.mark.parametrize("text,match", [
    ("rig,output\nface.npz,out/a.csv\n", r"missing column\(s\) frames; a solve manifest needs columns rig, frames, output"),
    ("rig,frames,output,speed\nface.npz,t0.npz,out/a.csv,1\n", r"unknown column\(s\) speed"),
    ("rig,frames,output\nface.npz,t0.npz,out/a.csv\nface.npz,t1.npz,out/./a.csv\n",
     r"line 3: duplicate output out/\./a\.csv \(also the output of m\.csv line 2\)"),
    ("rig,frames,output\nface.npz,,out/a.csv\n", r"m\.csv line 2: empty frames"),
    ("rig,frames,output\n", r"no takes"),
    ("rig,frames,output\nface.npz,t0.npz\n", r"line 2: 2 fields; the header has 3"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,\"--l2 'x\"\n", r"line 2: options .* do not parse"),
])
def test_bad_csv_manifests_are_refused_naming_the_line(folder, text, match):
    with pytest.raises(BlendrigError, match=match):
        read_manifest(write(folder, text), "solve")


@pytest.mark.parametrize("text,match", [
    ('{"takes": [{"rig": "face.npz", "output": "o.csv"}]}', r"take 1: missing frames"),
    ('{"takes": [{"rig": "face.npz", "frames": 3, "output": "o.csv"}]}', r"take 1: frames must be a path"),
    ('{"jobs": []}', r"a JSON manifest is a list of takes or an object with 'takes'"),
    ('[1, 2]', r"'takes' must be a list of objects"),
    ('{"takes": [', r"not valid JSON"),
])
def test_bad_json_manifests(folder, text, match):
    with pytest.raises(BlendrigError, match=match):
        read_manifest(write(folder, text, "m.json"), "solve")


def test_unknown_command_and_suffix(folder):
    with pytest.raises(BlendrigError, match="command must be one of solve, eval, personalize, transfer; got 'render'"):
        read_manifest(write(folder, "rig\n"), "render")
    with pytest.raises(BlendrigError, match=r"a manifest is a \.csv or \.json file; got '\.txt'"):
        read_manifest(write(folder, "rig\n", "m.txt"), "solve")


@pytest.mark.parametrize("text,match", [
    # an output inside a folder another take reads (an OBJ frame folder)
    ("rig,frames,output\nface.npz,frames,out/a.csv\nface.npz,t1.npz,frames/b.csv\n",
     r"line 3: output .*frames/b\.csv is inside the input folder .*frames \(of m\.csv line 2\)"),
    ("rig,frames,output\nface.npz,t0.npz,t1.npz\nface.npz,t1.npz,out/b.csv\n",
     r"line 2: output .*t1\.npz is an input of m\.csv line 3"),
    ("rig,frames,output\nface.npz,t0.npz,t0.npz\n", r"line 2: .*is the same file as"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--l2 -1\n", r"line 2: argument --l2: must be a number >= 0"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--json\n", r"line 2: option --json is the batch's to set"),
    ("rig,frames,output,options\nface.npz,t0.npz,out/a.csv,--per-frame out/b.csv\nface.npz,t1.npz,out/b.csv,\n",
     r"line 3: duplicate output .*out/b\.csv \(also written by m\.csv line 2\)"),
])
def test_takes_that_would_overwrite_inputs_or_each_other(folder, text, match):
    (folder / "frames").mkdir()
    with pytest.raises(BlendrigError, match=match):
        prepare(read_manifest(write(folder, text), "solve"))


def test_a_missing_input_fails_its_take_only(folder):
    takes = prepare(read_manifest(write(folder, "rig,frames,output\nface.npz,gone.npz,out/a.csv\n"
                                                "face.npz,t0.npz,out/b.csv\n"), "solve"))
    assert takes[0].error == f"{folder / 'gone.npz'}: no such file or folder"
    assert takes[1].error is None
