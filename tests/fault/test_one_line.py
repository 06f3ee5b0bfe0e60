"""Inputs that failed with an internal error (issue 27): one line and status 2 now, naming the
file and what is wrong — an npz whose rigid vertices are [1e9, -1], a glb whose mesh node has
scale 0 (render, info, convert, eval)."""

from __future__ import annotations

import json
import re
import struct

import pytest

import blendrig


@pytest.fixture
def rig(make_rig):
    return make_rig(nx=5, ny=4, K=3, seed=4)


@pytest.mark.parametrize("rigid", [[10**9, -1], [-1], [5, 10**9], ["a"], "all", [1.5]])
@pytest.mark.parametrize("out", ["o.glb", "o.npz", "o.usda"])
def test_an_npz_with_bad_rigid_vertices_is_one_line(rig, rigid, out, tmp_path, cli_run, contract):
    # written as another tool might: blendrig's own writer keeps the metadata as given
    blendrig.save(rig.replace(metadata={"rigid_vertices": rigid}), tmp_path / "rv.npz")
    code, o, err = cli_run("convert", tmp_path / "rv.npz", tmp_path / out)
    assert contract("bad rig metadata", code, o, err, named=tmp_path / "rv.npz") == 2
    assert re.search(r"rv\.npz: metadata rigid_vertices must be vertex indices 0\.\.19", err), err
    assert not (tmp_path / out).exists()


def _with_node(glb, path, **node):
    raw = glb.read_bytes()
    jl = struct.unpack_from("<I", raw, 12)[0]
    doc = json.loads(raw[20:20 + jl])
    for n in doc["nodes"]:
        if "mesh" in n:
            n.update(node)
    j = json.dumps(doc).encode()
    j += b" " * (-len(j) % 4)
    rest = raw[20 + jl:]
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 20 + len(j) + len(rest)) + struct.pack("<II", len(j), 0x4E4F534A)
                     + j + rest)
    return path


@pytest.mark.parametrize("node", [{"scale": [0, 0, 0]}, {"scale": [1, 0, 1]}, {"scale": [1e-300, 1, 1]},
                                  {"matrix": [0] * 16}, {"matrix": [1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1]}])
@pytest.mark.parametrize("argv", [["render", "{f}", "-o", "{d}/s.png", "--size", "32"], ["info", "{f}"],
                                  ["convert", "{f}", "{d}/o.npz"]])
def test_a_glb_whose_node_collapses_the_mesh_is_one_line(rig, node, argv, tmp_path, cli_run, contract):
    f = _with_node(blendrig.save(rig, tmp_path / "face.glb"), tmp_path / "flat.glb", **node)
    code, o, err = cli_run(*[a.format(f=f, d=tmp_path) for a in argv])
    assert contract("collapsed glb", code, o, err, named=f) == 2
    assert re.search(r"flat\.glb: nodes\[\d+\] \(mesh '.*'\) has a transform that collapses the mesh", err), err
    assert not (tmp_path / "s.png").exists() and not (tmp_path / "o.npz").exists()


def test_a_small_scale_is_not_a_collapse(rig, tmp_path, cli_run):
    f = _with_node(blendrig.save(rig, tmp_path / "face.glb"), tmp_path / "mm.glb", scale=[0.001, 0.001, 0.001])
    code, o, err = cli_run("render", f, "-o", tmp_path / "s.png", "--size", "32")
    assert code == 0, err


@pytest.mark.parametrize("argv,word", [(["convert", "{d}/face.npz", "{d}/face.npz", "--forc"], "--forc"),
                                       (["info", "{d}/face.npz", "--js"], "--js"),
                                       (["convert", "{d}/face.npz", "{d}/o.glb", "--max-mem", "1G"], "--max-mem")])
def test_an_abbreviated_option_is_no_option(rig, argv, word, tmp_path, cli_run, tally):
    """`--forc` is not `--force` (issue 27): a typo must not become an option, least of all
    the one that writes over an input."""
    blendrig.save(rig, tmp_path / "face.npz")
    before = (tmp_path / "face.npz").read_bytes()
    code, o, err = cli_run(*[a.format(d=tmp_path) for a in argv])
    tally("abbreviated option", "cases")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert f"unrecognized arguments: {word}" in err, err
    tally("abbreviated option", "exit2")
    assert (tmp_path / "face.npz").read_bytes() == before
