"""The path matrix (issue 26, item 7): inputs x commands x outputs. For every cell, each part of
the input (weights, channels, rate, units; for a scene its meshes, materials, textures and
animations) is in the output, or the command printed one line naming what it dropped.

The matrix is :data:`MATRIX`, one row per cell: a new command or format is one row. The table
is printed in the test log (``-s`` or the captured output of ``test_the_matrix_table``), and
each cell prints its verdict per part. USD outputs are read back with blendrig's readers and
usd-core's own API (meshes, UsdPreviewSurface materials, their texture files resolved, the
UsdSkel skeleton and skin weights, the SkelAnimation); the viewer's export is called through the
viewer's session API (:meth:`blendrig.viewer.Session.write`), as the page's download does.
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
#: the synthetic avatar's whole scene: with its skeleton and skin weights
AVATAR = ("meshes", "materials", "textures", "skeleton", "skin", "animations", "units")
#: a transfer's new rig: the scan's mesh, the source's targets, the scan's units
TRANSFER = ("meshes", "targets", "units")
#: Inputs added for the avatar and the scan: "avatar.glb" (the synthetic skinned avatar with eyes
#: and eye-look shapes that turn them, textures, two animations), "scan_mm.ply" (the avatar's
#: face 1.05 times larger, in millimetres, as a PLY scan), "avatar.usdc" (the avatar's USD scene). Rigs: "avatar" (that glb) and
#: "avatar.npz" (its face rig alone). Commands: "transfer" (--source RIG --target-neutral the
#: scan), "view export" (the page's "rig" glb download) and "view session" (its "session" glb).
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
    # the avatar: its whole scene into USD, glTF, a rig npz, a folder; the viewer's exports
    Cell("avatar.glb", "convert", ".usdc", parts=AVATAR),
    Cell("avatar.glb", "convert", ".usda", parts=AVATAR),
    Cell("avatar.glb", "convert", ".usdz", parts=AVATAR),
    Cell("avatar.glb", "convert", ".gltf", parts=AVATAR),
    Cell("avatar.glb", "convert", ".npz", parts=AVATAR),
    Cell("avatar.glb", "convert", "/", parts=AVATAR),
    Cell("avatar.usdc", "convert", ".npz", parts=AVATAR),
    Cell("avatar.usdc", "convert", ".glb", parts=AVATAR),
    Cell("avatar.glb", "view export", ".glb", parts=AVATAR),
    Cell("avatar.glb", "view session", ".glb", parts=AVATAR),
    # a take onto the avatar: its scene with the take, as glb and every USD flavour
    Cell("livelink.csv", "eval", ".glb", "avatar"),
    Cell("livelink.csv", "eval", ".usdc", "avatar"),
    Cell("livelink.csv", "eval", ".usda", "avatar"),
    Cell("livelink.csv", "eval", ".usdz", "avatar"),
    Cell("livelink.csv", "simplify", ".usda", "avatar"),
    Cell("livelink.csv", "simplify", ".usdc"),
    Cell("livelink.csv", "retarget", ".usdz", "avatar"),
    Cell("livelink.csv", "retarget", ".usdc", "avatar"),
    Cell("livelink.csv", "convert", ".usdc"),
    Cell("livelink.csv", "batch eval", ".usdc", "avatar"),
    Cell("take.glb", "convert", ".usda"),
    Cell("take_cm.npz", "eval", ".usda", "grid"),
    Cell("take_cm.npz", "simplify", ".usdz"),
    Cell("take_cm.npz", "convert", ".usda"),
    Cell("frames.npz", "solve", ".usdc", "objset"),
    Cell("video/", "capture", ".usdc", "sample"),
    # a PLY scan in mm: transfer from the avatar (its scene does not go to the new character:
    # named) and from its face rig alone
    Cell("scan_mm.ply", "transfer", ".glb", "avatar", parts=TRANSFER + AVATAR[1:-1]),
    Cell("scan_mm.ply", "transfer", ".usdc", "avatar", parts=TRANSFER + AVATAR[1:-1]),
    Cell("scan_mm.ply", "transfer", ".npz", "avatar.npz", parts=TRANSFER),
    Cell("scan_mm.ply", "transfer", ".usda", "avatar.npz", parts=TRANSFER),
    Cell("scan_mm.ply", "transfer", ".usdz", "avatar.npz", parts=TRANSFER),
    Cell("scan_mm.ply", "transfer", "/", "avatar.npz", parts=TRANSFER),
]


def _table() -> str:
    head = f"{'input':<14}{'command':<14}{'output':<8}{'rig':<12}parts"
    rows = [f"{c.input:<14}{c.command:<14}{c.output:<8}{c.rig or '-':<12}{', '.join(c.parts)}" for c in MATRIX]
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
    from blendrig.testing.avatar import build_avatar
    from blendrig.io.ply import write_ply

    avatar = build_avatar(d / "avatar.glb", eye_look=23.0)
    face = blendrig.load(avatar)
    write_ply(d / "scan_mm.ply", 1050.0 * face.neutral, face.faces)  # a bigger face, in millimetres
    return {"dir": d, "livelink.csv": ll, "take.glb": d / "take.glb", "take_cm.npz": take_cm,
            "frames.npz": d / "frames.npz", "facecap.glb": facecap_glb, "objset/": objset,
            "avatar.glb": avatar, "scan_mm.ply": d / "scan_mm.ply", "avatar.usdc": _avatar_usd(avatar),
            "rigs": {"facecap": facecap_glb, "grid": blendrig.save(grid, d / "grid.npz"),
                     "grid.glb": blendrig.save(grid, d / "grid.glb"), "objset": objset,
                     "avatar": avatar, "avatar.npz": blendrig.save(face, d / "avatar_face.npz")},
            "truth": {"frames.npz": Animation(tt, W, grid.names, cm, units="cm")}, "grid": grid}


def _avatar_usd(avatar: Path) -> Path | None:
    """The avatar written as a USD scene (every part of it: the convert cells check that), or
    None without usd-core (its cells then fail, or skip outside CI)."""
    try:
        from blendrig.io.usd.scene import write_usd_scene

        return write_usd_scene(avatar, avatar.with_suffix(".usdc")).path
    except ImportError:
        return None
    except blendrig.errors.MissingDependencyError:
        return None


@pytest.fixture(scope="module")
def video(inputs, request):
    """Frames of the sample rig with a planted head turn (yaw, pitch and roll), as PNG files."""
    request.getfixturevalue("capture_extra")
    from PIL import Image

    from blendrig.testing.planted_capture import planted_take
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
    if c == "transfer":
        return ["transfer", "--source", rig, "--target-neutral", src, "-o", out]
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


USD = (".usd", ".usda", ".usdc", ".usdz")


def _take_of(path: Path):
    if path.suffix.lower() in USD:  # the SkelAnimation's weights and blendrig:channel:* attributes
        from blendrig.io.usd import read_usd_animation

        return read_usd_animation(path)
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
        if m.unmatched_source:  # curves the rig has no target for: named in one line
            line = [ln for ln in err.splitlines() if "match no target" in ln]
            one = len(line) == 1 or cell.command.startswith("batch ")  # batch: its line and the record's
            assert line and one and all(n in line[-1] for n in m.unmatched_source[:3]), (m.unmatched_source, err)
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
    if part == "channels" and out_path.suffix.lower() in USD and src.channels:
        _check_usd_joints(cell, src, out_path, err)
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


def _check_usd_joints(cell, src, out_path, err) -> None:
    """A take's head written onto a USD scene turns its Head joint by the take's angle (in the
    SkelAnimation, as usd-core reads it); its eyes turn their joints or are named in one line."""
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(out_path))
    anims = [UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    moved = {str(j).rsplit("/", 1)[-1]: (a, i) for a in anims for i, j in enumerate(a.GetJointsAttr().Get() or [])}
    if not cell.rig:  # a take alone: its channels are blendrig:channel:* attributes (checked after)
        return
    if cell.rig not in ("avatar",):  # a rig without a scene: the channels are attributes (noted)
        assert _noted(err, "channel") or "blendrig:channel" in err or "holds the take's channels" in err, err
        return
    if {"HeadYaw", "HeadPitch", "HeadRoll"} <= set(src.channels):
        assert "Head" in moved, sorted(moved)
        a, i = moved["Head"]
        rate = stage.GetTimeCodesPerSecond()
        R = rotation_matrices(src.channels["HeadYaw"], src.channels["HeadPitch"], src.channels["HeadRoll"])
        want = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1))
        got = np.array([2 * np.arccos(min(1.0, abs(a.GetRotationsAttr().Get(float(t) * rate)[i].GetReal())))
                        for t in src.times])
        assert np.abs(got - want).max() < 0.02, np.abs(got - want).max()  # the turn's angle, any convention
    eyes = [g for g in ("LeftEye", "RightEye") if any(group_of(c) == g for c in src.channels)]
    unturned = [g for g in eyes if g not in moved]
    if unturned:
        assert _noted(err, *unturned), f"{cell}: the eyes' motion is lost silently ({err!r})"


def _usd_scene_facts(path: Path) -> dict:
    """What a USD stage holds, read with usd-core: mesh prims, materials, the texture files its
    UsdUVTexture shaders resolve to, the skeleton's joint names, skinned meshes (weights per
    vertex summing to 1) and the time samples of its SkelAnimation."""
    from pxr import Usd, UsdGeom, UsdShade, UsdSkel

    stage = Usd.Stage.Open(str(path))
    prims = list(stage.Traverse())
    tex = set()
    for p in prims:
        if p.IsA(UsdShade.Shader) and UsdShade.Shader(p).GetIdAttr().Get() == "UsdUVTexture":
            asset = UsdShade.Shader(p).GetInput("file").Get()
            assert asset is not None and asset.resolvedPath, f"{path.name}: texture {asset} does not resolve"
            tex.add(asset.resolvedPath)
    joints, skinned, samples = [], [], 0
    for p in prims:
        if p.IsA(UsdSkel.Skeleton):
            joints += [str(j).rsplit("/", 1)[-1] for j in UsdSkel.Skeleton(p).GetJointsAttr().Get()]
        if p.IsA(UsdSkel.Animation):
            a = UsdSkel.Animation(p)
            samples = max(samples, len(a.GetBlendShapeWeightsAttr().GetTimeSamples()),
                          len(a.GetRotationsAttr().GetTimeSamples()))
        if p.IsA(UsdGeom.Mesh):
            b = UsdSkel.BindingAPI(p)
            ji = b.GetJointIndicesPrimvar()
            if ji and ji.HasValue() and ji.GetElementSize() > 1:
                w = np.asarray(b.GetJointWeightsPrimvar().Get()).reshape(-1, ji.GetElementSize())
                assert np.allclose(w.sum(1), 1, atol=1e-5), p.GetName()
                skinned.append(p.GetName())
    return {"meshes": [p.GetName() for p in prims if p.IsA(UsdGeom.Mesh)],
            "materials": [p.GetName() for p in prims if p.IsA(UsdShade.Material)],
            "textures": sorted(tex), "joints": joints, "skinned": skinned, "samples": samples}


def _check_avatar_part(part, cell, src: Path, out_path: Path, err) -> str:
    """A part of the avatar's scene in a USD or glTF output, or named in one line."""
    import warnings

    from blendrig.io.gltf.info import describe_gltf

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d_in = describe_gltf(src)
    skin_joints = {j for sk in d_in["skins"] for j in sk["joint_names"]}
    n_skinned = sum(bool(m["skinned"]) for m in d_in["meshes"])
    suffix = out_path.suffix.lower()
    kept = None
    if part == "units":  # the avatar is in metres: a USD stage's metersPerUnit, a rig file's units
        if suffix in USD:
            from pxr import Usd, UsdGeom

            assert UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(out_path))) == 1.0
            return "kept (metersPerUnit 1)"
        back = blendrig.load(out_path)
        assert back.units == "m", back.units
        return "kept"
    if suffix in USD and cell.command != "transfer":
        f = _usd_scene_facts(out_path)
        kept = {"meshes": len(f["meshes"]) == len(d_in["meshes"]),
                "materials": len(f["materials"]) == len(d_in["materials"]),
                "textures": len(f["textures"]) == len(d_in["images"]),
                "skeleton": skin_joints <= set(f["joints"]),
                "skin": len(f["skinned"]) == n_skinned,
                "animations": f["samples"] >= 2}[part]
        if part == "animations" and kept and len(d_in["animations"]) > 1:  # merged, said in one line
            assert any("written as one take" in ln for ln in err.splitlines()), err
            return "kept (as one take, noted)"
    elif suffix in (".glb", ".gltf") and cell.command != "transfer":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d_out = describe_gltf(out_path)
        kept = {"meshes": len(d_out["meshes"]) == len(d_in["meshes"]),
                "materials": len(d_out["materials"]) == len(d_in["materials"]),
                "textures": len(d_out["images"]) == len(d_in["images"]),
                "skeleton": skin_joints <= {j for sk in d_out["skins"] for j in sk["joint_names"]},
                "skin": sum(bool(m["skinned"]) for m in d_out["meshes"]) == n_skinned,
                "animations": len(d_out["animations"]) >= len(d_in["animations"])}[part]
    if kept:
        return "kept"
    word = {"meshes": "mesh", "materials": "material", "textures": "texture", "skeleton": "skin",
            "skin": "skin", "animations": "animation"}[part]
    line = _noted(err, word)
    assert line, f"{cell}: the {part} of {src.name} are lost silently (stderr: {err!r})"
    return "noted"


