"""``blendrig corrective add|bake``: pose-space (RBF) correctives (paper 001 §6.2–6.3) — key one
from a sculpted mesh at a pose, or bake a rig's correctives into combination shapes (§3.3)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import add_command, add_neutral_option, emit, existing_path, load_rig, note, output_path
from ._run import UserError
from ._paths import existing_file

#: Output suffixes whose files keep pose correctives as they are (others need --bake).
KEEPS_CORRECTIVES = (".glb", ".gltf", ".npz")


def register(subparsers) -> None:
    p = add_command(
        subparsers, "corrective", _needs_subcommand,
        summary="add a pose-space (RBF) corrective from a sculpt, or bake correctives into combination shapes",
        description="""
            Pose-space correctives (paper 001 §6.2–6.3): corrective deltas keyed at poses in
            weight space, interpolated by radial basis functions. `add` keys one from a
            sculpted mesh; `bake` turns a rig's correctives into combination shapes.
        """,
        examples=['blendrig corrective add face.glb --pose "jawOpen=1,mouthSmileLeft=0.5" --sculpt sculpt.obj -o out.glb',
                  "blendrig corrective bake out.glb -o baked.glb"])
    sub = p.add_subparsers(dest="corrective_command", metavar="SUBCOMMAND")

    a = add_command(
        sub, "add", run_add, summary="key a corrective at a pose from a sculpted mesh",
        description="""
            Key a pose-space corrective of RIG at --pose from --sculpt, a mesh of the rig's
            vertices sculpted at that pose (OBJ or PLY, the rig's vertex order): the stored
            delta is what the sculpt adds to the rig's face there, so the rig gives the sculpt
            exactly at the pose. A new corrective is driven by the pose's targets; it is also
            keyed at the neutral and at each of its targets alone (zero deltas) unless
            --no-anchors, so the rest face and the primary targets stay as they were. Keying
            the same --name again adds a pose. Between keys the corrective is interpolated by
            a radial basis function (--kernel, --width in weight units; gaussian and inverse
            multiquadric fade away from the keys, thin-plate, cubic and multiquadric have an
            affine term). OUT (.glb/.gltf/.npz) keeps the corrective; with --bake it is
            replaced by fitted combination shapes (products of its targets, with in-betweens
            along the diagonal) and the bake's largest error against the RBF is reported.
        """,
        examples=[
            'blendrig corrective add face.glb --pose "jawOpen=1,mouthSmileLeft=0.5" --sculpt sculpt.obj -o out.glb',
            'blendrig corrective add out.glb --pose "jawOpen=0.5,mouthSmileLeft=1" --sculpt s2.obj '
            '--name "jawOpen+mouthSmileLeft" -o out2.glb --json',
            'blendrig corrective add face.npz --pose "a=1,b=1" --sculpt s.ply --kernel thin_plate --bake -o baked.glb',
        ])
    a.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(a)
    a.add_argument("--pose", required=True, metavar="NAME=W,...",
                   help="the pose the sculpt was made at: target=weight pairs (others 0)")
    a.add_argument("--sculpt", required=True, type=existing_file, metavar="MESH",
                   help="the sculpted face at the pose (.obj or .ply with the rig's vertices)")
    a.add_argument("--name", help="the corrective (default: the pose's targets joined by +)")
    a.add_argument("--kernel", choices=("gaussian", "inverse_multiquadric", "multiquadric", "thin_plate", "cubic"),
                   help="the radial basis function (default gaussian; an existing corrective keeps its own)")
    a.add_argument("--width", type=float, metavar="EPS", help="the kernel width in weight units (default 1)")
    poly = a.add_mutually_exclusive_group()
    poly.add_argument("--polynomial", dest="polynomial", action="store_const", const=True,
                      help="with the affine term (default: thin_plate, cubic, multiquadric)")
    poly.add_argument("--no-polynomial", dest="polynomial", action="store_const", const=False,
                      help="without the affine term")
    a.add_argument("--no-anchors", action="store_true",
                   help="do not key the pose's targets alone with zero deltas")
    _bake_options(a)
    a.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path,
                   help="the rig with the corrective (.glb, .gltf or .npz; other formats need --bake)")
    a.set_defaults(command="corrective add")

    b = add_command(
        sub, "bake", run_bake, summary="replace a rig's correctives by fitted combination shapes",
        description="""
            Replace every pose-space corrective of RIG by combination shapes (paper 001 §3.3):
            one product combination per subset of its targets with two or more members, the
            full one with in-betweens at the sculpted poses' products, fitted by least squares
            to the RBF over poses sampled in the keys' box. Prints, per corrective, the largest
            vertex error of the bake against the RBF over other sampled poses (rig units and
            relative to the sculpted deltas' largest displacement).
        """,
        examples=["blendrig corrective bake face.glb -o baked.glb",
                  "blendrig corrective bake face.npz -o baked.npz --samples 1024 --json"])
    b.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(b)
    b.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path, help="the baked rig")
    _bake_options(b, flag=False)
    b.set_defaults(command="corrective bake")


def _needs_subcommand(args: argparse.Namespace) -> dict:
    raise UserError("blendrig corrective needs a subcommand: add or bake (blendrig corrective --help)")


def _bake_options(p, flag: bool = True) -> None:
    if flag:
        p.add_argument("--bake", action="store_true",
                       help="write the correctives as fitted combination shapes (and report the error)")
    p.add_argument("--samples", type=int, default=256, metavar="N",
                   help="poses sampled to fit the bake and as many to measure it (default 256)")
    p.add_argument("--seed", type=int, default=0, help="the bake's sampling seed (default 0)")


def parse_pose(text: str, rig) -> dict[str, float]:
    """``"jawOpen=1,mouthSmileLeft=0.5"`` as {name: weight}, names checked against ``rig``."""
    out: dict[str, float] = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, eq, value = item.partition("=")
        name = name.strip()
        if not eq or not name:
            raise UserError(f"--pose: {item!r} is not NAME=WEIGHT (e.g. --pose \"jawOpen=1,mouthSmileLeft=0.5\")")
        try:
            w = float(value)
        except ValueError:
            raise UserError(f"--pose: the weight of {name!r} must be a number; got {value.strip()!r}") from None
        if name not in rig.names:
            import difflib

            close = difflib.get_close_matches(name, rig.names, n=3)
            raise UserError(f"--pose: {name!r} is not a target of the rig"
                            + (f"; did you mean {', '.join(close)}?" if close else ""))
        if name in out:
            raise UserError(f"--pose names {name!r} twice")
        out[name] = w
    if not out:
        raise UserError("--pose is empty; give NAME=WEIGHT pairs, e.g. --pose \"jawOpen=1,mouthSmileLeft=0.5\"")
    return out


def _read_sculpt(path, rig):
    suffix = path.suffix.lower()
    if suffix == ".obj":
        from ..io.obj import read_obj

        positions = read_obj(path)[0]
    elif suffix == ".ply":
        from ..io.ply import read_ply

        positions = read_ply(path)[0]
    else:
        raise UserError(f"--sculpt must be an .obj or .ply mesh; got {path.name}")
    if positions.shape != (rig.V, 3):
        raise UserError(f"--sculpt {path.name} has {positions.shape[0]} vertices; the rig has {rig.V} "
                        "(sculpt the rig's own mesh, vertex order kept)")
    return positions


def _write(args, rig) -> dict:
    from ..io import save

    out = args.output
    report = None
    if getattr(args, "bake", True):
        from ..correctives import bake_correctives

        if args.samples < 8:
            raise UserError(f"--samples must be at least 8; got {args.samples}")
        rig, report = bake_correctives(rig, samples=args.samples, seed=args.seed)
    elif out.suffix.lower() not in KEEPS_CORRECTIVES:
        raise UserError(f"{out.name}: only .glb, .gltf and .npz keep pose correctives; write one of those "
                        "or pass --bake (combination shapes)")
    lost = [c.inbetween_name(w) for c in rig.combinations for w, _ in c.inbetweens]
    if lost and out.suffix.lower() not in KEEPS_CORRECTIVES:
        from ..rig import Combination

        note(args, f"{out.name} cannot keep combinations' in-betweens; dropped {', '.join(lost[:5])}"
                   + (f" and {len(lost) - 5} more" if len(lost) > 5 else "") + " (write .glb, .gltf or .npz to keep them)")
        rig = rig.replace(combinations=tuple(Combination(c.members, c.delta, c.method) for c in rig.combinations))
    path = save(rig, out)
    src = args.rig
    if src.is_file() and src.suffix.lower() in (".glb", ".gltf", ".vrm"):
        from ._take import scene_drops

        # the output is written from the rig: the source file's other parts are named, not lost silently
        lost = scene_drops(src, rig, Path(path), f"{Path(path).name} is written from the rig (its meshes, targets "
                                                 "and correctives)")
        vrm = " its VRM extension (the expressions are plain morph targets there)" if src.suffix.lower() == ".vrm" else ""
        if lost or vrm:
            note(args, (lost + (";" + vrm if vrm else "")) if lost
                 else f"note: {Path(path).name} is written from the rig: not written from {src.name}:{vrm}")
    return path, report, rig


def _bake_lines(report, units) -> str:
    u = units or "rig units"
    return "\n".join(
        f"baked {n} into {', '.join(c)}: max error {e:.4g} {u} ({100 * r:.2f}% of its largest sculpted "
        f"displacement; {k:.3g} at the keys) over {report.samples} sampled poses"
        for n, c, e, r, k in zip(report.names, report.combinations, report.max_error,
                                 report.relative_error, report.key_error))


def run_add(args: argparse.Namespace) -> dict:
    import numpy as np

    from ..correctives import add_corrective
    from ..evaluate import evaluate

    rig = load_rig(args.rig, args.neutral)
    pose = parse_pose(args.pose, rig)
    sculpt = _read_sculpt(args.sculpt, rig)
    if args.width is not None and not (np.isfinite(args.width) and args.width > 0):
        raise UserError(f"--width must be a number > 0; got {args.width}")
    name = args.name or "+".join(pose)
    new = add_corrective(rig, pose, sculpt, name=name, kernel=args.kernel, width=args.width,
                         polynomial=args.polynomial, anchors=not args.no_anchors)
    w = np.zeros(rig.K)
    for n, v in pose.items():
        w[rig.index(n)] = v
    fit = float(np.sqrt(((evaluate(new, w) - sculpt) ** 2).sum(axis=1)).max())
    moved = float(np.sqrt(((sculpt - evaluate(rig.replace(correctives=tuple(
        c for c in rig.correctives if c.name != name)), w)) ** 2).sum(axis=1)).max())
    pc = next(c for c in new.correctives if c.name == name)
    path, report, written = _write(args, new)
    text = (f"corrective {name!r} ({pc.kernel}, width {pc.width:g}) keyed at "
            f"{', '.join(f'{n}={v:g}' for n, v in pose.items())}: {len(pc.poses)} poses, the sculpt "
            f"moves up to {moved:.4g} {rig.units or 'rig units'} off the rig's face there")
    if report is not None:
        text += "\n" + _bake_lines(report, rig.units)
    if written.correctives and fit > 1e-6 * (1.0 + moved):
        note(args, f"the rig misses the sculpt by {fit:.3g} at its pose")
    emit(args, text + f"\nwrote {path}")
    return {"output": str(path), "bake": None if report is None else report.as_dict(), "corrective": name, "drivers": list(pc.drivers), "poses": pc.poses.tolist(),
            "kernel": pc.kernel, "width": pc.width, "affine": pc.affine, "sculpt_offset": moved,
            "error_at_pose": fit, "units": rig.units}


def run_bake(args: argparse.Namespace) -> dict:
    rig = load_rig(args.rig, args.neutral)
    if not rig.correctives:
        raise UserError(f"{args.rig.name} has no pose correctives to bake")
    path, report, _ = _write(args, rig)
    emit(args, _bake_lines(report, rig.units) + f"\nwrote {path}")
    return {"output": str(path), "bake": report.as_dict(), "units": rig.units}


__all__ = ["register", "run_add", "run_bake", "parse_pose"]
