"""``blendrig discover SEQUENCE -k 50 -o RIG.glb``: a rig of sparse localized components found in
a mesh sequence (SPLOCS; paper 001 §8.3), compared with PCA and ICA in the report."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ._common import UserError, add_command, emit, existing_path, output_dir, output_path, progress_bar


def register(subparsers) -> None:
    p = add_command(
        subparsers, "discover", run,
        summary="discover a rig's targets from a mesh sequence (sparse localized components, SPLOCS)",
        description="""
            Finds K sparse, localized deformation components in SEQUENCE (Neumann et al. 2013;
            paper 001 §8.3): an ℓ1 penalty over vertices of each vertex's ℓ2 displacement,
            support maps from geodesic distances (no penalty within --d-min of a component's
            centre, full beyond --d-max; both fractions of the face's bounding-box diagonal),
            components by ADMM and weights by bounded least squares, alternated. The result is
            written as a rig: the rest face as neutral, one target per component.

            SEQUENCE is a sequence .npz, a folder of OBJ/PLY frames, or an animated glb/gltf.
            Its triangles come from --mesh (an OBJ/PLY or a rig file), else from the glb's rig
            or the folder's first OBJ. --rest mean (default: weights in [-1, 1]), mesh (the
            --mesh positions, e.g. a neutral: weights in [0, 1]) or a frame number. --report
            DIR adds heat maps of the components and the comparison with PCA and ICA
            (reconstruction RMSE and locality: the share of each component's energy within
            d_max of its centre); ICA needs scikit-learn.
        """,
        examples=[
            "blendrig discover frames.npz --mesh neutral.obj --rest mesh -k 50 -o found.glb --report rep/",
            "blendrig discover take.glb -k 20 -o found.npz --json",
        ],
    )
    p.add_argument("sequence", metavar="SEQUENCE", type=existing_path, help="the mesh sequence")
    p.add_argument("-k", "--components", type=int, default=50, help="number of components (default 50)")
    p.add_argument("-o", "--output", metavar="RIG", required=True, type=output_path, help="the rig to write")
    p.add_argument("--mesh", metavar="MESH", type=existing_path, help="the sequence's topology (OBJ/PLY or rig)")
    p.add_argument("--rest", default="mean", help="mean, mesh, or a frame number (default mean)")
    p.add_argument("--d-min", type=float, default=0.04, help="support radius without penalty (default 0.04)")
    p.add_argument("--d-max", type=float, default=0.2, help="support radius of full penalty (default 0.2)")
    p.add_argument("--sparsity", type=float, default=0.03, help="the group penalty λ per frame (default 0.03)")
    p.add_argument("--geodesic", choices=("heat", "graph"), default="heat",
                   help="support-map distances: the heat method (default) or edge paths")
    p.add_argument("--iterations", type=int, default=10, help="alternations (default 10)")
    p.add_argument("--report", metavar="DIR", type=output_dir, help="heat maps and the PCA/ICA comparison")


def _topology(args, seq_path: Path):
    """(faces, positions or None, units) of the sequence's mesh."""
    from ..errors import BlendrigError

    src = args.mesh
    if src is None:
        if seq_path.suffix.lower() in (".glb", ".gltf"):
            src = seq_path
        elif seq_path.is_dir():
            objs = sorted(q for q in seq_path.iterdir() if q.suffix.lower() in (".obj", ".ply"))
            src = objs[0] if objs else None
    if src is None:
        raise UserError(f"{seq_path.name} holds no triangles: give --mesh MESH (an OBJ/PLY or a rig with its topology)")
    from ..io.mesh import read_mesh

    pos, faces, _, rig = read_mesh(src)
    if faces is None or len(faces) == 0:
        raise BlendrigError(f"{src.name} has no triangles (the support maps need the mesh's edges)")
    return faces, pos, (rig.units if rig is not None else None)


def run(args: argparse.Namespace) -> dict:
    from ..discover import splocs
    from ..errors import BlendrigError
    from ..io import save
    from ..io.sequence import load_sequence

    seq = load_sequence(args.sequence)
    faces, pos, units = _topology(args, args.sequence)
    if pos is not None and len(pos) != seq.V:
        raise BlendrigError(f"the mesh has {len(pos)} vertices; the frames of {args.sequence.name} have {seq.V}")
    if seq.missing.any():
        raise BlendrigError(f"{int(seq.missing.sum())} frame(s) of {args.sequence.name} hold NaN (not captured); "
                            "discovery needs complete frames")
    frames = np.asarray(seq.frames, np.float64)
    if seq.T < 2:
        raise BlendrigError(f"{args.sequence.name} has {seq.T} frame; discovery needs at least 2")
    if args.components > seq.T:
        raise BlendrigError(f"-k {args.components} is more than the {seq.T} frames of {args.sequence.name} allow "
                            f"(at most {seq.T})")
    rest = None
    if args.rest == "mesh":
        if pos is None or args.mesh is None:
            raise UserError("--rest mesh needs --mesh MESH")
        rest = pos
    elif args.rest != "mean":
        try:
            i = int(args.rest)
        except ValueError:
            raise UserError(f"--rest must be mean, mesh or a frame number; got {args.rest!r}") from None
        if not 0 <= i < seq.T:
            raise BlendrigError(f"--rest {i} is outside the {seq.T} frames (0..{seq.T - 1})")
        rest = frames[i]
    t0 = time.perf_counter()
    with progress_bar(args, args.components + args.iterations, "discovering", unit="step") as bar:
        res = splocs(frames, faces, args.components, rest=rest, d_min=args.d_min, d_max=args.d_max,
                     sparsity=args.sparsity, iterations=args.iterations, geodesic=args.geodesic,
                     progress=bar)
    seconds = time.perf_counter() - t0
    new = res.to_rig(faces, units=units)
    out = save(new, args.output)
    from ._common import face_size_note

    face_size_note(args, new, out, "the frames' units (a --mesh rig file that records them, or "
                                   "blendrig convert OUT FIXED --from-units mm|cm|m)")
    rows, report = None, None
    if args.report is not None:
        from ..report.discover import write_discover_report

        report, rows = write_discover_report(args.report, frames, faces, res, units=units)
    emit(args, f"{args.components} components, reconstruction RMSE {res.rmse:.4g} {units or 'units'} "
               f"({seconds:.1f} s)\nwrote {out}" + (f" and {report}" if report else ""))
    return {"output": str(out), "components": args.components, "rmse": res.rmse, "seconds": seconds,
            "comparison": rows, "report": None if report is None else str(report), "units": units}


__all__ = ["register", "run"]
