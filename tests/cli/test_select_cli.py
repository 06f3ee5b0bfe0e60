"""``blendrig select``: OBJ folder and sequence .npz in, bases rig + report out, errors."""

from __future__ import annotations

import json

import numpy as np

from blendrig import load
from blendrig.cli import main
from blendrig.io.obj import write_obj


def _folder(tmp_path, n=10, E=6, seed=0):
    rng = np.random.default_rng(seed)
    xs = np.linspace(-1, 1, n)
    gx, gy = np.meshgrid(xs, xs)
    X = np.stack([gx.ravel(), gy.ravel(), 0.2 * gx.ravel() ** 2], axis=1)
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            faces += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
    faces = np.array(faces)
    D = rng.normal(scale=0.05, size=(3, len(X), 3))
    W = np.vstack([np.eye(3), rng.uniform(0.2, 1, (max(E - 3, 0), 3))])[:E]
    Y = X + np.einsum("ek,kvc->evc", W, D)
    d = tmp_path / "scans"
    d.mkdir()
    write_obj(d / "neutral.obj", X, faces)
    for e in range(E):
        write_obj(d / f"expr{e}.obj", Y[e], faces)
    return d, X, Y, faces


def _json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_select_obj_folder_local_with_report(tmp_path, capsys):
    d, X, Y, faces = _folder(tmp_path)
    out = tmp_path / "bases.glb"
    code = main(["select", str(d), "--local", "--patches", "4", "-o", str(out), "--report",
                 str(tmp_path / "rep"), "--json", "-q"])
    assert code == 0
    res = _json(capsys)
    assert res["model"] == "local" and res["stopped_by"] in ("rate", "count")
    assert len(res["selected"]) == len(res["errors"]) == len(res["errors_units"]) >= 3
    rig = load(out)
    assert list(rig.names) == res["selected"]
    k = rig.names.index(res["selected"][0])
    # the base written is its scan carried onto the neutral: the same shape, rigidly moved
    from blendrig.solve.rigid import aligned_rms
    assert aligned_rms(np.asarray(rig.neutral) + rig.deltas[k], Y[int(res["selected"][0][4:])],
                       scale=False) < 1e-5
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "errors.png" in html and (tmp_path / "rep" / "errors.png").stat().st_size > 1000
    # the local-vs-global table: one row per model, the bases each needs per error level
    assert "Local vs global: bases to reach an error level" in html
    assert "<td>local</td>" in html and "<td>global</td>" in html and "align = stable" in html


def test_select_sequence_npz_global(tmp_path, capsys):
    d, X, Y, faces = _folder(tmp_path)
    np.savez(tmp_path / "seq.npz", frames=np.concatenate([X[None], Y]))
    code = main(["select", str(tmp_path / "seq.npz"), "--max-bases", "2", "--rate", "0",
                 "-o", str(tmp_path / "b.npz"), "--json", "-q"])
    assert code == 0
    res = _json(capsys)
    assert res["model"] == "global" and res["stopped_by"] == "count" and len(res["selected"]) == 2
    assert all(n.startswith("frame") and n != "frame0" for n in res["selected"])


def test_select_errors(tmp_path, capsys):
    d, X, Y, faces = _folder(tmp_path, E=2)
    write_obj(d / "odd.obj", X[:-3], faces[:10])
    assert main(["select", str(d), "-o", str(tmp_path / "b.glb")]) == 2
    assert "vertices" in capsys.readouterr().err
    (d / "odd.obj").unlink()
    (d / "expr1.obj").unlink()
    assert main(["select", str(d), "-o", str(tmp_path / "b.glb")]) == 2
    assert "at least two expressions" in capsys.readouterr().err
    np.savez(tmp_path / "same.npz", frames=np.stack([X, X, X]))
    assert main(["select", str(tmp_path / "same.npz"), "-o", str(tmp_path / "b.npz")]) == 2
    assert "identical" in capsys.readouterr().err


