"""``blendrig convert IN OUT``: glb/gltf <-> OBJ folder <-> rig .npz, optionally renaming targets
to a naming convention and changing units."""

from __future__ import annotations

import argparse

from ..names import STYLES
from ..rig import UNITS
from ._common import add_command, add_neutral_option, emit, existing_path, load_rig, note, output_path

GLTF = (".glb", ".gltf")
IN_GLTF = GLTF + (".vrm",)  # a .vrm IN is a glb: copied and described as one


def register(subparsers) -> None:
    p = add_command(
        subparsers, "convert", run,
        summary="convert a rig between glb/gltf, USD, an OBJ folder and .npz; rename targets",
        description="""
            Read a rig and write it in another format; the format follows each path's suffix:
            .glb/.gltf, .npz (rig), .usd/.usda/.usdc/.usdz (UsdSkel blend shapes, the [usd]
            extra), or a folder of OBJs (a path without suffix; the neutral is written as
            neutral.obj beside the target OBJs). Vertex order and count are kept.

            --names renames the targets to a naming convention: arkit (eyeBlinkLeft),
            livelink (EyeBlinkLeft), suffix (eyeBlink_L, as ICT and facecap) or mediapipe.
            --units sets the units OBJ, PLY, .npz and USD carry: cm, m or mm (the input's units must
            be known, or given with --from-units). glTF is always in metres: a rig in cm or mm
            is scaled to metres when written as glb/gltf (its units are recorded, so blendrig
            reads it back in them), and a rig of unknown units is written as if metres.

            glb/gltf IN to glb/gltf OUT keeps the file: every node, mesh, material, texture,
            skin, camera, animation and extension survives; only the target names (--names) and
            the recorded units change. --rebuild writes a new file of the rig's meshes instead.

            glb/gltf IN to USD OUT writes the whole scene as UsdSkel: every mesh (with or without
            targets, its normals and UVs), materials as UsdPreviewSurface with their textures
            (PNG/JPEG, in the folder <OUT stem>_textures beside OUT, or inside a .usdz), the
            skeleton and the skin weights, and the file's take as a SkelAnimation (weights and
            joint motion). Reading OUT back gives IN's rig. What USD cannot hold (KTX2 or WebP
            textures, cameras, material extensions) is named in one line on stderr. --rebuild
            writes the rig's meshes only.

            A take IN (a plain or Live Link CSV, an animation .npz; or a glb/gltf's animation
            to a .csv OUT) is written as a take (.csv, .npz): every curve and channel (head and
            eye rotations, translations) kept; --names renames its curves, --units scales its
            translation channels; --angles right-handed writes its head and eye angles as
            (-yaw, pitch, -roll), the plain right-handed convention (blendrig's own, Live Link
            Face's, is R = Ry(-yaw) Rx(pitch) Rz(-roll)), --from-angles right-handed reads such a
            file back. What OUT cannot hold is named in one line.

            OUT ending in .vrm makes IN a VRM avatar (1.0, or 0.x with --vrm 0), keeping the
            whole file: expression presets built from its ARKit-style targets (aa ih ou ee oh,
            blinks, lookUp/Down/Left/Right, happy angry sad relaxed surprised; --presets CSV
            overrides a recipe), humanoid bones found by name (Ready Player Me, Mixamo, VRoid;
            the required ones it lacks are named on stderr and added as empty nodes, or an
            error with --strict-humanoid), a bone look-at when it has eye bones, and the meta
            (--vrm-name, --vrm-author, --vrm-license).
        """,
        examples=[
            "blendrig convert ../shared/data/ict-facekit/generic_neutral_mesh.obj ict.glb --from-units cm",
            "blendrig convert avatar.glb avatar-arkit.glb --names arkit",
            "blendrig convert face.glb face.npz --names arkit",
            "blendrig convert face.glb face-obj/ --units cm",
            "blendrig convert face.npz face.usdc",
            "blendrig convert avatar.glb avatar.usdz",
            "blendrig convert ../shared/data/livelinkface/alex_rom_3.csv take.npz --names suffix",
            "blendrig convert avatar.glb avatar.vrm",
            "blendrig convert avatar.glb -o avatar-0x.vrm --vrm 0 --presets presets.csv --vrm-author 'A. Person'",
        ],
    )
    p.add_argument("input", metavar="IN", type=existing_path, help="the rig to read")
    add_neutral_option(p)
    p.add_argument("output", metavar="OUT", type=output_path, nargs="?", help="the file or folder to write")
    p.add_argument("-o", dest="output_opt", metavar="OUT", type=output_path, help="OUT, given as an option")
    p.add_argument("--names", choices=STYLES, help="rename the targets to this convention")
    p.add_argument("--units", choices=tuple(UNITS), help="scale positions to these units (OBJ, PLY, .npz, USD)")
    p.add_argument("--from-units", choices=tuple(UNITS),
                   help="the input's units, when the file does not say (overrides the file)")
    p.add_argument("--angles", choices=("livelink", "right-handed"),
                   help="a take: write its head and eye angles in this convention (default: as read)")
    p.add_argument("--from-angles", choices=("livelink", "right-handed"), default="livelink",
                   help="a take: the convention its angles are in (default livelink, blendrig's own)")
    p.add_argument("--rebuild", action="store_true",
                   help="glb/gltf to glb/gltf: write a new file of the rig's meshes instead of keeping IN")
    from . import _vrm

    _vrm.add_options(p)


