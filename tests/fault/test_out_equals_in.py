"""An output that is an input is refused, for every command and every pair of its options.

:data:`PATHS` lists, per command, its input and output options and a command line that parses.
A command (or a path option) without an entry fails :func:`test_every_command_is_in_the_table`,
so a new one cannot slip past the check. Each refused run must exit 2 with one line, change no
file and leave nothing behind; ``--force`` writes anyway.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

import blendrig
from blendrig.cli import COMMANDS, build_parser
from blendrig.cli._paths import _roles

# command -> (inputs {dest: placeholder}, outputs {dest: placeholder}, argv template). The
# placeholders name the files of the `files` fixture; {dest} in the template is the value.
PATHS = {
    "info": ({"rig": "face.npz", "match_rig": "face.npz"}, {}, "info {rig}"),
    "convert": ({"input": "face.npz", "presets": "take.csv"}, {"output": "out.vrm"},
                "convert {input} {output} --presets {presets}"),
    # the same command with OUT given as -o (a second form of one parser: see _forms)
    "convert -o": ({"input": "face.npz", "presets": "take.csv"}, {"output_opt": "out.vrm"},
                   "convert {input} -o {output_opt} --presets {presets}"),
    "corrective add": ({"rig": "face.npz", "sculpt": "rigid.txt"}, {"output": "out.npz"},
                       "corrective add {rig} --pose t0=1 --sculpt {sculpt} -o {output}"),
    "corrective bake": ({"rig": "face.npz"}, {"output": "out.npz"}, "corrective bake {rig} -o {output}"),
    "eval": ({"rig": "face.npz", "weights": "take.csv"}, {"output": "out.npz"},
             "eval {rig} {weights} -o {output}"),
    "render": ({"rig": "face.npz", "weights": "take.csv"}, {"output": "out.png"},
               "render {rig} --weights {weights} -o {output}"),
    "solve": ({"rig": "face.npz", "frames": "frames.npz", "markers": "markers.txt",
               "rigid_vertices": "rigid.txt"},
              {"output": "w.csv", "per_frame": "pf.csv"},
              "solve {rig} {frames} -o {output} --markers {markers} --rigid --rigid-vertices "
              "{rigid_vertices} --per-frame {per_frame}"),
    "solve-landmarks": ({"rig": "face.npz", "points": "points.npz"}, {"output": "w.csv"},
                        "solve-landmarks {rig} {points} -o {output} --weak-perspective"),
    "select": ({"expressions": "frames.npz"}, {"output": "bases.npz", "report": "rep"},
               "select {expressions} -o {output} --report {report}"),
    "personalize": ({"template": "face.npz", "capture": "frames.npz", "capture_weights": "take.csv",
                     "retarget": "take2.csv"},
                    {"output": "me.npz", "report": "prep"},
                    "personalize --template {template} --capture {capture} --capture-weights "
                    "{capture_weights} --retarget {retarget} -o {output} --report {report}"),
    "capture": ({"video": "frames.npz", "images": "markers.txt", "rig": "face.npz", "model": "points.npz",
                 "map": "rigid.txt", "tracker": "take2.csv",
                 "calibration": "take.csv"},
                {"output": "w.csv", "livelink": "ll.csv", "preview": "prev", "recover": "w2.csv"},
                "capture --video {video} --images {images} --rig {rig} --model {model} --map {map} "
                "--tracker {tracker} -o {output} --livelink {livelink} --preview {preview} --recover {recover} "
                "--calibration {calibration}"),
    "record": ({"rig": "face.npz"}, {"output": "w.csv"}, "record --vmc --rig {rig} -o {output}"),
    "play": ({"take": "take.csv"}, {}, "play {take} --vmc"),
    "transfer": ({"source": "face.npz", "target_neutral": "face.npz", "markers": "markers.txt"},
                 {"output": "out.npz", "report": "trep"},
                 "transfer --source {source} --target-neutral {target_neutral} --markers {markers} "
                 "-o {output} --report {report}"),
    "rig-from-examples": ({"generic": "face.npz", "neutral": "face.npz", "examples": "scans", "weights": "take.csv"},
                          {"output": "out.npz"},
                          "rig-from-examples --generic {generic} --neutral {neutral} --examples {examples} "
                          "--weights {weights} -o {output}"),
    "retarget": ({"weights": "take.csv", "rig": "face.npz", "map": "take2.csv", "cloning_poses": "take.csv"},
                 {"output": "w.csv", "report": "rrep"},
                 "retarget {weights} --to {rig} --map {map} --cloning-poses {cloning_poses} {map} "
                 "-o {output} --report {report}"),
    "analyze": ({"rig": "face.npz", "animation": "take.csv"}, {"report": "arep"},
                "analyze {rig} --animation {animation} --report {report}"),
    "discover": ({"sequence": "frames.npz", "mesh": "face.npz"}, {"output": "found.npz", "report": "drep"},
                 "discover {sequence} --mesh {mesh} -k 2 -o {output} --report {report}"),
    "jaw": ({"rig": "face.npz"}, {"output": "out.glb"}, "jaw {rig} --bone Jaw --driver t0 --degrees 20 -o {output}"),
    "compress": ({"rig": "face.npz"}, {"output": "small.npz", "factors": "f.npz"},
                 "compress {rig} -o {output} --factors {factors}"),
    "simplify": ({"weights": "take.csv", "rig": "face.npz"}, {"output": "keys.npz"},
                 "simplify {weights} --rig {rig} -o {output}"),
    "view": ({"rig": "face.npz", "animation": "take.csv", "compare": "face.npz", "compare_frames": "frames.npz",
              "prior": "take2.csv"},
             {"save": "out.npz"},
             "view {rig} --animation {animation} --compare {compare} --compare-frames {compare_frames} "
             "--prior {prior} --save {save} --no-open"),
    "batch": ({"manifest": "take.csv"}, {"state": "brep"}, "batch solve {manifest} --state {state}"),
    "demo": ({}, {"output": "demo-out"}, "demo -o {output}"),
}


@pytest.fixture
def files(tmp_path, make_rig):
    rig = make_rig(nx=6, ny=5, K=3, seed=1, units="cm")
    blendrig.save(rig, tmp_path / "face.npz")
    t = np.arange(10) / 30
    w = np.random.default_rng(0).uniform(0, 0.5, (10, rig.K))
    blendrig.save_weights(blendrig.Animation(t, w, rig.names), tmp_path / "take.csv")
    blendrig.save_weights(blendrig.Animation(t, w, rig.names), tmp_path / "take2.csv")
    from blendrig.evaluate import evaluate
    from blendrig.io.sequence import Sequence, save_sequence

    save_sequence(Sequence(evaluate(rig, w), t, w, rig.names), tmp_path / "frames.npz")
    (tmp_path / "markers.txt").write_text("0 1 2 3 4 5 6 7\n")
    (tmp_path / "scans").mkdir()
    (tmp_path / "rigid.txt").write_text("0 1 2 3\n")
    np.savez(tmp_path / "points.npz", points=np.zeros((2, 4, 2)), vertex_ids=np.arange(4))
    return tmp_path


def _tree(root) -> dict:
    """Every file under ``root`` and the hash of its bytes."""
    out = {}
    for here, _, names in os.walk(root):
        for n in names:
            p = os.path.join(here, n)
            out[os.path.relpath(p, root)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


def _argv(command: str, files, values: dict) -> list[str]:
    inputs, outputs, template = PATHS[command]
    names = {**inputs, **outputs, **values}
    return [w.format(**{k: files / v for k, v in names.items()}) for w in template.split()]


def _parsers(command: str) -> dict:
    """``command``'s parser, or one per sub-command when the command is only a group of them
    ("corrective add", "corrective bake")."""
    sub = build_parser(command)._subparsers._group_actions[0].choices[command]
    if sub._subparsers is None or any(_roles(sub)):
        return {command: sub}
    return {f"{command} {name}": p for name, p in sub._subparsers._group_actions[0].choices.items()}


def _forms(name: str) -> list:
    """The table's entries for one parser: ``name`` and its other forms ("convert -o")."""
    return [v for k, v in PATHS.items() if k == name or k.startswith(name + " -")]


