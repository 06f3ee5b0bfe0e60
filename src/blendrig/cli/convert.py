"""``blendrig convert IN OUT``: glb/gltf <-> OBJ folder <-> rig .npz, optionally renaming targets
to a naming convention and changing units."""

from __future__ import annotations

import argparse

from ..names import STYLES
from ..rig import UNITS
from ._common import add_command, add_neutral_option, emit, existing_path, load_rig, note


def register(subparsers) -> None:
    p = add_command(
        subparsers, "convert", run,
        summary="convert a rig between glb/gltf, an OBJ folder and .npz; rename targets",
        description="""
            Read a rig and write it in another format; the format follows each path's suffix:
            .glb/.gltf, .npz (rig), or a folder of OBJs (a path without suffix; the neutral is
            written as neutral.obj beside the target OBJs). Vertex order and count are kept.

            --names renames the targets to a naming convention: arkit (eyeBlinkLeft),
            livelink (EyeBlinkLeft), suffix (eyeBlink_L, as ICT and facecap) or mediapipe.
            --units scales positions to cm, m or mm (the input's units must be known, or given
            with --from-units).
        """,
        examples=[
            "blendrig convert ../shared/data/ict-facekit/generic_neutral_mesh.obj ict.glb",
            "blendrig convert face.glb face.npz --names arkit",
            "blendrig convert face.glb face-obj/ --units cm",
        ],
    )
    p.add_argument("input", metavar="IN", type=existing_path, help="the rig to read")
    add_neutral_option(p)
    p.add_argument("output", metavar="OUT", help="the file or folder to write")
    p.add_argument("--names", choices=STYLES, help="rename the targets to this convention")
    p.add_argument("--units", choices=tuple(UNITS), help="scale positions to these units")
    p.add_argument("--from-units", choices=tuple(UNITS),
                   help="the input's units, when the file does not say (overrides the file)")


def run(args: argparse.Namespace) -> dict:
    from ..errors import BlendrigError
    from ..io import save
    from ..names import convert_names

    rig = load_rig(args.input, args.neutral)
    if args.from_units:
        rig = rig.replace(units=args.from_units)
    if args.names:
        new = convert_names(rig.names, args.names)
        changed = {a: b for a, b in zip(rig.names, new) if a != b}
        if changed:
            rig = rig.renamed(changed)
        note(args, f"renamed {len(changed)} of {rig.K} targets to the {args.names} convention")
    if args.units and args.units != rig.units:
        if rig.units not in UNITS:
            raise BlendrigError(
                f"{args.input}: its units are {rig.units or 'unknown'}; give them with "
                f"--from-units {{{','.join(UNITS)}}} to convert to {args.units}"
            )
        rig = rig.in_units(args.units)
    out = save(rig, args.output)
    result = {"output": str(out), "vertices": rig.V, "triangles": rig.M, "targets": rig.K,
              "names": list(rig.names), "units": rig.units}
    emit(args, f"wrote {out}: {rig.V} vertices, {rig.M} triangles, {rig.K} targets"
               + (f", units {rig.units}" if rig.units else ""))
    return result