def run(args: argparse.Namespace) -> dict:
    from pathlib import Path

    from ..errors import BlendrigError
    from ..io import save
    from ..names import convert_names

    from ..io.take import is_take_file as is_take

    from . import _vrm
    from ._common import UserError

    if (args.output is None) == (args.output_opt is None):
        raise UserError("give OUT once: as the second argument or with -o")
    args.output = args.output if args.output is not None else args.output_opt
    to_vrm = _vrm.check(args)
    if is_take(args.input) or (Path(args.output).suffix.lower() == ".csv"
                               and args.input.suffix.lower() in IN_GLTF + (".usd", ".usda", ".usdc", ".usdz")):
        from ._take import convert_take  # a take (or a file's animation) to another take format

        return convert_take(args)
    if args.angles is not None or args.from_angles != "livelink":
        from ._common import UserError

        raise UserError(f"--angles and --from-angles convert a take's head and eye angles; {args.input.name} is a rig")
    rig = load_rig(args.input, args.neutral)
    out_path = Path(args.output)
    to_gltf = out_path.suffix.lower() in GLTF
    in_place = to_gltf and args.input.suffix.lower() in IN_GLTF and not args.rebuild
    if args.from_units:
        if in_place:
            raise BlendrigError(f"{args.input}: a glTF file is in metres by definition; --from-units "
                                "cannot change that (it is for OBJ, PLY and .npz inputs)")
        rig = rig.replace(units=args.from_units)
    changed: dict[str, str] = {}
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
    if to_vrm or to_gltf:
        if rig.units in ("cm", "mm"):
            note(args, f"note: glTF is in metres: positions scaled from {rig.units} to m "
                       f"(the file records {rig.units}, so blendrig reads it back in {rig.units})")
        elif rig.units not in UNITS:
            note(args, "note: the rig's units are unknown; glTF is in metres, so its values are written "
                       "as metres (give --from-units cm if they are centimetres)")
    if to_vrm:
        return _vrm.convert(args, rig, changed)
    to_usd = out_path.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz")
    scene = None
    if to_usd and args.input.suffix.lower() in GLTF and not args.rebuild:
        from ..io.usd.scene import write_usd_scene

        scene = write_usd_scene(args.input, out_path, rig=rig, renames=changed)
        if scene.dropped_line():
            note(args, scene.dropped_line())
        for line in scene.notes:
            note(args, f"note: {line}")
        out = scene.path
    elif in_place:
        from ..io.gltf.edit import copy_gltf, edit_gltf

        if changed or args.units:
            exprs = [n for n in rig.names if "vrm_expression" in rig.target_flags(n)]
            if exprs:  # a .vrm's expressions stay the file's expressions, not new morph targets
                rig = rig.without_targets(exprs)
                changed = {a: b for a, b in changed.items() if b in rig.names}
            edit = edit_gltf(args.input, out_path, rig=rig, renames=changed)
        else:
            edit = copy_gltf(args.input, out_path)
        if edit.embedded:
            note(args, f"note: embedded {len(edit.embedded)} external file(s): {', '.join(edit.embedded)}")
        out = edit.path
    else:
        out = save(rig, out_path)
        if args.input.suffix.lower() in IN_GLTF and not (to_usd and args.input.suffix.lower() in GLTF):
            from ._take import scene_drops  # (USD keeps the scene: its writer says what it drops)

            dropped = scene_drops(args.input, rig, out_path)
            if dropped:
                note(args, dropped)
        elif args.input.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz"):
            from ._take import usd_scene_drops

            dropped = usd_scene_drops(args.input, rig, out_path)
            if dropped:
                note(args, dropped)
    from ..io.face_size import face_size_warning

    size = face_size_warning(rig, Path(out).name, "--from-units (the input's units)")
    if size:
        note(args, size)
    result = {"output": str(out), "vertices": rig.V, "triangles": rig.M, "targets": rig.K,
              "names": list(rig.names), "units": rig.units, "source_kept": in_place,
              "file_units": "m" if to_gltf else rig.units}
    if scene is not None:
        result["scene"] = {"meshes": scene.meshes, "skinned": scene.skinned, "materials": scene.materials,
                           "textures": scene.textures, "joints": scene.joints,
                           "animated_joints": scene.animated_joints, "frames": scene.frames,
                           "dropped": scene.dropped}
    emit(args, f"wrote {out}: {rig.V} vertices, {rig.M} triangles, {rig.K} targets"
               + (f", units {rig.units}" if rig.units else "")
               + (" (glTF in metres)" if to_gltf else "")
               + (f", everything else of {args.input.name} kept" if in_place else "")
               + (f"; the scene: {len(scene.meshes)} meshes ({len(scene.skinned)} skinned), "
                  f"{len(scene.materials)} materials, {len(scene.textures)} textures, {scene.joints} joints"
                  + (f", a take of {scene.frames} frames" if scene.frames else "") if scene is not None else ""))
    return result
