"""``blendrig solve RIG FRAMES -o OUT`` and ``blendrig solve-landmarks RIG POINTS.npz -o OUT``:
weights from captured meshes or from 2D landmarks, written as weight curves or a baked glb."""

from __future__ import annotations

import argparse
import time

import numpy as np

from ..io.take import MARKER_KEYS, RIG_OUTPUTS, read_vertex_ids, take_times, write_take
from ..solve.take import error_summary, smooth_solved
from ._common import (UserError, add_command, add_neutral_option, emit, existing_path, load_rig, note,
                      output_path, progress_bar)
from ._run import say



def register(subparsers) -> None:
    p = add_command(
        subparsers, "solve", run_solve,
        summary="solve for the weights that reproduce captured meshes (3D frames or markers)",
        description="""
            Fit RIG's weights to every frame of FRAMES (a sequence .npz with `frames`, a folder of
            OBJ/PLY frames, or a glb/gltf whose animation is evaluated) and write them to OUT: a
            plain weights CSV (time,<name>,...), an animation .npz, a glb/gltf with the
            animation baked onto the rig, or a USD stage (.usda/.usdc/.usdz: the rig and its
            SkelAnimation; the [usd] extra). Each frame is the exact optimum of a least-squares fit
            inside the rig's slider limits (--no-bounds: unconstrained), with optional L2
            (--l2) and L1 (--l1, sparse weights) terms; --sum-to-one also holds each frame's
            weights to a sum of 1 (convex weights with the [0, 1] limits, paper 001 §7.5).

            --markers fits only the listed vertex ids (FRAMES then holds those markers, or whole
            meshes). --rigid removes head motion first: a robust (trimmed) rigid alignment on
            the rigid vertices — --rigid-vertices, else the rig's metadata, else a
            vertex_indices.json beside the rig, else the vertices the rig's targets move least
            (how many, and from where, is reported); --scale fits a scale per frame too. With
            --rigid the head pose x -> R x + t is written out: as channels HeadYaw, HeadPitch,
            HeadRoll (radians, in Live Link Face's convention, the one every blendrig take uses:
            R = Ry(-yaw) Rx(pitch) Rz(-roll) about the rig's axes, x to the subject's left, y
            up, z out of the face; so a positive yaw turns the face to the subject's right, a
            positive pitch looks down, a positive roll lowers the subject's left side; the
            right-handed angles are (-yaw, pitch, -roll), see
            blendrig.animation.rotations.convert_angles) and HeadX, HeadY, HeadZ (rig units) of a
            CSV, .npz or USD OUT, as columns of --per-frame, and in a glb/gltf RIG edited in
            place as the head node's rotation (a rebuilt glb has no head node: said in one
            line). --smooth runs the Kalman/RTS smoother over the solved curves.
            Frames with NaN (missing markers, dropouts) are skipped and reported (--nan error
            to stop instead).
        """,
        examples=[
            "blendrig solve face.glb capture.npz -o weights.csv --json",
            "blendrig solve ict/generic_neutral_mesh.obj frames/ -o take.glb --rigid --smooth",
            "blendrig solve face.npz markers.npz -o w.npz --markers markers.txt --per-frame err.csv",
            "blendrig solve whole_face.npz capture.npz -o convex.csv --sum-to-one",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(p)
    p.add_argument("frames", metavar="FRAMES", type=existing_path,
                   help="sequence .npz, folder of OBJ/PLY frames, or glb/gltf animation")
    p.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path,
                   help="weights .csv, animation .npz, or .glb/.gltf or .usda/.usdc/.usdz with the animation baked")
    p.add_argument("--no-bounds", action="store_true", help="do not hold weights to the slider limits")
    p.add_argument("--l2", type=_nonneg, default=0.0, help="L2 (Tikhonov) weight toward zero (default 0)")
    p.add_argument("--l1", type=_nonneg, default=0.0, help="L1 weight: larger gives sparser weights (default 0)")
    p.add_argument("--sum-to-one", action="store_true",
                   help="convex weights: each frame's weights also sum to 1 (the whole-face form's "
                        "affine constraint, paper 001 §7.5)")
    p.add_argument("--markers", metavar="FILE", type=existing_path,
                   help="fit only these vertex ids (one per line, .npy or .json)")
    p.add_argument("--rigid", action="store_true",
                   help="remove head motion first (robust rigid alignment); writes the head pose")
    p.add_argument("--rigid-vertices", metavar="FILE", type=existing_path,
                   help="rigid vertex ids for --rigid (one per line, .npy or .json)")
    p.add_argument("--scale", action="store_true",
                   help="with --rigid: fit a scale per frame too (default: rigid motion only)")
    p.add_argument("--nan", choices=("skip", "error"), default="skip",
                   help="frames holding NaN: skip and report them (default) or stop")
    p.add_argument("--per-frame", metavar="FILE", type=output_path,
                   help="write every frame's errors (and, with --rigid, head pose) to this CSV")
    p.add_argument("--fps", type=_positive, help="frame rate when FRAMES carries no times (default 30)")
    _rebuild(p)
    _smoothing(p)

    q = add_command(
        subparsers, "solve-landmarks", run_landmarks,
        summary="solve weights and head pose from 2D landmarks through a camera",
        description="""
            Fit RIG's weights and the head pose to 2D landmarks, frame by frame (Levenberg-
            Marquardt inside the slider limits, warm-started from the previous frame).
            POINTS.npz holds `points` (T,L,2) in pixels (NaN = not seen), `vertex_ids` (L,)
            (the rig vertex of each landmark) and optionally `times` (T,). Give the pinhole
            camera with --camera fx,fy,cx,cy, or --weak-perspective. OUT as for `solve`.
        """,
        examples=[
            "blendrig solve-landmarks ict/generic_neutral_mesh.obj points.npz -o w.csv "
            "--camera 1000,1000,640,360",
            "blendrig solve-landmarks face.glb points.npz -o take.glb --weak-perspective --smooth",
        ],
    )
    q.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(q)
    q.add_argument("points", metavar="POINTS.npz", type=existing_path,
                   help=".npz with points (T,L,2) and vertex_ids (L,)")
    q.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path,
                   help="weights .csv, animation .npz, or .glb/.gltf or .usda/.usdc/.usdz with the animation baked")
    cam = q.add_mutually_exclusive_group(required=True)
    cam.add_argument("--camera", type=_camera, metavar="FX,FY,CX,CY",
                     help="pinhole intrinsics in pixels (perspective)")
    cam.add_argument("--weak-perspective", action="store_true", help="scaled orthographic projection")
    q.add_argument("--no-bounds", action="store_true", help="do not hold weights to the slider limits")
    from ..solve.landmarks import DEFAULT_L2

    q.add_argument("--l2", type=_nonneg, default=DEFAULT_L2,
                   help=f"L2 weight toward zero, pixels² per weight² (default {DEFAULT_L2:g})")
    q.add_argument("--fps", type=_positive, help="frame rate when POINTS.npz has no times (default 30)")
    _rebuild(q)
    _smoothing(q)


