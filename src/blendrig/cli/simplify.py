"""``blendrig simplify WEIGHTS --tolerance T -o OUT``: dense capture curves turned into few keys
(paper 001 §5.4), by the optimal dynamic programme, with spline or linear keys."""

from __future__ import annotations

import argparse
import time

from pathlib import Path

from ._common import (UserError, add_command, add_neutral_option, curves_from_file, emit, existing_path,
                      load_rig, note, output_path)

GLTF = (".glb", ".gltf")
USD = (".usd", ".usda", ".usdc", ".usdz")


def register(subparsers) -> None:
    p = add_command(
        subparsers, "simplify", run,
        summary="simplify dense weight curves into few keys (dynamic programming, spline or linear)",
        description="""
            Keeps, for each curve of WEIGHTS, the fewest of its samples as keys such that the
            curve through them stays within --tolerance (weight units) of every sample (paper
            001 §5.4). Between keys the curve is glTF's cubic spline with fitted in- and
            out-tangents (--interpolation cubicspline, the default) or a straight line.
            --shared keys all curves at the same times. With --rig the curves are matched to
            its targets and the worst distance of the re-evaluated face from the original is
            reported in the rig's units; --face-tolerance T (rig units, or a percentage of the
            face size like 0.5%) bounds that distance instead of (or with) --tolerance.

            The take's extra channels (Live Link's head and eye rotations, a solve's HeadX/Y/Z,
            a glb take's node channels) are simplified too, as linear keys within their own
            tolerance: --angle-tolerance radians (default 0.002, about 0.1 degree) for
            rotations, --position-tolerance rig units (default 0.1% of the face size, or of the
            channel's span without --rig) for translations; the key times are the union of all.

            OUT: .npz (an animation with its tangents and channels), .glb/.gltf (needs --rig: a
            glb/gltf rig is written with everything it holds and the simplified take on its
            morph meshes, the head and eye channels on the nodes they bind to, as `eval` does;
            another rig is rebuilt, without head or eye nodes), or .csv (linear keys: a CSV
            holds no tangents), or USD (.usda/.usdc/.usdz: linear keys, USD's interpolation).
            By default (--interpolation auto, --times auto) a glb/gltf or .npz gets whichever
            of spline or linear keys, and of per-target or shared times, writes the fewest
            bytes; a CSV or USD file linear keys at whichever times write fewer.
            The JSON gives the bytes written and those of the dense take in the same format.
            What the output cannot hold is named in one line on stderr.
        """,
        examples=[
            "blendrig simplify take.csv --tolerance 0.01 -o keys.npz --json",
            "blendrig simplify take.csv --rig face.glb --face-tolerance 0.5% -o keys.glb",
        ],
    )
    p.add_argument("weights", metavar="WEIGHTS", type=existing_path, help="the dense weight curves")
    p.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path, help=".npz, .glb/.gltf or .csv")
    add_neutral_option(p)
    p.add_argument("--tolerance", type=float, help="largest weight error at a sample (default 0.01 "
                                                    "unless --face-tolerance is given)")
    p.add_argument("--rig", metavar="RIG", type=existing_path, help="the rig the curves drive")
    p.add_argument("--face-tolerance", metavar="T", help="largest face error: rig units or a percentage of the face size")
    p.add_argument("--interpolation", choices=("auto", "cubicspline", "linear"), default="auto",
                   help="keys joined by glTF's cubic spline or by straight lines (default auto: see above)")
    p.add_argument("--times", choices=("auto", "per-target", "shared"), default="auto",
                   help="key times per target (their union is written) or shared by all (default auto)")
    p.add_argument("--shared", action="store_true", help="the same as --times shared")
    p.add_argument("--angle-tolerance", metavar="RAD", type=float, default=None,
                   help="largest error of a rotation channel, radians (default 0.002)")
    p.add_argument("--position-tolerance", metavar="T", type=float, default=None,
                   help="largest error of a translation channel, rig units (default 0.1%% of the face size)")
    p.add_argument("--max-gap", type=int, default=60, help="the most samples between two keys (default 60)")


def _writer(args, rig, suffix: str):
    """``write(animation, path) -> (path, notes)`` for OUT's format."""
    from ..io import save_weights

    if suffix in GLTF:
        if args.rig.suffix.lower() in GLTF:
            from ..io.gltf.edit import edit_gltf
            from ..io.gltf.motion import motion_notes

            def write(anim, path):
                notes: list = []
                edit = edit_gltf(args.rig, path, animation=anim)
                motion_notes(notes, edit.motion)
                return path, [n for n in notes if "not written" in n or "not bound" in n]
            return write

        from ..io.gltf.write import write_gltf

        def write(anim, path):
            notes = []
            if anim.channels:
                notes.append(f"channels not written: {', '.join(list(anim.channels)[:9])}"
                             f"{' and more' if len(anim.channels) > 9 else ''} (a glb rebuilt from "
                             f"{args.rig.name} has no head or eye nodes; give a glb/gltf --rig to keep them)")
            write_gltf(rig, path, animation=anim)
            return path, notes
        return write

    if suffix in USD and rig is not None:  # the whole scene of a glb RIG with the take, else the curves alone

        def write(anim, path):
            from ..io.usd.scene import write_take_usd

            return path, list(write_take_usd(path, rig, anim, source=args.rig))
        return write

    def write(anim, path):
        return save_weights(anim, path), []
    return write


