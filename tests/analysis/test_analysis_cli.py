"""``blendrig analyze / compress / simplify / discover`` on small planted inputs: the JSON keys of
the CLI contract, files that read back, a report with its plots."""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.io.sequence import Sequence, save_sequence

NEW = {"analyze": ("analyze", "analyze a rig"), "discover": ("discover", "discover components"),
       "compress": ("compress", "compress a rig"), "simplify": ("simplify", "simplify curves")}


@pytest.fixture
def cli4(cli, monkeypatch):
    """The in-process CLI with the four commands registered (as cli/__init__.py lists them)."""
    from blendrig.cli import COMMANDS

    for k, v in NEW.items():
        monkeypatch.setitem(COMMANDS, k, COMMANDS.get(k, v))
    return cli


def _json(out):
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture
def files(tmp_path, make_rig):
    rig = make_rig(nx=8, ny=6, K=4, seed=0, units="cm")
    blendrig.save(rig, tmp_path / "face.npz")
    t = np.arange(90) / 30.0
    W = np.clip(np.stack([np.sin(t * f) for f in (1, 2, 3, 4)], axis=1), 0, 1)
    blendrig.save_weights(Animation(t, W, rig.names), tmp_path / "take.csv")
    save_sequence(Sequence(blendrig.evaluate(rig, W)), tmp_path / "frames.npz")
    return tmp_path


def test_analyze(cli4, files):
    code, out, err = cli4("analyze", files / "face.npz", "--animation", files / "take.csv",
                          "--report", files / "rep", "--json")
    assert code == 0, err
    j = _json(out)
    for key in ("report", "coherence_max", "sparsity_blendshape", "sparsity_pca"):
        assert key in j
    assert 0 < j["coherence_max"] < 1 and set(j["compression"]) == {"sparse", "pca", "blocks"}
    for png in ("coherence.png", "sparsity.png", "norms.png", "compression.png"):
        assert (files / "rep" / png).stat().st_size > 1000
    assert "Mutual coherence" in (files / "rep" / "index.html").read_text()


def test_compress(cli4, files):
    code, out, err = cli4("compress", files / "face.npz", "--method", "pca", "--tolerance", "1%",
                          "-o", files / "small.glb", "--factors", files / "f.npz", "--json")
    assert code == 0, err
    j = _json(out)
    assert j["ratio"] > 0 and j["max_error"] <= j["tolerance"] * (1 + 1e-5)
    assert blendrig.load(files / "small.glb").K == 4 and (files / "f.npz").exists()


def test_simplify_npz_and_glb(cli4, files):
    code, out, err = cli4("simplify", files / "take.csv", "--tolerance", "0.01", "-o", files / "k.npz", "--json")
    assert code == 0, err
    j = _json(out)
    assert j["keys_after"] < j["keys_before"] == 360 and j["max_error"] <= 0.01 + 1e-9
    back = blendrig.load_weights(files / "k.npz")
    assert back.interpolation == j["interpolation"] and back.T == j["key_times"]  # the smaller of spline and linear
    code, out, err = cli4("simplify", files / "take.csv", "--rig", files / "face.npz", "--face-tolerance", "0.5%",
                          "-o", files / "k.glb", "--json")
    assert code == 0, err
    j = _json(out)
    size = np.linalg.norm(np.ptp(blendrig.load(files / "face.npz").neutral, axis=0))
    assert j["face_error"] <= 0.005 * size and j["units"] == "cm"
    assert blendrig.load_weights(files / "k.glb").interpolation == "cubicspline"


def test_discover(cli4, files):
    code, out, err = cli4("discover", files / "frames.npz", "--mesh", files / "face.npz", "--rest", "mesh",
                          "-k", "4", "--iterations", "20", "--sparsity", "0", "--d-min", "1", "--d-max", "2", "-o", files / "found.npz",
                          "--report", files / "drep", "--json")
    assert code == 0, err
    j = _json(out)
    assert j["components"] == 4 and j["rmse"] < 0.01  # unpenalized: the 4 planted targets explain all
    rig = blendrig.load(files / "found.npz")
    assert rig.K == 4 and rig.names[0] == "component_00"
    assert [r["method"] for r in j["comparison"]] == ["splocs", "pca", "ica"]
    for name in ("splocs.png", "pca.png", "ica.png", "index.html"):
        assert (files / "drep" / name).stat().st_size > 500
