"""``blendrig solve RIG FRAMES -o OUT`` and ``blendrig solve-landmarks RIG POINTS.npz -o OUT``:
weights from captured meshes or from 2D landmarks, written as weight curves or a baked glb."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ._common import UserError, add_command, emit, existing_path, note, output_path, progress_bar

# Rigid-vertex lists that may sit beside a rig (ICT-FaceKit ships vertex_indices.json).
RIGID_KEYS = ("rigid_vertices", "idx_to_rigid_verts")
MARKER_KEYS = ("markers", "vertex_ids", "vertices", "idx_to_landmark_verts")
WRITE_SUFFIXES = (".csv", ".npz", ".glb", ".gltf")


def register(subparsers) -> None:
    p = add_command(
        subparsers, "solve", run_solve,
        summary="solve for the weights that reproduce captured meshes (3D frames or markers)",
        description="""
            Fit RIG's weights to every frame of FRAMES (a sequence .npz with `frames`, a folder of
            OBJ/PLY frames, or a glb/gltf whose animation is evaluated) and write them to OUT: a
            plain weights CSV (time,<name>,...), an animation .npz, or a glb/gltf with the
            animation baked onto the rig. Each frame is the exact optimum of a least-squares fit
            inside the rig's slider limits (--no-bounds: unconstrained), with optional L2
            (--l2) and L1 (--l1, sparse weights) terms.

            --markers fits only the listed vertex ids. --rigid removes head motion first with a
            robust similarity alignment on the rigid vertices (--rigid-vertices, else the
            rig's metadata, else a vertex_indices.json beside the rig, else all vertices).
            --smooth runs the Kalman/RTS smoother over the solved curves. Frames with NaN are
            skipped and reported (--nan error to stop instead).
        """,
        examples=[
            "blendrig solve face.glb capture.npz -o weights.csv --json",
            "blendrig solve ict/generic_neutral_mesh.obj frames/ -o take.glb --rigid --smooth",
            "blendrig solve face.npz markers.npz -o w.npz --markers markers.txt --per-frame err.csv",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    p.add_argument("frames", metavar="FRAMES", type=existing_path,
                   help="sequence .npz, folder of OBJ/PLY frames, or glb/gltf animation")
    p.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path,
                   help="weights .csv, animation .npz, or .glb/.gltf with the animation baked")
    p.add_argument("--no-bounds", action="store_true", help="do not hold weights to the slider limits")
    p.add_argument("--l2", type=_nonneg, default=0.0, help="L2 (Tikhonov) weight toward zero (default 0)")
    p.add_argument("--l1", type=_nonneg, default=0.0, help="L1 weight: larger gives sparser weights (default 0)")
    p.add_argument("--markers", metavar="FILE", type=existing_path,
                   help="fit only these vertex ids (one per line, .npy or .json)")
    p.add_argument("--rigid", action="store_true", help="remove head motion first (robust Procrustes)")
    p.add_argument("--rigid-vertices", metavar="FILE", type=existing_path,
                   help="rigid vertex ids for --rigid (one per line, .npy or .json)")
    p.add_argument("--nan", choices=("skip", "error"), default="skip",
                   help="frames holding NaN: skip and report them (default) or stop")
    p.add_argument("--per-frame", metavar="FILE", type=output_path,
                   help="write every frame's errors to this CSV")
    p.add_argument("--fps", type=_positive, help="frame rate when FRAMES carries no times (default 30)")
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
    q.add_argument("points", metavar="POINTS.npz", type=existing_path,
                   help=".npz with points (T,L,2) and vertex_ids (L,)")
    q.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path,
                   help="weights .csv, animation .npz, or .glb/.gltf with the animation baked")
    cam = q.add_mutually_exclusive_group(required=True)
    cam.add_argument("--camera", type=_camera, metavar="FX,FY,CX,CY",
                     help="pinhole intrinsics in pixels (perspective)")
    cam.add_argument("--weak-perspective", action="store_true", help="scaled orthographic projection")
    q.add_argument("--no-bounds", action="store_true", help="do not hold weights to the slider limits")
    from ..solve.landmarks import DEFAULT_L2

    q.add_argument("--l2", type=_nonneg, default=DEFAULT_L2,
                   help=f"L2 weight toward zero, pixels² per weight² (default {DEFAULT_L2:g})")
    q.add_argument("--fps", type=_positive, help="frame rate when POINTS.npz has no times (default 30)")
    _smoothing(q)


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
def read_ids(path: Path, what: str, keys: tuple[str, ...] = ()) -> np.ndarray:
    """Vertex ids from a text file (one per line or separated by commas/spaces, # comments), a
    .npy array, or a .json list (or an object holding one list, e.g. ICT's vertex_indices.json)."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            ids = np.load(path, allow_pickle=False)
        elif suffix == ".json":
            data = json.loads(path.read_text())
            if isinstance(data, dict):
                found = [k for k in keys if k in data]
                lists = [k for k, v in data.items() if isinstance(v, list)]
                if found:
                    data = data[found[0]]
                elif len(lists) == 1:
                    data = data[lists[0]]
                else:
                    raise UserError(f"{path}: a JSON object must hold one of {', '.join(keys)} or a "
                                    f"single list of {what} vertex ids")
            ids = np.asarray(data)
        else:
            words = []
            for line in path.read_text().splitlines():
                words += line.split("#", 1)[0].replace(",", " ").split()
            ids = np.asarray([int(w) for w in words])
    except (ValueError, json.JSONDecodeError) as exc:
        raise UserError(f"{path}: cannot read {what} vertex ids ({exc})") from None
    ids = np.asarray(ids).reshape(-1)
    if ids.size == 0 or ids.dtype.kind not in "iu" and not (
            ids.dtype.kind == "f" and np.all(ids == np.round(ids))):
        raise UserError(f"{path}: {what} vertex ids must be a non-empty list of integers")
    return ids.astype(np.int64)


def _default_rigid(args, rig) -> np.ndarray | None:
    if args.rigid_vertices is not None:
        return read_ids(args.rigid_vertices, "rigid", RIGID_KEYS)
    if "rigid_vertices" in rig.metadata:
        return np.asarray(rig.metadata["rigid_vertices"], dtype=np.int64)
    base = args.rig if args.rig.is_dir() else args.rig.parent
    beside = base / "vertex_indices.json"
    if beside.is_file():
        ids = read_ids(beside, "rigid", RIGID_KEYS)
        if ids.max() < rig.V:
            note(args, f"note: --rigid uses the {len(ids)} rigid vertices of {beside}")
            return ids
    note(args, "note: --rigid without a rigid vertex list aligns on all vertices (trimmed)")
    return None


def _times(T: int, times, fps) -> np.ndarray:
    if times is not None and len(times) == T and (T < 2 or np.all(np.diff(times) > 0)):
        return np.asarray(times, dtype=np.float64)
    return np.arange(T) / (fps or 30.0)


def _smooth(args, W: np.ndarray, times: np.ndarray, rig, bounded: bool) -> np.ndarray:
    from ..solve.filters import smooth_weights

    return smooth_weights(W, method=args.smoother, times=times if len(times) > 1 else None,
                          process_noise=args.process_noise,
                          measurement_noise=args.measurement_noise,
                          limits=rig.limits if bounded else None)


def write_weights(rig, out: Path, times: np.ndarray, W: np.ndarray) -> str:
    """Write the solved curves (finite rows only) by OUT's suffix; returns what was written."""
    from ..animation import Animation
    from ..errors import BlendrigError

    suffix = out.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise BlendrigError(f"{out}: cannot write weights as {out.suffix or 'no suffix'!r}; use "
                            ".csv, .npz, .glb or .gltf")
    ok = np.isfinite(W).all(axis=1)
    if not ok.any():
        raise BlendrigError("no frame could be solved; nothing to write")
    anim = Animation(times[ok], W[ok], rig.names)
    if suffix in (".glb", ".gltf"):
        from ..io.gltf_write import write_gltf

        write_gltf(rig, out, animation=anim)
        return "animated glb"
    from ..io import save_weights

    save_weights(anim, out)
    return "weights CSV" if suffix == ".csv" else "animation .npz"


def _errors(rig, frames: np.ndarray, W: np.ndarray, ids) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame RMSE and worst vertex distance of weights W against frames (observed ids)."""
    from ..evaluate import evaluate

    T = len(W)
    rmse = np.full(T, np.nan)
    worst = np.full(T, np.nan)
    for i in range(0, T, 64):
        w = W[i:i + 64]
        ok = np.isfinite(w).all(axis=1)
        if not ok.any():
            continue
        face = evaluate(rig, w[ok])
        f = frames[i:i + 64][ok]
        if ids is not None:
            face = face[:, ids]
            f = f if f.shape[1] == len(ids) else f[:, ids]
        d = np.linalg.norm(face - f, axis=-1)
        idx = np.arange(i, i + len(w))[ok]
        rmse[idx] = np.sqrt(np.mean(d * d, axis=1))
        worst[idx] = d.max(axis=1)
    return rmse, worst


def write_per_frame(path: Path, columns: dict[str, np.ndarray]) -> None:
    from ..io.atomic import atomic_path

    names = list(columns)
    T = len(columns[names[0]])
    lines = [",".join(names)]
    for t in range(T):
        cells = []
        for n in names:
            v = columns[n][t]
            cells.append("" if isinstance(v, float) and not np.isfinite(v) else
                         (str(int(v)) if float(v).is_integer() and n in ("frame", "skipped")
                          else f"{float(v):.9g}"))
        lines.append(",".join(cells))
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")


def _summary(rmse: np.ndarray) -> tuple[float | None, int | None]:
    ok = np.isfinite(rmse)
    if not ok.any():
        return None, None
    return float(np.sqrt(np.mean(rmse[ok] ** 2))), int(np.nanargmax(rmse))


def _npz_with_gaps(path: Path, rig):
    """A sequence .npz whose frames hold NaN (capture dropouts), read directly so --nan can
    skip them (a Sequence holds finite frames only); (None, None) for anything else."""
    from ..errors import FormatError, ShapeError

    if path.suffix.lower() != ".npz" or not path.is_file():
        return None, None
    try:
        with np.load(path, allow_pickle=False) as data:
            if "frames" not in data.files:
                return None, None
            frames = np.asarray(data["frames"])
            if frames.dtype.kind != "f" or np.isfinite(frames).all():
                return None, None
            times = np.asarray(data["times"], dtype=np.float64) if "times" in data.files else None
    except (OSError, ValueError) as exc:
        raise FormatError(path, f"not a readable .npz ({exc})") from None
    if frames.ndim != 3 or frames.shape[1:] != (rig.V, 3):
        raise ShapeError(f"frames in {path} must have shape (T, {rig.V}, 3) to match the rig; got {frames.shape}")
    return np.array(frames, dtype=np.float64), times


# ---------------------------------------------------------------------------- commands
def run_solve(args: argparse.Namespace) -> dict:
    from ..io import load
    from ..io.sequence import load_sequence
    from ..solve import solve_weights

    start = time.perf_counter()
    rig = load(args.rig)
    frames, seq_times = _npz_with_gaps(args.frames, rig)
    if frames is None:
        seq = load_sequence(args.frames, rig=rig)
        frames = np.array(seq.frames, dtype=np.float64)  # a writable copy: --rigid aligns in place
        seq_times = seq.times
    T = len(frames)
    times = _times(T, seq_times, args.fps)
    markers = read_ids(args.markers, "marker", MARKER_KEYS) if args.markers else None
    if args.rigid_vertices is not None and not args.rigid:
        raise UserError("--rigid-vertices needs --rigid")
    rotation_deg = None
    if args.rigid:
        from ..solve.rigid import align_frames, rotation_angle

        ids = _default_rigid(args, rig)
        finite = np.isfinite(frames).all(axis=(1, 2))
        if not finite.all() and args.nan == "error":
            bad = np.flatnonzero(~finite)
            raise UserError(f"frames contain NaN or inf in {bad.size} frame(s) (first: "
                            f"{', '.join(map(str, bad[:8]))}); use --nan skip to skip them")
        if finite.any():
            aligned, H = align_frames(frames[finite], rig.neutral, vertices=ids)
            frames[finite] = aligned
            rotation_deg = np.full(T, np.nan)
            rotation_deg[finite] = rotation_angle(H.rotation)
    bounded = not args.no_bounds
    with progress_bar(args, T, "solving") as bar:
        res = solve_weights(rig, frames, bounds=bounded, l2=args.l2, l1=args.l1,
                            vertices=markers, nan=args.nan, progress=bar)
    W = np.array(res.weights, dtype=np.float64)
    rmse, worst = np.asarray(res.rmse, dtype=float), np.asarray(res.max_error, dtype=float)
    if args.smooth:
        W = _smooth(args, W, times, rig, bounded)
        W[np.asarray(res.skipped, dtype=np.int64)] = np.nan  # keep skipped frames out
        rmse, worst = _errors(rig, frames, W, markers)
    kind = write_weights(rig, args.output, times, W)
    skipped = [int(i) for i in res.skipped]
    if skipped:
        note(args, f"note: skipped {len(skipped)} frame(s) with NaN (first: "
                   f"{', '.join(map(str, skipped[:8]))})")
    if args.per_frame:
        cols = {"frame": np.arange(T), "time": times, "rmse": rmse, "max_error": worst,
                "skipped": np.isin(np.arange(T), skipped).astype(int)}
        if rotation_deg is not None:
            cols["head_rotation_deg"] = rotation_deg
        write_per_frame(args.per_frame, cols)
    total, worst_frame = _summary(rmse)
    max_error = float(np.nanmax(worst)) if np.isfinite(worst).any() else None
    seconds = time.perf_counter() - start
    emit(args, f"wrote {args.output} ({kind}): {T} frames, RMSE {total if total is not None else float('nan'):.4g}"
               f" {rig.units or 'units'}, worst vertex {max_error if max_error is not None else float('nan'):.4g}"
               f" at frame {worst_frame}, {seconds:.2f} s")
    return {"output": str(args.output), "frames": T, "rmse": total, "max_error": max_error,
            "worst_frame": worst_frame, "seconds": seconds, "skipped": skipped,
            "method": res.method, "rigid": bool(args.rigid),
            "smooth": args.smoother if args.smooth else None, "units": rig.units}


def run_landmarks(args: argparse.Namespace) -> dict:
    from ..errors import FormatError
    from ..io import load
    from ..solve.landmarks import solve_landmarks

    start = time.perf_counter()
    rig = load(args.rig)
    try:
        with np.load(args.points, allow_pickle=False) as data:
            files = set(data.files)
            missing = {"points", "vertex_ids"} - files
            if missing:
                raise FormatError(args.points, f"missing {', '.join(sorted(missing))}; the file needs "
                                               "points (T,L,2) and vertex_ids (L,)")
            points = np.asarray(data["points"], dtype=np.float64)
            vertex_ids = np.asarray(data["vertex_ids"])
            times = np.asarray(data["times"], dtype=np.float64) if "times" in files else None
    except (OSError, ValueError) as exc:
        raise FormatError(args.points, f"not a readable .npz ({exc})") from None
    if points.ndim == 2:
        points = points[None]
    bounded = not args.no_bounds
    with progress_bar(args, len(points), "solving") as bar:
        res = solve_landmarks(rig, points, vertex_ids, camera=args.camera,
                              weak_perspective=args.weak_perspective, bounds=bounded, l2=args.l2,
                              progress=bar)
    T = len(points)
    times = _times(T, times, args.fps)
    W = np.array(res.weights)
    if args.smooth:
        W = _smooth(args, W, times, rig, bounded)
        W[res.skipped] = np.nan
    kind = write_weights(rig, args.output, times, W)
    skipped = [int(i) for i in res.skipped]
    if skipped:
        note(args, f"note: skipped {len(skipped)} frame(s) with fewer than 4 visible landmarks")
    rmse, _ = _summary(np.asarray(res.rmse_px))
    seconds = time.perf_counter() - start
    emit(args, f"wrote {args.output} ({kind}): {T} frames, reprojection RMSE "
               f"{rmse if rmse is not None else float('nan'):.3g} px, {seconds:.2f} s")
    return {"output": str(args.output), "frames": T, "rmse_px": rmse, "seconds": seconds,
            "skipped": skipped, "model": res.model,
            "converged": int(np.count_nonzero(res.converged))}