def _candidates(args, suffix: str) -> list[tuple[str, bool]]:
    """(interpolation, shared) pairs to try."""
    shared = True if args.shared or args.times == "shared" else (False if args.times == "per-target" else None)
    interp = args.interpolation
    if interp == "auto":
        # USD interpolates its time samples linearly: spline keys would be resampled on write
        interp = "linear" if suffix == ".csv" or suffix in USD else None
    interps = ("cubicspline", "linear") if interp is None else (interp,)
    shareds = (False, True) if shared is None else (shared,)
    return [(i, s) for i in interps for s in shareds]


def run(args: argparse.Namespace) -> dict:
    import tempfile

    from ..animation import Animation
    from ..animation.keys import channel_tolerances, simplify
    from ..errors import BlendrigError
    from ..io import load_weights

    out = args.output
    suffix = out.suffix.lower()
    if suffix not in (".npz", ".glb", ".gltf", ".csv") + USD:
        raise UserError(f"-o {out.name}: write .npz, .glb/.gltf, .usd/.usda/.usdc/.usdz or .csv")
    if suffix in GLTF and args.rig is None:
        raise UserError(f"-o {out.name}: a glTF output needs --rig RIG (the mesh the curves drive)")
    if suffix == ".csv" and args.interpolation == "cubicspline":
        raise UserError("a CSV holds no spline tangents: write .npz or .glb, or give --interpolation linear")
    if args.shared and args.times == "per-target":
        raise UserError("--shared and --times per-target contradict each other; give one")
    if args.tolerance is not None and not args.tolerance > 0:
        raise UserError(f"--tolerance must be > 0; got {args.tolerance}")
    for opt in ("angle_tolerance", "position_tolerance"):
        v = getattr(args, opt)
        if v is not None and not v > 0:
            raise UserError(f"--{opt.replace('_', '-')} must be > 0; got {v}")
    if args.face_tolerance is not None and args.rig is None:
        raise UserError("--face-tolerance needs --rig RIG (the face whose error it bounds)")
    rig = None
    if args.rig is not None:
        rig = load_rig(args.rig, args.neutral)
        curves = curves_from_file(args.weights, rig)
        if curves.report():
            note(args, "note: " + curves.report())
        anim = Animation(curves.times, curves.weights, rig.names, channels=curves.channels, units=curves.units)
    else:
        src = load_weights(args.weights)
        anim = Animation(src.times, src.weights, src.names, channels=src.channels, units=src.units)
    ftol = None
    if args.face_tolerance is not None:
        from ..analysis.compress import parse_tolerance

        ftol = parse_tolerance(args.face_tolerance, rig, "--face-tolerance")
    tol = args.tolerance if args.tolerance is not None or ftol is not None else 0.01
    if anim.T < 2:
        raise BlendrigError(f"{args.weights.name}: simplify needs at least 2 frames; got {anim.T}")
    kw = {} if args.angle_tolerance is None else {"angle": args.angle_tolerance}
    ctol = channel_tolerances(anim, rig=rig, position=args.position_tolerance, **kw)
    write = _writer(args, rig, suffix)
    t0 = time.perf_counter()
    tried = []
    with tempfile.TemporaryDirectory(prefix="blendrig-simplify-") as tmp:
        for interp, shared in _candidates(args, suffix):
            res = simplify(anim, tol, interpolation=interp, shared=shared, rig=rig, face_tolerance=ftol,
                           max_gap=args.max_gap, channel_tolerance=ctol)
            size = None
            if len(_candidates(args, suffix)) > 1:
                trial = Path(tmp) / f"{interp}-{int(shared)}{suffix}"
                write(res.animation, trial)
                size = trial.stat().st_size
            tried.append((size, interp, shared, res))
        dense_path = Path(tmp) / f"dense{suffix}"
        write(anim, dense_path)  # the dense take in the same format: what the keys are measured against
        dense_bytes = dense_path.stat().st_size
        size, interp, shared, res = min(tried, key=lambda x: (x[0] or 0))
        seconds = time.perf_counter() - t0
        written, notes = write(res.animation, out)
    for n in dict.fromkeys(notes):
        note(args, n if n.startswith(("note:", "warning:")) else "note: " + n)
    out_bytes = Path(written).stat().st_size if Path(written).is_file() else None
    face = "" if res.face_error is None else f", worst face error {res.face_error:.4g} {rig.units or 'rig units'}"
    chans = ""
    if res.channel_keys:
        n = sum(len(v) for v in res.channel_keys.values())
        chans = f"; {len(res.channel_keys)} channels: {anim.T * len(res.channel_keys)} keys -> {n}"
    emit(args, f"{res.keys_before} keys -> {res.keys_after} ({res.fraction:.1%}); worst weight error "
               f"{res.max_error:.4g}{face}{chans}\n{interp} keys, {'shared' if shared else 'per-target'} times: "
               f"{out_bytes} bytes (the dense take: {dense_bytes})\nwrote {written}")
    return {"output": str(written), "keys_before": res.keys_before, "keys_after": res.keys_after,
            "fraction": res.fraction, "max_error": res.max_error, "face_error": res.face_error,
            "key_times": res.animation.T, "interpolation": interp, "shared": res.shared,
            "bytes": out_bytes, "dense_bytes": dense_bytes,
            "candidates": [{"interpolation": i, "shared": s, "bytes": b} for b, i, s, _ in tried],
            "channels": {k: {"keys": int(len(v)), "tolerance": res.channel_tolerance[k],
                             "max_error": res.channel_errors[k]} for k, v in (res.channel_keys or {}).items()},
            "seconds": seconds, "units": None if rig is None else rig.units}


__all__ = ["register", "run"]
