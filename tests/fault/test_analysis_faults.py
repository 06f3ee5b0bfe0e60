"""`blendrig analyze / discover / compress / simplify` with bad input: one line on stderr, exit 2,
nothing written; a rig with duplicate targets is analyzed (coherence 1 reported), not refused."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.io.sequence import Sequence, save_sequence

NEW = {"analyze": ("analyze", "analyze a rig"), "discover": ("discover", "discover components"),
       "compress": ("compress", "compress a rig"), "simplify": ("simplify", "simplify curves")}


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    from blendrig.cli import COMMANDS

    for k, v in NEW.items():
        monkeypatch.setitem(COMMANDS, k, COMMANDS.get(k, v))


@pytest.fixture
def inputs(tmp_path, make_rig):
    rig = make_rig(nx=6, ny=5, K=3, seed=2, units="cm")
    d = tmp_path
    blendrig.save(rig, d / "face.npz")
    dup = rig.with_target("copy", rig.deltas[0] * 2)
    blendrig.save(dup, d / "dup.npz")
    t = np.arange(20) / 30
    w = np.random.default_rng(0).uniform(0, 1, (20, 3))
    blendrig.save_weights(Animation(t, w, rig.names), d / "take.csv")
    text = (d / "take.csv").read_text().splitlines()
    cells = text[3].split(",")
    cells[2] = "nan"
    (d / "nan.csv").write_text("\n".join(text[:3] + [",".join(cells)] + text[4:]) + "\n")
    save_sequence(Sequence(blendrig.evaluate(rig, w[:1])), d / "one.npz")
    save_sequence(Sequence(blendrig.evaluate(rig, w[:5])), d / "five.npz")
    return {"d": d}


A = ["analyze", "{d}/face.npz", "--report", "{d}/rep"]
D = ["discover", "--mesh", "{d}/face.npz", "-o", "{d}/out.npz"]
C = ["compress", "{d}/face.npz", "-o", "{d}/out.npz"]
S = ["simplify", "{d}/take.csv", "-o", "{d}/out.npz"]
CASES = [
    (D + ["{d}/one.npz", "-k", "1"], r"one\.npz has 1 frame; discovery needs at least 2"),
    (D + ["{d}/five.npz", "-k", "6"], r"-k 6 is more than the 5 frames of five\.npz allow"),
    (D + ["{d}/five.npz", "-k", "2", "--rest", "9"], r"--rest 9 is outside the 5 frames"),
    (D + ["{d}/five.npz", "-k", "2", "--d-min", "0.5", "--d-max", "0.1"], r"d_min < d_max"),
    (["discover", "{d}/five.npz", "-k", "2", "-o", "{d}/out.npz"], r"holds no triangles: give --mesh"),
    (S + ["--tolerance", "0"], r"--tolerance must be > 0; got 0"),
    (S + ["--tolerance", "-0.5"], r"--tolerance must be > 0"),
    (["simplify", "{d}/nan.csv", "--tolerance", "0.01", "-o", "{d}/out.npz"], r"nan\.csv.*(NaN|nan)"),
    (["simplify", "{d}/take.csv", "-o", "{d}/out.csv", "--interpolation", "cubicspline"], r"a CSV holds no spline tangents"),
    (["simplify", "{d}/take.csv", "-o", "{d}/out.glb"], r"a glTF output needs --rig"),
    (S + ["--face-tolerance", "1%"], r"--face-tolerance needs --rig"),
    (C + ["--tolerance", "0"], r"--tolerance must be > 0"),
    (C + ["--tolerance", "abc"], r"--tolerance must be a number"),
    (C + ["--method", "pca", "--rank", "9"], r"rank must be an integer in 1\.\.3"),
    (C + ["--rank", "2"], r"--rank applies to --method pca only"),
    (A + ["--animation", "{d}/nan.csv"], r"nan\.csv.*(NaN|nan)"),
]


@pytest.mark.parametrize("argv,match", CASES, ids=[c[1][:40] for c in CASES])
def test_bad_input_is_one_line(argv, match, inputs, cli_run, contract):
    code, out, err = cli_run(*[a.format(**inputs) for a in argv])
    assert contract("analysis bad input", code, out, err) == 2
    assert re.search(match, err), err
    assert not (inputs["d"] / "out.npz").exists() and not (inputs["d"] / "out.csv").exists()


def test_duplicate_targets_are_reported_not_refused(inputs, cli_run, contract):
    d = inputs["d"]
    code, out, err = cli_run("analyze", d / "dup.npz", "--report", d / "rep", "--no-curves", "--json")
    assert contract("analysis duplicate targets", code, out, err) == 0
    j = json.loads(out.strip().splitlines()[-1])
    assert j["coherence_max"] == pytest.approx(1.0) and j["duplicates"] == [["t0", "copy"]]
    # compressing such a rig works too (a dependent basis is just low rank)
    code, out, err = cli_run("compress", d / "dup.npz", "--method", "pca", "-o", d / "c.npz", "--json")
    assert contract("analysis duplicate targets", code, out, err) == 0
    assert json.loads(out.strip().splitlines()[-1])["ratio"] > 1
