"""``blendrig retarget WEIGHTS --to RIG -o OUT.csv``: a performance onto another rig."""

from __future__ import annotations

import argparse

import numpy as np

from ._common import (UserError, add_command, add_neutral_option, curves_from_file, emit, existing_path,
                      load_rig, note, output_dir, output_path)

# channels plotted in the report: those the limits touch, then the most clipped ones (at most)
REPORT_CHANNELS = 4


def register(subparsers) -> None:
    p = add_command(
        subparsers, "retarget", run,
        summary="retarget weight curves onto another rig: by name, a learned map, under its limits",
        description="""
            Expression cloning (paper 001 §5.3): the curves of WEIGHTS become slider values of
            the rig --to by name through the naming conventions (parallel parameterization),
            through --map FILE (CSV source,target,scale), or through a linear map learned from
            corresponding poses (--cloning-poses SRC_W.csv TGT_W.csv: the same poses as source
            and target weights, one per row; the regularization is chosen on held-out poses).
            The result is then kept within the rig's slider limits and every --limit (fixed,
            "jawOpen<=0.6", or depending on other targets, "jawOpen<=1-0.3*mouthSmile_L"):
            clipped frame by frame, or with --movement-matching by matching the curves'
            temporal derivatives under the limits (Seol et al. 2012), which keeps the shape of
            the motion where the rig cannot follow it. --json reports both derivative errors.

            The take's extra channels (Live Link's head and eye rotations, a solve's HeadX/Y/Z,
            a glb take's node channels) pass through unchanged: no rig limit applies to them. A
            --map row whose source is a channel maps it instead (renamed, scaled: e.g.
            HeadYaw,HeadYaw,-1 converts a yaw to the opposite sign); the channels no row
            names pass through.
        """,
        examples=[
            "blendrig retarget take.csv --to character.glb --movement-matching "
            "--limit 'jawOpen<=1-0.3*mouthSmile_L' -o take_character.csv --json",
            "blendrig retarget take.csv --to creature.glb --map arkit_to_creature.csv -o creature.csv",
        ],
    )
    p.add_argument("weights", metavar="WEIGHTS", type=existing_path,
                   help="weight curves (.csv incl. Live Link, .npz, or a glb's animation)")
    p.add_argument("--to", metavar="RIG", required=True, type=existing_path, dest="rig",
                   help="the rig to retarget onto (its names, limits and drivers are used)")
    add_neutral_option(p)
    p.add_argument("-o", "--output", metavar="OUT.csv", required=True, type=output_path,
                   help="the retargeted curves (.csv or .npz)")
    p.add_argument("--map", metavar="FILE", type=existing_path,
                   help="mapping CSV source,target,scale (instead of matching names)")
    p.add_argument("--cloning-poses", metavar=("SRC_W.csv", "TGT_W.csv"), nargs=2, type=existing_path,
                   help="corresponding poses as source and target weights: learn the linear map")
    p.add_argument("--movement-matching", action="store_true",
                   help="match temporal derivatives under the limits instead of clipping each frame")
    p.add_argument("--limit", metavar="EXPR", action="append", default=[],
                   help="an extra limit, e.g. 'jawOpen<=0.6' or 'jawOpen<=1-0.3*mouthSmile_L' (repeatable)")
    p.add_argument("--report", metavar="DIR", type=output_dir,
                   help="write the curves before/after (PNG) and a contact sheet into DIR")


def _clone(args, anim, rig):
    """(target weights (T, K), a dict for the JSON)."""
    from ..io import load_weights

    if args.map is not None and args.cloning_poses is not None:
        raise UserError("give --map or --cloning-poses, not both")
    if args.map is not None:
        from ..transfer.cloning import clone_by_mapping, read_mapping

        rows = [r for r in read_mapping(args.map) if r[0] not in anim.channels]
        if not rows:
            raise UserError(f"--map {args.map.name} names only channels of {args.weights.name}; "
                            "give rows source,target,scale for its weight curves too")
        return clone_by_mapping(anim.weights, anim.names, rig.names, rows), {"method": "map"}
    if args.cloning_poses is not None:
        from ..errors import BlendrigError
        from ..transfer.cloning import fit_linear_cloning

        src = load_weights(args.cloning_poses[0])
        tgt = curves_from_file(args.cloning_poses[1], rig)
        if src.T != tgt.weights.shape[0]:
            raise BlendrigError(f"--cloning-poses: {args.cloning_poses[0].name} has {src.T} poses, "
                                f"{args.cloning_poses[1].name} {tgt.weights.shape[0]}; they must correspond row by row")
        missing = [n for n in anim.names if n not in src.names]
        if missing:
            raise BlendrigError(f"--cloning-poses: {args.cloning_poses[0].name} lacks the curves "
                                f"{', '.join(missing[:6])} of {args.weights.name}")
        model = fit_linear_cloning(src.select(anim.names).weights, tgt.weights)
        return model.apply(anim.weights), {"method": "linear", "l2": model.l2,
                                           "held_out_error": model.held_out_error}
    curves = curves_from_file(args.weights, rig, animation=anim)
    if curves.report():
        note(args, "note: " + curves.report())
    return curves.weights, {"method": "names"}


