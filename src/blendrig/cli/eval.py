"""``blendrig eval RIG WEIGHTS -o OUT``: bake weight curves into an animated glb, an .npz frame
sequence or a folder of OBJs."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import (add_command, add_neutral_option, emit, existing_path, load_rig, output_path,
                      progress, weights_for_rig)

# Frames evaluated per step of the progress bar (large enough to keep the matrix product fast).
CHUNK = 128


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
            .npz (a frame sequence: frames, times, weights, names), or a folder (one OBJ per
            frame). --fps resamples the curves first.
        """,
        examples=[
            "blendrig eval face.glb take.csv -o take.glb",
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


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a number > 0; got {text!r}")
    return value


def evaluate_frames(args, rig, weights: np.ndarray, dtype=np.float64) -> np.ndarray:
    """Frames (T,V,3) for weights (T,K), in chunks with a progress bar on long jobs."""
    from ..evaluate import evaluate

    T = weights.shape[0]
    frames = np.empty((T, rig.V, 3), dtype)
    starts = range(0, T, CHUNK)
    for i in progress(args, starts, total=len(starts), desc="evaluating"):
        evaluate(rig, weights[i:i + CHUNK], out=frames[i:i + CHUNK])
    return frames


def write_animated_glb(rig, path: Path, times: np.ndarray, weights: np.ndarray) -> Path:
    from ..animation import Animation
    from ..io.gltf_write import write_gltf

    write_gltf(rig, path, animation=Animation(times, weights, rig.names))
    return path


def run(args: argparse.Namespace) -> dict:
    from ..io import load_weights

    rig = load_rig(args.rig, args.neutral)
    animation = load_weights(args.weights)
    times, weights = weights_for_rig(args, rig, animation, fps=args.fps, clip=args.clip)
    out: Path = args.output
    suffix = out.suffix.lower()
    if suffix in (".glb", ".gltf"):
        write_animated_glb(rig, out, times, weights)
        kind = "animated glb"
    elif suffix == ".npz" or suffix == "" or out.is_dir():
        from ..io.sequence import Sequence, save_sequence

        frames = evaluate_frames(args, rig, weights)
        seq = Sequence(frames, times=times, weights=weights, names=rig.names, copy=False)
        del frames  # the sequence holds the only reference (no second copy of the frames)
        save_sequence(seq, out, rig=rig)
        kind = "frame sequence" if suffix == ".npz" else "OBJ folder"
    else:
        from ..errors import BlendrigError

        raise BlendrigError(f"{out}: cannot write frames as {out.suffix!r}; use .glb, .gltf, .npz or a folder")
    duration = float(times[-1] - times[0]) if len(times) else 0.0
    emit(args, f"wrote {out} ({kind}): {len(times)} frames over {duration:.2f} s")
    return {"output": str(out), "frames": int(len(times)), "duration": duration,
            "targets": rig.K, "format": kind}