def _check_transfer_part(part, cell, inputs, out_path, err) -> str:
    """The new rig: the scan's mesh (its vertices, in its mm, its true size), every target of
    the source, the units recorded (a glb holds metres and records mm)."""
    from blendrig.io.face_size import face_across
    from blendrig.io.ply import read_ply

    scan = read_ply(inputs["scan_mm.ply"])[0]
    src = blendrig.load(inputs["rigs"][cell.rig])
    back = blendrig.load(out_path)
    if part == "meshes":
        assert back.V == len(scan)
        np.testing.assert_allclose(back.neutral, scan, atol=1e-3)  # mm, as the scan
        return "kept"
    if part == "targets":
        assert back.names == src.names and np.abs(back.deltas).max() > 0
        # the shapes scale with the face: the source's metres become the scan's millimetres
        ratio = np.abs(back.deltas).max() / np.abs(src.deltas).max()
        assert 800 < ratio < 1300, ratio
        return "kept"
    assert back.units == "mm" and abs(face_across(back) - 1.05 * face_across(src)) < 1e-3 * face_across(src)
    assert any("in mm" in ln for ln in err.splitlines()), err  # the scale found, and the units, said
    return "kept (mm, recorded)"


def _check_scene_part(part, cell, inputs, out_path, err) -> str:
    import warnings

    from blendrig.io.gltf.info import describe_gltf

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


