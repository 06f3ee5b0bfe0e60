"""``blendrig rig-from-examples`` (cli/rig_from_examples.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import blendrig
from blendrig.io.obj import write_obj

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "transfer"))
from test_examples import _planted, _rel  # noqa: E402


def test_rig_from_examples_command(tmp_path, cli):
    generic, person, truth = _planted()
    blendrig.save(generic, tmp_path / "generic.npz")
    write_obj(tmp_path / "neutral.obj", person, generic.faces)
    scans = tmp_path / "scans"
    scans.mkdir()
    known = [0, 3, 5]
    for k in known:
        write_obj(scans / f"ex{k}.obj", person + truth[k], generic.faces)
    code, out, err = cli("rig-from-examples", "--generic", tmp_path / "generic.npz", "--neutral",
                         tmp_path / "neutral.obj", "--examples", scans, "-o", tmp_path / "me.glb", "--json")
    assert code == 0, err
    info = json.loads(out.strip().splitlines()[-1])
    assert info["examples"] == ["ex0", "ex3", "ex5"]
    assert info["residuals"][-1] < 0.2 * info["residuals"][0]
    assert list(info["weights"]["ex3"])[0] == "t3"
    # the examples' weights given (one frame per example, file-name order): used as the prior
    w = np.zeros((3, generic.K))
    w[[0, 1, 2], known] = 1.0
    blendrig.save_weights(blendrig.Animation(np.arange(3) / 30, w, generic.names), tmp_path / "w.csv")
    code, out, err = cli("rig-from-examples", "--generic", tmp_path / "generic.npz", "--neutral",
                         tmp_path / "neutral.obj", "--examples", scans, "--weights", tmp_path / "w.csv",
                         "-o", tmp_path / "me2.npz", "--json")
    assert code == 0, err
    assert json.loads(out.strip().splitlines()[-1])["residuals"][-1] < 0.2 * info["residuals"][0]
    me = blendrig.load(tmp_path / "me.glb")
    held = [k for k in range(generic.K) if k not in known]
    from blendrig.transfer import transfer_rig

    dt = transfer_rig(generic, person).rig
    assert _rel(np.asarray(me.deltas)[held], truth[held]).mean() < _rel(np.asarray(dt.deltas)[held], truth[held]).mean()


def test_rig_from_examples_errors(tmp_path, cli):
    generic, person, truth = _planted(K=3)
    blendrig.save(generic, tmp_path / "generic.npz")
    write_obj(tmp_path / "neutral.obj", person, generic.faces)
    (tmp_path / "empty").mkdir()
    code, _, err = cli("rig-from-examples", "--generic", tmp_path / "generic.npz", "--neutral",
                       tmp_path / "neutral.obj", "--examples", tmp_path / "empty", "-o", tmp_path / "me.npz")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no .obj or .ply" in err
    bad = tmp_path / "bad"
    bad.mkdir()
    write_obj(bad / "a.obj", person[:-3], generic.faces[:10])
    code, _, err = cli("rig-from-examples", "--generic", tmp_path / "generic.npz", "--neutral",
                       tmp_path / "neutral.obj", "--examples", bad, "-o", tmp_path / "me.npz")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "a.obj" in err, err
    assert not (tmp_path / "me.npz").exists()
    ok = tmp_path / "ok"
    ok.mkdir()
    write_obj(ok / "a.obj", person + truth[0], generic.faces)
    blendrig.save_weights(blendrig.Animation(np.arange(2) / 30, np.eye(3)[:2], generic.names), tmp_path / "w.csv")
    code, _, err = cli("rig-from-examples", "--generic", tmp_path / "generic.npz", "--neutral",
                       tmp_path / "neutral.obj", "--examples", ok, "--weights", tmp_path / "w.csv", "-o", tmp_path / "me.npz")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "one per example (1: a)" in err, err
    code, out, _ = cli("rig-from-examples", "--help")
    assert code == 0 and "blendrig rig-from-examples --generic" in out
