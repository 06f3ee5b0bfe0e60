"""``blendrig eval RIG WEIGHTS -o OUT``: bake weight curves (and head and eye motion) into an
animated glb, an .npz frame sequence or a folder of OBJs."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import (add_command, add_neutral_option, curves_from_file, emit, existing_path, load_rig, note,
                      output_path, progress_bar)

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
    """``--bind PART=NODE`` items (:func:`blendrig.io.gltf.motion.parse_bind`)."""
    from ..io.gltf.motion import parse_bind as parse

    return parse(items)


def run(args: argparse.Namespace) -> dict:
    from ..io.take import write_curves

    rig = load_rig(args.rig, args.neutral)
    bind = parse_bind(args.bind)
    curves = curves_from_file(args.weights, rig, fps=args.fps, clip=args.clip)
    notes = [curves.report()] if curves.report() else []  # one note line for the whole run
    times = curves.times
    out: Path = args.output
    with progress_bar(args, len(times), "evaluating") as bar:
        written = write_curves(rig, out, curves, source=args.rig, rebuild=args.rebuild, bind=bind, progress=bar)
    notes.extend(written.notes)
    kind = written.kind
    result: dict = {}
    if written.motion is not None:
        result["motion"] = written.motion
    if written.source_kept is not None:
        result["source_kept"] = written.source_kept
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