def test_select_option_values_and_broken_input(tmp_path, capsys):
    """--rate nan used to select everything (NaN never stops); a report path that is a file, a
    corrupted sequence .npz: each one line, nothing written."""
    d, X, Y, faces = _folder(tmp_path)
    np.savez(tmp_path / "seq.npz", frames=np.concatenate([X[None], Y]))
    for argv, match in ((["--rate", "nan"], "--rate: must be a finite number >= 0"),
                        (["--overlap", "1"], "--overlap: must be a number in [0, 1)"),
                        (["--max-bases", "0"], "--max-bases: must be an integer >= 1"),
                        (["--report", str(tmp_path / "seq.npz")], "a file of that name exists; give a folder")):
        assert main(["select", str(tmp_path / "seq.npz"), "-o", str(tmp_path / "b.npz"), *argv]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and match in err, err
    data = (tmp_path / "seq.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    assert main(["select", str(tmp_path / "cut.npz"), "-o", str(tmp_path / "b.npz")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "cut.npz: not a readable .npz file" in err, err
    assert not (tmp_path / "b.npz").exists()


def test_select_writes_aligned_bases_of_moved_scans(tmp_path, capsys):
    """Scans each turned by up to 3° and shifted: the bases written are back in the neutral's
    frame (what selection chose from), and the JSON names the stop's settings."""
    from blendrig.transform import rotation_from_vector

    d, X, Y, faces = _folder(tmp_path, n=14, E=6)
    rng = np.random.default_rng(1)
    c = X.mean(axis=0)
    for e in range(len(Y)):
        R = rotation_from_vector(rng.uniform(-1, 1, 3) * np.deg2rad(3))
        write_obj(d / f"expr{e}.obj", (Y[e] - c) @ R.T + c + rng.uniform(-0.03, 0.03, 3), faces)
    out = tmp_path / "bases.npz"
    assert main(["select", str(d), "--align", "procrustes", "--rate", "0", "--max-bases", "3",
                 "-o", str(out), "--json", "-q"]) == 0
    res = _json(capsys)
    assert res["align"] == "procrustes" and res["pose"] == "face" and res["paper"] is False
    assert res["tol"] == 0.005 and res["face_size"] > 0
    np.testing.assert_allclose(res["errors_relative"], np.array(res["errors_units"]) / res["face_size"])
    from blendrig.solve.rigid import procrustes
    rig = load(out)
    for name in res["selected"]:
        scan = load(d / f"{name}.obj").neutral
        want = procrustes(scan, X).apply(scan)          # the scan carried onto the neutral
        np.testing.assert_allclose(np.asarray(rig.neutral) + rig.deltas[rig.names.index(name)],
                                   want, atol=1e-5)


def test_select_paper_preset_and_its_options(tmp_path, capsys):
    d, X, Y, faces = _folder(tmp_path, E=4)
    assert main(["select", str(d), "--paper", "--patches", "4", "--max-bases", "2", "-o",
                 str(tmp_path / "b.npz"), "--json", "-q"]) == 0
    res = _json(capsys)
    assert (res["model"], res["align"], res["pose"], res["paper"]) == ("local", "procrustes", "patch", True)
    # an explicit option overrides the preset
    assert main(["select", str(d), "--paper", "--align", "stable", "--patches", "4", "--max-bases",
                 "2", "-o", str(tmp_path / "c.npz"), "--json", "-q"]) == 0
    assert _json(capsys)["align"] == "stable"
    for argv, match in ((["--tol", "nan"], "--tol: must be a number >= 0"),
                        (["--tol", "-1"], "--tol: must be a number >= 0"),
                        (["--pose", "patch"], "--pose patch needs --local"),
                        (["--align", "icp"], "--align: invalid choice")):
        assert main(["select", str(d), "-o", str(tmp_path / "e.npz"), *argv]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and match in err, err
    assert not (tmp_path / "e.npz").exists()
    help_text = _help(capsys)
    for phrase in ("--paper", "--align procrustes", "--pose patch", "--tol"):
        assert phrase in help_text


def _help(capsys):
    assert main(["select", "--help"]) == 0
    return capsys.readouterr().out
