"""``blendrig eval RIG WEIGHTS -o OUT``: bake weight curves (and head and eye motion) into an
animated glb, an .npz frame sequence or a folder of OBJs."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import (UserError, add_command, add_neutral_option, curves_from_file, emit, existing_path,
                      load_rig, note, output_path, progress)

# Frames evaluated per step of the progress bar (large enough to keep the matrix product fast).
CHUNK = 128
GLTF = (".glb", ".gltf", ".vrm")
USD = (".usd", ".usda", ".usdc", ".usdz")


def register(subparsers) -> None:
    p = add_command(
        subparsers, "eval", run,
        summary="bake weight curves (CSV or glb animation) into a glb, .npz frames or OBJs",
        description="""
            Evaluate RIG under the weight curves in WEIGHTS and write the result. WEIGHTS is a
            plain CSV (time,<name>,...), a Live Link Face CSV, an animation .npz, or a glb/gltf
            with a "weights" animation. Curve names are matched to the rig's targets across the
            ARKit, Live Link, _L/_R and MediaPipe spellings (browInnerUp drives browInnerUp_L
            and _R); what stays unmatched is reported as one line on stderr.

            OUT by suffix: .glb/.gltf (the rig with the weights animation; players evaluate it),
            .usd/.usda/.usdc/.usdz (a glb/gltf RIG's whole scene as UsdSkel: every mesh,
            material, texture and skin, the take as a SkelAnimation of weights and head/eye
            joints; another RIG: the rig with the take),
            .npz (a frame sequence: frames, times, weights, names), or a folder (one OBJ per
            frame). --fps resamples the curves first.

            A glb/gltf RIG written to a glb/gltf OUT is edited in place: every node, mesh,
            material, texture, skin, camera, animation and extension of RIG is kept, and the take
            becomes the weights channels of its morph meshes (those outside the rig too, by
            target name: a teeth mesh with jawOpen). Head and eye rotations of the take (Live
            Link's HeadYaw.., LeftEyeYaw.., radians; a solve's HeadX/Y/Z) become rotation and
            translation channels of the nodes they bind to: eye nodes or joints and the head
            joint (else the root of the face), found by name; --bind PART=NODE names the node
            (PART is Head, LeftEye or RightEye, or one of their channels; an empty NODE leaves
            it out). Eyes turn once: when the rig's eye-look shapes already turn its eye meshes
            (a Ready Player Me avatar's, about 23°), the eye joints are not turned as well;
            --bind eyes=joints turns the joints instead (the eye meshes' eye-look shapes held at
            0), --bind eyes=both does both. A glb take's own node channels (<node>.rotation.x ...)
            go back on the nodes of that name; a head translation in cm or mm (the take's units)
            is written in metres. The angles are Live Link Face's (R = Ry(-yaw) Rx(pitch)
            Rz(-roll), see `blendrig solve --help`). What cannot bind, and every channel an
            output cannot hold (frames, a rebuilt file), is named in one line. --rebuild writes
            a new file with the rig's meshes only (the old behaviour). glTF is in metres: a rig
            in cm or mm is scaled.
        """,
        examples=[
            "blendrig eval avatar.glb take.csv -o take.glb",
            "blendrig eval facecap.glb take.csv -o take.glb --bind Head=grp_transform",
            "blendrig eval avatar.glb take.csv -o take.usdz",
            "blendrig eval face.npz ../shared/data/livelinkface/alex_rom_3.csv -o frames.npz --fps 30",
            "blendrig eval face.glb anim.glb -o frames/ --quiet",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(p)
    p.add_argument("weights", metavar="WEIGHTS", type=existing_path, help="the weight curves")
    p.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path,
                   help="the .glb/.gltf, .npz or folder to write")
    p.add_argument("--fps", type=_positive, help="resample the curves to this rate first")
    p.add_argument("--clip", action="store_true", help="clamp weights to the rig's slider limits")
    p.add_argument("--bind", action="append", default=[], metavar="PART=NODE",
                   help="drive node NODE with the head or eye channels of PART (Head, LeftEye, "
                        "RightEye or a channel such as LeftEyeYaw; repeatable); eyes=auto|shapes|joints|both "
                        "says what turns the eyes")
    p.add_argument("--rebuild", action="store_true",
                   help="write a new glb/gltf holding only the rig's meshes instead of editing RIG")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a number > 0; got {text!r}")
    return value


def parse_bind(items: list[str]) -> dict[str, str | None]:
    """``--bind PART=NODE`` items as {part: node name or None}."""
    out: dict[str, str | None] = {}
    for item in items:
        part, sep, node = item.partition("=")
        if not sep or not part.strip():
            raise UserError(f"--bind takes PART=NODE (e.g. LeftEye=eyeLeft, or Head= to leave it out); got {item!r}")
        out[part.strip()] = node.strip() or None
    return out


def evaluate_frames(args, rig, weights: np.ndarray, dtype=np.float64) -> np.ndarray:
    """Frames (T,V,3) for weights (T,K), in chunks with a progress bar on long jobs."""
    from ..evaluate import evaluate

    from ..validate import check_memory

    T = weights.shape[0]
    check_memory(T * rig.V * 3 * np.dtype(dtype).itemsize, f"evaluating {T} frames of {rig.V} vertices")
    frames = np.empty((T, rig.V, 3), dtype)
    starts = range(0, T, CHUNK)
    for i in progress(args, starts, total=len(starts), desc="evaluating"):
        evaluate(rig, weights[i:i + CHUNK], out=frames[i:i + CHUNK])
    return frames


def write_animated_glb(rig, path: Path, times: np.ndarray, weights: np.ndarray) -> Path:
    """A new glb/gltf of the rig's meshes with the weights animation (``--rebuild``)."""
    from ..animation import Animation
    from ..io.gltf.write import write_gltf

    write_gltf(rig, path, animation=Animation(times, weights, rig.names))
    return path


def report_motion(notes: list, motion) -> dict:
    """Notes on what the head and eye channels drive (appended to ``notes``); the same as a JSON
    dict."""
    for g, (node, how) in motion.bound.items():
        notes.append(f"{g} motion drives node {node!r} ({how})")
    shaped = [g for g, why in motion.unbound.items() if why.startswith("its eye-look shapes")]
    if len(shaped) == 2:  # both eyes turn by their shapes: one note
        meshes = ", ".join(motion.unbound[g].split("the eye mesh ", 1)[-1].split(" (", 1)[0] for g in shaped)
        notes.append(f"LeftEye, RightEye motion not written: the eye-look shapes already turn the eye meshes {meshes}: "
                     "the eyes turn by the shapes, the eye joints are not turned as well (--bind eyes=joints turns "
                     "the joints instead)")
    for g, why in motion.unbound.items():
        if g in shaped and len(shaped) == 2:
            continue
        notes.append(f"{g} motion not written: {why}" + ("" if "--bind" in why else f" (name the node with --bind {g}=NODE)"))
    if getattr(motion, "dropped", None):
        more = f" and {len(motion.dropped) - 6} more" if len(motion.dropped) > 6 else ""
        notes.append(f"channels not written: {', '.join(motion.dropped[:6])}{more}")
    if motion.followers:
        notes.append(f"also animated by target name: {', '.join(motion.followers)}")
    for anim, node, path in motion.also_animated:
        notes.append(f"the file's animation {anim!r} also moves {node} ({path}); kept (a player "
                     "that plays both mixes them)")
    return {"bound": {g: node for g, (node, _) in motion.bound.items()}, "unbound": dict(motion.unbound),
            "followers": list(motion.followers), "dropped": list(getattr(motion, "dropped", []))}


def run(args: argparse.Namespace) -> dict:
    from ..animation import Animation
    from ..animation.rotations import motion_groups
    from ..errors import BlendrigError

    rig = load_rig(args.rig, args.neutral)
    bind = parse_bind(args.bind)
    curves = curves_from_file(args.weights, rig, fps=args.fps, clip=args.clip)
    notes = [curves.report()] if curves.report() else []  # one note line for the whole run
    times, weights = curves.times, curves.weights
    out: Path = args.output
    suffix = out.suffix.lower()
    result: dict = {}
    from ..animation.rotations import group_of

    moving = sorted(motion_groups(curves.channels))
    # channels of no head or eye part (a glb take's node channels, anything else it carries)
    moving += [n for n in curves.channels if group_of(n) is None]
    if suffix in GLTF:
        in_place = args.rig.suffix.lower() in GLTF and not args.rebuild
        if suffix == ".vrm" and not (in_place and args.rig.suffix.lower() == ".vrm"):
            raise UserError(f"{out.name}: a .vrm OUT is a copy of a .vrm RIG with the take (without --rebuild); "
                            "make a VRM avatar with 'blendrig convert RIG OUT.vrm'")
        if in_place:
            from ..io.gltf.edit import edit_gltf
            from ._vrm import fold_expressions

            names, file_weights = fold_expressions(rig, weights)  # a .vrm's expressions onto its morph targets
            anim = Animation(times, file_weights, names, channels=curves.channels, units=curves.units)
            edit = edit_gltf(args.rig, out, animation=anim, bind=bind)
            result["motion"] = report_motion(notes, edit.motion)
            if edit.embedded:
                notes.append(f"embedded {len(edit.embedded)} external file(s) of {args.rig.name}: {', '.join(edit.embedded)}")
            kind = f"{args.rig.name} with the take"
        else:
            if bind:
                raise UserError("--bind needs a glb/gltf RIG edited in place (a rebuilt file has no head or eye nodes)")
            if moving:
                how = ("edit a glb/gltf RIG without --rebuild to keep it" if args.rig.suffix.lower() in GLTF
                       else f"{args.rig.name} is no glb/gltf: give one with head and eye nodes to keep it")
                notes.append(f"{', '.join(moving)} motion not written: a rebuilt file holds only the rig's "
                             f"meshes (no head or eye nodes); {how}")
            if rig.units in ("cm", "mm"):
                notes.append(f"glTF is in metres: the rig's {rig.units} are scaled on write")
            write_animated_glb(rig, out, times, weights)
            kind = "animated glb"
        result["source_kept"] = in_place
    elif suffix in USD:
        from ..animation import Animation as _Anim
        from ..io.usd.scene import write_take_usd

        anim = _Anim(times, weights, rig.names, channels=curves.channels, units=curves.units)
        notes.extend(line.removeprefix("note: ") for line in
                     write_take_usd(out, rig, anim, source=args.rig, bind=bind))
        kind = "USD scene with the take" if args.rig.suffix.lower() in GLTF else "USD rig with the take"
    elif suffix == ".npz" or suffix == "" or out.is_dir():
        if bind:
            raise UserError("--bind drives glTF nodes; it needs a .glb/.gltf OUT")
        from ..io.sequence import Sequence, save_sequence

        if moving:
            notes.append(f"{', '.join(moving)} motion not applied: frames hold the rig's vertices "
                         "(write a .glb/.gltf to keep it)")
        frames = evaluate_frames(args, rig, weights)
        seq = Sequence(frames, times=times, weights=weights, names=rig.names, copy=False)
        del frames  # the sequence holds the only reference (no second copy of the frames)
        save_sequence(seq, out, rig=rig)
        kind = "frame sequence" if suffix == ".npz" else "OBJ folder"
    else:
        raise BlendrigError(f"{out}: cannot write frames as {out.suffix!r}; use .glb, .gltf, .usd/.usda/.usdc/.usdz, "
                            ".npz or a folder")
    if notes:
        note(args, "note: " + "; ".join(notes))
    from ..io.face_size import face_size_warning

    size = face_size_warning(rig, out.name, "the rig's units (blendrig convert RIG FIXED --from-units mm|cm|m)")
    if size:
        note(args, size)
    duration = float(times[-1] - times[0]) if len(times) else 0.0
    emit(args, f"wrote {out} ({kind}): {len(times)} frames over {duration:.2f} s")
    return {"output": str(out), "frames": int(len(times)), "duration": duration,
            "targets": rig.K, "format": kind, **result}
