"""The command line: exit codes, one-line errors, --json keys, outputs that read back."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.cli import COMMANDS

INFO_KEYS = {"vertices", "triangles", "parts", "targets", "moved_fraction", "inbetweens",
             "combinations", "units", "animation"}




def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def assert_one_line_error(err: str):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "error" in lines[0] and "Traceback" not in err


@pytest.fixture
def face(make_rig):
    """A planted rig with ARKit-style names in suffix spelling, in cm: t0 moves only 6 vertices."""
    rig = make_rig(nx=6, ny=5, K=3, seed=1, units="cm")
    rig = rig.renamed({"t0": "jawOpen", "t1": "eyeBlink_L", "t2": "eyeBlink_R"})
    d = np.array(rig.deltas)
    d[0, 6:] = 0.0
    return rig.replace(deltas=d)


@pytest.fixture
def face_npz(face, tmp_path) -> Path:
    return blendrig.save(face, tmp_path / "face.npz")


@pytest.fixture
def take_csv(tmp_path) -> Path:
    """Live Link-style curves: JawOpen, EyeBlinkLeft, and one that matches nothing."""
    t = np.arange(40) / 30.0
    w = np.stack([0.5 + 0.5 * np.sin(t * 3), np.linspace(0, 1, 40), np.full(40, 0.3)], axis=1)
    anim = Animation(t, w, ("jawOpen", "eyeBlinkLeft", "tongueOut"))
    return blendrig.save_weights(anim, tmp_path / "take.csv")


# ------------------------------------------------------------------ parser and help
def test_top_help_lists_every_command(cli):
    code, out, _ = cli("--help")
    assert code == 0
    for name in COMMANDS:
        assert name in out
    assert "examples:" in out


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_each_command_help_teaches(cli, command):
    code, out, _ = cli(command, "--help")
    assert code == 0
    assert "examples:" in out and f"blendrig {command}" in out and "--json" in out


def test_usage_errors_exit_2_with_one_line(cli, face_npz):
    for argv in (["frob"], ["info"], ["info", face_npz, "--bogus"], ["render", face_npz],
                 ["eval", face_npz, face_npz, "-o", "x.glb", "--fps", "-3"]):
        code, out, err = cli(*argv)
        assert code == 2, argv
        assert_one_line_error(err)


def test_missing_file_exit_2(cli, tmp_path):
    code, _, err = cli("info", tmp_path / "nope.glb")
    assert code == 2
    assert_one_line_error(err)
    assert "nope.glb" in err


def test_bad_glb_exit_2(cli, tmp_path):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 7)
    code, _, err = cli("info", bad, "--json")
    assert code == 2
    assert_one_line_error(err)
    assert "bad.glb" in err


def test_internal_failure_exit_1(cli, face_npz, monkeypatch):
    import blendrig.cli.info as info

    def boom(rig):
        raise RuntimeError("planted bug")

    monkeypatch.setattr(info, "describe", boom)
    code, _, err = cli("info", face_npz)
    assert code == 1
    assert_one_line_error(err)
    assert "internal error" in err and "planted bug" in err


# ------------------------------------------------------------------ info
def test_info_json_keys_and_values(cli, face, face_npz):
    code, out, err = cli("info", face_npz, "--json")
    assert code == 0, err
    r = last_json(out)
    assert INFO_KEYS <= set(r)
    assert r["vertices"] == face.V and r["triangles"] == face.M
    assert r["targets"] == list(face.names)
    assert r["units"] == "cm" and r["animation"] is None
    assert r["parts"] == [{"name": "mesh", "vertices": face.V, "triangles": face.M}]
    # planted: jawOpen moves exactly its first 6 vertices (random deltas, far above 1e-4 of the diagonal)
    assert r["moved_fraction"]["jawOpen"] == pytest.approx(6 / face.V, abs=1e-6)
    assert r["moved_fraction"]["eyeBlink_L"] == pytest.approx(1.0)


def test_info_table_without_json(cli, face_npz):
    code, out, _ = cli("info", face_npz)
    assert code == 0
    assert "vertices" in out and "jawOpen" in out and "20.0%" in out  # 6 of 30 vertices
    with pytest.raises(json.JSONDecodeError):
        json.loads(out.strip().splitlines()[-1])


def test_info_reports_glb_animation(cli, face, tmp_path):
    from blendrig.io.gltf.write import write_gltf

    t = np.linspace(0, 2, 21)
    w = np.stack([np.linspace(0, 0.9, 21), np.full(21, 0.2), np.linspace(-0.1, 0.5, 21)], axis=1)
    path = tmp_path / "anim.glb"
    write_gltf(face, path, animation=Animation(t, w, face.names))
    code, out, err = cli("info", path, "--json")
    assert code == 0, err
    a = last_json(out)["animation"]
    assert a["frames"] == 21 and a["duration"] == pytest.approx(2.0)
    assert a["weight_min"] == pytest.approx(-0.1, abs=1e-6) and a["weight_max"] == pytest.approx(0.9, abs=1e-6)


# ------------------------------------------------------------------ convert
def test_convert_npz_glb_obj_round_trip(cli, face, face_npz, tmp_path):
    code, out, err = cli("convert", face_npz, tmp_path / "face.glb", "--json")
    assert code == 0, err
    r = last_json(out)
    assert {"output", "vertices", "targets"} <= set(r) and r["vertices"] == face.V
    code, _, err = cli("convert", tmp_path / "face.glb", tmp_path / "objs", "--quiet")
    assert code == 0, err
    back = blendrig.load(tmp_path / "objs")
    assert back.names == face.names
    np.testing.assert_allclose(back.neutral, face.neutral, atol=1e-5)
    np.testing.assert_allclose(back.deltas, face.deltas, atol=1e-5)


def test_convert_names_and_units(cli, face, face_npz, tmp_path):
    out_path = tmp_path / "m.npz"
    code, out, err = cli("convert", face_npz, out_path, "--names", "livelink", "--units", "m", "--json")
    assert code == 0, err
    back = blendrig.load(out_path)
    assert back.names == ("JawOpen", "EyeBlinkLeft", "EyeBlinkRight")
    assert back.units == "m"
    np.testing.assert_allclose(back.neutral, face.neutral / 100)
    np.testing.assert_allclose(back.deltas, face.deltas / 100)


def test_convert_units_unknown_is_user_error(cli, make_rig, tmp_path):
    src = blendrig.save(make_rig(), tmp_path / "nounits.npz")
    code, _, err = cli("convert", src, tmp_path / "o.npz", "--units", "cm")
    assert code == 2
    assert_one_line_error(err)
    assert "--from-units" in err


# ------------------------------------------------------------------ eval
def test_eval_csv_to_npz_frames_match_evaluate(cli, face, face_npz, take_csv, tmp_path):
    out_path = tmp_path / "frames.npz"
    code, out, err = cli("eval", face_npz, take_csv, "-o", out_path, "--json")
    assert code == 0, err
    r = last_json(out)
    assert r["output"] == str(out_path) and r["frames"] == 40
    # unmatched names: one line on stderr
    assert len(err.strip().splitlines()) == 1 and "tongueOut" in err and "eyeBlink_R" in err
    from blendrig.io.sequence import load_sequence

    seq = load_sequence(out_path)
    anim = blendrig.load_weights(take_csv)
    w = np.zeros((40, 3))
    w[:, 0], w[:, 1] = anim.weights[:, 0], anim.weights[:, 1]
    frames = seq.frames if hasattr(seq, "frames") else seq["frames"]
    np.testing.assert_allclose(frames, blendrig.evaluate(face, w), atol=1e-5)


def test_eval_to_glb_animation_reads_back(cli, face, face_npz, take_csv, tmp_path):
    out_path = tmp_path / "take.glb"
    code, out, err = cli("eval", face_npz, take_csv, "-o", out_path, "--json", "--quiet", "--fps", "10")
    assert code == 0, err
    assert err == ""  # --quiet silences the unmatched-names note
    assert last_json(out)["frames"] == 14  # 1.3 s at 10 fps
    anim = blendrig.load_weights(out_path)
    jaw = anim.weights[:, list(anim.names).index("jawOpen")]
    src = blendrig.load_weights(take_csv).resample(10)
    np.testing.assert_allclose(jaw, src.weights[:, 0], atol=1e-5)


def test_eval_to_obj_folder(cli, face, face_npz, take_csv, tmp_path):
    from blendrig.io.sequence import load_sequence

    out_path = tmp_path / "frames"
    code, out, err = cli("eval", face_npz, take_csv, "-o", out_path, "--json", "-q")
    assert code == 0, err
    assert last_json(out)["frames"] == 40
    assert len(list(out_path.glob("*.obj"))) == 40
    seq = load_sequence(out_path)
    anim = blendrig.load_weights(take_csv)
    w = np.zeros(3)
    w[:2] = anim.weights[7, :2]
    np.testing.assert_allclose(seq.frames[7], blendrig.evaluate(face, w), atol=1e-5)


@pytest.mark.slow
def test_eval_real_livelink_take_on_the_sample(cli, livelink_csv, tmp_path):
    with __import__("blendrig.data", fromlist=["sample_path"]).sample_path("rig") as rig_path:
        code, out, err = cli("eval", rig_path, livelink_csv, "-o", tmp_path / "t.glb", "--fps", "5", "--json")
    assert code == 0, err
    assert last_json(out)["frames"] == 672  # 134.38 s at 5 fps
    assert err.count("\n") == 1 and "tongueOut" in err  # one note line: what stayed unmatched


def test_info_real_facecap_warns_in_one_line(cli, facecap_glb):
    code, out, err = cli("info", facecap_glb, "--json")
    assert code == 0, err
    r = last_json(out)
    assert r["vertices"] == 2694 and len(r["targets"]) == 52 and r["units"] == "m"
    assert r["animation"]["frames"] == 335 and r["animation"]["duration"] == pytest.approx(11.1, abs=0.1)
    for line in err.strip().splitlines():  # the undecodable textures: a warning, not a failure
        assert line.startswith("blendrig info: warning:")


def test_eval_no_matching_names_is_user_error(cli, face_npz, tmp_path):
    csv = blendrig.save_weights(Animation(np.arange(3) / 30, np.zeros((3, 1)), ("foo",)), tmp_path / "w.csv")
    code, _, err = cli("eval", face_npz, csv, "-o", tmp_path / "o.npz")
    assert code == 2
    assert_one_line_error(err)


# ------------------------------------------------------------------ render
def test_render_still_and_sheet(cli, face_npz, take_csv, tmp_path):
    from PIL import Image

    code, out, err = cli("render", face_npz, "--set", "jawOpen=1", "--size", "64", "-o", tmp_path / "s.png", "--json")
    assert code == 0, err
    assert last_json(out)["kind"] == "still"
    assert Image.open(tmp_path / "s.png").size == (64, 64)
    code, out, err = cli("render", face_npz, "--weights", take_csv, "--frames", "0,10,20",
                         "--size", "48", "--view", "three-quarter", "-o", tmp_path / "g.png", "--json", "-q")
    assert code == 0, err
    r = last_json(out)
    assert r["frames"] == [0, 10, 20] and r["kind"] == "contact sheet"
    w, h = Image.open(tmp_path / "g.png").size
    assert w >= 2 * 48 and h >= 2 * 48  # three tiles: two columns, two rows by default


def test_render_bad_frame_and_bad_set(cli, face_npz, take_csv, tmp_path):
    code, _, err = cli("render", face_npz, "--weights", take_csv, "--frames", "0,400", "-o", tmp_path / "g.png", "-q")
    assert code == 2 and "400" in err
    assert_one_line_error(err)
    code, _, err = cli("render", face_npz, "--set", "nosuch=1", "-o", tmp_path / "g.png")
    assert code == 2 and "nosuch" in err
    assert not (tmp_path / "g.png").exists()


# ------------------------------------------------------------------ demo
@pytest.mark.slow
def test_demo_writes_glb_and_sheet(cli, tmp_path):
    out_dir = tmp_path / "demo"
    code, out, err = cli("demo", "--output", out_dir, "--size", "64", "--json")
    assert code == 0, err
    r = last_json(out)
    assert r["output_dir"] == str(out_dir.resolve())
    glb, sheet = Path(r["glb"]), Path(r["contact_sheet"])
    assert glb.parent == out_dir.resolve() and sheet.exists()
    anim = blendrig.load_weights(glb)
    assert anim.T == 300
    report = Path(r["personalization_report"])
    page = report.read_text()
    assert "Table 3" in page and "Retargeting (Figs. 18–20)" in page
    # three held-out frames and three one-sided poses, each next to the person's own face
    assert len(list(report.parent.glob("retarget_*.png"))) == 6 and "eyeBlink_L 1" in page


def test_demo_human_output_ends_with_the_folder(cli, tmp_path, monkeypatch):
    import blendrig.cli.demo as demo

    monkeypatch.setattr(demo, "STEPS", demo.STEPS[:1])  # the loading step only: the output contract
    code, out, _ = cli("demo", "-o", tmp_path / "d", "--size", "32")
    assert code == 0
    assert out.strip().splitlines()[-1].endswith(str((tmp_path / "d").resolve()))


# ------------------------------------------------------------------ the installed script
def test_console_script_help_and_error(tmp_path, console_script):
    exe = console_script
    ok = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "demo" in ok.stdout
    bad = subprocess.run([exe, "info", tmp_path / "missing.glb", "--json"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr


def test_console_script_info_json(face_npz, console_script):
    exe = console_script
    res = subprocess.run([exe, "info", face_npz, "--json"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert INFO_KEYS <= set(json.loads(res.stdout.strip().splitlines()[-1]))


@pytest.mark.slow
@pytest.mark.node
def test_demo_glb_passes_the_khronos_validator(cli, tmp_path, monkeypatch, gltf_validator):
    import blendrig.cli.demo as demo

    # the steps up to the animated glb (the full demo runs in test_demo_writes_glb_and_sheet)
    monkeypatch.setattr(demo, "STEPS", [demo.step_load, demo.step_animated_glb])
    code, out, err = cli("demo", "-o", tmp_path, "--size", "32", "--json")
    assert code == 0, err
    assert gltf_validator(last_json(out)["glb"])["issues"]["numErrors"] == 0


def test_version(cli):
    code, out, _ = cli("--version")
    assert code == 0 and out.strip() == f"blendrig {blendrig.__version__}"


def test_a_module_may_register_several_commands(cli, monkeypatch):
    """How later issues add commands: a module with register(subparsers), listed in COMMANDS."""
    import types

    import blendrig.cli as cli_package
    from blendrig.cli._common import add_command

    mod = types.ModuleType("blendrig.cli._planted")

    def register(sub):
        for name in ("plant", "plant-more"):
            add_command(sub, name, lambda args, name=name: {"ran": name}, summary=name,
                        description=f"{name} things", examples=[f"blendrig {name}"])

    mod.register = register
    monkeypatch.setitem(sys.modules, "blendrig.cli._planted", mod)
    monkeypatch.setitem(cli_package.COMMANDS, "plant", ("_planted", "plant things"))
    monkeypatch.setitem(cli_package.COMMANDS, "plant-more", ("_planted", "more"))
    for name in ("plant-more", "plant"):
        code, out, _ = cli(name, "--json")
        assert code == 0 and last_json(out) == {"ran": name}
    code, out, _ = cli("--help")
    assert "plant-more" in out


def test_eval_weights_from_a_glb_animation(cli, face, face_npz, tmp_path):
    from blendrig.io.gltf.write import write_gltf
    from blendrig.io.sequence import load_sequence

    t = np.linspace(0, 1, 11)
    w = np.stack([np.linspace(0, 1, 11), np.zeros(11), np.linspace(1, 0, 11)], axis=1)
    src = tmp_path / "anim.glb"
    write_gltf(face, src, animation=Animation(t, w, face.names))
    code, out, err = cli("eval", face_npz, src, "-o", tmp_path / "f.npz", "--json")
    assert code == 0, err
    assert last_json(out)["frames"] == 11 and err == ""  # every name matched: no note
    np.testing.assert_allclose(load_sequence(tmp_path / "f.npz").frames, blendrig.evaluate(face, w), atol=1e-5)


# ------------------------------------------------------------------ render --set: names and limits
def test_render_set_maps_names_across_conventions(cli, face, face_npz, tmp_path):
    def still(rig_path, *sets, name):
        argv = ["render", rig_path, "--size", "48", "-o", tmp_path / name, "--json"]
        for s in sets:
            argv += ["--set", s]
        code, out, err = cli(*argv)
        assert code == 0, err
        return (tmp_path / name).read_bytes(), last_json(out)["set"]

    plain, chosen = still(face_npz, "jawOpen=1", "eyeBlink_L=0.5", name="a.png")
    assert chosen == {"jawOpen": 1.0, "eyeBlink_L": 0.5}
    # Live Link / ARKit spellings find the same targets and render the same picture
    mapped, chosen = still(face_npz, "JawOpen=1", "EyeBlinkLeft=0.5", name="b.png")
    assert chosen == {"jawOpen": 1.0, "eyeBlink_L": 0.5} and mapped == plain
    assert still(face_npz, name="c.png")[0] != plain  # --set does change the still
    # several at once, comma-separated: the same as one --set each
    both, chosen = still(face_npz, "jawOpen=1,eyeBlink_L=0.5", name="b2.png")
    assert chosen == {"jawOpen": 1.0, "eyeBlink_L": 0.5} and both == plain
    code, _, err = cli("render", face_npz, "--set", "jawOpen=1,", "-o", tmp_path / "y.png")
    assert code == 2 and not (tmp_path / "y.png").exists()
    assert_one_line_error(err)
    # a whole channel feeds both halves
    halves = blendrig.save(face.renamed({"eyeBlink_L": "browInnerUp_L", "eyeBlink_R": "browInnerUp_R"}),
                           tmp_path / "halves.npz")
    whole, chosen = still(halves, "browInnerUp=0.7", name="d.png")
    assert chosen == {"browInnerUp_L": 0.7, "browInnerUp_R": 0.7}
    assert whole == still(halves, "browInnerUp_L=0.7", "browInnerUp_R=0.7", name="e.png")[0]
    # a left/right pair by its stem
    pair, chosen = still(face_npz, "eyeBlink=0.5", name="f.png")
    assert chosen == {"eyeBlink_L": 0.5, "eyeBlink_R": 0.5}
    assert pair == still(face_npz, "eyeBlink_L=0.5", "eyeBlink_R=0.5", name="g.png")[0]
    # an unknown name: one line, with the close names
    code, _, err = cli("render", face_npz, "--set", "jawOpn=1", "-o", tmp_path / "x.png")
    assert code == 2 and not (tmp_path / "x.png").exists()
    assert_one_line_error(err)
    assert "jawOpn" in err and "close: jawOpen" in err


def test_render_set_outside_the_limits_says_so(cli, face, face_npz, tmp_path):
    assert tuple(face.limits[face.index("jawOpen")]) == (0.0, 1.0)
    code, _, err = cli("render", face_npz, "--set", "jawOpen=1.5", "--size", "48", "-o", tmp_path / "a.png")
    assert code == 0, err
    notes = [line for line in err.splitlines() if "limits" in line]
    assert notes == ["note: --set jawOpen=1.5: jawOpen = 1.5 is outside its limits [0, 1]; evaluated as given"]
    code, _, err = cli("render", face_npz, "--set", "jawOpen=1", "--size", "48", "-o", tmp_path / "b.png")
    assert code == 0 and "limits" not in err
    # evaluated as given, not clipped to 1
    assert (tmp_path / "a.png").read_bytes() != (tmp_path / "b.png").read_bytes()
    code, _, err = cli("render", face_npz, "--set", "jawOpen=1.5", "-q", "--size", "48", "-o", tmp_path / "c.png")
    assert code == 0 and err == ""
    code, _, err = cli("render", face_npz, "--set", "jawOpen=nan", "-o", tmp_path / "d.png")
    assert code == 2 and "finite weight" in err


# ------------------------------------------------------------------ --neutral for info and render
def test_info_and_render_take_the_neutral_their_advice_names(cli, face, tmp_path):
    folder = blendrig.save(face, tmp_path / "scan")
    (folder / "neutral.obj").rename(folder / "base.obj")
    (folder / "blendrig.json").unlink()  # a plain folder: nothing says which mesh is the neutral
    code, _, err = cli("info", folder)
    assert code == 2
    assert_one_line_error(err)
    assert "--neutral" in err
    code, out, err = cli("info", folder, "--neutral", "base.obj", "--json")
    assert code == 0, err
    r = last_json(out)
    assert r["vertices"] == face.V and sorted(r["targets"]) == sorted(face.names)
    code, out, err = cli("render", folder, "--neutral", "base.obj", "--set", "jawOpen=1", "--size", "32",
                         "-o", tmp_path / "s.png", "--json")
    assert code == 0, err
    assert (tmp_path / "s.png").is_file()
    code, _, err = cli("info", blendrig.save(face, tmp_path / "f.npz"), "--neutral", "base.obj")
    assert code == 2 and "--neutral names the neutral mesh of an OBJ or PLY folder" in err


# ------------------------------------------------------------------ closed pipes end quietly
def _blendrig(*argv) -> list[str]:
    """The command line of ``blendrig ARGV`` as the console script runs it, in a fresh process."""
    entry = "import sys; from blendrig.cli import main; sys.exit(main())"
    return [sys.executable, "-c", entry, *map(str, argv)]


def test_closed_pipe_in_process_is_no_internal_error(cli, face_npz, monkeypatch):
    import blendrig.cli.info as info

    def closed(*args, **kw):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(info, "emit", closed)
    code, out, err = cli("info", face_npz)
    assert code == 0 and out == "" and err == ""  # issue 26: a closed pipe is status 0


def test_info_into_head_ends_quietly(tmp_path, make_rig, require):
    """``blendrig info RIG | head -1`` with a table far longer than the pipe holds: head leaves
    after one line, the rest of the table meets a closed pipe."""
    import shutil

    require(shutil.which("head") is not None, "no `head` on PATH")
    base = make_rig(nx=3, ny=3, K=1)
    K = 6000
    deltas = np.random.default_rng(0).normal(size=(K, base.V, 3))
    names = tuple(f"a_rather_long_target_name_{k:05d}" for k in range(K))
    rig = blendrig.save(blendrig.Rig(base.neutral, deltas, names, base.faces), tmp_path / "many.npz")
    producer = subprocess.Popen(_blendrig("info", rig), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    head = subprocess.Popen(["head", "-1"], stdin=producer.stdout, stdout=subprocess.PIPE)
    producer.stdout.close()  # head holds the only read end now
    first, _ = head.communicate(timeout=120)
    err = producer.stderr.read().decode()
    code = producer.wait(timeout=120)
    producer.stderr.close()
    assert first.decode().startswith("rig ")
    assert err == "" and code == 0, (code, err)


@pytest.mark.parametrize("argv", [("info", "{rig}"), ("info", "{rig}", "--json"),
                                  ("render", "{rig}", "--size", "16", "-o", "{out}")])
def test_closed_stdout_ends_quietly(face_npz, tmp_path, argv):
    import os

    read, write = os.pipe()
    os.close(read)  # nobody will ever read: the first write meets a closed pipe
    try:
        res = subprocess.run(_blendrig(*(a.format(rig=face_npz, out=tmp_path / "s.png") for a in argv)),
                             stdout=write, stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(write)
    assert res.stderr.decode() == "" and res.returncode == 0


def test_closed_stderr_ends_quietly(tmp_path):
    import os

    read, write = os.pipe()
    os.close(read)
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 7)
    try:  # a user error whose one-line message meets a closed stderr
        res = subprocess.run(_blendrig("info", bad), stdout=subprocess.PIPE, stderr=write, timeout=120)
    finally:
        os.close(write)
    assert res.returncode == 2 and res.stdout == b""


# ------------------------------------------------------------------ issue 11 / 12: info, render, eval
def test_info_lists_every_mesh_material_texture_skin_and_animation(cli, tmp_path):
    from blendrig.testing.avatar import AVATAR_JOINTS, AVATAR_MESHES, build_avatar

    avatar = build_avatar(tmp_path / "a.glb")
    code, out, err = cli("info", avatar, "--json")
    assert code == 0, err
    s = last_json(out)["scene"]
    assert [m["name"] for m in s["meshes"]] == list(AVATAR_MESHES)
    assert [(m["name"], m["targets"], m["skinned"], m["in_rig"]) for m in s["meshes"]][:2] == [
        ("Head", 5, True, True), ("Teeth", 1, True, False)]
    assert [m["skinned"] for m in s["meshes"]][4:] == [True, False]  # Body skinned, Hair not
    assert [m["name"] for m in s["materials"]] == ["Skin", "Teeth", "Eye", "Outfit", "Hair"]
    assert [(i["mime"], i["width"], i["decodable"]) for i in s["images"]] == [("image/png", 64, True), ("image/jpeg", 64, True)]
    assert s["skins"][0]["joint_names"] == list(AVATAR_JOINTS) and s["units"] == "m"
    assert [(a["name"], a["paths"]) for a in s["animations"]] == [("Idle", {"rotation": 1}), ("Talk", {"weights": 1})]
    code, out, _ = cli("info", avatar)
    assert code == 0
    for line in ("  Hair           93 v", "no targets, skinned  [Outfit]", "skeleton      Armature: 6 joints",
                 "textures      2: iris (image/png, 64x64)", "animation     Idle: 1.000 s"):
        assert line in out, out


def test_info_reports_a_broken_animation_as_an_error(cli, face, tmp_path):
    from blendrig.io.gltf.container import read_container, write_glb
    from blendrig.io.gltf.write import write_gltf

    path = write_gltf(face, tmp_path / "a.glb", animation=Animation([0.0, 1.0], np.zeros((2, face.K)), face.names))
    doc, bufs = read_container(path)
    doc["animations"][0]["samplers"][0]["output"] = 999
    write_glb(tmp_path / "broken.glb", doc, bufs[0])
    for argv in (("info", tmp_path / "broken.glb"), ("eval", tmp_path / "broken.glb", tmp_path / "broken.glb", "-o", tmp_path / "f.npz")):
        code, out, err = cli(*argv)
        assert code == 2, (argv, out, err)
        assert_one_line_error(err)
        assert "broken.glb: accessors index" in err or "refers to accessors[999]" in err, err


def test_render_writes_jpeg_for_jpg_and_refuses_other_suffixes(cli, face_npz, tmp_path):
    from PIL import Image

    for name in ("still.jpg", "still.jpeg"):
        code, _, err = cli("render", face_npz, "-o", tmp_path / name, "--size", "48")
        assert code == 0, err
        with Image.open(tmp_path / name) as im:
            assert im.format == "JPEG" and im.size == (48, 48)
    code, _, err = cli("render", face_npz, "-o", tmp_path / "still.webp")
    assert code == 2 and not (tmp_path / "still.webp").exists()
    assert_one_line_error(err)
    assert ".png, .jpg, .jpeg" in err


def test_eval_fps_beyond_memory_is_a_user_error(cli, face_npz, take_csv, tmp_path):
    """A 1.3 s take at 1e9 fps asks for tens of GB: refused before allocating (Animation.resample's
    documented memory limit), one line that says how to raise it."""
    code, _, err = cli("eval", face_npz, take_csv, "-o", tmp_path / "f.npz", "--fps", "1e9")
    assert code == 2, err
    assert_one_line_error(err)
    assert "memory limit" in err and "--max-memory" in err and not (tmp_path / "f.npz").exists()


def test_eval_and_convert_glb_keep_the_source(cli, face, take_csv, tmp_path):
    """glb in, glb out: the source's extra node and material survive eval and convert."""
    from blendrig.io.gltf.container import read_container, write_glb
    from blendrig.io.gltf.write import write_gltf

    path = write_gltf(face, tmp_path / "f.glb")
    doc, bufs = read_container(path)
    doc["materials"] = [{"name": "skin", "pbrMetallicRoughness": {"baseColorFactor": [1, 0.8, 0.7, 1]}}]
    doc["meshes"][0]["primitives"][0]["material"] = 0
    doc["nodes"].append({"name": "prop", "translation": [0, 1, 0], "extras": {"keep": True}})
    doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
    write_glb(path, doc, bufs[0])
    for argv in (("eval", path, take_csv, "-o", tmp_path / "e.glb"), ("convert", path, tmp_path / "e.glb", "--names", "livelink")):
        code, _, err = cli(*argv)
        assert code == 0, err
        d1, _ = read_container(tmp_path / "e.glb")
        assert d1["materials"] == doc["materials"] and d1["nodes"] == doc["nodes"]
    assert blendrig.load(tmp_path / "e.glb").names == ("JawOpen", "EyeBlinkLeft", "EyeBlinkRight")
