"""``blendrig analyze RIG [--animation W] --report DIR``: what a rig's parameterization is like
(paper 001 §7): coherence, sparsity of blendshape vs PCA encodings, face norms, compression."""

from __future__ import annotations

import argparse

from ._common import add_command, add_neutral_option, curves_from_file, emit, existing_path, load_rig, note, output_dir


def register(subparsers) -> None:
    p = add_command(
        subparsers, "analyze", run,
        summary="analyze a rig: coherence, blendshape vs PCA sparsity, face norms, compression curves",
        description="""
            Measures a rig's parameterization (paper 001 §7) and writes an HTML report with
            plots: the mutual coherence of its targets (Fig. 11; duplicate targets have
            coherence 1 and are reported, not refused), and with --animation the sparsity of
            the blendshape weights against the PCA coefficients of the same faces (Fig. 14,
            mean Hoyer sparsity: 1 = one active coefficient, 0 = all equal), the face norm
            cᵀΛ⁻¹c of every frame with the frames above the χ² threshold (§7.9), and the
            compression curves of the sparse, PCA and low-rank block schemes (§7.10: size
            ratio against the worst vertex error).
        """,
        examples=[
            "blendrig analyze face.glb --report analysis/",
            "blendrig analyze face.npz --animation take.csv --report analysis/ --json",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(p)
    p.add_argument("--animation", metavar="W", type=existing_path,
                   help="weight curves on the rig (CSV, animation .npz or glb) for the sparsity and norms")
    p.add_argument("--report", metavar="DIR", type=output_dir, required=True, help="the report folder")
    p.add_argument("--no-curves", action="store_true", help="skip the compression curves (faster)")


def run(args: argparse.Namespace) -> dict:
    from ..analysis.rig_analysis import analyze_rig
    from ..report.rig import write_rig_report
    from ..errors import BlendrigError

    rig = load_rig(args.rig, args.neutral)
    if rig.K == 0:
        raise BlendrigError(f"{args.rig.name} has no targets to analyze")
    weights = None
    if args.animation is not None:
        curves = curves_from_file(args.animation, rig)
        if curves.report():
            note(args, "note: " + curves.report())
        weights = curves.weights
        if len(weights) < 2:
            raise BlendrigError(f"{args.animation.name}: the sparsity comparison needs at least 2 frames; got {len(weights)}")
    a = analyze_rig(rig, weights, curves=not args.no_curves)
    out = write_rig_report(args.report, a)
    c = a.coherence
    if c.duplicates:
        note(args, f"duplicate targets (coherence 1): {', '.join(f'{x}={y}' for x, y in c.duplicates[:5])}")
    enc = a.encodings
    lines = [f"mutual coherence {c.max:.4f}" + (f" ({c.pair[0]}, {c.pair[1]})" if c.pair else "")]
    if enc is not None:
        lines.append(f"Hoyer sparsity: blendshape {enc.sparsity_blendshape:.3f}, PCA {enc.sparsity_pca:.3f}; "
                     f"{len(a.outliers)} of {len(a.norms)} frames above the face-norm threshold")
    emit(args, "\n".join(lines + [f"wrote {out}"]))
    return {"report": str(out), "coherence_max": c.max, "coherence_pair": list(c.pair) if c.pair else None,
            "duplicates": [list(d) for d in c.duplicates], "still": list(c.still),
            "sparsity_blendshape": None if enc is None else enc.sparsity_blendshape,
            "sparsity_pca": None if enc is None else enc.sparsity_pca,
            "active_blendshape": None if enc is None else enc.active_blendshape,
            "active_pca": None if enc is None else enc.active_pca,
            "zeros_blendshape": None if enc is None else enc.zeros_blendshape,
            "zeros_pca": None if enc is None else enc.zeros_pca,
            "outlier_frames": None if a.outliers is None else a.outliers.tolist()[:100],
            "norm_threshold": a.norm_threshold, "compression": a.curves, "units": rig.units}


__all__ = ["register", "run"]