def map_channels(channels: dict, mapping) -> tuple[dict, list[str]]:
    """The take's channels after the mapping rows whose source is a channel (``target +=
    scale * source``); channels no row names pass through. Returns (channels, the names of the
    channels that were mapped)."""
    rows = [(s, t, k) for s, t, k in (mapping or []) if s in channels]
    out = {n: np.asarray(v, np.float64) for n, v in channels.items() if n not in {s for s, _, _ in rows}}
    mapped = {}
    for s, t, k in rows:
        mapped[t] = mapped.get(t, 0.0) + k * np.asarray(channels[s], np.float64)
    clash = [t for t in mapped if t in out]
    if clash:
        raise UserError(f"--map writes the channel {clash[0]!r}, which the take already carries unmapped; "
                        f"map that channel too, or name another target")
    out.update(mapped)
    return out, sorted({s for s, _, _ in rows})


def run(args: argparse.Namespace) -> dict:
    from ..animation import Animation
    from ..io import load_weights, save_weights
    from ..solve.bounds import resolve_bounds
    from ..transfer.movement import clip_frames, derivative_error, movement_match, parse_limit

    anim = load_weights(args.weights)
    rig = load_rig(args.rig, args.neutral)
    limits = [parse_limit(t, rig.names) for t in args.limit]
    source, cloning = _clone(args, anim, rig)
    lo, hi = resolve_bounds(rig, True)
    if args.movement_matching:
        res = movement_match(source, rig.names, lo, hi, limits)
        weights, clipped, limited = res.weights, res.clipped, res.limited_frames
    else:
        weights = clipped = clip_frames(source, rig.names, lo, hi, limits)
        limited = int(np.any(np.abs(clipped - source) > 1e-12, axis=1).sum())
    mapping = None
    if args.map is not None:
        from ..transfer.cloning import read_mapping

        mapping = read_mapping(args.map)
    channels, mapped = map_channels(dict(anim.channels), mapping)
    take = Animation(np.asarray(anim.times), weights, rig.names, channels=channels, units=anim.units)
    if args.output.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz") and args.rig.suffix.lower() in (".glb", ".gltf"):
        from ..io.usd.scene import write_take_usd  # USD wherever glb: the whole scene of --to with the take

        for line in write_take_usd(args.output, rig, take, source=args.rig):
            note(args, line)
        out = args.output
    else:
        out = save_weights(take, args.output)
    err, err_clip = derivative_error(weights, source), derivative_error(clipped, source)
    report = None
    if args.report is not None:
        from ..report.transfer import retarget_plot

        touched = list(dict.fromkeys(lim.target for lim in limits))
        moved = np.abs(clipped - source).sum(axis=0)
        for k in np.argsort(-moved):
            if len(touched) >= REPORT_CHANNELS or moved[k] == 0:
                break
            if rig.names[k] not in touched:
                touched.append(rig.names[k])
        cols = lambda a: {n: a[:, rig.index(n)] for n in touched}  # noqa: E731
        bounds = {}
        for n in touched:
            b = np.full(len(weights), hi[rig.index(n)])
            for lim in limits:
                if lim.target == n and lim.upper:
                    b = np.minimum(b, lim.bound({m: weights[:, rig.index(m)] for m in rig.names}))
            bounds[n] = b
        curves = {"source": cols(source), "clipped per frame": cols(clipped)}
        if args.movement_matching:
            curves["movement matching"] = cols(weights)
        report = retarget_plot(args.report, np.asarray(anim.times), curves, bounds, touched,
                               title=f"derivative RMS error: clipping {err_clip:.4g}, ours {err:.4g}")
    emit(args, f"retargeted {len(weights)} frames onto {rig.K} targets ({cloning['method']}); "
               f"{limited} frames over a limit; derivative error {err:.4g} (per-frame clipping {err_clip:.4g})"
               + (f"; {len(channels)} channels kept" + (f" ({len(mapped)} through --map)" if mapped else "")
                  if channels else "")
               + f"\nwrote {out}" + (f" and {report}" if report else ""))
    return {"output": str(out), "frames": int(len(weights)), "clipped_frames": limited,
            "derivative_error": err, "derivative_error_clipping": err_clip,
            "movement_matching": bool(args.movement_matching), "limits": [str(x) for x in limits],
            "cloning": cloning, "report": None if report is None else str(report),
            "channels": sorted(channels), "mapped_channels": mapped}


__all__ = ["register", "run"]