def _rebuild(p) -> None:
    p.add_argument("--rebuild", action="store_true",
                   help="for a glb/gltf OUT from a glb/gltf RIG: write a new file from the rig alone "
                        "instead of editing RIG's file (which keeps its materials, skins, other meshes)")


def _smoothing(p) -> None:
    from ..solve.filters import DEFAULT_MEASUREMENT_NOISE, DEFAULT_PROCESS_NOISE

    p.add_argument("--smooth", action="store_true",
                   help="smooth the solved curves (Kalman filter + RTS smoother, constant velocity)")
    p.add_argument("--smoother", choices=("rts", "kalman"), default="rts",
                   help="rts: offline, no lag (default); kalman: causal filter only")
    p.add_argument("--process-noise", type=_nonneg, default=DEFAULT_PROCESS_NOISE,
                   help=f"smoother process noise, weight²/s³ (default {DEFAULT_PROCESS_NOISE:g})")
    p.add_argument("--measurement-noise", type=_positive, default=DEFAULT_MEASUREMENT_NOISE,
                   help=f"smoother measurement noise, weight² (default {DEFAULT_MEASUREMENT_NOISE:g})")


# ---------------------------------------------------------------------------- argparse types
def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def _nonneg(text: str) -> float:
    v = _number(text)
    if not (np.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0; got {text!r}")
    return v


def _positive(text: str) -> float:
    v = _number(text)
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0; got {text!r}")
    return v


def _camera(text: str) -> tuple[float, float, float, float]:
    parts = [_number(s) for s in text.split(",")]
    if len(parts) != 4 or not all(np.isfinite(parts)) or parts[0] <= 0 or parts[1] <= 0:
        raise argparse.ArgumentTypeError(f"camera must be fx,fy,cx,cy (four numbers, fx and fy > 0); got {text!r}")
    return tuple(parts)  # type: ignore[return-value]


# ---------------------------------------------------------------------------- helpers
def rigid_ids(args, rig, markers) -> tuple[np.ndarray, str]:
    """The rigid vertex ids for --rigid and where they came from."""
    from ..solve.take import rigid_set_of

    return rigid_set_of(rig, args.rig, rigid_vertices=args.rigid_vertices, markers=markers)


def smooth_options(args) -> dict | None:
    """--smooth's options for :func:`blendrig.solve.take.smooth_solved` (None without --smooth)."""
    if not args.smooth:
        return None
    return {"method": args.smoother, "process_noise": args.process_noise,
            "measurement_noise": args.measurement_noise}


# ---------------------------------------------------------------------------- commands
def run_solve(args: argparse.Namespace) -> dict:
    from ..io.sequence import load_sequence
    from ..solve import solve_weights
    from ..solve.take import finish_take

    start = time.perf_counter()
    if args.rigid_vertices is not None and not args.rigid:
        raise UserError("--rigid-vertices needs --rigid")
    if args.scale and not args.rigid:
        raise UserError("--scale needs --rigid")
    if args.sum_to_one and args.smooth:
        raise UserError("--sum-to-one cannot be combined with --smooth (the smoothed curves would "
                        "no longer sum to 1)")
    from ._vrm import morph_targets_only

    rig = morph_targets_only(args, load_rig(args.rig, args.neutral))
    if args.sum_to_one:
        from ..solve.weights import nonlinear_parts

        if nonlinear_parts(rig):
            raise UserError(f"--sum-to-one needs a rig linear in its weights; {args.rig.name} has "
                            f"{nonlinear_parts(rig)} (solve without --sum-to-one, or with a rig without them)")
    markers = read_vertex_ids(args.markers, "marker", MARKER_KEYS) if args.markers else None
    # NaN (not captured) stays NaN: the solve skips those frames. Marker frames hold L
    # vertices, not the rig's V: solve_weights checks their shape
    evaluated = args.frames.suffix.lower() in (".glb", ".gltf")
    seq = load_sequence(args.frames, rig=rig if markers is None or evaluated else None)
    frames = seq.frames
    T = len(frames)
    times = take_times(T, seq.times, args.fps)
    rigid, rigid_info = False, None
    if args.rigid:
        ids, source = rigid_ids(args, rig, markers)
        rigid = {"vertex_ids": ids, "scale": bool(args.scale)}
        rigid_info = {"count": int(len(ids)), "source": source}
    bounded = not args.no_bounds
    with progress_bar(args, T, "solving") as bar:
        res = solve_weights(rig, frames, bounds=bounded, l2=args.l2, l1=args.l1,
                            vertex_ids=markers, rigid=rigid, nan=args.nan, progress=bar,
                            sum_to_one=args.sum_to_one)
    if rigid_info is not None:
        note(args, f"note: --rigid aligned on {rigid_info['count']} rigid vertices from "
                   f"{rigid_info['source']} ({'with' if args.scale else 'no'} scale)")
    done = finish_take(rig, res.weights, res.rmse, res.max_error, times, args.output,
                       skipped=res.skipped, head=res.head_pose, markers=markers,
                       smooth=smooth_options(args), bounded=bounded, frames=frames,
                       source=None if args.rebuild else args.rig, per_frame=args.per_frame,
                       frames_name=args.frames)
    for line in done.notes:
        say(line)
    kind, rmse, channels = done.kind, done.rmse, done.channels
    if args.output.suffix.lower() in RIG_OUTPUTS:  # the rig is written with the take: its size said
        from ._common import face_size_note

        face_size_note(args, rig, args.output)
    skipped = [int(i) for i in res.skipped]
    if skipped:
        note(args, f"note: skipped {len(skipped)} frame(s) with NaN (first: "
                   f"{', '.join(map(str, skipped[:8]))})")
    total, worst_frame = done.errors.rmse, done.errors.worst_frame
    max_error, worst_vertex_frame = done.errors.max_error, done.errors.worst_vertex_frame
    seconds = time.perf_counter() - start
    units = rig.units or "units"
    fmt = lambda v: f"{v:.4g}" if v is not None else "nan"  # noqa: E731
    emit(args, f"wrote {args.output} ({kind}): {T} frames, RMSE {fmt(total)} {units} "
               f"(worst frame {worst_frame}: {fmt(None if worst_frame is None else float(rmse[worst_frame]))}), "
               f"worst vertex {fmt(max_error)} at frame {worst_vertex_frame}, {seconds:.2f} s")
    return {"output": str(args.output), "frames": T, "rmse": total, "max_error": max_error,
            "worst_frame": worst_frame, "worst_vertex_frame": worst_vertex_frame,
            "seconds": seconds, "skipped": skipped, "method": res.method, "rigid": bool(args.rigid),
            "rigid_vertices": rigid_info, "scale": bool(args.scale),
            "head_pose_channels": sorted(channels) if channels else None,
            "smooth": args.smoother if args.smooth else None, "units": rig.units}


def run_landmarks(args: argparse.Namespace) -> dict:
    from ..errors import FormatError
    from ..solve.landmarks import solve_landmarks

    start = time.perf_counter()
    from ._vrm import morph_targets_only

    rig = morph_targets_only(args, load_rig(args.rig, args.neutral))
    from ..io.npz import load_npz

    data = load_npz(args.points)  # a FormatError naming the file when it is no readable .npz
    missing = {"points", "vertex_ids"} - set(data)
    if missing:
        raise FormatError(args.points, f"missing {', '.join(sorted(missing))}; the file needs "
                                       "points (T,L,2) and vertex_ids (L,)")
    try:
        points = np.asarray(data["points"], dtype=np.float64)
        times = np.asarray(data["times"], dtype=np.float64) if "times" in data else None
    except (TypeError, ValueError) as exc:
        raise FormatError(args.points, f"points and times must be numbers ({exc})") from None
    vertex_ids = np.asarray(data["vertex_ids"])
    if points.ndim == 2:
        points = points[None]
    bounded = not args.no_bounds
    with progress_bar(args, len(points), "solving") as bar:
        res = solve_landmarks(rig, points, vertex_ids, camera=args.camera,
                              weak_perspective=args.weak_perspective, bounds=bounded, l2=args.l2,
                              progress=bar)
    T = len(points)
    times = take_times(T, times, args.fps)
    W = np.array(res.weights)
    if args.smooth:
        W = smooth_solved(W, times, limits=rig.limits if bounded else None, skipped=res.skipped,
                          **smooth_options(args))
    written = write_take(rig, args.output, times, W, source=None if args.rebuild else args.rig,
                         frames=args.points)
    for line in written.notes:
        say(line)
    kind = written.kind
    if args.output.suffix.lower() in RIG_OUTPUTS:
        from ._common import face_size_note

        face_size_note(args, rig, args.output)
    skipped = [int(i) for i in res.skipped]
    if skipped:
        note(args, f"note: skipped {len(skipped)} frame(s) with fewer than 4 visible landmarks")
    rmse = error_summary(np.asarray(res.rmse_px)).rmse
    seconds = time.perf_counter() - start
    emit(args, f"wrote {args.output} ({kind}): {T} frames, reprojection RMSE "
               f"{rmse if rmse is not None else float('nan'):.3g} px, {seconds:.2f} s")
    return {"output": str(args.output), "frames": T, "rmse_px": rmse, "seconds": seconds,
            "skipped": skipped, "model": res.model,
            "converged": int(np.count_nonzero(res.converged))}
