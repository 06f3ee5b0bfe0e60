"""``blendrig render RIG -o OUT.png``: a still of a rig, or a contact sheet of frames. A glb/gltf
RIG is drawn whole: every mesh, its textures and colours, the skeleton's rest pose, and the
take's head and eye motion."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import (UserError, add_command, add_neutral_option, curves_from_file, emit, existing_path,
                      load_rig, note, output_path, parse_frames)

VIEWS = ("front", "three-quarter", "side")
UP_CHOICES = ("+y", "-y", "+z", "-z", "+x", "-x", "x", "y", "z")
# files drawn as their whole scene (every mesh, material and texture): glTF and VRM avatars
SCENES = (".glb", ".gltf", ".vrm")
# Frames on a contact sheet when --weights is given without --frames.
DEFAULT_SHEET = 6


def register(subparsers) -> None:
    p = add_command(
        subparsers, "render", run,
        summary="render a still or a contact sheet of frames to PNG or JPEG",
        description="""
            Render RIG to a PNG or JPEG (by the suffix of OUT: .png, .jpg, .jpeg) with a fixed
            camera (no display or GPU needed). A glb/gltf RIG is drawn as a player shows it:
            every mesh (those without morph targets too; skinned ones posed by the skeleton's
            rest transforms), base-colour textures (PNG, JPEG; a KTX2/basisu texture cannot be
            decoded here and its material colour is drawn, with one warning) and material
            colours, and the take's node motion: a glb take's own node channels (facecap's
            head and eye turns) and a capture's head and eye rotations on the nodes they bind
            to (see `blendrig eval --help`). A .vrm avatar is drawn the same way, its
            expressions (--set aa=1, happy=0.5) moving every morph target they bind, on every
            mesh, as a VRM client does (a 0.x avatar, which faces -z, is turned to face the
            camera). The camera frames the face (the meshes with morph targets)
            from the front; the up axis is the file's (+y for glTF and by default; a rig's
            metadata "up" where it has one) or --up: +z for a Z-up export, -y for a scan in a
            camera's y-down frame (its front is then -z). Without
            --weights: a still of the rig at its default weights, posed further with --set
            (names matched across conventions as in `eval`: JawOpen, jawOpen and EyeBlinkLeft
            find jawOpen and eyeBlink_L; a whole channel such as browInnerUp sets both halves
            browInnerUp_L and browInnerUp_R, and a pair's stem such as mouthSmile sets
            mouthSmile_L and mouthSmile_R; a weight outside a target's limits is rendered as
            given, with a note).
            With --weights (a CSV, animation .npz or glb animation; names matched as in `eval`):
            one frame is a still, several frames a contact sheet with each frame's index and
            time as its title. --weights without --frames shows six evenly spaced frames.
            All frames share one framing.
        """,
        examples=[
            "blendrig render face.glb -o face.png",
            "blendrig render face.glb --set jawOpen=0.8 --set eyeBlink_L=1 -o pose.png",
            "blendrig render face.glb --set JawOpen=0.8 --set EyeBlinkLeft=1 --set browInnerUp=0.5 -o pose.png",
            "blendrig render face.glb --weights take.csv --frames 0,100,200 --view three-quarter -o sheet.png",
            "blendrig render scan.obj --up -y -o scan.jpg",
            "blendrig render avatar.vrm --set aa=1 --set happy=0.5 -o vrm.png",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(p)
    p.add_argument("-o", "--output", metavar="OUT.png", required=True, type=output_path,
                   help="the image to write: .png, .jpg or .jpeg")
    p.add_argument("--weights", metavar="W", type=existing_path, help="weight curves to take frames from")
    p.add_argument("--frames", type=parse_frames,
                   help="frame indices into --weights: 0,100,200 or start:stop:step")
    p.add_argument("--set", dest="pose", action="append", default=[], metavar="NAME=WEIGHT",
                   help="set a target's weight for the still (repeatable, or several at once: "
                        "jawOpen=0.8,mouthSmile_L=0.5; ARKit, Live Link and _L/_R spellings)")
    p.add_argument("--view", choices=VIEWS, default="front", help="camera direction (default: front)")
    p.add_argument("--size", type=_size, default=512, help="pixels per frame, width and height (default: 512)")
    p.add_argument("--shading", choices=("smooth", "flat"), default="smooth", help="default: smooth")
    p.add_argument("--columns", type=_size, help="frames per row of a contact sheet (default: automatic)")
    p.add_argument("--up", choices=UP_CHOICES, help="the model's up axis (default: the file's, else +y)")
    p.add_argument("--bind", action="append", default=[], metavar="PART=NODE",
                   help="glb/gltf: the node a head or eye part of --weights turns (as in eval)")


def _size(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 8192:
        raise argparse.ArgumentTypeError(f"must be an integer in 1..8192; got {text!r}")
    return value


def _pose(args, rig, items: list[str]) -> tuple[np.ndarray, dict[str, float]]:
    """The still's weights (K,): the rig's defaults with each ``NAME=WEIGHT`` applied to the
    targets NAME means (:func:`blendrig.names.map_names`); and what was set, by target."""
    weights = np.array(rig.default_weights, dtype=np.float64)
    chosen: dict[str, float] = {}
    # "--set jawOpen=0.8,puff=0.5" is "--set jawOpen=0.8 --set puff=0.5"
    items = [part for item in items for part in (item.split(",") if "," in item else [item])]
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        try:
            w = float(value)
        except ValueError:
            w = float("nan")
        if not sep or not name or not np.isfinite(w):
            raise UserError(f"--set takes NAME=WEIGHT with a finite weight (e.g. jawOpen=0.5); got {item!r}")
        for target in _targets_named(rig, name):
            k = rig.index(target)
            weights[k] = w
            chosen[target] = w
            lo, hi = (float(x) for x in rig.limits[k])
            if not lo <= w <= hi:
                note(args, f"note: --set {item}: {target} = {w:g} is outside its limits "
                           f"[{lo:g}, {hi:g}]; evaluated as given")
            if rig.muted[k]:
                note(args, f"note: --set {item}: {target} is muted in this rig, so it does not show")
    return weights, chosen


def _targets_named(rig, name: str) -> list[str]:
    """The rig's targets that ``name`` means: itself, or its spelling in the rig's convention
    (ARKit ``jawOpen`` / Live Link ``JawOpen``, ``EyeBlinkLeft`` / ``_L``, ``_R``), or both halves
    of a whole channel (``browInnerUp`` -> ``browInnerUp_L``, ``browInnerUp_R``) or of a
    left/right pair named by its stem (``mouthSmile`` -> ``mouthSmile_L``, ``mouthSmile_R``)."""
    import difflib

    from ..errors import BlendrigError
    from ..names import map_names

    if name in rig.names:
        return [name]
    try:
        pairs = map_names([name], rig.names).pairs
    except BlendrigError:
        pairs = ()
    if pairs:
        return [t for _, t in pairs]
    # a pair of halves named by their stem (mouthSmile -> mouthSmile_L, mouthSmile_R; also the
    # ARKit spellings mouthSmileLeft / mouthSmileRight through map_names)
    halves = []
    for side in ("_L", "_R"):
        try:
            halves += [t for _, t in map_names([name + side], rig.names).pairs]
        except BlendrigError:
            pass
    if len(halves) == 2:
        return halves
    lower = {n.lower(): n for n in rig.names}
    close = [lower[c] for c in difflib.get_close_matches(name.lower(), list(lower), n=3, cutoff=0.6)]
    hint = f"; close: {', '.join(close)}" if close else f" (`blendrig info` lists its {rig.K} targets)"
    raise BlendrigError(f"--set {name}: the rig has no target of that name in any naming convention "
                        f"(ARKit, Live Link, _L/_R){hint}")


def render_gltf(args, rig, weights: np.ndarray, titles, channels: dict | None, frames: list[int], up: str) -> Path:
    """Render the whole glTF scene of ``args.rig`` under rig weights (N, K) or (K,)."""
    import warnings

    from ..evaluate import expand_weights, expanded_names
    from ..io.gltf.scene import load_scene, warn_undecoded
    from ..render.image import save_image
    from ..render.scene import render_scene

    scene = load_scene(args.rig)
    warn_undecoded(scene)
    W = np.atleast_2d(weights)
    names = expanded_names(rig)
    derived = expand_weights(rig, W)
    per_frame = [dict(zip(names, row)) for row in derived]
    front = "+z"
    if args.rig.suffix.lower() == ".vrm":  # the expressions move every mesh they bind (eyes, teeth)
        from ..io.gltf.vrm_read import scene_morph_weights

        per_frame = [scene_morph_weights(rig, scene, d) for d in per_frame]
        front = "-z" if (rig.metadata.get("vrm") or {}).get("version") == "0.x" else "+z"
    nodes = None
    if channels:
        from ..animation.rotations import motion_groups
        from ..io.gltf.motion import posed_nodes, take_tracks
        from ..io.gltf.motion import parse_bind

        picked = {k: np.asarray(v)[frames] for k, v in channels.items()}
        if args.bind and not motion_groups(picked):
            raise UserError("--bind needs --weights with head or eye channels to show")
        # the take's own node motion (a glb's) and a capture's head and eyes (Live Link's)
        tracks, notes = take_tracks(scene.doc, picked, parse_bind(args.bind), args.rig)
        from ..io.gltf.motion import hold_eye_shapes  # --bind eyes=joints: the joints turn the eyes

        held = hold_eye_shapes(scene, parse_bind(args.bind), args.rig, picked)
        if held:
            note(args, f"note: the eye joints turn the eyes (--bind eyes=joints): the eye-look shapes of "
                       f"{', '.join(held)} are held at 0")
        for line in notes:
            note(args, f"note: {line}")
        if tracks:
            nodes = [posed_nodes(scene.doc, tracks, i) for i in range(len(frames))]
    elif args.bind:
        raise UserError("--bind needs --weights with head or eye channels to show")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        image = render_scene(scene, per_frame, nodes, view=args.view, up=up, size=(args.size, args.size),
                             titles=titles, columns=args.columns, front=front)
    return save_image(image, args.output)


def _up(args, rig) -> str:
    if args.up:
        return args.up if args.up.startswith(("+", "-")) else "+" + args.up
    meta = rig.metadata.get("up") if hasattr(rig, "metadata") else None
    return meta if meta in UP_CHOICES[:6] else "+y"


def run(args: argparse.Namespace) -> dict:
    from ..errors import BlendrigError
    from ..render.image import IMAGE_SUFFIXES

    if args.output.suffix.lower() not in IMAGE_SUFFIXES:
        raise UserError(f"{args.output}: render writes {', '.join(IMAGE_SUFFIXES)} images; got suffix "
                        f"{args.output.suffix or '(none)'!r}")
    rig = load_rig(args.rig, args.neutral)
    up = _up(args, rig)
    chosen: dict[str, float] = {}
    channels = None
    if args.weights is None:
        if args.frames:
            raise UserError("--frames needs --weights (the curves to take the frames from)")
        (weights, chosen), titles, indices = _pose(args, rig, args.pose), None, []
    else:
        if args.pose:
            raise UserError("--set poses a still; it cannot be combined with --weights")
        curves = curves_from_file(args.weights, rig)
        if curves.report():
            note(args, "note: " + curves.report())
        times, all_weights = curves.times, curves.weights
        T = len(times)
        indices = args.frames or sorted(set(np.linspace(0, T - 1, min(DEFAULT_SHEET, T)).round().astype(int).tolist()))
        bad = [i for i in indices if i >= T]
        if bad:
            raise BlendrigError(f"{args.weights}: frame {bad[0]} is out of range; it has {T} frames (0..{T - 1})")
        weights = all_weights[indices]
        channels = dict(curves.channels)
        titles = [f"frame {i}  ({times[i] - times[0]:.2f} s)" for i in indices]
        if len(indices) == 1:
            weights, titles = weights[0], None
    if args.rig.suffix.lower() in SCENES:
        out = render_gltf(args, rig, weights, titles, channels, indices or [0], up)
    else:
        if args.bind:
            raise UserError("--bind turns glTF nodes; RIG is not a glb/gltf")
        if channels:
            note(args, f"note: {', '.join(list(channels)[:9])}{' ...' if len(channels) > 9 else ''} not shown: "
                       f"{args.rig.name} has no head or eye nodes to turn (render a glb/gltf RIG to see them)")
        from ..render.scene import render_weights

        out = render_weights(rig, weights, titles, args.output, view=args.view, size=args.size,
                            shading=args.shading, columns=args.columns, up=up)
    kind = "contact sheet" if titles else "still"
    emit(args, f"wrote {out} ({kind}" + (f" of frames {', '.join(map(str, indices))}" if titles else "") + ")")
    return {"output": str(out), "frames": [int(i) for i in indices], "kind": kind,
            "view": args.view, "size": args.size, "set": chosen, "up": up}
