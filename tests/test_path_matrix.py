"""The path matrix (issue 26, item 7): inputs x commands x outputs. For every cell, each part of
the input (weights, channels, rate, units; for a scene its meshes, materials, textures and
animations) is in the output, or the command printed one line naming what it dropped.

The matrix is :data:`MATRIX`, one row per cell: a new command or format is one row. The table
is printed in the test log (``-s`` or the captured output of ``test_the_matrix_table``), and
each cell prints its verdict per part. Not here yet: USD outputs, transfer, the viewer's export
(other parts of the issue).
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import blendrig
from blendrig.animation import Animation
from blendrig.animation.keys import channel_kind
from blendrig.animation.rotations import group_of, rotation_matrices
from blendrig.rig import Rig

pytestmark = pytest.mark.slow  # facecap and the real take in ~40 cells: tens of seconds


@dataclass(frozen=True)
class Cell:
    input: str        # a key of the inputs fixture
    command: str      # the blendrig command
    output: str       # the output's suffix, or "/" for a folder
    rig: str = ""     # the rig argument: "facecap", "grid" (a .npz in cm), "grid.glb"
    parts: tuple = ("weights", "channels", "rate", "units")


#: inputs x commands x outputs. Inputs: "livelink.csv" (the real Live Link take, 90 frames, with a
#: planted head turn and its own eye channels), "take.glb" (that take baked into facecap: node
#: channels), "take_cm.npz" (a solve-style take in cm: HeadX/Y/Z and angles), "frames.npz" (a
#: planted OBJ-set performance seen through head motion, in cm), "facecap.glb" (a scene: meshes,
#: material, texture, animations), "objset/" (an OBJ set: neutral and targets), "video/" (the
#: sample rig rendered with a planted head turn, a folder of frames: `capture --images`; the
#: sample rig through the fit driver, facecap through MediaPipe's scores).
SCENE = ("meshes", "materials", "textures", "animations")
MATRIX = [
    Cell("livelink.csv", "eval", ".glb", "facecap"),
    Cell("livelink.csv", "eval", ".gltf", "facecap"),
    Cell("livelink.csv", "eval", ".npz", "facecap"),
    Cell("livelink.csv", "eval", "/", "facecap"),
    Cell("livelink.csv", "simplify", ".npz"),
    Cell("livelink.csv", "simplify", ".csv"),
    Cell("livelink.csv", "simplify", ".glb", "facecap"),
    Cell("livelink.csv", "simplify", ".gltf", "facecap"),
    Cell("take_cm.npz", "eval", ".glb", "objset"),
    Cell("livelink.csv", "retarget", ".csv", "facecap"),
    Cell("livelink.csv", "retarget", ".npz", "facecap"),
    Cell("livelink.csv", "convert", ".npz"),
    Cell("livelink.csv", "convert", ".csv"),
    Cell("take.glb", "eval", ".glb", "facecap"),
    Cell("take.glb", "simplify", ".glb", "facecap"),
    Cell("take.glb", "simplify", ".npz"),
    Cell("take.glb", "eval", ".gltf", "facecap"),
    Cell("take.glb", "retarget", ".npz", "facecap"),
    Cell("take.glb", "convert", ".csv"),
    Cell("take_cm.npz", "eval", ".glb", "grid.glb"),
    Cell("take_cm.npz", "eval", ".npz", "grid"),
    Cell("take_cm.npz", "simplify", ".npz"),
    Cell("take_cm.npz", "simplify", ".csv"),
    Cell("take_cm.npz", "retarget", ".csv", "grid"),
    Cell("take_cm.npz", "convert", ".csv"),
    Cell("take_cm.npz", "convert", ".npz"),
    Cell("frames.npz", "solve", ".csv", "objset"),
    Cell("frames.npz", "solve", ".npz", "objset"),
    Cell("frames.npz", "solve", ".glb", "objset"),
    Cell("livelink.csv", "batch eval", ".glb", "facecap"),
    Cell("livelink.csv", "batch eval", ".npz", "facecap"),
    Cell("frames.npz", "batch solve", ".csv", "objset"),
    Cell("video/", "capture", ".csv", "sample"),
    Cell("video/", "capture", ".npz", "sample"),
    Cell("video/", "capture", ".glb", "sample"),
    Cell("video/", "capture", ".glb", "facecap"),
    Cell("facecap.glb", "convert", ".gltf", parts=SCENE),
    Cell("facecap.glb", "convert", ".npz", parts=SCENE),
    Cell("facecap.glb", "convert", "/", parts=SCENE),
    Cell("objset/", "convert", ".glb", parts=("meshes", "targets", "units")),
    Cell("objset/", "convert", ".npz", parts=("meshes", "targets", "units")),
]


def _table() -> str:
    head = f"{'input':<14}{'command':<13}{'output':<8}{'rig':<10}parts"
    rows = [f"{c.input:<14}{c.command:<13}{c.output:<8}{c.rig or '-':<10}{', '.join(c.parts)}" for c in MATRIX]
    return "\n".join([head, "-" * len(head)] + rows)


def test_the_matrix_table(capsys):
    with capsys.disabled():
        print("\npath matrix (inputs x commands x outputs; each part kept, or named in one line):")
        print(_table())
    assert len({(c.input, c.command, c.output, c.rig) for c in MATRIX}) == len(MATRIX)


# --------------------------------------------------------------------------- the inputs
#: the cell's rigs by name (set per cell: the capture check reads its rig's target count)
RIGS: dict = {}


def _grid_rig(nx=7, ny=6, K=3, seed=2, units="cm") -> Rig:
    """A bumpy grid with depth, K random targets; vertices 0..11 move with the head only."""
    from blendrig.geometry import triangulate

    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(-1, 1, ny))
    x, y = X.ravel(), Y.ravel()
    neutral = np.stack([x, y, 0.3 * np.sin(3 * x) * np.cos(2 * y)], axis=1)
    quads = [(j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i)
             for j in range(ny - 1) for i in range(nx - 1)]
    faces, poly = triangulate(quads)
    deltas = rng.normal(scale=0.1, size=(K, neutral.shape[0], 3))
    deltas[:, :12] = 0
    return Rig(neutral, deltas, tuple(f"t{k}" for k in range(K)), faces, polygon_ids=poly, units=units)


def _run(*argv) -> tuple[int, str, str]:
    from blendrig.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, livelink_csv, facecap_glb):
    d = tmp_path_factory.mktemp("matrix")
    real = blendrig.load_weights(livelink_csv, names_style="livelink")
    n = 90
    t = real.times[:n]
    ch = {k: np.asarray(v[:n]) for k, v in real.channels.items()}
    ch.update(HeadYaw=0.25 * np.sin(2 * t), HeadPitch=0.1 * np.cos(3 * t), HeadRoll=0.08 * np.sin(5 * t))
    from blendrig.io.csv import write_weights_csv

    ll = write_weights_csv(Animation(t, real.weights[:n], real.names, ch), d / "livelink.csv", style="livelink")
    code, _, err = _run("eval", facecap_glb, ll, "-o", d / "take.glb")
    assert code == 0, err
    grid = _grid_rig()
    rng = np.random.default_rng(5)
    T = 24
    tt = np.arange(T) / 24
    W = rng.uniform(0, 1, (T, grid.K))
    cm = {"HeadYaw": 0.2 * np.sin(4 * tt), "HeadPitch": 0.1 * tt, "HeadRoll": -0.1 * tt,
          "HeadX": 1.5 * np.sin(3 * tt), "HeadY": 0.5 * tt, "HeadZ": np.zeros(T)}
    take_cm = blendrig.save_weights(Animation(tt, W, grid.names, cm, units="cm"), d / "take_cm.npz")
    objset = blendrig.save(grid, d / "objset")
    R = rotation_matrices(cm["HeadYaw"], cm["HeadPitch"], cm["HeadRoll"])
    shift = np.stack([cm["HeadX"], cm["HeadY"], cm["HeadZ"]], axis=1)
    frames = np.einsum("tij,tvj->tvi", R, blendrig.evaluate(grid, W)) + shift[:, None]
    np.savez(d / "frames.npz", frames=frames, times=tt)
    (objset / "rigid.txt").write_text("\n".join(map(str, range(12))) + "\n")
    return {"dir": d, "livelink.csv": ll, "take.glb": d / "take.glb", "take_cm.npz": take_cm,
            "frames.npz": d / "frames.npz", "facecap.glb": facecap_glb, "objset/": objset,
            "rigs": {"facecap": facecap_glb, "grid": blendrig.save(grid, d / "grid.npz"),
                     "grid.glb": blendrig.save(grid, d / "grid.glb"), "objset": objset},
            "truth": {"frames.npz": Animation(tt, W, grid.names, cm, units="cm")}, "grid": grid}


@pytest.fixture(scope="module")
def video(inputs, request):
    """Frames of the sample rig with a planted head turn (yaw, pitch and roll), as PNG files."""
    request.getfixturevalue("capture_extra")
    from PIL import Image

    from blendrig.capture.planted import planted_take
    from blendrig.data import sample_rig, sample_session

    take = planted_take(sample_rig(), sample_session(), fps=4.0, seconds=3.0, start=5.0, size=224,
                        yaw=12.0, pitch=8.0, roll=8.0, periods=(3.0, 2.5), roll_period=3.5)
    d = inputs["dir"] / "video"
    d.mkdir(exist_ok=True)
    for i, im in enumerate(take.images):
        Image.fromarray(im).save(d / f"frame_{i:03d}.png")
    h = take.images.shape[1]
    fov = float(np.degrees(2 * np.arctan(h / 2 / take.intrinsics.fy)))
    truth = Animation(take.times, take.weights, sample_rig().names,
                      dict(zip(("HeadYaw", "HeadPitch", "HeadRoll"), take.angles.T)))
    return {"dir": d, "fov": fov, "truth": truth}


def _argv(cell: Cell, inputs, out: Path) -> list:
    src = inputs.get(cell.input)
    rig = inputs["rigs"].get(cell.rig)
    c = cell.command
    if c == "eval":
        return ["eval", rig, src, "-o", out]
    if c == "simplify":
        return ["simplify", src, "-o", out] + (["--rig", rig] if rig else [])
    if c == "retarget":
        return ["retarget", src, "--to", rig, "-o", out]
    if c == "convert":
        return ["convert", src, out]
    if c == "solve":
        return ["solve", rig, src, "-o", out, "--rigid", "--rigid-vertices", Path(rig) / "rigid.txt"]
    if c.startswith("batch "):
        cmd = c.split()[1]
        manifest = out.parent / "manifest.csv"
        if cmd == "eval":
            manifest.write_text(f"rig,weights,output\n{rig},{src},{out}\n")
        else:
            manifest.write_text(f"rig,frames,output,options\n{rig},{src},{out},--rigid --rigid-vertices "
                                f"{Path(rig) / 'rigid.txt'}\n")
        return ["batch", cmd, manifest, "--workers", "1"]
    if c == "capture":
        v = inputs["video"]
        rig_args = ["--sample", "--driver", "fit", "--camera-fov", f"{v['fov']:.6f}"] if cell.rig == "sample" \
            else ["--rig", rig, "--driver", "arkit"]
        return ["capture", "--images", v["dir"], "--fps", "4", *rig_args, "-o", out]
    raise AssertionError(c)


# --------------------------------------------------------------------------- the checks
def _noted(err: str, *words) -> str | None:
    """The one stderr line that names one of ``words`` as not kept, else None."""
    lines = [ln for ln in err.splitlines() if any(w in ln for w in words)
             and any(k in ln for k in ("not written", "not applied", "not kept", "no units", "holds no",
                                       "not shown", "dropped", "only"))]
    return lines[0] if lines else None


def _take_of(path: Path):
    if path.suffix.lower() in (".csv", ".npz", ".glb", ".gltf"):
        from blendrig.io.npz import load_npz, npz_kind

        if path.suffix.lower() == ".npz" and npz_kind(load_npz(path)) != "animation":
            return None
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return blendrig.load_weights(path)
    return None


def _source_take(cell: Cell, inputs):
    if cell.input == "video/":
        return inputs["video"]["truth"]
    if cell.input in inputs["truth"]:
        return inputs["truth"][cell.input]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return blendrig.load_weights(inputs[cell.input])


def _check_take_part(part, cell, src, out_path, take, err) -> str:
    gltf = out_path.suffix.lower() in (".glb", ".gltf")
    if part == "weights":
        if take is None:  # frames: the weights are applied to the rig's vertices
            from blendrig.io.sequence import load_sequence

            seq = load_sequence(out_path)
            assert seq.T == src.T, (seq.T, src.T)
            return "applied (frames)"
        from blendrig.names import map_names

        if cell.command == "capture":  # a capture's own curves: one per target of its rig
            rig = blendrig.load(cell_rig) if (cell_rig := RIGS.get(cell.rig)) else None
            assert take.T == src.T and take.K == (rig.K if rig is not None else src.K)
            return "kept (the rig's curves)"
        m = map_names(src.names, take.names)
        assert not m.unmatched_source, m.unmatched_source
        want = np.clip(np.asarray(m.apply(src.weights)), 0, 1)
        mine = np.clip(take.select(m.target).sample(src.times), 0, 1)
        tol = 0.011 if cell.command in ("simplify",) else 2e-3
        assert np.abs(mine - want).max() <= tol, np.abs(mine - want).max()
        return "kept"
    if part == "rate":
        if take is None:
            return "kept (frames)"
        assert abs(take.times[0] - src.times[0]) < 1e-5 and abs(take.times[-1] - src.times[-1]) < 1e-4
        if cell.command != "simplify":
            assert take.T == src.T
        return "kept"
    if part == "units":
        if src.units is None:
            return "n/a"
        if take is not None and take.units == src.units:
            return "kept"
        if take is None:  # frames: the units are the translation channels', which frames do not hold
            assert _noted(err, "Head"), err
            return "with the channels (noted)"
        if gltf:
            from blendrig.rig import UNITS

            tx = [k for k in take.channels if k.endswith(".translation.x")]
            if "HeadX" in src.channels and tx:  # the head node moves by HeadX, in metres
                moved = float(np.ptp(take.sample_channels(src.times)[tx[0]]))
                want = float(np.ptp(src.channels["HeadX"])) * UNITS[src.units]
                assert moved == pytest.approx(want, rel=1e-3), (moved, want)
                return "metres (glTF), checked"
            if "HeadX" in src.channels:  # no head node moved: the units went with the channels
                assert _noted(err, "Head", "HeadX"), err
                return "with the channels (noted)"
            return "metres (glTF)"
        line = _noted(err, "units", src.units)
        assert line, f"{cell}: the take's units {src.units} are lost silently"
        return "noted"
    if part == "channels":
        if not src.channels:
            return "n/a"
        missing = []
        node_rot = {k.rsplit(".", 2)[0] for k in (take.channels if take is not None else {}) if ".rotation." in k}
        node_tr = {k.rsplit(".", 2)[0] for k in (take.channels if take is not None else {}) if ".translation." in k}
        groups = {group_of(c) for c in src.channels} - {None}
        for c, v in src.channels.items():
            if take is not None and c in take.channels and cell.command == "capture":
                # measured, not copied: the planted turn is recovered (same sign, same shape)
                r = np.corrcoef(take.sample_channels(src.times)[c], v)[0, 1]
                assert r > 0.7, (c, r)
                continue
            if take is not None and c in take.channels:
                tol = 5e-3 if channel_kind(c) == "angle" else 2e-3 * max(float(np.ptp(v)), 1.0)
                assert np.abs(take.sample_channels(src.times)[c] - v).max() <= tol, c
                continue
            if gltf and take is not None and group_of(c) is not None:
                want = node_tr if c in ("HeadX", "HeadY", "HeadZ") else node_rot
                if len(want) >= (1 if c in ("HeadX", "HeadY", "HeadZ") else len(groups)):
                    continue
            missing.append(c)
        if not missing:
            return "kept"
        names = set(missing) | {group_of(c) for c in missing} - {None}
        line = _noted(err, *names)
        assert line, f"{cell}: channels {missing} are lost silently (stderr: {err!r})"
        return "noted"
    raise AssertionError(part)


def _check_scene_part(part, cell, inputs, out_path, err) -> str:
    import warnings

    from blendrig.io.gltf_info import describe_gltf

    src = inputs[cell.input]
    if part in ("targets", "units", "meshes") and cell.input == "objset/":
        rig = blendrig.load(src)
        back = blendrig.load(out_path)
        if part == "meshes":
            assert back.V == rig.V and back.M == rig.M
        elif part == "targets":
            assert sorted(back.names) == sorted(rig.names)
            np.testing.assert_allclose(back.deltas[[back.index(n) for n in rig.names]], rig.deltas, atol=1e-5 * 100)
        else:
            return "kept" if back.units == rig.units else (_noted(err, "units") and "noted")
        return "kept"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d_in = describe_gltf(Path(src))
        d_out = describe_gltf(out_path) if out_path.suffix.lower() in (".glb", ".gltf") else None
    key = {"meshes": "meshes", "materials": "materials", "textures": "images", "animations": "animations"}[part]
    if d_out is not None and len(d_out[key]) == len(d_in[key]):
        return "kept"
    word = {"meshes": "mesh", "materials": "material", "textures": "texture", "animations": "animation"}[part]
    line = _noted(err, word)
    assert line, f"{cell}: the {part} of {Path(src).name} are lost silently"
    return "noted"


@pytest.mark.parametrize("cell", MATRIX, ids=[f"{c.input}-{c.command}-{c.output}" + (f"-{c.rig}" if c.rig else "") for c in MATRIX])
def test_every_part_is_kept_or_named(cell, inputs, capsys, request):
    d = inputs["dir"] / f"{cell.input.strip('/').replace('.', '_')}-{cell.command}"
    d.mkdir(exist_ok=True)
    out = d / ("out" + ("" if cell.output == "/" else cell.output))
    if cell.output == "/":
        out = d / "out_folder"
    if cell.input == "video/":
        inputs = {**inputs, "video": request.getfixturevalue("video")}
    RIGS.clear()
    RIGS.update(inputs["rigs"])
    code, stdout, err = _run(*_argv(cell, inputs, out), "--json")
    assert code == 0, err
    result = json.loads(stdout.strip().splitlines()[-1])
    if cell.command.startswith("batch "):
        assert result["failed"] == [], result
        report = json.loads(Path(result["report_json"]).read_text())
        lost = [w for t in report["takes"] for w in t["warnings"] if "not applied" in w or "not written" in w]
        if lost:  # the batch's own stderr says so in one line, the report has each take's notes
            assert len([ln for ln in err.splitlines() if "do not hold everything" in ln]) == 1, err
        err += "\n".join(w for t in report["takes"] for w in t["warnings"])
    verdicts = {}
    if cell.parts == SCENE or cell.input == "objset/":
        for part in cell.parts:
            verdicts[part] = _check_scene_part(part, cell, inputs, out, err)
    else:
        src = _source_take(cell, inputs)
        take = _take_of(out)
        for part in cell.parts:
            verdicts[part] = _check_take_part(part, cell, src, out, take, err)
    with capsys.disabled():
        print(f"\n  {cell.input:<14}{cell.command:<13}{cell.output:<8}{cell.rig or '-':<10}"
              + ", ".join(f"{p}: {v}" for p, v in verdicts.items()))
