"""``blendrig rig-from-examples --generic RIG --neutral MESH --examples DIR -o person.glb``: a
person's whole rig from a generic rig and a few of the person's expressions (paper 001 §8.1)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import UserError, add_command, count, emit, existing_path, note, output_path, progress_bar

MESH_SUFFIXES = (".obj", ".ply")


def register(subparsers) -> None:
    p = add_command(
        subparsers, "rig-from-examples", run,
        summary="build a person's whole rig from a generic rig, their neutral and a few example scans",
        description="""
            Example-based facial rigging (Li, Weise & Pauly 2010; paper 001 §8.1): every target
            of the generic rig is deformation-transferred onto the person's neutral and then
            fitted so that the person's example expressions (3 to 8 scans in DIR, .obj or .ply
            with the neutral's topology, one expression each, in file-name order) are
            reproduced. The examples' weights are estimated too (alternating with the targets'
            fit, within the generic rig's limits, pulled toward the weights the example gets on
            the transferred rig), and the transfer is the regularizer where the examples say
            nothing. A per-triangle map learned from the examples carries what they teach to
            the other targets (--plain-prior: the paper's own prior, plain transfer).

            Names, limits and metadata are the generic rig's; in-betweens and combination
            shapes of the generic rig are not fitted and not kept (a note says so). The output
            is in the neutral's units (the generic rig's, unless --units says otherwise).
        """,
        examples=[
            "blendrig rig-from-examples --generic ict.glb --neutral me/neutral.obj --examples me/scans -o me.glb",
            "blendrig rig-from-examples --generic ict.npz --neutral n.obj --examples scans --iterations 6 -o me.npz --json",
            "blendrig rig-from-examples --generic ict.glb --neutral n.obj --examples scans --weights guess.csv -o me.glb",
        ],
    )
    p.add_argument("--generic", metavar="RIG", required=True, type=existing_path,
                   help="the generic rig (.glb, .gltf, .npz, OBJ folder or its neutral)")
    p.add_argument("--neutral", metavar="MESH", required=True, type=existing_path,
                   help="the person's neutral (.obj, .ply, or a rig file whose neutral is taken)")
    p.add_argument("--examples", metavar="DIR", required=True, type=existing_path,
                   help="a folder of the person's example expressions (.obj/.ply, the neutral's topology)")
    p.add_argument("-o", "--output", metavar="RIG.glb", required=True, type=output_path,
                   help="the person's rig (.glb, .gltf, .npz, or a folder)")
    p.add_argument("--weights", metavar="W.csv", type=existing_path,
                   help="the examples' approximate weights (the paper's user-given prior): weight curves "
                        "(.csv, .npz) with one frame per example, in the examples' file-name order, "
                        "matched to the generic rig's targets by name (default: estimated)")
    p.add_argument("--iterations", type=count, default=3, metavar="N",
                   help="alternations of the targets' fit and the weights' estimate (default 3)")
    p.add_argument("--beta", type=float, default=0.01,
                   help="weight of the closeness to the transferred targets (default 0.01)")
    p.add_argument("--plain-prior", action="store_true",
                   help="the paper's prior: plain deformation transfer (no map learned from the examples)")
    p.add_argument("--units", choices=("m", "cm", "mm"), help="units of the generic rig when it does not say")


def _read_examples(folder: Path, V: int) -> tuple[list[str], np.ndarray]:
    from ..errors import BlendrigError
    from ..io.mesh import read_mesh

    if not folder.is_dir():
        raise UserError(f"--examples must be a folder of .obj/.ply scans; {folder} is a file")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if not paths:
        raise UserError(f"--examples {folder} holds no .obj or .ply file")
    out = []
    for p in paths:
        pos = read_mesh(p)[0]
        if len(pos) != V:
            raise BlendrigError(f"example {p.name} has {len(pos)} vertices; the neutral has {V} "
                                "(the examples must have the neutral's topology)")
        out.append(np.asarray(pos, dtype=np.float64))
    return [p.stem for p in paths], np.stack(out)


def run(args: argparse.Namespace) -> dict:
    from ..errors import BlendrigError
    from ..io import load, save
    from ..transfer import rig_from_examples
    from ..io.mesh import read_mesh

    generic = load(args.generic, **({"units": args.units} if args.units else {}))
    pos = read_mesh(args.neutral)[0]
    if len(pos) != generic.V:
        raise BlendrigError(f"topology mismatch: the generic rig has {generic.V} vertices, "
                            f"{args.neutral.name} {len(pos)} (the neutral must have the generic rig's topology)")
    names, scans = _read_examples(args.examples, generic.V)
    if len(names) < 3 or len(names) > 8:
        note(args, f"note: {len(names)} examples; the method is made for 3 to 8")
    if generic.inbetweens or generic.combinations:
        note(args, f"note: the generic rig's {len(generic.inbetweens)} in-betweens and "
                   f"{len(generic.combinations)} combination shapes are not fitted and not kept")
    prior = None
    if args.weights is not None:
        from ._common import curves_from_file

        curves = curves_from_file(args.weights, generic.replace(inbetweens=(), combinations=()))
        if curves.report():
            note(args, "note: --weights: " + curves.report())
        prior = np.asarray(curves.weights, dtype=np.float64)
        if len(prior) != len(names):
            raise BlendrigError(f"--weights {args.weights.name} has {len(prior)} frames; give one per "
                                f"example ({len(names)}: {', '.join(names)})")
    with progress_bar(args, args.iterations, "fitting", unit="iteration", min_total=1) as bar:
        res = rig_from_examples(generic, pos, scans, prior, iterations=args.iterations, beta=args.beta,
                                learn_map=not args.plain_prior, progress=bar)
    out = save(res.rig, args.output)
    top = {}
    for n, w in zip(names, res.weights):
        order = np.argsort(-w)[:3]
        top[n] = {res.rig.names[i]: round(float(w[i]), 4) for i in order if w[i] > 1e-4}
    emit(args, f"fitted {res.rig.K} targets to {len(names)} examples in {res.seconds:.2f} s; examples RMS "
               f"{res.residuals[0]:.4g} (transfer) -> {res.residuals[-1]:.4g} {res.rig.units or 'units'}"
               f"\nwrote {out}")
    return {"output": str(out), "targets": list(res.rig.names), "examples": names,
            "weights": top, "residuals": res.residuals.tolist(),
            "example_rmse": dict(zip(names, res.example_rmse.tolist())), "units": res.rig.units,
            "seconds": res.seconds}


__all__ = ["register", "run"]
