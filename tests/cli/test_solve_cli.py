"""`blendrig solve` and `blendrig solve-landmarks`: outputs read back, --json keys, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import blendrig
from blendrig import evaluate, load_weights
from blendrig.cli import main
from blendrig.solve.landmarks import project_landmarks
from blendrig.solve.rigid import Similarity

SOLVE_KEYS = {"output", "frames", "rmse", "max_error", "worst_frame", "seconds"}
LANDMARK_KEYS = {"output", "frames", "rmse_px", "seconds"}




def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def one_line_error(err: str, match: str):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in err, err
    assert match in lines[0], lines[0]


@pytest.fixture
def planted(make_rig, tmp_path):
    """A 5-target rig file, weights inside the limits, and their frames as a sequence .npz."""
    rig = make_rig(nx=7, ny=6, K=5, seed=2, units="cm")
    rng = np.random.default_rng(0)
    T = 12
    W = np.clip(0.5 + 0.4 * np.sin(np.arange(T)[:, None] * 0.4 + np.arange(5)), 0, 1)
    frames = evaluate(rig, W)
    times = np.arange(T) / 24.0
    rig_path = blendrig.save(rig, tmp_path / "rig.npz")
    seq = tmp_path / "seq.npz"
    np.savez(seq, frames=frames, times=times)
    return {"rig": rig, "rig_path": rig_path, "W": W, "frames": frames, "times": times,
            "seq": seq, "rng": rng, "dir": tmp_path}


def test_solve_to_csv_json_and_per_frame(cli, planted):
    out = planted["dir"] / "w.csv"
    per = planted["dir"] / "errors.csv"
    code, stdout, err = cli("solve", planted["rig_path"], planted["seq"], "-o", out,
                            "--json", "--per-frame", per)
    assert code == 0, err
    info = last_json(stdout)
    assert SOLVE_KEYS <= set(info)
    assert info["frames"] == 12 and info["output"] == str(out) and info["rmse"] < 1e-9
    assert 0 <= info["worst_frame"] < 12 and info["max_error"] < 1e-8
    anim = load_weights(out)
    np.testing.assert_allclose(anim.times, planted["times"], atol=1e-9)
    np.testing.assert_allclose(anim.select(planted["rig"].names).weights, planted["W"], atol=1e-7)
    rows = per.read_text().strip().splitlines()
    assert rows[0].split(",") == ["frame", "time", "rmse", "max_error", "skipped"]
    assert len(rows) == 13


@pytest.fixture
def moving(planted):
    """The planted take seen through random head motion, on a rig whose vertices 0..9 no target
    moves (so they carry the head motion only)."""
    rig, W = planted["rig"], planted["W"]
    rng = planted["rng"]
    R = Rotation.from_rotvec(np.radians(rng.uniform(-10, 10, (12, 3)))).as_matrix()
    H = Similarity(R, rng.uniform(-0.5, 0.5, (12, 3)), np.ones(12))
    d = np.array(rig.deltas)
    d[:, :10] = 0
    rig = rig.replace(deltas=d)
    rig_path = blendrig.save(rig, planted["dir"] / "rigid_rig.npz")
    frames = H.apply(evaluate(rig, W))
    seq = planted["dir"] / "moved.npz"
    np.savez(seq, frames=frames)
    ids = planted["dir"] / "rigid.txt"
    ids.write_text("# rigid vertices\n" + "\n".join(map(str, range(10))) + "\n")
    return {"rig": rig, "rig_path": rig_path, "H": H, "frames": frames, "seq": seq, "ids": ids,
            "W": W, "dir": planted["dir"]}


def test_solve_rigid_glb_and_head_pose_channels(cli, moving):
    m = moving
    out = m["dir"] / "w.glb"
    code, stdout, err = cli("solve", m["rig_path"], m["seq"], "-o", out, "--rigid",
                            "--rigid-vertices", m["ids"], "--json", "--fps", "30")
    assert code == 0, err
    info = last_json(stdout)
    assert info["rmse"] < 1e-6 and info["rigid"] is True and info["scale"] is False
    assert info["rigid_vertices"] == {"count": 10, "source": str(m["ids"])}
    assert "aligned on 10 rigid vertices from" in err
    anim = load_weights(out)
    np.testing.assert_allclose(anim.select(m["rig"].names).weights, m["W"], atol=1e-5)
    np.testing.assert_allclose(anim.times, np.arange(12) / 30, atol=1e-6)
    # a CSV carries the head pose as channels, the per-frame table too
    out = m["dir"] / "w.csv"
    per = m["dir"] / "per.csv"
    code, stdout, err = cli("solve", m["rig_path"], m["seq"], "-o", out, "--rigid",
                            "--rigid-vertices", m["ids"], "--per-frame", per, "--json")
    assert code == 0, err
    anim = load_weights(out)
    # Live Link's convention (blendrig.animation.rotations): R = R_y(-yaw) R_x(pitch) R_z(-roll)
    want = Rotation.from_matrix(m["H"].rotation).as_euler("YXZ") * [-1, 1, -1]
    got = np.stack([anim.channels[c] for c in ("HeadYaw", "HeadPitch", "HeadRoll")], axis=1)
    np.testing.assert_allclose(got, want, atol=1e-7)
    got_t = np.stack([anim.channels[c] for c in ("HeadX", "HeadY", "HeadZ")], axis=1)
    np.testing.assert_allclose(got_t, m["H"].translation, atol=1e-7)
    header = per.read_text().splitlines()[0].split(",")
    assert header[:5] == ["frame", "time", "rmse", "max_error", "skipped"]
    assert {"head_rotation_deg", "HeadYaw", "HeadPitch", "HeadRoll", "HeadX", "HeadY", "HeadZ"} <= set(header)
    rows = np.genfromtxt(per, delimiter=",", skip_header=1)
    np.testing.assert_allclose(rows[:, header.index("HeadYaw")], want[:, 0], atol=1e-7)


def test_solve_rigid_with_markers(cli, moving):
    """--rigid and --markers together: marker frames are aligned on the rigid markers."""
    m = moving
    markers = np.concatenate([np.arange(0, 10), np.arange(10, m["rig"].V, 2)])
    path = m["dir"] / "markers.npy"
    np.save(path, markers)
    seq = m["dir"] / "moved_markers.npz"
    np.savez(seq, frames=m["frames"][:, markers])
    out = m["dir"] / "w.csv"
    for extra in ([], ["--rigid-vertices", m["ids"]]):
        code, stdout, err = cli("solve", m["rig_path"], seq, "-o", out, "--rigid", "--markers", path,
                                "--json", *extra)
        assert code == 0, err
        info = last_json(stdout)
        assert info["rmse"] < 1e-6, extra
        np.testing.assert_allclose(load_weights(out).select(m["rig"].names).weights, m["W"], atol=1e-6)
        np.testing.assert_allclose(load_weights(out).channels["HeadZ"], m["H"].translation[:, 2], atol=1e-6)
    # derived from the rig among the markers (vertices 0..9 never move): the still ones
    assert info["rigid_vertices"]["count"] == 10
    code, stdout, err = cli("solve", m["rig_path"], seq, "-o", out, "--rigid", "--markers", path, "--json")
    assert "move least (among the markers)" in last_json(stdout)["rigid_vertices"]["source"]
    # without --rigid the head motion spoils the fit
    code, stdout, err = cli("solve", m["rig_path"], seq, "-o", out, "--markers", path, "--json")
    assert code == 0 and last_json(stdout)["rmse"] > 1e-3
    # rigid ids that are not markers
    bad = m["dir"] / "bad_rigid.txt"
    bad.write_text("1\n3\n11\n")
    code, _, err = cli("solve", m["rig_path"], seq, "-o", out, "--rigid", "--markers", path,
                       "--rigid-vertices", bad)
    assert code == 2
    one_line_error(err, "must be among the markers; not so for 11")


def test_solve_scale_and_markers_npz_smooth(cli, moving, planted):
    m = moving
    H = m["H"]
    scaled = Similarity(H.rotation, H.translation, np.full(12, 1.05)).apply(evaluate(m["rig"], m["W"]))
    seq = m["dir"] / "scaled.npz"
    np.savez(seq, frames=scaled)
    out = m["dir"] / "w.csv"
    code, stdout, err = cli("solve", m["rig_path"], seq, "-o", out, "--rigid", "--scale",
                            "--rigid-vertices", m["ids"], "--json")
    assert code == 0, err
    assert last_json(stdout)["scale"] is True and last_json(stdout)["rmse"] < 1e-6
    code, stdout, err = cli("solve", m["rig_path"], seq, "-o", out, "--rigid",
                            "--rigid-vertices", m["ids"], "--json")
    assert last_json(stdout)["rmse"] > 1e-4  # a rigid fit cannot follow a size change
    code, _, err = cli("solve", m["rig_path"], seq, "-o", out, "--scale")
    assert code == 2
    one_line_error(err, "--scale needs --rigid")
    # markers from a .npy, written as an animation .npz, smoothed; errors re-measured after
    markers = planted["dir"] / "markers.npy"
    np.save(markers, np.arange(10, planted["rig"].V, 2))
    out = planted["dir"] / "w.npz"
    per = planted["dir"] / "per.csv"
    code, stdout, err = cli("solve", planted["rig_path"], planted["seq"], "-o", out,
                            "--markers", markers, "--json", "--smooth", "--process-noise", "1e4",
                            "--per-frame", per)
    assert code == 0, err
    assert last_json(stdout)["smooth"] == "rts"
    smoothed = load_weights(out).select(planted["rig"].names).weights
    np.testing.assert_allclose(smoothed, planted["W"], atol=0.05)
    rows = np.genfromtxt(per, delimiter=",", skip_header=1)
    ids = np.arange(10, planted["rig"].V, 2)
    d = np.linalg.norm(evaluate(planted["rig"], smoothed)[:, ids] - planted["frames"][:, ids], axis=2)
    np.testing.assert_allclose(rows[:, 2], np.sqrt(np.mean(d ** 2, axis=1)), rtol=1e-7)
    np.testing.assert_allclose(rows[:, 3], d.max(axis=1), rtol=1e-7)


def test_solve_worst_frame_and_worst_vertex_frame_each_their_own(cli, planted):
    """One frame with one far-off vertex (largest vertex error), another with every vertex a
    little off (largest RMSE): each is reported with its own frame."""
    frames = planted["frames"].copy()
    rng = np.random.default_rng(4)
    frames[7] += rng.normal(scale=0.15, size=frames[7].shape)  # broad: the worst RMSE
    frames[2, 11] += [1.2, 0.0, 0.0]                             # one vertex: the worst vertex
    seq = planted["dir"] / "spoiled.npz"
    np.savez(seq, frames=frames)
    out = planted["dir"] / "w.csv"
    code, stdout, err = cli("solve", planted["rig_path"], seq, "-o", out, "--json")
    assert code == 0, err
    info = last_json(stdout)
    assert info["worst_frame"] == 7 and info["worst_vertex_frame"] == 2
    code, stdout, err = cli("solve", planted["rig_path"], seq, "-o", out)
    assert "(worst frame 7:" in stdout and "at frame 2," in stdout


def test_solve_help_says_where_the_head_pose_goes(cli):
    code, stdout, _ = cli("solve", "--help")
    assert code == 0
    text = " ".join(stdout.split())
    assert "HeadYaw, HeadPitch, HeadRoll (radians" in text and "HeadX, HeadY, HeadZ (rig units)" in text
    assert "--scale" in text and "move least" in text


def test_solve_nan_frames_skip_or_error(cli, planted):
    frames = planted["frames"].copy()
    frames[3, 5, 1] = np.nan
    seq = planted["dir"] / "nan.npz"
    np.savez(seq, frames=frames)
    out = planted["dir"] / "w.csv"
    code, stdout, err = cli("solve", planted["rig_path"], seq, "-o", out, "--json")
    assert code == 0, err
    info = last_json(stdout)
    assert info["skipped"] == [3] and "skipped 1 frame" in err
    assert load_weights(out).T == 11
    code, _, err = cli("solve", planted["rig_path"], seq, "-o", out, "--nan", "error")
    assert code == 2
    one_line_error(err, "NaN")


def test_solve_user_errors(cli, planted, make_rig):
    other = np.zeros((2, 5, 3))
    bad = planted["dir"] / "bad.npz"
    np.savez(bad, frames=other)
    code, _, err = cli("solve", planted["rig_path"], bad, "-o", planted["dir"] / "w.csv")
    assert code == 2
    one_line_error(err, "vertices")
    code, _, err = cli("solve", planted["rig_path"], planted["seq"], "-o",
                       planted["dir"] / "w.txt")
    assert code == 2
    one_line_error(err, "cannot write weights")
    ids = planted["dir"] / "ids.txt"
    ids.write_text("1\n2\n9999\n")
    code, _, err = cli("solve", planted["rig_path"], planted["seq"], "-o",
                       planted["dir"] / "w.csv", "--markers", ids)
    assert code == 2
    one_line_error(err, "9999")
    code, _, err = cli("solve", planted["rig_path"], planted["seq"], "-o",
                       planted["dir"] / "w.csv", "--rigid-vertices", ids)
    assert code == 2
    one_line_error(err, "--rigid-vertices needs --rigid")
    code, _, err = cli("solve", planted["rig_path"], planted["seq"], "-o",
                       planted["dir"] / "w.csv", "--l2", "-1")
    assert code == 2
    one_line_error(err, "--l2")


@pytest.fixture
def landmark_scene(make_rig, tmp_path):
    rig = make_rig(nx=8, ny=8, K=3, seed=4)
    rng = np.random.default_rng(5)
    W = rng.uniform(0.1, 0.9, (6, 3))
    R = Rotation.from_euler("xyz", rng.uniform(-8, 8, (6, 3)), degrees=True).as_matrix()
    t = np.array([[0.1, -0.1, 8.0]] * 6)
    ids = np.arange(0, rig.V, 2)
    cam = (800.0, 800.0, 320.0, 240.0)
    pts = project_landmarks(rig, W, ids, R, t, camera=cam)
    path = tmp_path / "points.npz"
    np.savez(path, points=pts, vertex_ids=ids, times=np.arange(6) / 30)
    return {"rig_path": blendrig.save(rig, tmp_path / "rig.npz"), "rig": rig, "W": W,
            "points": path, "cam": cam, "dir": tmp_path, "ids": ids, "pts": pts}


def test_solve_landmarks(cli, landmark_scene):
    s = landmark_scene
    out = s["dir"] / "w.csv"
    code, stdout, err = cli("solve-landmarks", s["rig_path"], s["points"], "-o", out,
                            "--camera", ",".join(map(str, s["cam"])), "--l2", "1e-8", "--json")
    assert code == 0, err
    info = last_json(stdout)
    assert LANDMARK_KEYS <= set(info) and info["frames"] == 6 and info["rmse_px"] < 1e-3
    np.testing.assert_allclose(load_weights(out).select(s["rig"].names).weights, s["W"], atol=1e-4)
    code, stdout, err = cli("solve-landmarks", s["rig_path"], s["points"], "-o",
                            s["dir"] / "w.glb", "--weak-perspective", "--json")
    assert code == 0, err
    assert last_json(stdout)["rmse_px"] < 5.0  # a perspective scene seen as weak perspective


def test_solve_landmarks_errors(cli, landmark_scene):
    s = landmark_scene
    out = s["dir"] / "w.csv"
    code, _, err = cli("solve-landmarks", s["rig_path"], s["points"], "-o", out)
    assert code == 2
    one_line_error(err, "--camera")
    bad = s["dir"] / "bad.npz"
    np.savez(bad, points=s["pts"], vertex_ids=s["ids"] + 1000)
    code, _, err = cli("solve-landmarks", s["rig_path"], bad, "-o", out, "--camera", "800,800,320,240")
    assert code == 2
    one_line_error(err, "outside 0..63 (the rig has 64 vertices)")
    np.savez(bad, points=s["pts"])
    code, _, err = cli("solve-landmarks", s["rig_path"], bad, "-o", out, "--weak-perspective")
    assert code == 2
    one_line_error(err, "vertex_ids")
    code, _, err = cli("solve-landmarks", s["rig_path"], s["points"], "-o", out,
                       "--camera", "800,800,320")
    assert code == 2
    one_line_error(err, "fx,fy,cx,cy")


# ---------------------------------------------------------------- progress bars of long commands
class _Terminal:
    """A stand-in stderr that says it is a terminal (a bar is drawn only on one)."""

    def __init__(self):
        import io

        self.buffer = io.StringIO()

    def write(self, text):
        return self.buffer.write(text)

    def flush(self):
        pass

    def isatty(self):
        return True


def _select_input(tmp_path):
    rng = np.random.default_rng(3)
    xs = np.linspace(-1, 1, 6)
    gx, gy = np.meshgrid(xs, xs)
    X = np.stack([gx.ravel(), gy.ravel(), 0.2 * gx.ravel() ** 2], axis=1)
    Y = X + rng.normal(scale=0.05, size=(5, len(X), 3))
    path = tmp_path / "expr.npz"
    np.savez(path, frames=np.concatenate([X[None], Y]))
    return path


@pytest.mark.parametrize("command", ["solve", "solve-landmarks", "select"])
def test_no_bar_unless_stderr_is_a_terminal(cli, capsys, monkeypatch, request, command):
    import re

    if command == "solve-landmarks":
        s = request.getfixturevalue("landmark_scene")
        argv = ["solve-landmarks", s["rig_path"], s["points"], "-o", s["dir"] / "l.csv",
                "--camera", ",".join(map(str, s["cam"])), "--l2", "1e-8"]
        total, desc = 6, "solving"
    else:
        p = request.getfixturevalue("planted")
        argv = (["solve", p["rig_path"], p["seq"], "-o", p["dir"] / "w.csv"] if command == "solve"
                else ["select", _select_input(p["dir"]), "-o", p["dir"] / "bases.npz",
                      "--max-bases", "3", "--rate", "0"])
        total, desc = (12, "solving") if command == "solve" else (3, "selecting")
    untimed = lambda text: re.sub(r"[0-9.]+ s\b", "", text)  # noqa: E731
    # capsys: stderr is not a terminal, so no bar (only notes, if any)
    code, plain_out, err = cli(*argv)
    assert code == 0, err
    assert desc not in err and "%|" not in err and "\r" not in err
    # on a terminal the bar is drawn on stderr; stdout says the same as before
    term = _Terminal()
    monkeypatch.setattr("sys.stderr", term)
    assert main([str(a) for a in argv]) == 0
    drawn = term.buffer.getvalue()
    assert desc in drawn and f"/{total}" in drawn
    assert untimed(capsys.readouterr().out) == untimed(plain_out)
    if command == "select":  # the per-base notes still show, above the bar
        assert "base 3:" in drawn and "base 3:" in err
    # --quiet: no bar even on a terminal
    term = _Terminal()
    monkeypatch.setattr("sys.stderr", term)
    assert main([str(a) for a in argv] + ["--quiet"]) == 0
    assert term.buffer.getvalue() == ""


def test_marker_and_point_files_that_cannot_be_read_are_one_line(cli, planted):
    """A marker id of 1e300 is named as written (it used to wrap to -9223372036854775808); a
    points file that is one .npy renamed .npz, or truncated, names the file; an output that is
    the frames file is refused and the frames are kept."""
    d = planted["dir"]
    (d / "m.json").write_text("[0, 1, 1e300]")
    code, _, err = cli("solve", planted["rig_path"], planted["seq"], "-o", d / "w.csv", "--markers", d / "m.json")
    assert code == 2
    one_line_error(err, "marker vertex id 1e+300 is not a vertex id")
    np.save(d / "p.npy", np.zeros((2, 4, 2)))
    (d / "p.npz").write_bytes((d / "p.npy").read_bytes())
    code, _, err = cli("solve-landmarks", planted["rig_path"], d / "p.npz", "-o", d / "w.csv", "--weak-perspective")
    assert code == 2
    one_line_error(err, "p.npz: is a single .npy array (renamed .npz?), not an .npz archive")
    before = planted["seq"].read_bytes()
    code, _, err = cli("solve", planted["rig_path"], planted["seq"], "-o", planted["seq"])
    assert code == 2 and planted["seq"].read_bytes() == before
    one_line_error(err, "is the same file as the input FRAMES")


def test_solve_sum_to_one(cli, planted):
    """--sum-to-one: every frame's weights sum to 1 and match the library's convex solve;
    with --smooth it is refused in one line."""
    rig, dirp = planted["rig"], planted["dir"]
    rng = np.random.default_rng(8)
    W = rng.dirichlet(np.ones(5), size=12) * rng.uniform(0.8, 1.3, size=(12, 1))  # sums off 1
    seq = dirp / "convex.npz"
    frames = evaluate(rig, W) + rng.normal(scale=0.01, size=(12, rig.V, 3))
    np.savez(seq, frames=frames)
    out = dirp / "convex.csv"
    code, stdout, err = cli("solve", planted["rig_path"], seq, "-o", out, "--sum-to-one", "--json")
    assert code == 0, err
    got = load_weights(out).select(rig.names).weights
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-9)
    ref = blendrig.solve_weights(rig, frames, sum_to_one=True).weights
    np.testing.assert_allclose(got, ref, atol=1e-9)
    assert not np.allclose(got, blendrig.solve_weights(rig, frames).weights, atol=1e-3)
    code, _, err = cli("solve", planted["rig_path"], seq, "-o", dirp / "s.csv", "--sum-to-one", "--smooth")
    assert code == 2
    one_line_error(err, "--sum-to-one cannot be combined with --smooth")
