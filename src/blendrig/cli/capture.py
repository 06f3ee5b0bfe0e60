"""``blendrig capture``: drive a rig from a webcam, a video or images (paper 004); and its
helpers ``capture map`` (a rig's landmark map), ``capture train`` (the emotion model) and
``capture train-landmarks`` (the paper's regression-tree tracker)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from . import _run
from ._live import address
from ._common import (UserError, add_command, add_neutral_option, count, emit, existing_path, note, number, output_dir,
                      output_path, port)

DRIVERS = ("arkit", "fit", "emotion")


_device = number(int, lo=0, what="a camera number >= 0")


_seconds = number(float, lo=0, what="a number of seconds >= 0")


_fov = number(float, lo=1, hi=170, what="a field of view in degrees in 1..170")


def _sources(p) -> None:
    # one of the three, checked when the command runs (after the output-is-an-input check)
    p.add_argument("--camera", type=_device, metavar="N", help="webcam number N (OpenCV)")
    p.add_argument("--video", type=existing_path, metavar="FILE", help="a video file")
    p.add_argument("--images", type=existing_path, metavar="DIR", help="a folder of images (name order)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of --images (default 30)")


def _rig_options(p) -> None:
    p.add_argument("--rig", type=existing_path, metavar="RIG", help="the rig file or folder")
    p.add_argument("--sample", action="store_true", help="use the embedded sample rig instead of --rig")
    add_neutral_option(p)  # the same rig as `personalize --neutral` (its calibration's key)


def register(subparsers) -> None:
    p = add_command(
        subparsers, "capture", run_capture,
        summary="drive a rig from a webcam, a video or images (landmarks -> weights, paper 004)",
        description="""
            Track the face in every frame of --camera, --video or --images (Viola-Jones face
            detection every --detect-every frames, MediaPipe's Face Landmarker on the face) and
            turn it into RIG's weights with --driver:

              arkit    MediaPipe's 52 ARKit-style scores, matched to RIG's targets by name
              fit      RIG itself fitted to the landmarks (weights + head pose) through its
                       landmark map (--map PATH, else `blendrig capture map`'s, built on
                       first use and kept in $XDG_CACHE_HOME/blendrig keyed by RIG's
                       content, never beside RIG; shipped for the sample rig)
              emotion  the paper's Gaussian mixture (--model from `blendrig capture train`):
                       weights of six expression targets, the mix of the model's six
                       expression shapes closest to the face (--paper: the posteriors)

            Frames without a face hold the last pose (--hold s), then ease to the neutral
            (--ease s). --smooth runs the Kalman filter (causal, for a camera) or the RTS
            smoother (video, images). OUT: plain CSV, .npz, or .glb with the animation on RIG;
            --livelink adds a Live Link CSV, --preview PNG frames. Every frame is also written
            to OUT.partial.csv as it comes, so Ctrl-C or a camera that stops loses nothing;
            after a killed take, `blendrig capture --recover OUT` writes OUT from it (a new
            take refuses while it is there; --force moves it aside to OUT.partial.N.csv).

            Live outputs: --vmc sends every frame to a VTuber app (VSeeFace, VMagicMirror,
            Warudo...), --livelink-udp to Unreal's Live Link, as it comes (after --calibrate's
            calibration and the One Euro filter, the default on a camera); without -o nothing
            is written. `blendrig record` receives either into a take, `blendrig play` sends a
            take out again.

            Subcommands: `capture map RIG`, `capture train`, `capture train-landmarks`.
        """,
        examples=[
            "blendrig capture --video take.mp4 --sample --driver arkit -o take.csv --json",
            "blendrig capture --camera 0 --rig face.glb --driver fit -o live.glb --smooth",
            "blendrig capture --images frames/ --rig face.glb --driver emotion --model me.npz -o e.csv",
            "blendrig capture map face.glb",
            "blendrig capture --video take.mp4 --rig face.glb --paper --model me.npz --tracker tr.npz -o p.csv",
            "blendrig capture --recover take.csv",
            "blendrig capture --camera 0 --rig face.glb --driver fit --vmc --vmc-names vrm",
            "blendrig capture --camera 0 --sample --livelink-udp 127.0.0.1:11111 -o take.csv",
            "blendrig capture --camera 0 --sample --calibrate 3 --vmc 39540",
        ],
    )
    p.add_argument("--recover", type=output_path, metavar="OUT",
                   help="write OUT (and each -o) from OUT.partial.csv, the frames a killed take "
                        "recorded (a .glb needs --rig or --sample), then remove the partial file "
                        "(kept when only a .glb, which holds no head angles, is written)")
    _sources(p)
    _rig_options(p)
    p.add_argument("--driver", choices=DRIVERS, default=None, help="how landmarks become weights (default arkit)")
    p.add_argument("--paper", action="store_true",
                   help="paper 004 as written: --driver emotion with the posteriors as weights, the "
                        "regression-tree --tracker, Viola-Jones every frame, Kalman smoothing "
                        "(blendrig.capture.paper lists each difference from the default)")
    p.add_argument("--model", type=existing_path, metavar="MODEL.npz", help="emotion model (--driver emotion)")
    p.add_argument("--map", type=existing_path, metavar="MAP.npz", help="landmark map of RIG (--driver fit)")
    p.add_argument("--tracker", type=existing_path, metavar="TRACKER.npz",
                   help="the paper's 68-point tracker (`capture train-landmarks`) in place of MediaPipe "
                        "(drivers fit and emotion)")
    p.add_argument("-o", "--output", type=output_path, action="append", metavar="OUT",
                   help="weights .csv / .npz, or .glb with the animation on RIG (repeat for several)")
    p.add_argument("--livelink", type=output_path, metavar="FILE", help="also write a Live Link Face CSV")
    p.add_argument("--preview", type=output_dir, metavar="DIR", help="write preview PNG frames here")
    p.add_argument("--preview-every", type=count, default=1, metavar="N", help="preview every N-th frame")
    p.add_argument("--window", action="store_true",
                   help="show a live preview window (the picture, its landmarks, the rig's pose); "
                        "closing it ends the take, keeping every frame. Needs a display; without one "
                        "use --preview DIR")
    p.add_argument("--smooth", action="store_true", help="Kalman (camera) or RTS (files) smoothing")
    p.add_argument("--detect-every", type=count, default=10, metavar="N",
                   help="run the face detector every N frames (default 10)")
    p.add_argument("--fit-prior", choices=("scores", "none"), default="scores",
                   help="--driver fit: pull toward MediaPipe's scores mapped by name (default) or "
                        "toward the neutral (geometry only)")
    p.add_argument("--camera-fov", type=_fov, metavar="DEG",
                   help="--driver fit: vertical field of view of the camera (default: weak perspective)")
    p.add_argument("--hold", type=_seconds, default=0.5, help="seconds a lost face holds its pose (default 0.5)")
    p.add_argument("--ease", type=_seconds, default=0.5, help="seconds to ease to neutral after that (default 0.5)")
    p.add_argument("--max-frames", type=count, metavar="N", help="stop after N frames")
    p.add_argument("--workers", type=count, metavar="N",
                   help="MediaPipe landmarkers working on frames of a video or images at once "
                        "(default: one per core, at most 2; a camera always 1)")
    p.add_argument("--stream", type=port, metavar="PORT",
                   help="also publish every frame live as Server-Sent Events on "
                        "http://127.0.0.1:PORT/stream (0: any free port; printed on stderr)")
    p.add_argument("--stream-host", default="127.0.0.1", metavar="HOST",
                   help="address the stream binds (default 127.0.0.1; another one is reachable "
                        "from the network and warns)")
    _live_options(p)
    sub = p.add_subparsers(dest="capture_command", metavar="SUBCOMMAND")

    m = add_command(
        sub, "map", run_map, summary="find where the landmarks sit on a rig",
        description="""
            Render RIG's neutral from a few views, run the landmarker on the renders and
            back-project each landmark through the z-buffer onto the mesh; keep the landmarks
            the views agree on. Writes the map into $XDG_CACHE_HOME/blendrig/landmark-maps/
            (keyed by RIG's content, where `capture --driver fit` finds it) or to -o, and
            reports the map's reprojection error.
        """,
        examples=["blendrig capture map face.glb", "blendrig capture map face.glb -o face_map.npz --json"])
    m.add_argument("rig", metavar="RIG", type=existing_path, nargs="?", help="the rig file or folder")
    add_neutral_option(m)
    m.add_argument("--sample", action="store_true", help="map the embedded sample rig")
    m.add_argument("-o", "--output", type=output_path, metavar="MAP.npz", help="default: the cache ($XDG_CACHE_HOME/blendrig)")
    m.add_argument("--size", type=count, default=384, help="render size in pixels (default 384)")
    m.set_defaults(command="capture map")

    from ._capture_train import run_train, run_train_landmarks

    t = add_command(
        sub, "train", run_train, summary="train the emotion model (paper 004's Gaussian mixture)",
        description="""
            Train the per-user expression classifier: from --camera (guided: each expression
            is prompted, counted down and captured for --seconds), or from --video/--images
            with --labels CSV (columns frame,label; frame is the frame number of the video or
            the image's file name; labels neutral, happiness, sadness, surprise, anger,
            disgust). With neutral frames among them, the subject's own six expression shapes
            are fitted too (on --rig, default the sample rig: its ARKit channel weights whose
            landmarks move as the subject's do) and stored in the model; the emotion driver
            builds the rig's expression targets from them.
        """,
        examples=["blendrig capture train --camera 0 -o me.npz",
                  "blendrig capture train --video calib.mp4 --labels calib.csv -o me.npz"])
    _sources(t)
    t.add_argument("--labels", type=existing_path, metavar="CSV", help="frame,label rows (with --video/--images)")
    t.add_argument("--seconds", type=_seconds, default=3.0, help="guided capture per expression (default 3)")
    _rig_options(t)
    t.add_argument("--paper", action="store_true",
                   help="the paper's EM as written: no variance floor (see blendrig.capture.paper)")
    t.add_argument("--frontal", action="store_true",
                   help="undo head turns before classifying (for a subject who turns 20 degrees or more)")
    t.add_argument("-o", "--output", type=output_path, required=True, metavar="MODEL.npz")
    t.set_defaults(command="capture train")

    r = add_command(
        sub, "train-landmarks", run_train_landmarks, summary="train the paper's regression-tree tracker",
        description="""
            Train the 68-point regression-tree tracker on frames that MediaPipe labels (the
            teacher): --video or --images (your calibration video). Every fifth frame is held
            out and the error there reported (mean distance over the inter-ocular distance).
        """,
        examples=["blendrig capture train-landmarks --video calib.mp4 -o tracker.npz"])
    _sources(r)
    r.add_argument("-o", "--output", type=output_path, required=True, metavar="TRACKER.npz")
    r.set_defaults(command="capture train-landmarks")


_positive_seconds = number(float, lo=0, above=True, what="a number of seconds > 0")


def _live_options(p) -> None:
    from ..capture.session import FILTERS
    from ..capture.vmc import NAME_STYLES

    p.add_argument("--vmc", type=address(39539), nargs="?", const="127.0.0.1:39539", metavar="[HOST:]PORT",
                   help="send every frame as VMC (OSC over UDP: /VMC/Ext/Blend/Val per expression, then "
                        "/VMC/Ext/Blend/Apply, and /VMC/Ext/Bone/Pos for Head, LeftEye, RightEye in Unity's "
                        "axes) to HOST:PORT (default 127.0.0.1:39539; another host warns)")
    p.add_argument("--vmc-names", choices=NAME_STYLES, default="arkit",
                   help="the expression names VMC sends: arkit (default), livelink (PascalCase), rig (the "
                        "rig's own), vrm (VRM 1.0 presets: aa, blinkLeft, happy ...), vrm0 (A, Blink_L, Joy ...)")
    p.add_argument("--livelink-udp", type=address(11111), nargs="?", const="127.0.0.1:11111",
                   metavar="[HOST:]PORT",
                   help="send every frame as Live Link Face packets (Unreal's Live Link) to HOST:PORT "
                        "(default 127.0.0.1:11111)")
    p.add_argument("--subject", default="blendrig", help="the Live Link subject name (default blendrig)")
    p.add_argument("--filter", choices=FILTERS, default=None,
                   help="auto (default): One Euro on a camera, none on a file; oneeuro (causal, per frame, "
                        "before the network outputs); kalman (causal) or rts (offline) on the take when it "
                        "ends. --smooth is oneeuro on a camera, rts on a file")
    p.add_argument("--calibrate", type=_positive_seconds, metavar="SECONDS",
                   help="calibrate on the first SECONDS (a neutral face): each curve's offset (and gain) is "
                        "stored for this rig and --person in $XDG_CACHE_HOME/blendrig/calibrations and "
                        "applied to this take and later ones")
    p.add_argument("--calibrate-extremes", type=_positive_seconds, metavar="SECONDS",
                   help="after the neutral seconds, SECONDS of each expression made as far as it goes: "
                        "the gains (with --calibrate)")
    p.add_argument("--person", default="default",
                   help="whose calibration to make or apply (default: default); the one stored for this rig and "
                        "person (by --calibrate or by `blendrig personalize --person`) is applied unless "
                        "--calibration or --no-calibration")
    p.add_argument("--calibration", type=existing_path, metavar="FILE",
                   help="apply this calibration file instead of the stored one")
    p.add_argument("--no-calibration", action="store_true", help="do not apply the stored calibration")


# ---------------------------------------------------------------------------- helpers
def _neutral_needs_rig(args) -> None:
    if args.neutral is not None:
        raise UserError("--neutral names the neutral mesh of the --rig OBJ/PLY folder; give --rig with it "
                        "(the sample rig has its own)")


def _rig(args):
    from ._common import load_rig

    if args.sample and args.rig is not None:
        raise UserError("give --rig RIG or --sample, not both")
    if args.sample:
        from ..data import sample_rig

        _neutral_needs_rig(args)
        return sample_rig(), None
    if args.rig is None:
        raise UserError("give the rig: --rig RIG (or --sample for the embedded sample rig)")
    return load_rig(args.rig, args.neutral), args.rig


def _map_for(args, rig, rig_file):
    """--map, else the shipped one, else the cached one, else built now (the library decides:
    :func:`blendrig.capture.session.surface_map_for`)."""
    from ..capture.session import surface_map_for

    return surface_map_for(rig, path=args.map, rig_file=rig_file, note=lambda line: note(args, line))


class _FpsLine:
    """The live line: frames, fps end to end and per stage, once a second, on a terminal."""

    def __init__(self, args):
        self.on = not args.quiet and not args.json and hasattr(sys.stderr, "isatty") and sys.stderr.isatty()
        self.last = 0.0

    def __call__(self, res) -> None:
        now = time.perf_counter()
        if not self.on or now - self.last < 1.0:
            return
        self.last = now
        stages = " ".join(f"{k} {v:.0f}" for k, v in res.fps_by_stage.items() if v)
        sys.stderr.write(f"\r{res.frames} frames, {res.fps:.1f} fps ({stages}) ")
        sys.stderr.flush()

    def end(self) -> None:
        if self.on and self.last:
            sys.stderr.write("\n")


# ---------------------------------------------------------------------------- commands
def run_capture(args: argparse.Namespace) -> dict:
    """Parse → build a :class:`blendrig.capture.Capture` → run it → print."""
    from ..capture.sources import CameraStopped

    if getattr(args, "recover", None) is not None:
        return run_recover(args)
    live_outputs = [f for f, v in (("--vmc", args.vmc), ("--livelink-udp", args.livelink_udp),
                                   ("--stream", args.stream)) if v is not None]
    if not args.output and not live_outputs:
        raise UserError("give at least one output: -o OUT.csv | OUT.npz | OUT.glb, or --vmc / --livelink-udp / --stream")
    from ._capture_train import open_source_of, paper_options

    paper_options(args)  # --paper: checks its inputs, sets driver, detection and smoothing
    outs = [Path(o) for o in args.output or ()] + ([args.livelink] if args.livelink else [])
    if len({o.resolve() for o in outs}) < len(outs):
        raise UserError("two outputs are the same file; give each output its own path")
    _earlier_partials(args, outs)
    if args.driver == "emotion" and args.model is None:
        raise UserError("--driver emotion needs --model MODEL.npz (from `blendrig capture train`)")
    if args.model is not None and args.driver != "emotion":
        raise UserError("--model is for --driver emotion")
    if args.map is not None and args.driver != "fit":
        raise UserError("--map is for --driver fit")
    if args.tracker is not None and args.driver == "arkit":
        raise UserError("--driver arkit needs MediaPipe's scores; with --tracker use --driver fit or emotion")
    if args.calibration is not None and args.calibrate is not None:
        raise UserError("give --calibrate SECONDS (make one) or --calibration FILE (use one), not both")
    if args.calibrate_extremes and args.calibrate is None:
        raise UserError("--calibrate-extremes SECONDS follows the neutral seconds of --calibrate SECONDS")
    rig, rig_file = _rig(args)
    source = open_source_of(args)
    with source:
        kw = {}
        if args.driver == "fit":
            kw["surface_map"] = _map_for(args, rig, rig_file)
            if args.tracker is not None:
                kw["surface_map"] = kw["surface_map"].to_ibug68()
            kw["prior"] = None if args.fit_prior == "none" else "scores"
        if args.driver == "emotion":
            from ..capture.emotion import EmotionModel

            kw["model"] = EmotionModel.load(args.model)
            kw["paper"] = args.paper
        landmarker = None  # MediaPipe's, one per core on a file (Capture's default)
        if args.tracker is not None:
            from ..capture.ert import LandmarkTracker
            from ..capture.landmarks import TrackerLandmarker

            landmarker = TrackerLandmarker(LandmarkTracker.load(args.tracker))
        elif args.workers:
            from ..capture.landmarks import MediaPipeLandmarker

            landmarker = [MediaPipeLandmarker() for _ in range(1 if source.live else args.workers)]
        first = _Deferred(source)
        if args.camera_fov is not None:
            from ..camera import Intrinsics

            h, w = first.peek().image.shape[:2]
            kw["camera"] = Intrinsics.from_fov(args.camera_fov, w, h)
        calibration = None
        if args.calibration is not None:
            from ..capture.calibrate import Calibration

            calibration = Calibration.load(args.calibration)
        elif args.calibrate is None and not args.no_calibration:
            calibration = "stored"
        if args.filter is not None:
            filt = args.filter
        elif args.paper:
            filt = "kalman"
        elif args.smooth:
            filt = "oneeuro" if source.live else "rts"
        else:
            filt = "auto"
        from ..capture import Capture

        cap = Capture(rig, first, driver=args.driver, landmarker=landmarker, detect_every=args.detect_every,
                      filter=filt, calibration=calibration, calibrate=args.calibrate,
                      extremes=args.calibrate_extremes or 0.0, person=args.person, outputs=args.output or (),
                      livelink_csv=args.livelink, rig_file=rig_file, preview=args.preview,
                      preview_every=args.preview_every, vmc=args.vmc, vmc_names=args.vmc_names,
                      livelink=args.livelink_udp, subject=args.subject, window=True if args.window else None,
                      stream=args.stream, stream_host=args.stream_host,
                      hold=args.hold, ease=args.ease, max_frames=args.max_frames,
                      warn=lambda line: note(args, line), **kw)
        line = _FpsLine(args)

        def ready(c) -> None:  # before the first frame: a viewer or an app needs the address now
            if args.quiet:
                return
            if c.live_stream is not None:
                _run.say_now(f"streaming on {c.live_stream.url}")
            for sender in c.senders:
                if hasattr(sender, "address"):
                    _run.say_now(f"sending {getattr(sender, 'label', type(sender).__name__)} to {sender.address}")

        if args.stream is not None and args.stream_host not in ("127.0.0.1", "localhost", "::1"):
            note(args, f"warning: the live stream binds {args.stream_host}: anyone who can reach this machine "
                       "there can read the capture")
        try:
            res = cap.run(on_frame=line, on_ready=ready)
        finally:
            line.end()
            if landmarker is not None:
                for lm in landmarker if isinstance(landmarker, list) else [landmarker]:
                    lm.close()
    driver = cap.driver
    if res.frames == 0:
        raise UserError(f"{source.name}: no frame could be read ({source.failed} failed to decode); "
                        "nothing was written")
    for text in cap.notes:
        note(args, "note: " + text)
    if args.calibration is not None:
        note(args, f"note: applied the calibration in {args.calibration}")
    if res.calibration is not None:
        if cap.calibration_path is not None:
            note(args, f"note: calibrated on the first {args.calibrate:g} s ({res.calibration.neutral_frames} neutral "
                       f"frames); stored in {cap.calibration_path}, applied to this take and later ones "
                       f"(--no-calibration leaves it out)")
    for name, c in res.live.items():
        if c.get("errors") or c.get("dropped"):
            note(args, f"note: {name}: {c['errors']} datagram(s) not delivered (nobody listening?), "
                       f"{c['dropped']} dropped (send buffer full) of {c['sent'] + c['errors'] + c['dropped']}")
    if source.failed:
        note(args, f"note: {source.failed} frame(s) failed to decode and were skipped")
    if res.no_face:
        note(args, f"note: {res.no_face} of {res.frames} frame(s) had no face ({res.held} held the last "
                   f"pose, {res.eased} eased to neutral)")
    if res.closed:
        note(args, f"note: the preview window was closed after {res.frames} frames; the take ends there")
    if res.several:
        note(args, f"note: several faces in {res.several} detection(s); the largest was followed")
    if res.stopped:
        raise CameraStopped(f"{source.name} stopped after {res.frames} frames; wrote "
                            f"{', '.join(map(str, res.outputs))}")
    stages = ", ".join(f"{k} {v:.0f}" for k, v in res.fps_by_stage.items() if v)
    where = ", ".join(map(str, res.outputs)) or "nothing to files"
    sent = "".join(f", {c['frames']} frames sent as {n}" for n, c in res.live.items())
    emit(args, f"wrote {where}: {res.frames} frames, face in {res.faces_found}, {res.fps:.1f} fps ({stages} fps "
               f"by stage), driver {driver.name}{sent}")
    out = res.summary()
    out.update(output=[str(p) for p in res.outputs], driver=driver.name, rig_targets=driver.rig.K,
               smooth=res.filter if res.filter in ("kalman", "rts") else None,
               calibration_file=None if cap.calibration_path is None else str(cap.calibration_path))
    return out


def partial_path(out) -> Path:
    """Where a take records OUT's frames as they come (``OUT.partial.csv``)."""
    out = Path(out)
    return out.with_name(out.name + ".partial.csv")


def _earlier_partials(args, outs) -> None:
    """An earlier take's partial file is never deleted: without --force a new take refuses
    (naming it and how to recover it), with --force it is moved aside (``OUT.partial.N.csv``)."""
    import os

    for out in outs:
        part = partial_path(out)
        if not os.path.lexists(part):
            continue
        if not args.force:
            raise UserError(f"{part} holds the frames of an earlier take that did not end (killed?); "
                            f"recover them with `blendrig capture --recover {out}`, or move the file away, "
                            "or give --force to move it aside and record a new take")
        for n in range(1, 10_000):
            aside = out.with_name(f"{out.name}.partial.{n}.csv")
            try:
                os.link(part, aside)  # never over another file
            except FileExistsError:
                continue
            except OSError:  # a file system without hard links: a rename where nothing is
                if os.path.lexists(aside):
                    continue
                os.rename(part, aside)
                break
            os.unlink(part)
            break
        else:
            raise UserError(f"{part}: 9,999 earlier partial takes are kept beside it; move them away")
        note(args, f"note: moved the earlier take's {part.name} aside to {aside.name} (--force)")


def read_partial(part: Path):
    """The take a partial file holds: (Animation with the head-angle channels, rows dropped
    from its end). The last line may be cut short (the process was killed mid-write): it is
    dropped; any other bad line is an error naming it."""
    from ..animation import Animation
    from ..capture.pipeline import HEAD_ANGLES

    try:
        text = part.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise UserError(f"{part}: not a capture's partial file (not UTF-8 text)") from None
    lines = text.split("\n")
    header = lines[0].split(",")
    if (len(header) < 5 or header[0] != "time" or tuple(header[-4:-1]) != HEAD_ANGLES
            or header[-1] != "face"):
        raise UserError(f"{part}: not a capture's partial file (its header is not "
                        f"time,<targets>,{','.join(HEAD_ANGLES)},face)")
    names = tuple(header[1:-4])
    body = [ln for ln in lines[1:]]
    while body and not body[-1].strip():
        body.pop()
    rows, dropped = [], 0
    for i, line in enumerate(body):
        fields = line.split(",")
        try:
            if len(fields) != len(header):
                raise ValueError
            values = [float(v) for v in fields]
        except ValueError:
            if i == len(body) - 1:  # cut short by the kill
                dropped += 1
                continue
            raise UserError(f"{part}: line {i + 2} is not a recorded frame ({len(fields)} fields; "
                            f"the header has {len(header)})") from None
        rows.append(values)
    if not rows:
        raise UserError(f"{part}: holds no whole frame; nothing to recover")
    a = np.asarray(rows, np.float64)
    if not np.isfinite(a).all():
        raise UserError(f"{part}: holds values that are not finite numbers")
    times = a[:, 0]
    if np.any(np.diff(times) <= 0):
        raise UserError(f"{part}: its times do not increase; not one take")
    channels = {n: a[:, len(names) + 1 + j] for j, n in enumerate(HEAD_ANGLES)}
    return Animation(times, a[:, 1:len(names) + 1], names, channels=channels), dropped


def run_recover(args: argparse.Namespace) -> dict:
    """``capture --recover OUT [-o MORE]``: OUT (and each -o) written from OUT.partial.csv, then
    the partial removed (kept when only a glb, which holds no head angles, was written)."""
    from ..capture.pipeline import OUTPUT_SUFFIXES

    out = Path(args.recover)
    given = [f"--{k}" for k in ("camera", "video", "images") if getattr(args, k) is not None]
    given += ["--livelink"] if args.livelink else []
    given += ["--stream"] if args.stream is not None else []
    if given:
        raise UserError(f"--recover writes OUT from its partial file; give no {given[0]} "
                        "(a new take is another run)")
    outs = [out] + [Path(o) for o in (args.output or [])]
    if len({o.resolve() for o in outs}) < len(outs):
        raise UserError("two outputs are the same file; give each output its own path")
    for o in outs:
        if o.suffix.lower() not in OUTPUT_SUFFIXES:
            raise UserError(f"{o}: cannot write a capture as {o.suffix or 'no suffix'!r}; use "
                            f"{', '.join(OUTPUT_SUFFIXES)}")
    part = partial_path(out)
    if not part.is_file():
        raise UserError(f"{part}: no such file; --recover OUT reads the OUT.partial.csv a killed take left")
    anim, dropped = read_partial(part)
    rig = rig_file = None
    if any(o.suffix.lower() in (".glb", ".gltf") for o in outs):
        if args.rig is None and not args.sample:
            raise UserError(f"{out}: a glb take is written on its rig: give --rig RIG (or --sample)")
        rig, rig_file = _rig(args)
        if tuple(rig.names) != tuple(anim.names):
            raise UserError(f"{part}: its {len(anim.names)} targets are not the rig's {rig.K} "
                            f"({', '.join(anim.names[:3])}... against {', '.join(rig.names[:3])}...)")
    whole = False
    for o in outs:
        if o.suffix.lower() in (".glb", ".gltf"):
            from ..animation import Animation

            bare = Animation(anim.times, anim.weights, anim.names)
            if rig_file is not None and rig_file.suffix.lower() in (".glb", ".gltf"):
                from ..io.gltf.edit import edit_gltf

                edit_gltf(rig_file, o, animation=bare)
            else:
                from ..io.gltf.write import write_gltf

                write_gltf(rig, o, animation=bare)
        else:
            from ..io import save_weights

            save_weights(anim, o)
            whole = True  # the weights and the head angles
    if whole:
        part.unlink()
    else:  # a glb holds the weights only: the partial keeps the head angles
        note(args, f"note: {out.name} holds the weights; the head angles ({', '.join(anim.channels)}) "
                   f"are not written to a glb, so {part.name} is kept (add -o take.csv to keep them too)")
    if dropped:
        note(args, f"note: the last line of {part.name} was cut short (the take was killed mid-write) "
                   "and is left out")
    emit(args, f"recovered {', '.join(map(str, outs))} from {part.name}: {len(anim.times)} frames, "
               f"{len(anim.names)} targets")
    return {"output": [str(o) for o in outs], "partial": str(part), "partial_kept": not whole,
            "frames": int(len(anim.times)), "targets": len(anim.names), "dropped_lines": dropped}


class _Deferred:
    """A source whose first frame can be looked at before the take starts (the picture size
    sets the camera of --camera-fov)."""

    def __init__(self, source):
        self.source = source
        self._it = iter(source)
        self._head = []
        self.live = source.live

    def peek(self):
        if not self._head:
            try:
                self._head.append(next(self._it))
            except StopIteration:
                raise UserError(f"{self.source.name}: no frame could be read; nothing was written") from None
        return self._head[0]

    def __iter__(self):
        yield from self._head
        self._head = []
        yield from self._it

    def __getattr__(self, name):
        return getattr(self.source, name)


def run_map(args: argparse.Namespace) -> dict:
    from ..capture.surface_map import build_surface_map, shipped_map

    if args.sample and args.rig is not None:
        raise UserError("give RIG or --sample, not both")
    if args.sample:
        from ..data import sample_rig

        _neutral_needs_rig(args)
        rig, rig_file = sample_rig(), None
    elif args.rig is None:
        raise UserError("give the rig: blendrig capture map RIG (or --sample)")
    else:
        from ._common import load_rig

        rig, rig_file = load_rig(args.rig, args.neutral), args.rig
    from ..capture.surface_map import map_cache_path

    if args.output is None and rig_file is None:
        raise UserError("--sample has no file to store the map beside; give -o MAP.npz "
                        "(capture uses the sample rig's shipped map)")
    out = args.output or map_cache_path(rig)  # the cache, keyed by the rig's content
    m = build_surface_map(rig, size=args.size)
    if args.output is None:
        out.parent.mkdir(parents=True, exist_ok=True)
    m.save(out)
    s = m.summary()
    check = None
    if args.sample:
        from ..capture.surface_map import compare_maps

        check = compare_maps(rig, m, shipped_map("sample"))
    emit(args, f"wrote {out}: {s['mapped']} of {s['landmarks']} landmarks on the mesh, reprojection "
               f"error {s['reprojection_px_mean']:.2f} px mean ({s['reprojection_px_median']:.2f} median)")
    return {"output": str(out), **s, "check_against_shipped": check}
