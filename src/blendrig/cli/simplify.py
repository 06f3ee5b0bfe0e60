"""``blendrig simplify WEIGHTS --tolerance T -o OUT``: dense capture curves turned into few keys
(paper 001 §5.4), by the optimal dynamic programme, with spline or linear keys."""

from __future__ import annotations

import argparse
import time

from ._common import UserError, add_command, curves_from_file, emit, existing_path, note, output_path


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
            face size like 0.5%%) bounds that distance instead of (or with) --tolerance.

            OUT: .npz (an animation with its tangents), .glb/.gltf (needs --rig: the rig with
            the simplified animation, CUBICSPLINE where the rig has no in-betweens or
            combinations), or .csv (linear keys only: a CSV holds no tangents).
        """,
        examples=[
            "blendrig simplify take.csv --tolerance 0.01 -o keys.npz --json",
            "blendrig simplify take.csv --rig face.glb --face-tolerance 0.5% -o keys.glb",
        ],
    )
    p.add_argument("weights", metavar="WEIGHTS", type=existing_path, help="the dense weight curves")
    p.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path, help=".npz, .glb/.gltf or .csv")
    p.add_argument("--tolerance", type=float, help="largest weight error at a sample (default 0.01 "
                                                    "unless --face-tolerance is given)")
    p.add_argument("--rig", metavar="RIG", type=existing_path, help="the rig the curves drive")
    p.add_argument("--face-tolerance", metavar="T", help="largest face error: rig units or a percentage of the face size")
    p.add_argument("--interpolation", choices=("cubicspline", "linear"), default="cubicspline")
    p.add_argument("--shared", action="store_true", help="key every curve at the same times")
    p.add_argument("--max-gap", type=int, default=60, help="the most samples between two keys (default 60)")


def run(args: argparse.Namespace) -> dict:
    from ..animation import Animation
    from ..animation.keys import simplify
    from ..errors import BlendrigError
    from ..io import load, load_weights, save, save_weights

    out = args.output
    suffix = out.suffix.lower()
    if suffix not in (".npz", ".glb", ".gltf", ".csv", ".usd", ".usda", ".usdc", ".usdz"):
        raise UserError(f"-o {out.name}: write .npz, .glb/.gltf, .usd/.usda/.usdc/.usdz or .csv")
    if suffix in (".glb", ".gltf") and args.rig is None:
        raise UserError(f"-o {out.name}: a glTF output needs --rig RIG (the mesh the curves drive)")
    if suffix == ".csv" and args.interpolation != "linear":
        raise UserError("a CSV holds no spline tangents: write .npz or .glb, or give --interpolation linear")
    if args.tolerance is not None and not args.tolerance > 0:
        raise UserError(f"--tolerance must be > 0; got {args.tolerance}")
    if args.face_tolerance is not None and args.rig is None:
        raise UserError("--face-tolerance needs --rig RIG (the face whose error it bounds)")
    rig = None
    if args.rig is not None:
        rig = load(args.rig)
        curves = curves_from_file(args.weights, rig)
        if curves.report():
            note(args, "note: " + curves.report())
        anim = Animation(curves.times, curves.weights, rig.names)
    else:
        src = load_weights(args.weights)
        anim = Animation(src.times, src.weights, src.names)
    ftol = None
    if args.face_tolerance is not None:
        from ..analysis.compress import parse_tolerance

        ftol = parse_tolerance(args.face_tolerance, rig, "--face-tolerance")
    tol = args.tolerance if args.tolerance is not None or ftol is not None else 0.01
    if anim.T < 2:
        raise BlendrigError(f"{args.weights.name}: simplify needs at least 2 frames; got {anim.T}")
    t0 = time.perf_counter()
    res = simplify(anim, tol, interpolation=args.interpolation, shared=args.shared, rig=rig,
                   face_tolerance=ftol, max_gap=args.max_gap)
    seconds = time.perf_counter() - t0
    if suffix in (".usd", ".usda", ".usdc", ".usdz"):  # the whole scene of a glb RIG, else the curves
        from ..io.usd_scene import write_take_usd

        if rig is None:
            written = save_weights(res.animation, out)  # the curves alone, a SkelAnimation
        else:
            written = out
            for line in write_take_usd(out, rig, res.animation, source=args.rig):
                note(args, line)
    elif suffix == ".npz" or suffix == ".csv":
        written = save_weights(res.animation, out)
    else:
        written = save(rig, out, animation=res.animation)
    face = "" if res.face_error is None else f", worst face error {res.face_error:.4g} {rig.units or 'rig units'}"
    emit(args, f"{res.keys_before} keys -> {res.keys_after} ({res.fraction:.1%}); worst weight error "
               f"{res.max_error:.4g}{face}\nwrote {written}")
    return {"output": str(written), "keys_before": res.keys_before, "keys_after": res.keys_after,
            "fraction": res.fraction, "max_error": res.max_error, "face_error": res.face_error,
            "key_times": res.animation.T, "interpolation": args.interpolation, "shared": res.shared,
            "seconds": seconds, "units": None if rig is None else rig.units}


__all__ = ["register", "run"]
