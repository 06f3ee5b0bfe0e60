"""``blendrig select EXPRESSIONS -o BASES.glb``: pick the base expressions that rebuild the rest."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import (UserError, add_command, count, emit, existing_path, note, output_dir, output_path,
                      progress_bar)

# reconstructions shown as heat maps in the report (the worst unselected ones)
REPORT_HEATMAPS = 4


def register(subparsers) -> None:
    p = add_command(
        subparsers, "select", run,
        summary="select the few base expressions that reconstruct all the others (paper 003)",
        description="""
            EXPRESSIONS is a folder of OBJ or PLY meshes of one topology with the neutral among
            them (the file whose name contains "neutral", or --neutral NAME), or a sequence .npz
            (frame 0 is the neutral unless --neutral INDEX). Every expression is first carried
            onto the neutral once (--align; the bases written are these aligned scans). Starting
            from the neutral, the expression worst reconstructed by the current model
            (normalized Procrustes disparity) is added to the bases until the errors are small
            AND change slowly, as paper 003 stops: the max aligned RMS error over the unselected
            is at most --tol of the face size (its bounding-box diagonal) and its change rate
            (e[k-1] - e[k]) / e[k-1] is below --rate; or --max-bases are chosen. --local uses the
            patch model of paper 003 (--patches, --overlap); without it an ordinary whole-face
            model. --paper runs paper 003 as written (see --paper below). The selected bases are
            written as a rig (glb, npz or an OBJ folder); --report DIR writes an HTML report with
            the error curves of the local and the global model and heat maps of
            reconstructions.
        """,
        examples=[
            "blendrig select scans/ --local -o bases.glb --report select-report",
            "blendrig select ict/generic_neutral_mesh.obj --local --vertices 0:9409 --max-bases 12 -o bases.npz",
            "blendrig select scans/ --paper -o bases.glb            # paper 003 as written",
            "blendrig select scans/ --local --tol 0.003 --rate 0.05 -o bases.glb",
        ],
    )
    p.add_argument("expressions", metavar="EXPRESSIONS", type=existing_path,
                   help="folder of OBJ/PLY meshes (or its neutral file), or a sequence .npz")
    p.add_argument("-o", "--output", metavar="BASES.glb", required=True, type=output_path,
                   help="rig of the selected bases to write (.glb, .gltf, .npz, or a folder)")
    p.add_argument("--report", metavar="DIR", type=output_dir, help="write an HTML report into DIR")
    p.add_argument("--local", action="store_true", help="use the local (patch) model")
    p.add_argument("--patches", type=count, default=100, help="patches of the local model (default 100)")
    p.add_argument("--overlap", type=_fraction, default=0.2,
                   help="shared fraction per patch, in [0, 1) (default 0.2)")
    p.add_argument("--max-bases", type=count, help="select at most N bases (neutral not counted)")
    p.add_argument("--rate", type=_rate, default=None,
                   help="change-rate threshold, a number >= 0 (default 0.1; 0: stop by count only)")
    p.add_argument("--tol", type=_tol, default=None, metavar="FRACTION",
                   help="'small enough': max aligned RMS error over the unselected as a fraction of "
                        "the face size, the neutral's bounding-box diagonal (default 0.005; inf: the "
                        "change rate alone)")
    p.add_argument("--align", choices=("stable", "procrustes", "none"), default=None,
                   help="how each scan is carried onto the neutral before selection: a rigid fit on "
                        "the least-moving vertices (stable, the default), one whole-face similarity "
                        "(procrustes, the paper's), or not at all (none: scans already aligned)")
    p.add_argument("--pose", choices=("face", "patch"), default=None,
                   help="with --local: no pose beyond --align (face, the default), or a rigid pose "
                        "per patch fitted with its weights (patch, paper 003 §6.1; 45-85x slower)")
    p.add_argument("--paper", action="store_true",
                   help="paper 003 as written. Differences from the default: --align procrustes "
                        "(the paper's Procrustes analysis, not a rigid fit on stable vertices, "
                        "which keeps each expression's own motion whole); --pose patch (§6.1's "
                        "per-patch pose in every reconstruction; measured on ICT, the patches' "
                        "own motion hides about half the error its bases leave as a blendshape "
                        "rig, they rebuild the rest worse than the default's, and it takes 45-85x "
                        "the time); --local implied. The stop (--rate 0.1 and --tol), the error (max "
                        "Procrustes disparity), 100 patches, 20%% overlap and the overlap weight 7 "
                        "are the paper's in both. Options given explicitly override the preset")
    p.add_argument("--neutral", help="the neutral's file name (folder) or frame index (.npz)")
    p.add_argument("--vertices", metavar="START:STOP",
                   help="measure and fit on this vertex range only (ICT's face region: 0:9409)")


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def _rate(text: str) -> float:
    # NaN compares false with every error change, so it would never stop: refuse it
    v = _number(text)
    if not (np.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0; got {text!r}")
    return v


def _tol(text: str) -> float:
    v = _number(text)
    if not (v >= 0):  # NaN fails too
        raise argparse.ArgumentTypeError(f"must be a number >= 0 (inf: the rate alone); got {text!r}")
    return v


def _fraction(text: str) -> float:
    v = _number(text)
    if not (np.isfinite(v) and 0 <= v < 1):
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1); got {text!r}")
    return v


def _load(args):
    """The expressions as a rig: the neutral and one target per other expression.

    A sequence .npz becomes a rig on the spot (frame ``--neutral`` as the neutral, the other
    frames named ``frame<i>``, no faces)."""
    from ..errors import BlendrigError
    from ..io import load
    from ..rig import Rig

    path: Path = args.expressions
    if path.suffix.lower() == ".npz":
        from ..io.npz import load_npz, npz_kind

        if npz_kind(load_npz(path)) == "sequence":
            from ..io.sequence import load_sequence

            frames = load_sequence(path).frames
            try:
                k = 0 if args.neutral is None else int(args.neutral)
            except ValueError:
                raise UserError(f"--neutral must be a frame index for a sequence .npz; got {args.neutral!r}") from None
            if not 0 <= k < len(frames):
                raise BlendrigError(f"--neutral {k} is out of range; the sequence has {len(frames)} frames")
            rest = [i for i in range(len(frames)) if i != k]
            return Rig.from_shapes(frames[k], frames[rest], [f"frame{i}" for i in rest],
                                   np.zeros((0, 3), np.int64))
    opts = {} if args.neutral is None else {"neutral": args.neutral}
    return load(path, **opts)


def _restrict(text: str | None, rig):
    """The rig on the vertex range ``START:STOP`` (:meth:`blendrig.Rig.subset`)."""
    from ..errors import BlendrigError

    if text is None:
        return rig
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise UserError(f"--vertices takes START:STOP (e.g. 0:9409); got {text!r}") from None
    if not 0 <= a < b <= rig.V:
        raise BlendrigError(f"--vertices {text} is outside 0:{rig.V} (the meshes have {rig.V} vertices)")
    return rig.subset(np.arange(a, b))


def _on_base(args, bar, notes: bool = True):
    """select_bases' progress: advance the bar (if any) and note each base chosen."""
    def on_base(k: int, total: int, message: str | None = None) -> None:
        if bar is not None:
            bar(k, total)
        if not notes or not message:
            return
        if bar is not None:
            bar.write(message)  # above the bar, not through it
        else:
            note(args, message)

    return on_base


