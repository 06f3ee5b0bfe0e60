"""``blendrig jaw RIG.glb --bone Jaw --driver jawOpen --axis x --degrees 25 -o OUT.glb``: a hybrid
rig (paper 001 §3.4): a target's weight turns one of the file's joints, skinned beside the
blendshapes.

A command of its own, not an option of ``convert``: it edits a glTF in place (the skin, the
other joints, materials and animations stay as they were; only the joint node's extras gain
the driver), where ``convert`` rewrites a rig from what blendrig reads.
"""

from __future__ import annotations

import argparse

from ._common import add_command, emit, existing_path, output_path


def register(subparsers) -> None:
    p = add_command(
        subparsers, "jaw", run,
        summary="let a target's weight turn a joint of a glb (a hybrid jaw: skinning beside the blendshapes)",
        description="""
            Makes the joint --bone of RIG (a .glb/.gltf with a skin, e.g. an avatar's jaw bone)
            turn with the weight of target --driver: --degrees per unit weight about --axis (in
            the joint's own frame), or a curve of knots. The driver is written into the joint
            node's extras (extras.blendrig.driver); the skin and every other part of the file
            stay as they were. blendrig then poses the rig by linear blend skinning after the
            blendshapes (glTF's order) in `eval`, `solve`, `view` and Python, and solves weights
            through the skinning.
        """,
        examples=[
            "blendrig jaw avatar.glb --bone Jaw --driver jawOpen --axis x --degrees 25 -o hybrid.glb",
            "blendrig jaw avatar.glb --bone Jaw --driver jawOpen --curve 0:0,0.5:8,1:25 -o hybrid.glb --json",
            "blendrig jaw avatar.vrm --bone Jaw --driver jawOpen --degrees 20 -o hybrid.vrm",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="a .glb, .gltf or .vrm with a skin")
    p.add_argument("--bone", required=True, help="the joint's node name (e.g. Jaw)")
    p.add_argument("--driver", required=True, metavar="TARGET", help="the target whose weight turns it (e.g. jawOpen)")
    p.add_argument("--axis", default="x", help="x, y, z (optionally -x ...) or three numbers 1,0,0, in the joint's "
                                               "frame; default x (a jaw opens about its left-right axis)")
    p.add_argument("--degrees", type=float, help="degrees per unit weight")
    p.add_argument("--curve", metavar="W:DEG,...", help="a curve instead: weight:degrees knots, e.g. 0:0,0.5:8,1:25")
    p.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path, help="the edited .glb or .gltf (or .vrm, from a .vrm RIG)")


def _curve(text: str):
    from ..errors import BlendrigError

    try:
        pairs = [tuple(float(x) for x in item.split(":")) for item in text.split(",") if item.strip()]
    except ValueError:
        pairs = []
    if len(pairs) < 2 or any(len(p) != 2 for p in pairs):
        raise BlendrigError(f"--curve must be two or more weight:degrees knots like 0:0,1:25; got {text!r}")
    return [p[0] for p in pairs], [p[1] for p in pairs]


def run(args: argparse.Namespace) -> dict:
    from ..errors import BlendrigError
    from ..io.gltf.jaw import set_joint_driver

    if (args.degrees is None) == (args.curve is None):
        raise BlendrigError("give --degrees (per unit weight) or --curve, one of them")
    knots, angles = _curve(args.curve) if args.curve is not None else (None, None)
    res = set_joint_driver(args.rig, args.output, bone=args.bone, target=args.driver, axis=args.axis,
                           degrees=args.degrees, knots=knots, angles=angles)
    curve = ", ".join(f"{d:g}° at {k:g}" for k, d in zip(res["knots"], res["degrees"]))
    emit(args, f"{res['bone']} turns with {res['target']} about {res['axis']} ({curve}); "
               f"it moves {res['vertices']} vertices\nwrote {res['output']}")
    return res


__all__ = ["register", "run"]