def test_every_command_is_in_the_table():
    for command in COMMANDS:
        for name, parser in _parsers(command).items():
            forms = _forms(name)
            assert forms, f"`{name}` has no entry in PATHS: list its input and output options"
            ins, outs = _roles(parser)
            assert {a.dest for a in ins} == set().union(*(set(f[0]) for f in forms)), name
            assert {a.dest for a in outs} == set().union(*(set(f[1]) for f in forms)), name


PAIRS = [(c, o, i) for c, (ins, outs, _) in PATHS.items() for o in outs for i in ins]


@pytest.mark.parametrize("command,output,input", PAIRS)
def test_an_output_that_is_an_input_is_refused(command, output, input, files, cli, tally):
    before = _tree(files)
    argv = _argv(command, files, {output: PATHS[command][0][input]})
    code, out, err = cli(*argv)
    tally("out=in refused", "cases")
    changed = _tree(files) != before
    if changed:
        tally("out=in refused", "overwritten")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    # a report folder named like an input file is refused as "a file of that name exists"
    assert ("destroy the input" in err or "a file of that name exists; give a folder" in err) \
        and f"{PATHS[command][0][input]}" in err, err
    assert not changed
    tally("out=in refused", "exit2")


LINKS = [("hard link", os.link), ("symbolic link", os.symlink)]


@pytest.mark.parametrize("how,link", LINKS)
def test_a_link_to_an_input_is_the_input(how, link, files, cli, tally):
    link(files / "frames.npz", files / "alias.npz")
    before = _tree(files)
    code, out, err = cli("solve", files / "face.npz", files / "frames.npz", "-o", files / "alias.npz")
    tally("out=in link", "cases")
    assert code == 2 and "same file" in err and _tree(files) == before, err
    tally("out=in link", "exit2")


def test_a_folder_output_that_contains_an_input(files, cli, tally, make_rig):
    """A report folder holding the input, an output folder holding it, and an output that would
    replace the target folder of an OBJ rig given by its neutral file."""
    blendrig.save(make_rig(nx=5, ny=4, K=2), files / "scans")
    cases = [
        ["select", files / "frames.npz", "-o", files / "b.npz", "--report", files],
        ["convert", files / "scans" / "neutral.obj", files],
        ["eval", files / "scans" / "neutral.obj", files / "take.csv", "-o", files / "scans" / "expressions"],
        ["eval", files / "scans", files / "take.csv", "-o", files / "scans"],
    ]
    for argv in cases:
        before = _tree(files)
        code, out, err = cli(*argv)
        tally("out=in folder", "cases")
        assert code == 2 and len(err.strip().splitlines()) == 1 and "destroy the input" in err, (argv, err)
        assert _tree(files) == before
        tally("out=in folder", "exit2")


def test_force_writes_anyway_and_two_outputs_must_differ(files, cli):
    code, out, err = cli("convert", files / "face.npz", files / "face.npz", "--force")
    assert code == 0, err
    assert blendrig.load(files / "face.npz").K == 3
    code, _, err = cli("solve", files / "face.npz", files / "frames.npz", "-o", files / "w.csv",
                       "--per-frame", files / "w.csv")
    assert code == 2 and "is the same path as --output" in err, err
    assert not (files / "w.csv").exists()