def run(args: argparse.Namespace) -> dict:
    from ..io import save
    from ..select.greedy import DEFAULT_RATE, DEFAULT_TOL, select_bases

    full = _load(args)
    sub = _restrict(args.vertices, full)
    faces = sub.faces if sub.M else None
    X, Y = np.asarray(sub.neutral), np.asarray(sub.shapes)
    model = "local" if (args.local or args.paper) else "global"
    if args.pose == "patch" and model != "local":
        raise UserError("--pose patch needs --local (a whole-face model has no patches)")
    rate = DEFAULT_RATE if args.rate is None else args.rate
    tol = DEFAULT_TOL if args.tol is None else args.tol
    common = dict(names=sub.names, faces=faces, uvs=sub.uvs if faces is not None else None,
                  n_patches=args.patches, overlap=args.overlap, rate=rate, tol=tol,
                  max_bases=args.max_bases, rigid=args.align, paper=args.paper)
    cap = sub.K if args.max_bases is None else max(1, min(args.max_bases, sub.K))
    with progress_bar(args, cap, f"selecting ({model})", unit="base") as bar:
        result = select_bases(X, Y, model=model, pose=args.pose, **common,
                              progress=_on_base(args, bar))
    order = result.order
    chosen = set(result.names)
    # the bases as a rig on the whole meshes, in the order they were chosen, each carried onto
    # the neutral by the transform selection found for it (on --vertices, when given)
    bases = full.without_targets([n for n in full.names if n not in chosen]).reordered(result.names)
    shapes = result.transforms[order].inverse().apply(np.asarray(full.shapes)[[full.index(n) for n in result.names]])
    deltas = np.asarray(shapes - np.asarray(full.neutral)[None], dtype=np.asarray(bases.deltas).dtype)
    bases = bases.replace(deltas=deltas)
    out = save(bases, args.output)
    from ._common import face_size_note

    face_size_note(args, bases, out)
    report = None
    if args.report is not None and faces is None:
        note(args, "the input has no faces: the report shows the curves but no heat maps")
    if args.report is not None:
        from ..report.select import write_report

        other = "global" if model == "local" else "local"
        # the other model over twice as many bases (+2), for the comparison curve and the
        # table of bases per error level (pose as it allows)
        common2 = dict(common, rate=0.0, max_bases=min(sub.K, 2 * len(order) + 2))
        with progress_bar(args, common2["max_bases"], f"comparing ({other})", unit="base") as bar:
            cmp = select_bases(X, Y, model=other, **common2,
                               pose=result.settings["pose"] if other == "local" else "face",
                               progress=None if bar is None else _on_base(args, bar, notes=False))
        report = write_report(args.report, result, cmp, result.aligned, faces, sub.units,
                              REPORT_HEATMAPS, sub.names)
    s = result.settings
    emit(args, f"selected {len(order)} bases ({model} model, stopped by {result.stopped_by}): "
               + ", ".join(result.names) + f"\nwrote {out}" + (f" and {report}" if report else ""))
    return {"selected": list(result.names), "errors": result.errors.tolist(),
            "errors_units": result.errors_units.tolist(),
            "errors_relative": result.errors_relative.tolist(), "model": model,
            "stopped_by": result.stopped_by, "initial_error": result.initial_error,
            "initial_error_units": result.initial_error_units, "rates": result.rates.tolist(),
            "face_size": result.face_size, "tol": s["tol"], "rate": s["rate"], "align": s["align"],
            "pose": s["pose"], "paper": s["paper"],
            "units": sub.units, "output": str(out), "report": None if report is None else str(report)}


__all__ = ["register", "run"]
