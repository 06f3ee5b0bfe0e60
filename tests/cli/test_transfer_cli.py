"""``blendrig transfer`` and ``blendrig retarget``: files in, rig / curves out, the JSON, the
reports, the correspondence saved and reused, errors as one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig import Animation, load, load_weights
from blendrig.cli import main
from blendrig.io.obj import write_obj


def _json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture
def source(tmp_path, make_rig):
    rig = make_rig(nx=8, ny=7, K=3, seed=4).replace(units="cm")
    rig = rig.renamed({"t0": "jawOpen", "t1": "mouthSmile_L", "t2": "eyeBlink_L"})
    path = tmp_path / "src.npz"
    blendrig.save(rig, path)
    return rig, path


def test_transfer_same_topology(tmp_path, capsys, source):
    rig, path = source
    write_obj(tmp_path / "new.obj", 1.5 * rig.neutral + [1, 2, 3], rig.faces)
    out = tmp_path / "new.npz"
    code = main(["transfer", "--source", str(path), "--target-neutral", str(tmp_path / "new.obj"),
                 "-o", str(out), "--report", str(tmp_path / "rep"), "--json", "-q"])
    assert code == 0
    res = _json(capsys)
    assert set(res) >= {"output", "targets", "seconds", "seconds_factor", "flipped_triangles"}
    assert res["targets"] == list(rig.names) and res["flipped_triangles"] == res["source_flipped_triangles"]
    new = load(out)
    assert np.abs(new.deltas - 1.5 * rig.deltas).max() < 1e-6  # OBJ text precision
    assert (tmp_path / "rep" / "transfer.png").stat().st_size > 1000


def test_transfer_other_topology_saves_and_reuses_the_correspondence(tmp_path, capsys, source):
    rig, path = source
    # a coarser mesh of the same surface: every other grid column and row
    keep = [j * 8 + i for j in range(0, 7, 2) for i in range(0, 8, 2)]
    pos = rig.neutral[keep]
    faces = []
    for j in range(3):
        for i in range(3):
            a = j * 4 + i
            faces += [(a, a + 1, a + 5), (a, a + 5, a + 4)]
    write_obj(tmp_path / "coarse.obj", pos, np.array(faces))
    (tmp_path / "pairs.csv").write_text("source,target\n" + "".join(
        f"{keep[t]},{t}\n" for t in (0, 3, 12, 15, 5)))
    out = tmp_path / "coarse.npz"
    argv = ["transfer", "--source", str(path), "--target-neutral", str(tmp_path / "coarse.obj"),
            "--markers", str(tmp_path / "pairs.csv"), "-o", str(out), "--json", "-q"]
    assert main(argv) == 0
    res = _json(capsys)
    corr = tmp_path / "coarse.npz.corr.npz"
    assert res["correspondence"] == str(corr) and corr.exists()
    assert res["registration"]["marker_rms"] < 1e-2
    first = load(out).deltas
    assert main(argv + ["--force"]) == 0  # the correspondence file now exists: no registration
    again = _json(capsys)
    assert again["registration"] is None
    assert np.array_equal(load(out).deltas, first)


def test_transfer_errors_are_one_line(tmp_path, capsys, source):
    rig, path = source
    write_obj(tmp_path / "small.obj", rig.neutral[:-4], rig.faces[:10])
    code = main(["transfer", "--source", str(path), "--target-neutral", str(tmp_path / "small.obj"),
                 "-o", str(tmp_path / "o.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "topology mismatch" in err[0] and "56 vertices" in err[0] and "52" in err[0]
    write_obj(tmp_path / "same.obj", rig.neutral, rig.faces)
    code = main(["transfer", "--source", str(path), "--target-neutral", str(tmp_path / "same.obj"),
                 "-o", str(tmp_path / "o.npz"), "--rigid-part", "eyes"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--rigid-part 'eyes' is neither a part" in err[0]


@pytest.fixture
def take(tmp_path, source):
    rig, _ = source
    t = np.arange(300) / 30.0
    jaw = 0.5 + 0.5 * np.sin(2 * np.pi * t / 3)
    smile = 0.5 + 0.5 * np.cos(2 * np.pi * t / 4)
    anim = Animation(t, np.stack([jaw, smile, 0.2 * np.ones_like(t)], axis=1),
                     ("JawOpen", "MouthSmileLeft", "EyeBlinkLeft"))
    p = tmp_path / "take.csv"
    blendrig.save_weights(anim, p)
    return anim, p


def test_retarget_by_name_with_movement_matching(tmp_path, capsys, source, take):
    rig, path = source
    anim, tpath = take
    out = tmp_path / "out.csv"
    code = main(["retarget", str(tpath), "--to", str(path), "--movement-matching",
                 "--limit", "jawOpen<=0.7", "--limit", "jawOpen<=1-0.3*mouthSmile_L",
                 "-o", str(out), "--report", str(tmp_path / "rep"), "--json", "-q"])
    assert code == 0
    res = _json(capsys)
    assert res["frames"] == 300 and res["clipped_frames"] > 0
    assert res["derivative_error"] < res["derivative_error_clipping"]
    w = load_weights(out).select(rig.names).weights
    assert (w[:, 0] <= np.minimum(0.7, 1 - 0.3 * w[:, 1]) + 1e-9).all()
    assert np.allclose(w[:, 2], 0.2)
    assert (tmp_path / "rep" / "retarget.png").exists()


def test_retarget_by_mapping_and_by_learned_poses(tmp_path, capsys, source, take):
    rig, path = source
    anim, tpath = take
    (tmp_path / "map.csv").write_text("source,target,scale\nJawOpen,mouthSmile_L,0.5\nMouthSmileLeft,jawOpen,1\n")
    assert main(["retarget", str(tpath), "--to", str(path), "--map", str(tmp_path / "map.csv"),
                 "-o", str(tmp_path / "m.csv"), "--json", "-q"]) == 0
    assert _json(capsys)["cloning"] == {"method": "map"}
    w = load_weights(tmp_path / "m.csv").select(rig.names).weights
    assert np.allclose(w[:, 0], np.clip(anim.weights[:, 1], 0, 1), atol=1e-6)
    assert np.allclose(w[:, 1], 0.5 * anim.weights[:, 0], atol=1e-6)
    # corresponding poses: the target is the source with jaw and smile swapped
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, size=(20, 3))
    blendrig.save_weights(Animation(np.arange(20.0), P, anim.names), tmp_path / "src_poses.csv")
    blendrig.save_weights(Animation(np.arange(20.0), P[:, [1, 0, 2]], rig.names), tmp_path / "tgt_poses.csv")
    assert main(["retarget", str(tpath), "--to", str(path), "--cloning-poses", str(tmp_path / "src_poses.csv"),
                 str(tmp_path / "tgt_poses.csv"), "-o", str(tmp_path / "l.csv"), "--json", "-q"]) == 0
    res = _json(capsys)
    assert res["cloning"]["method"] == "linear" and res["cloning"]["held_out_error"] < 1e-3
    w = load_weights(tmp_path / "l.csv").select(rig.names).weights
    assert np.allclose(w[:, 0], anim.weights[:, 1], atol=1e-3)


def test_retarget_errors_are_one_line(tmp_path, capsys, source, take):
    _, path = source
    _, tpath = take
    for limit, msg in [("jawOpen<=1-0.3*mouthSmle_L", "unknown target 'mouthSmle_L'"),
                       ("jawOpen<1", "does not parse")]:
        code = main(["retarget", str(tpath), "--to", str(path), "--limit", limit, "-o", str(tmp_path / "o.csv")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and msg in err[0], err