def _view_export(cell: Cell, inputs, out: Path) -> str:
    """The viewer's download of the avatar ("rig" glb, or a "session" of two poses) written to
    ``out``; returns the session's notes (what the page shows about what it cannot hold)."""
    from blendrig.io.gltf.read import read_gltf
    from blendrig.viewer import Session

    src = Path(inputs[cell.input])
    rig = read_gltf(src)
    session = Session(rig, "avatar", path=src)
    if cell.command == "view export":
        _, data = session.write("rig", "glb")
    else:
        frames = [[0.0] * rig.K, [1.0] * rig.K]
        _, data = session.write("session", "glb", frames, fps=10.0)
    out.write_bytes(data)
    back = blendrig.load(out)
    assert back.names == rig.names and back.V == rig.V  # the face rig itself
    if cell.command == "view session":  # the session's two poses are the file's take
        take = blendrig.load_weights(out)
        np.testing.assert_allclose(take.sample(np.array([0.0, 0.1])), [[0.0] * rig.K, [1.0] * rig.K], atol=1e-6)
    return "\n".join(session.errors)


@pytest.mark.parametrize("cell", MATRIX, ids=[f"{c.input}-{c.command}-{c.output}" + (f"-{c.rig}" if c.rig else "") for c in MATRIX])
def test_every_part_is_kept_or_named(cell, inputs, capsys, request):
    d = inputs["dir"] / f"{cell.input.strip('/').replace('.', '_')}-{cell.command}"
    d.mkdir(exist_ok=True)
    out = d / ("out" + ("" if cell.output == "/" else cell.output))
    if cell.output == "/":
        out = d / "out_folder"
    if cell.input == "video/":
        inputs = {**inputs, "video": request.getfixturevalue("video")}
    if cell.output in USD or cell.input.endswith(".usdc"):
        try:
            import pxr  # noqa: F401
            missing = None
        except ImportError as exc:
            missing = exc
        request.getfixturevalue("require")(missing is None, f"the USD cells need usd-core, the [usd] extra ({missing})")
    RIGS.clear()
    RIGS.update(inputs["rigs"])
    if cell.command.startswith("view "):  # the page's download, through the viewer's session
        code, result, err = 0, {}, _view_export(cell, inputs, out)
    else:
        code, stdout, err = _run(*_argv(cell, inputs, out), "--json")
        assert code == 0, err
        result = json.loads(stdout.strip().splitlines()[-1])
    if cell.command.startswith("batch "):
        assert result["failed"] == [], result
        report = json.loads(Path(result["report_json"]).read_text())
        from blendrig.batch.jobs import LOST

        lost = [w for t in report["takes"] for w in t["warnings"] if any(k in w for k in LOST)]
        if lost:  # the batch's own stderr says so in one line, the report has each take's notes
            assert len([ln for ln in err.splitlines() if "do not hold everything" in ln]) == 1, err
        err += "\n".join(w for t in report["takes"] for w in t["warnings"])
    verdicts = {}
    if cell.command == "transfer":
        for part in cell.parts:
            verdicts[part] = (_check_transfer_part(part, cell, inputs, out, err) if part in TRANSFER
                              else _check_avatar_part(part, cell, Path(inputs["rigs"][cell.rig]), out, err))
    elif cell.parts == AVATAR:  # (a USD avatar is the glb's scene: its parts are the glb's)
        for part in cell.parts:
            verdicts[part] = _check_avatar_part(part, cell, Path(inputs["avatar.glb"]), out, err)
    elif cell.parts == SCENE or cell.input == "objset/":
        for part in cell.parts:
            verdicts[part] = _check_scene_part(part, cell, inputs, out, err)
    else:
        src = _source_take(cell, inputs)
        take = _take_of(out)
        for part in cell.parts:
            verdicts[part] = _check_take_part(part, cell, src, out, take, err)
    with capsys.disabled():
        print(f"\n  {cell.input:<14}{cell.command:<14}{cell.output:<8}{cell.rig or '-':<12}"
              + ", ".join(f"{p}: {v}" for p, v in verdicts.items()))
