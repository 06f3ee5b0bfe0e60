"""``blendrig capture train`` (the paper's expression model, from a guided camera session or
labelled video/images) and ``blendrig capture train-landmarks`` (the paper's regression-tree
tracker, taught by MediaPipe): registered by :mod:`blendrig.cli.capture`."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ._common import UserError, emit


def open_source_of(args):
    """The one source --camera, --video or --images names (exactly one)."""
    from ..capture.sources import open_source

    given = [f"--{k}" for k in ("camera", "video", "images") if getattr(args, k) is not None]
    if not given:
        raise UserError("give a source: --camera N, --video FILE or --images DIR")
    if len(given) > 1:
        raise UserError(f"give one source, not {' and '.join(given)}")
    return open_source(camera=args.camera, video=args.video, images=args.images, fps=args.fps)


def _read_labels(path: Path) -> dict[str, str]:
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read the labels ({exc})") from None
    if rows and rows[0][:2] == ["frame", "label"]:
        rows = rows[1:]
    if not rows or any(len(r) < 2 for r in rows):
        raise UserError(f"{path}: labels must be rows of frame,label (a frame number or an image name)")
    return {r[0].strip(): r[1].strip() for r in rows}


def _teacher_points(source, keep=None):
    """MediaPipe's 68 iBUG points (13b's layout68) of every frame it finds a face in."""
    from ..capture.detect import FaceTracker
    from ..capture.landmarks import MediaPipeLandmarker
    from ..capture.layout68 import from_mediapipe

    tracker = FaceTracker()
    frames, shapes, boxes = [], [], []
    with MediaPipeLandmarker() as lm:
        for fr in source:
            if keep is not None and not keep(fr):
                continue
            obs = lm.detect(fr.image, tracker.box(fr.image))
            tracker.follow(None if obs is None else obs.points)
            if obs is None:
                continue
            frames.append(fr)
            shapes.append(np.asarray(from_mediapipe(obs.points), np.float64))
            boxes.append(obs.box)
    return frames, shapes, boxes


def paper_options(args: argparse.Namespace) -> None:
    """``capture --paper`` (paper 004 as written, :mod:`blendrig.capture.paper`): the emotion
    driver with a --model and the paper's regression-tree --tracker; sets the driver, Viola-Jones
    on every frame and the Kalman filter. Without --paper: the default driver (arkit)."""
    args.paper = bool(getattr(args, "paper", False))
    if not args.paper:
        args.driver = getattr(args, "driver", None) or "arkit"
        return
    from ..capture.paper import PAPER_DETECT_EVERY

    if args.driver not in (None, "emotion"):
        raise UserError(f"--paper is paper 004's emotion driver; drop --driver {args.driver}")
    if args.model is None:
        raise UserError("--paper needs --model MODEL.npz (from `blendrig capture train --paper`)")
    if args.tracker is None:
        raise UserError("--paper needs the paper's regression-tree landmarks: --tracker TRACKER.npz "
                        "(from `blendrig capture train-landmarks`)")
    args.driver = "emotion"
    args.detect_every = PAPER_DETECT_EVERY
    args.smooth = True
    from ..capture.emotion import EmotionModel
    from ._common import note

    model = EmotionModel.load(args.model)
    if not model.info.get("paper", False):
        note(args, f"note: {args.model} was trained with the default variance floor, not the paper's EM; "
                   "train it with `blendrig capture train --paper` for the paper's method throughout")
    if not model.recipes:
        note(args, f"note: {args.model} has no expression shapes of the subject (no neutral frames in "
                   "training); the rig's expression targets are built by recipe")


def _fit_shapes(args, model) -> dict:
    """The subject's own expression shapes on --rig (default the sample rig), kept in the model;
    what was fitted, for the report."""
    from ..capture.emotion import fit_expression_recipes

    if "neutral" not in model.labels:
        from ._common import note

        note(args, "note: no neutral frames among the labels, so the subject's own expression shapes "
                   "were not fitted; the emotion driver will build them by recipe")
        return {"shapes": "recipe"}
    if args.sample and args.rig is not None:
        raise UserError("give --rig RIG or --sample, not both")
    if args.rig is None:
        from ..data import sample_rig

        rig, rig_file, where = sample_rig(), None, "the sample rig"
    else:
        from ._common import load_rig

        rig, rig_file, where = load_rig(args.rig, args.neutral), args.rig, str(args.rig)
    landmarks = None
    if rig.metadata.get("landmarks_multipie68") is None:
        from ..capture.session import surface_map_for
        from ._common import note

        landmarks = surface_map_for(rig, path=None, rig_file=rig_file, note=lambda line: note(args, line))
    try:
        model.recipes = fit_expression_recipes(model, rig, landmarks=landmarks)
    except Exception as exc:  # noqa: BLE001 - a rig the fit cannot use: say which and why
        from ..errors import BlendrigError

        if not isinstance(exc, BlendrigError):
            raise
        raise UserError(f"fitting the subject's expression shapes on {where}: {exc}") from None
    return {"shapes": "subject", "shapes_rig": where}


def run_train(args: argparse.Namespace) -> dict:
    from ..capture.emotion import train_emotion

    if args.paper and args.frontal:
        raise UserError("--paper reads the points as they are (the paper's user faces the webcam); drop --frontal")
    if args.neutral is not None and args.rig is None:
        raise UserError("--neutral names the neutral mesh of the --rig OBJ/PLY folder; give --rig with it")
    if args.camera is not None:
        if args.labels is not None:
            raise UserError("--labels is for --video or --images; a camera session is guided")
        return _train_guided(args)
    if args.labels is None:
        raise UserError("training from --video or --images needs --labels CSV (frame,label rows)")
    labels = _read_labels(args.labels)
    source = open_source_of(args)
    names = getattr(source, "files", None)

    def key(fr):
        return names[fr.index].name if names is not None else str(fr.index)

    with source:
        frames, shapes, _ = _teacher_points(source, keep=lambda fr: key(fr) in labels)
    if not frames:
        raise UserError(f"no labelled frame had a face the landmarker found ({len(labels)} labels)")
    y = np.array([labels[key(fr)] for fr in frames])
    model = train_emotion(np.stack(shapes), y, paper=args.paper, frontal=args.frontal)
    fitted = _fit_shapes(args, model)
    model.save(args.output)
    emit(args, f"wrote {args.output}: {len(y)} frames, expressions {', '.join(model.labels)}; "
               f"expression shapes: {_said(fitted)}")
    return {"output": str(args.output), "frames": int(len(y)), "labels": list(model.labels),
            "paper": args.paper, **fitted}


def _said(fitted: dict) -> str:
    return (f"the subject's own, fitted on {fitted['shapes_rig']}" if fitted["shapes"] == "subject"
            else "by recipe (no neutral frames)")


def _train_guided(args) -> dict:
    from ..capture.emotion import train_emotion
    from ..capture.sources import open_source

    expressions = ("neutral", "happiness", "sadness", "surprise", "anger", "disgust")
    shapes, y = [], []
    with open_source(camera=args.camera) as source:
        frames = iter(source)
        for label in expressions:
            for n in (3, 2, 1):
                sys.stderr.write(f"\rmake the {label} face: {n} ")
                sys.stderr.flush()
                time.sleep(1.0)
            sys.stderr.write(f"\rcapturing {label} for {args.seconds:g} s...\n")
            _, pts, _ = _teacher_points(_Until(frames, time.monotonic() + args.seconds))
            shapes += pts
            y += [label] * len(pts)
    if not shapes:
        raise UserError("the landmarker found no face in the camera's frames")
    model = train_emotion(np.stack(shapes), np.array(y), paper=args.paper, frontal=args.frontal)
    fitted = _fit_shapes(args, model)
    model.save(args.output)
    emit(args, f"wrote {args.output}: {len(y)} frames over {len(expressions)} expressions; "
               f"expression shapes: {_said(fitted)}")
    return {"output": str(args.output), "frames": len(y), "labels": list(model.labels),
            "paper": args.paper, **fitted}


class _Until:
    def __init__(self, frames, end):
        self.frames, self.end = frames, end

    def __iter__(self):
        for fr in self.frames:
            yield fr
            if time.monotonic() >= self.end:
                return


def run_train_landmarks(args: argparse.Namespace) -> dict:
    from ..capture.ert import LandmarkTracker
    from ..capture.sources import cv2_module

    source = open_source_of(args)
    with source:
        frames, shapes, boxes = _teacher_points(source)
    if len(frames) < 10:
        raise UserError(f"the teacher found a face in {len(frames)} frame(s); training needs at least 10")
    cv2 = cv2_module()
    grays = [cv2.cvtColor(fr.image, cv2.COLOR_RGB2GRAY) for fr in frames]
    test = np.arange(len(frames)) % 5 == 4
    tr = np.flatnonzero(~test)
    tracker = LandmarkTracker.train([grays[i] for i in tr], np.stack([shapes[i] for i in tr]),
                                    np.stack([boxes[i] for i in tr]))
    errs = []
    for i in np.flatnonzero(test):
        pred = np.asarray(tracker.predict(grays[i], boxes[i]))
        iod = np.linalg.norm(shapes[i][36] - shapes[i][45])
        errs.append(np.mean(np.linalg.norm(pred - shapes[i], axis=1)) / iod)
    tracker.save(args.output)
    err = float(np.mean(errs)) if errs else None
    emit(args, f"wrote {args.output}: trained on {len(tr)} frames; held-out error "
               f"{err if err is not None else float('nan'):.3f} of the inter-ocular distance")
    return {"output": str(args.output), "train_frames": int(len(tr)), "test_frames": int(test.sum()),
            "heldout_error_iod": err}
