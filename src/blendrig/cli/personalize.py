"""``blendrig personalize``: the person's own rig from a capture session (paper 000)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import (add_command, add_neutral_option, emit, existing_path, load_rig, note, output_dir,
                      output_path)


def register(subparsers) -> None:
    p = add_command(
        subparsers, "personalize", run,
        summary="learn a person's own rig from a capture session (frames + coefficients)",
        description="""
            Build a personalized rig from a capture session: per frame a face mesh and the
            capture device's coefficients (paper 000). The neutral and deltas are learned by
            exact linear regression (ridge toward the template's deltas, its strength chosen
            on held-out frames; --ridge 0 is the paper's plain LR), broken frames are detected
            and excluded, and targets are added for what the rig cannot express (aug_1, ...)
            until the ten worst frames' error falls by --target-fraction. Writes the rig and,
            with --report, an HTML report (Table 2, Fig. 12 and 15 curves, Table 3, the
            excluded frames, the worst frames rendered side by side with heat maps).

            CAPTURE is a sequence .npz with frames, weights and names; or give --capture
            FRAMES (an .npz, an OBJ/PLY folder) and --capture-weights WEIGHTS.csv.

            --paper runs the method exactly as paper 000 writes it. Each setting, beside what
            the default does instead: plain LR (--ridge 0; the default pulls each delta toward
            the template's with a cross-validated ridge, so degenerate columns do not get
            arbitrary opposite deltas); the frames within 5 of every multiple of 300 ignored
            (--exclude paper; the default detects broken frames); no left/right tie (the
            default ties each _L/_R pair's asymmetry to the template's); eqs. 10-12's
            pseudo-inverse for the added target's weight alone (the default re-solves every
            weight within the sliders' ranges); eq. 9's weights kept as they come (the default
            moves what the device's coefficients explain into their deltas; no face changes);
            targets added until the ten worst frames' error fell by --target-fraction alone
            (the default also stops when a target gains less than 2%); the plain LR refit per
            added target; the autoencoder's batches of 52 (the default: 128). --max-targets
            stays a cap. Unused targets still keep the template's delta, and added targets
            still get a driver for retargeting.

            --person NAME also stores NAME's capture calibration on the template: the
            template's weights of the personalized neutral (what a driver of the template
            reads on NAME's face at rest) become the offsets that `blendrig capture --rig
            TEMPLATE --person NAME` takes off every frame (in
            $XDG_CACHE_HOME/blendrig/calibrations; --no-calibration: not stored).
        """,
        examples=[
            "blendrig personalize --template ict.glb --capture session.npz -o me.glb --report report",
            "blendrig personalize --template ict.glb --capture frames/ --capture-weights take.csv -o me.glb",
            "blendrig personalize --template ict.glb --capture session.npz -o me.glb --paper",
            "blendrig personalize --template ict.glb --capture session.npz -o me.glb --heldout 0.2 --autoencoder 300 --report report",
            "blendrig personalize --template ict.glb --capture session.npz -o me.glb --report report --retarget other.csv",
            "blendrig personalize --template ict.glb --capture session.npz -o me.glb --person ana",
        ],
    )
    p.add_argument("--template", required=True, type=existing_path, metavar="RIG",
                   help="the template rig (same topology as the capture)")
    add_neutral_option(p)
    p.add_argument("--capture", required=True, type=existing_path, metavar="CAPTURE",
                   help="sequence .npz (frames, weights, names) or frames (.npz, OBJ/PLY folder)")
    p.add_argument("--capture-weights", type=existing_path, metavar="WEIGHTS",
                   help="the device's coefficients per frame (CSV, Live Link or plain)")
    p.add_argument("-o", "--output", required=True, type=output_path, metavar="PERSONAL",
                   help="the personalized rig to write (.glb, .gltf, .npz or an OBJ folder)")
    p.add_argument("--report", type=output_dir, metavar="DIR", help="write an HTML report into DIR")
    p.add_argument("--ridge", default="auto", type=_ridge,
                   help="ridge strength toward the template's deltas in virtual frames, or 'auto' "
                        "(cross-validated; default); 0 = the paper's plain LR")
    p.add_argument("--exclude", default="auto", type=_exclude,
                   help="broken frames: 'auto' (detected; default), 'paper' (multiples of 300 ± 5), "
                        "'none', or frame indices like 10,300:306")
    p.add_argument("--max-targets", type=int, default=5, help="most targets to add (default 5; 0: none)")
    p.add_argument("--target-fraction", type=float, default=0.8,
                   help="stop adding when the ten worst frames' error fell by this fraction (default 0.8)")
    p.add_argument("--heldout", type=float, default=0.0,
                   help="fraction of the last frames kept out of the fit and only scored (default 0)")
    p.add_argument("--retarget", type=existing_path, metavar="WEIGHTS",
                   help="another performer's coefficients (CSV, Live Link or plain): the report "
                        "shows frames of it on the personalized rig next to the template (Figs. 18-20)")
    p.add_argument("--retarget-frames", type=int, default=4, metavar="N",
                   help="frames of --retarget shown, evenly spread (default 4)")
    p.add_argument("--rebuild", action="store_true",
                   help="write a new glb/gltf from the rig alone instead of editing the template's "
                        "file (which keeps its materials, textures, skins and other meshes)")
    p.add_argument("--autoencoder", type=int, default=0, metavar="EPOCHS",
                   help="also train the autoencoder of §3.1.2 (at most EPOCHS; it stops once its error on "
                        "validation blocks of the training frames stops falling) and keep the generation "
                        "with the lower error on the --heldout frames (else the training frames); needs torch")
    p.add_argument("--paper", action="store_true",
                   help="the method exactly as paper 000 writes it (see above): sets --ridge 0, "
                        "--exclude paper, no tie, pinv weights, no reparameterization, the "
                        "--target-fraction stop alone, the AE's batches of 52")
    p.add_argument("--person", metavar="NAME",
                   help="store NAME's capture calibration on the template from this personalization (the "
                        "template's weights of the personalized neutral), for `capture --rig TEMPLATE --person NAME`")
    p.add_argument("--no-calibration", action="store_true",
                   help="with --person: do not store the calibration")


def _ridge(text: str):
    """argparse type of --ridge: 'auto' or a number >= 0."""
    if text == "auto":
        return "auto"
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"--ridge must be 'auto' or a number >= 0; got {text!r}")
    return v


def _exclude(text: str):
    """argparse type of --exclude: 'auto', 'paper', 'none' or frame indices."""
    if text in ("auto", "paper", "none"):
        return text
    from ._common import parse_frames

    try:
        return np.array(parse_frames(text), np.int64)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"--exclude: {exc}") from None


def run(args: argparse.Namespace) -> dict:
    from ..errors import BlendrigError
    from ..io import save
    from ..personalize import personalize_session

    if args.retarget is not None and args.report is None:
        raise BlendrigError("--retarget needs --report DIR (the side-by-side pictures go into the report)")
    if args.retarget_frames < 1:
        raise BlendrigError(f"--retarget-frames must be >= 1; got {args.retarget_frames}")
    ridge, exclude = args.ridge, args.exclude
    if args.autoencoder < 0:
        raise BlendrigError(f"--autoencoder must be a number of epochs >= 0; got {args.autoencoder}")
    if args.paper:
        if ridge != "auto" and ridge != 0:
            raise BlendrigError(f"--paper sets --ridge 0 (the paper's plain LR); got --ridge {args.ridge}")
        if not (isinstance(exclude, str) and exclude in ("auto", "paper")):
            raise BlendrigError(f"--paper sets --exclude paper (multiples of 300 ± 5); got --exclude {args.exclude}")
        ridge, exclude = "auto", "auto"  # personalize_session(paper=True) sets the paper's
    if args.person is not None:
        from ..capture.calibrate import _person

        _person(args.person)  # a bad name fails before the long work
    template = load_rig(args.template, args.neutral)
    from ..io.session import load_session

    capture = load_session(args.capture, vertices=template.V, weights=args.capture_weights)
    frames, weights, names, faces, times = (capture.frames, capture.weights, capture.names, capture.faces,
                                            capture.times)
    retargeting = None
    if args.retarget is not None:  # read before the long work: a bad file fails at once
        retargeting = _retargeting(template, args.retarget, args.retarget_frames)
    session = personalize_session(
        template, frames, weights, names=names, faces=faces, ridge=ridge, exclude=exclude,
        heldout=args.heldout, max_targets=args.max_targets, target_fraction=args.target_fraction,
        autoencoder_epochs=args.autoencoder, paper=args.paper)
    pers, aug = session.personalization, session.augmentation
    if session.dropped_channels:
        note(args, f"note: {len(session.dropped_channels)} capture channel(s) the template lacks were "
                   f"dropped: {', '.join(session.dropped_channels)}")
    if pers.fit.fixed:
        note(args, f"note: {len(pers.fit.fixed)} target(s) never used in the session keep the "
                   f"template's delta: {', '.join(pers.fit.fixed)}")
    if pers.columns.duplicates:
        note(args, "note: duplicate weight columns (split channels fed by one device channel): "
             + ", ".join(f"{a}={b}" for a, b in pers.columns.duplicates))
    # a glb template's own file, edited: its materials, textures, skins and other meshes stay
    onto = args.template.suffix.lower() in (".glb", ".gltf") and not args.rebuild
    save(session.rig, args.output, source=args.template if onto else None)
    from ._common import face_size_note

    face_size_note(args, session.rig, args.output, "the template's units (blendrig convert TEMPLATE FIXED "
                                                   "--from-units mm|cm|m)")
    calibration_file = None
    if args.person is not None and not args.no_calibration:
        from ..capture.calibrate import calibration_from_personalization, calibration_path

        cal = calibration_from_personalization(template, session, person=args.person)
        p = calibration_path(template, args.person)
        p.parent.mkdir(parents=True, exist_ok=True)
        calibration_file = str(cal.save(p))
        big = ", ".join(f"{k} {v:.2f}" for k, v in list(cal.summary()["largest_offsets"].items())[:3]
                        if abs(v) >= 0.005) or "none"
        note(args, f"note: {args.person}'s calibration on the template stored in {p} (largest offsets: {big}); "
                   f"`blendrig capture --rig {args.template} --person {args.person}` applies it")
    report = None
    if args.report is not None:
        from ..report.personalize import session_report

        report = session_report(args.report, session, template=template, frames=frames,
                                retargeting=retargeting, times=times)
    result = {"output": str(args.output), **session.summary(),
              "report": None if report is None else str(report), "calibration_file": calibration_file}
    emit(args, f"personalized rig: {args.output} ({session.rig.K} targets, {len(aug.added)} added)")
    ae = next((r for r in session.table2 if r["method"] == "autoencoder"), None)
    if ae is not None:
        emit(args, f"autoencoder: {ae['epochs']} epochs ({'converged' if ae['converged'] else 'stopped at the cap'}"
                   f", best {ae['best_epoch']}), {ae['seconds']:.1f} s; generation kept: {session.method}")
    emit(args, f"RMSE template {result['rmse_template']:.4g}, LR {result['rmse_lr']:.4g}, "
               f"final {result['rmse_final']:.4g} ({template.units or 'model units'}); "
               f"ridge {pers.fit.ridge:g}; {len(pers.excluded)} frame(s) excluded")
    if report is not None:
        emit(args, f"report: {report}")
    return result


def _retargeting(template, path: Path, n: int):
    """Evenly spread frames of another performer's coefficients, for the report's pictures."""
    from ..report.personalize import Retargeting
    from ..io import load_weights
    from ..personalize import capture_weights

    other = load_weights(path)
    Wb = capture_weights(template, np.asarray(other.weights), other.names)
    pick = np.linspace(0, len(Wb) - 1, min(n, len(Wb))).round().astype(int)
    return Retargeting(Wb[pick], tuple(f"{path.name} frame {int(j)}" for j in pick))
