"""``blendrig transfer --source RIG --target-neutral MESH -o RIG.glb``: a rig for a new character."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import UserError, add_command, emit, existing_path, note, output_dir, output_path, progress_bar

# targets shown in the report's contact sheet (those that move the most, at most)
REPORT_TARGETS = 6


def register(subparsers) -> None:
    p = add_command(
        subparsers, "transfer", run,
        summary="transfer a rig's deformations onto a new character's neutral (deformation transfer)",
        description="""
            Builds the new character's rig from the source rig and the character's neutral mesh
            alone (paper 001 §8.1, Sumner & Popović 2004): every target, in-between and
            combination shape of the source gives one deformation gradient per triangle, and
            the new shapes come from one factored sparse least-squares system. Names, limits,
            mutes, masks, in-betweens, combinations and parts are carried over. Without
            --markers the neutral must have the source's topology; with --markers PAIRS.csv
            (a CSV: the header source,target[,name], then a source vertex index and a target
            vertex index per line) the source neutral is registered onto the
            new mesh first (non-rigid ICP, markers as strong constraints) and the triangle
            correspondence is written beside the output (or to --correspondence FILE), and
            read back from there when given an existing file. --rigid-part NAME (a part name
            or START:STOP vertex range, repeatable) moves those vertices as a rigid body; --pin
            START:STOP keeps vertices still in every shape.

            Units: the new rig is in the target's units and records them (a glb OUT holds
            metres: a target in mm is scaled on write and reads back in mm). The target's
            units are --target-units, else those its file records (a glb, .npz), else found
            from the scale between the two faces (the registration's similarity with
            --markers, else the ratio of their sizes): a scan 1,000 times the size of a source
            in metres is in mm. The scale and the units chosen are reported; a new face under
            1 cm or over 10 m across is warned about.
        """,
        examples=[
            "blendrig transfer --source ict.glb --target-neutral identity000.obj -o id0.glb --json",
            "blendrig transfer --source ict.glb --target-neutral canonical.obj --markers pairs.csv -o mp.glb",
        ],
    )
    p.add_argument("--source", metavar="RIG", required=True, type=existing_path,
                   help="the source rig (.glb, .gltf, .npz, OBJ folder or its neutral)")
    p.add_argument("--target-neutral", metavar="MESH", required=True, type=existing_path,
                   help="the new character's neutral (.obj, .ply, or a rig file whose neutral is taken)")
    p.add_argument("-o", "--output", metavar="RIG.glb", required=True, type=output_path,
                   help="the new rig (.glb, .gltf, .npz, or a folder)")
    p.add_argument("--markers", metavar="PAIRS.csv", type=existing_path,
                   help="marker pairs for a different topology: a CSV with the header source,target[,name], "
                        "then a source vertex index and a target vertex index per line")
    p.add_argument("--correspondence", metavar="FILE.npz", type=Path,
                   help="where the correspondence is saved (read when it exists; default OUTPUT.corr.npz)")
    p.add_argument("--rigid-part", metavar="NAME", action="append", default=[],
                   help="a part name or START:STOP range of target vertices that moves rigidly")
    p.add_argument("--pin", metavar="START:STOP", action="append", default=[],
                   help="target vertices that stay still in every shape")
    p.add_argument("--units", choices=("m", "cm", "mm"), help="units of the source rig when it does not say")
    p.add_argument("--target-units", choices=("m", "cm", "mm"),
                   help="units of the target mesh (default: the file's own, else found from its size "
                        "against the source's: a scan in millimetres is mm)")
    p.add_argument("--report", metavar="DIR", type=output_dir,
                   help="write before/after contact sheets (PNG) into DIR")


def _range(text: str, V: int, what: str) -> np.ndarray:
    from ..errors import BlendrigError

    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise UserError(f"{what} takes a part name or START:STOP; got {text!r}") from None
    if not 0 <= a < b <= V:
        raise BlendrigError(f"{what} {text} is outside 0:{V} (the target has {V} vertices)")
    return np.arange(a, b)


def read_mesh(path: Path):
    """(positions, faces, uvs, rig or None): :func:`blendrig.io.mesh.read_mesh`."""
    from ..io.mesh import read_mesh as read

    return read(path)


def _groups(args, V: int, parts) -> list[np.ndarray]:
    out = []
    for text in args.rigid_part:
        named = [p for p in parts if p.name == text]
        if named:
            out.append(np.arange(named[0].vertex_start, named[0].vertex_stop))
        elif ":" in text:
            out.append(_range(text, V, "--rigid-part"))
        else:
            from ..errors import BlendrigError

            raise BlendrigError(f"--rigid-part {text!r} is neither a part of the target "
                                f"({', '.join(p.name for p in parts)}) nor START:STOP")
    return out


_UNITS_FROM = {"flag": "--target-units", "file": "the target file's own",
               "registration": "found from the scale; --target-units says otherwise",
               "size": "found from the scale; --target-units says otherwise",
               "source": "the source's; --target-units says otherwise"}


def _target_units(args, source, pos, target_rig, registration) -> tuple[str | None, float, str]:
    """(the target's units, the scale from the source onto it, where the units come from)."""
    from ..transfer.register import units_from_scale

    if registration is not None and np.isfinite(registration.get("scale", np.nan)):
        scale, kind = float(registration["scale"]), "registration"
    else:
        a = float(np.ptp(source.neutral, axis=0).max())
        b = float(np.ptp(np.asarray(pos, float), axis=0).max())
        scale, kind = (b / a if a > 0 and b > 0 else 1.0), "size"
    if args.target_units:
        return args.target_units, scale, "flag"
    if target_rig is not None and target_rig.units and args.target_neutral.suffix.lower() not in (".obj", ".ply"):
        return target_rig.units, scale, "file"
    found = units_from_scale(source.units, scale)
    return found, scale, (kind if found != source.units else "source")


def run(args: argparse.Namespace) -> dict:
    from ..io import load, save
    from ..rig import Part
    from ..transfer import transfer_rig

    source = load(args.source, **({"units": args.units} if args.units else {}))
    pos, faces, uvs, target_rig = read_mesh(args.target_neutral)
    parts = target_rig.parts if target_rig is not None else (Part("mesh", 0, len(pos), 0, len(faces)),)
    if args.markers is None and target_rig is None and len(pos) == source.V and len(faces) == source.M:
        parts = source.parts  # same topology: the source's parts name the target's vertices too
    groups = _groups(args, len(pos), parts)
    pins = np.concatenate([_range(t, len(pos), "--pin") for t in args.pin]) if args.pin else None
    corr, corr_path, registration = None, None, None
    if args.markers is not None:
        from ..transfer.correspondence import Correspondence, read_markers
        from ..transfer.register import correspond

        corr_path = args.correspondence or args.output.with_name(args.output.name + ".corr.npz")
        if corr_path.exists():
            corr = Correspondence.load(corr_path)
            note(args, f"read the correspondence from {corr_path} (registration skipped)")
        else:
            pairs = read_markers(args.markers, source.V, len(pos))
            corr, registration = correspond(source.neutral, source.faces, pos, faces, pairs)
            corr.save(corr_path)
    elif len(pos) != source.V:
        from ..errors import ShapeError

        raise ShapeError(f"topology mismatch: the source rig has {source.V} vertices and {source.M} "
                         f"triangles, {args.target_neutral.name} {len(pos)} and {len(faces)}; "
                         "give --markers PAIRS.csv for a different topology")
    total = source.K + len(source.inbetweens) + len(source.combinations)
    with progress_bar(args, total, "transferring", unit="shape") as bar:
        res = transfer_rig(source, pos, faces=None if corr is None else faces, correspondence=corr,
                           pinned=pins, rigid=groups, progress=bar)
    rig = res.rig
    if corr is not None and uvs is not None and len(uvs) == len(faces):
        rig = rig.replace(uvs=uvs)
    units, scale, units_from = _target_units(args, source, pos, target_rig, registration)
    rig = rig.replace(units=units)
    if units != source.units or abs(np.log10(scale)) > np.log10(1.5) or registration is not None:
        how = "the registration's similarity" if units_from == "registration" else "the faces' sizes"
        note(args, f"note: the target is x{scale:.4g} the source ({how}): the new rig is in "
                   f"{units or 'unknown units'} ({_UNITS_FROM[units_from]})"
                   + (f"; {args.output.suffix} holds metres: scaled on write, {units} recorded"
                      if args.output.suffix.lower() in (".glb", ".gltf") and units in ("cm", "mm") else ""))
    out = save(rig, args.output)
    # a hybrid source's driven joints (paper 001 §3.4) hinge on the source's face: not carried
    skin = None if getattr(source, "skin", None) is None or getattr(rig, "skin", None) is not None else (
        "its driven joints are not transferred (their pivots are the source's): "
        + ", ".join(f"{j.name} (by {j.target})" for j in source.skin.joints)
        + " (give the new character its own with `blendrig jaw` or blendrig.skinning.Skin)")
    lost = None
    if args.source.suffix.lower() in (".glb", ".gltf") and args.source.is_file():
        from ._take import scene_drops

        # the new character is its neutral and the transferred shapes: the source file's other
        # meshes, materials, textures, skin and animations belong to the source's character
        lost = scene_drops(args.source, source, out, f"{out.name} is the new character's face and its shapes "
                                                     f"only (on {args.target_neutral.name})")
    if lost or skin:
        note(args, lost + "; " + skin if lost and skin else lost or f"note: {out.name}: {skin}")
    from ..io.face_size import face_size_warning

    size = face_size_warning(rig, out.name, "--target-units (the target's) or --units (the source's)")
    if size:
        note(args, size)
    flips = sum(res.flipped_triangles.values())
    src_flips = sum(res.source_flipped.values()) if res.source_flipped else None
    if res.degenerate_triangles:
        note(args, f"{res.degenerate_triangles} degenerate (zero-area) triangles of the target were "
                   "left out of the fit; their vertices follow their neighbours")
    report = None
    if args.report is not None:
        from ..report.transfer import transfer_sheet

        report = transfer_sheet(args.report, source, rig, REPORT_TARGETS)
    emit(args, f"transferred {total} shapes in {res.seconds:.2f} s (factor {res.seconds_factor:.2f} s); "
               f"{flips} flipped triangles" + (f" (the source has {src_flips})" if src_flips is not None else "")
               + f"\nwrote {out}" + (f" and {corr_path}" if corr_path else "") + (f" and {report}" if report else ""))
    return {"output": str(out), "targets": list(rig.names), "shapes": total, "seconds": res.seconds,
            "seconds_factor": res.seconds_factor, "seconds_per_target": res.seconds_per_target,
            "flipped_triangles": flips, "source_flipped_triangles": src_flips,
            "flipped_per_target": res.flipped_triangles, "degenerate_triangles": res.degenerate_triangles,
            "correspondence": None if corr_path is None else str(corr_path),
            "units": units, "source_units": source.units, "units_from": units_from, "scale": scale,
            "registration": registration, "report": None if report is None else str(report)}


__all__ = ["register", "run", "read_mesh"]
