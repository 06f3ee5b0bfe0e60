"""`blendrig transfer` and `blendrig retarget` with bad input: one line on stderr, exit 2, the
line says what is wrong (both counts of a topology mismatch, the marker line, the number of
pieces, the limit and its unknown name); degenerate triangles are handled and reported."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.io.obj import write_obj


@pytest.fixture
def inputs(tmp_path, make_rig):
    rig = make_rig(nx=6, ny=5, K=3, seed=2, units="cm").renamed({"t0": "jawOpen", "t1": "mouthSmile_L"})
    d = tmp_path
    write_obj(d / "same.obj", rig.neutral * 1.1, rig.faces)
    write_obj(d / "fewer.obj", rig.neutral[:-3], rig.faces[:20])
    write_obj(d / "two.obj", np.concatenate([rig.neutral, rig.neutral + 5]),
              np.concatenate([rig.faces, rig.faces + rig.V]))
    (d / "pairs.csv").write_text("source,target\n0,0\n5,5\n24,24\n29,29\n")
    (d / "pairs_range.csv").write_text("source,target\n0,0\n5,5\n24,24\n29,99\n")
    (d / "pairs_few.csv").write_text("source,target\n0,0\n5,5\n")
    (d / "pairs_text.csv").write_text("source,target\n0,zero\n5,5\n24,24\n29,29\n")
    (d / "corrupt.npz").write_bytes(b"PK\x03\x04 not really")
    (d / "map_bad.csv").write_text("source,target,scale\nJawOpen,jawOpen,lots\n")
    (d / "map_unknown.csv").write_text("source,target,scale\nJawOpen,jaw,1\n")
    t = np.arange(20) / 30
    w = np.random.default_rng(0).uniform(0, 1, (20, 2))
    blendrig.save_weights(Animation(t, w, ("JawOpen", "MouthSmileLeft")), d / "take.csv")
    blendrig.save_weights(Animation(t[:10], w[:10], ("JawOpen", "MouthSmileLeft")), d / "poses10.csv")
    blendrig.save_weights(Animation(t[:12], w[:12, [1, 0]], ("jawOpen", "mouthSmile_L")), d / "poses12.csv")
    return {"d": d, "rig": blendrig.save(rig, d / "face.npz")}


T = ["transfer", "--source", "{rig}", "-o", "{d}/out.npz"]
R = ["retarget", "{d}/take.csv", "--to", "{rig}", "-o", "{d}/out.csv"]
CASES = [
    (T + ["--target-neutral", "{d}/fewer.obj"], r"topology mismatch: the source rig has 30 vertices and 40 triangles, fewer\.obj 27 and 20"),
    (T + ["--target-neutral", "{d}/two.obj", "--markers", "{d}/pairs.csv"], r"in 2 disconnected pieces"),
    (T + ["--target-neutral", "{d}/two.obj", "--markers", "{d}/pairs_range.csv"], r"pairs_range\.csv: line 5: target vertex 99 is out of range \(the target has 60"),
    (T + ["--target-neutral", "{d}/two.obj", "--markers", "{d}/pairs_few.csv"], r"too few markers: 2 pairs; at least 4"),
    (T + ["--target-neutral", "{d}/two.obj", "--markers", "{d}/pairs_text.csv"], r"line 2: expected two integer vertex ids"),
    (T + ["--target-neutral", "{d}/two.obj", "--markers", "{d}/pairs.csv", "--correspondence", "{d}/corrupt.npz"],
     r"corrupt\.npz.*cannot read a correspondence"),
    (T + ["--target-neutral", "{d}/same.obj", "--pin", "0:99"], r"--pin 0:99 is outside 0:30"),
    (T + ["--target-neutral", "{d}/same.obj", "--pin", "x"], r"--pin takes a part name or START:STOP"),
    (T + ["--target-neutral", "{d}/same.obj", "--rigid-part", "eyes"], r"--rigid-part 'eyes' is neither a part"),
    (R + ["--limit", "jawOpen<=1-0.3*"], r"limit 'jawOpen<=1-0\.3\*' does not parse"),
    (R + ["--limit", "jawOpen=1"], r"limit 'jawOpen=1' does not parse"),
    (R + ["--limit", "jawOpen<=1-0.3*mouthSmile"], r"names an unknown target 'mouthSmile'; did you mean mouthSmile_L"),
    (R + ["--limit", "jawOpen<=mouthSmile_L*mouthSmile_L"], r"is not linear"),
    (R + ["--limit", "jawOpen<=1-mouthSmile_L", "--limit", "mouthSmile_L<=1-jawOpen"], r"cycle"),
    (R + ["--map", "{d}/map_bad.csv"], r"map_bad\.csv: line 2: scale must be a number"),
    (R + ["--map", "{d}/map_unknown.csv"], r"names 'jaw', which is not a target of the rig"),
    (R + ["--cloning-poses", "{d}/poses10.csv", "{d}/poses12.csv"], r"poses10\.csv has 10 poses, poses12\.csv 12"),
    (R + ["--cloning-poses", "{d}/poses10.csv", "{d}/poses10.csv", "--map", "{d}/map_bad.csv"], r"give --map or --cloning-poses, not both"),
]


@pytest.mark.parametrize("argv,match", CASES, ids=[c[1][:40] for c in CASES])
def test_bad_input_is_one_line(argv, match, inputs, cli_run, contract):
    code, out, err = cli_run(*[a.format(**inputs) for a in argv])
    assert contract("transfer/retarget bad input", code, out, err) == 2
    assert re.search(match, err), err
    assert not (inputs["d"] / "out.npz").exists() and not (inputs["d"] / "out.csv").exists()


def test_degenerate_triangles_are_handled_and_reported(inputs, cli_run, contract, make_rig):
    from blendrig import Rig

    base = make_rig(nx=6, ny=5, K=2, seed=3)
    faces = np.concatenate([base.faces, [[0, 1, 1]]])  # a zero-area triangle
    d = inputs["d"]
    blendrig.save(Rig(base.neutral, base.deltas, base.names, faces), d / "degen.npz")
    write_obj(d / "degen.obj", base.neutral * 2, faces)
    code, out, err = cli_run("transfer", "--source", d / "degen.npz", "--target-neutral", d / "degen.obj",
                             "-o", d / "t.npz", "--json", "-v")
    assert contract("transfer degenerate", code, out, err) == 0
    res = json.loads(out.strip().splitlines()[-1])
    assert res["degenerate_triangles"] == 1 and "1 degenerate (zero-area) triangles" in err
    assert np.abs(blendrig.load(d / "t.npz").deltas - 2 * base.deltas).max() < 1e-6
