"""A face out of size is warned about by every command that writes one (issue 26, item 4): solve
(the rig baked with its take), personalize, compress, discover, select and batch print one line
naming the size, the units assumed and how to say otherwise; a face of a plausible size, or an
output without the face (solve's weights), prints none.

Planted truth: a face 0.25 m across written with its numbers in millimetres but called metres
(250 m across), beside the same face in true metres."""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig import Rig


def _face(units_wrong: bool, K: int = 4, seed: int = 0) -> Rig:
    """A bumpy 0.25 m face with K smooth targets; ``units_wrong``: its numbers x1000, called m."""
    rng = np.random.default_rng(seed)
    n = 8
    X, Y = np.meshgrid(np.linspace(-0.125, 0.125, n), np.linspace(-0.125, 0.125, n))
    x, y = X.ravel(), Y.ravel()
    neutral = np.stack([x, y, 0.03 * np.cos(10 * x) * np.cos(8 * y)], axis=1)
    faces = np.array([(j * n + i, j * n + i + 1, (j + 1) * n + i + 1) for j in range(n - 1) for i in range(n - 1)]
                     + [(j * n + i, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(n - 1) for i in range(n - 1)])
    centres = rng.uniform(-0.1, 0.1, (K, 2))
    deltas = np.zeros((K, n * n, 3))
    for k, (cx, cy) in enumerate(centres):
        deltas[k, :, 2] = 0.01 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / 0.002)
    rig = Rig(neutral, deltas, tuple(f"s{k}" for k in range(K)), faces, units="m")
    return rig.scaled(1000.0) if units_wrong else rig


def _size_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if "a face is 1 cm to 10 m across" in ln]


@pytest.fixture
def faces(tmp_path):
    out = {}
    for wrong in (True, False):
        rig = _face(wrong)
        tag = "big" if wrong else "ok"
        out[tag] = blendrig.save(rig, tmp_path / f"{tag}.npz")
        rng = np.random.default_rng(1)
        W = rng.uniform(0, 1, (12, rig.K))
        frames = blendrig.evaluate(rig, W)
        np.savez(tmp_path / f"{tag}_frames.npz", frames=frames, times=np.arange(12) / 12)
        out[f"{tag}_frames"] = tmp_path / f"{tag}_frames.npz"
    return out


def _check(cli, tag, *argv, flag="--from-units"):
    code, _, err = cli(*argv)
    assert code == 0, err
    lines = _size_lines(err)
    if tag == "big":
        assert len(lines) == 1, err
        assert "250 m across (units m)" in lines[0] and flag in lines[0]
    else:
        assert lines == [], err


@pytest.mark.parametrize("tag", ["big", "ok"])
def test_compress_select_discover_warn(cli, faces, tmp_path, tag):
    _check(cli, tag, "compress", faces[tag], "--method", "pca", "--tolerance", "1%", "-o", tmp_path / f"c_{tag}.npz")
    _check(cli, tag, "select", faces[tag], "-o", tmp_path / f"s_{tag}.npz", "--max-bases", "2")
    _check(cli, tag, "discover", faces[f"{tag}_frames"], "--mesh", faces[tag], "-k", "2", "--iterations", "2",
           "-o", tmp_path / f"d_{tag}.npz")


@pytest.mark.parametrize("tag", ["big", "ok"])
def test_solve_warns_where_it_writes_the_rig(cli, faces, tmp_path, tag):
    _check(cli, tag, "solve", faces[tag], faces[f"{tag}_frames"], "-o", tmp_path / f"w_{tag}.glb")
    # weights alone hold no face: nothing to warn about
    code, _, err = cli("solve", faces[tag], faces[f"{tag}_frames"], "-o", tmp_path / f"w_{tag}.csv")
    assert code == 0 and _size_lines(err) == [], err


def test_personalize_warns(cli, faces, tmp_path):
    rig = blendrig.load(faces["big"])
    rng = np.random.default_rng(0)
    W = rng.random((60, rig.K)) ** 2
    F = blendrig.evaluate(rig, W) + rng.normal(scale=0.01, size=(60, rig.V, 3))
    np.savez(tmp_path / "cap.npz", frames=F.astype(np.float32), weights=W, names=np.array(rig.names))
    _check(cli, "big", "personalize", "--template", faces["big"], "--capture", tmp_path / "cap.npz",
           "-o", tmp_path / "me.npz", flag="--from-units")


def test_batch_names_the_takes_out_of_size(cli, faces, tmp_path):
    (tmp_path / "t.csv").write_text("time,s0,s1\n0,0,0\n0.1,1,0.5\n")
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"rig,weights,output\n{faces['big']},{tmp_path / 't.csv'},{tmp_path / 'a.glb'}\n"
                        f"{faces['ok']},{tmp_path / 't.csv'},{tmp_path / 'b.glb'}\n")
    code, out, err = cli("batch", "eval", manifest, "--workers", "1", "--json")
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if "over 10 m across" in ln]
    assert len(lines) == 1 and lines[0].startswith("warning: 1 take(s)") and "250 m across" in lines[0], err
    from pathlib import Path

    report = json.loads(Path(json.loads(out.strip().splitlines()[-1])["report_json"]).read_text())
    by = {t["take"]: t["warnings"] for t in report["takes"]}
    assert any("250 m across" in w for w in by["a.glb"]) and not any("across" in w for w in by["b.glb"])
