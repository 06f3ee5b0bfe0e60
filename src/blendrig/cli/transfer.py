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
    p.add_argument("--report", metavar="DIR", type=output_dir,
                   help="write before/after contact sheets (PNG) into DIR")


def _range(text: str, V: int, what: str) -> np.ndarray:
    from ..errors import BlendrigError

    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise UserError(f"{what} takes a part name or START:STOP; got {text!r}")
    if not 0 <= a < b <= V:
        raise BlendrigError(f"{what} {text} is outside 0:{V} (the target has {V} vertices)")
    return np.arange(a, b)


def read_mesh(path: Path):
    """(positions, faces, uvs, rig or None) of a mesh file or a rig file's neutral."""
    suffix = path.suffix.lower()
    if suffix == ".obj":
        from ..io.obj import read_obj

        pos, faces, uvs, _ = read_obj(path)
        return pos, faces, uvs, None
    if suffix == ".ply":
        from ..io.ply import read_ply

        pos, faces, _, _ = read_ply(path)
        return pos, faces, None, None
    from ..io import load

    rig = load(path)
    return rig.neutral, rig.faces, rig.uvs, rig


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
    out = save(rig, args.output)
    flips = sum(res.flipped_triangles.values())
    src_flips = sum(res.source_flipped.values()) if res.source_flipped else None
    if res.degenerate_triangles:
        note(args, f"{res.degenerate_triangles} degenerate (zero-area) triangles of the target were "
                   "left out of the fit; their vertices follow their neighbours")
    report = None
    if args.report is not None:
        from ..transfer.report import transfer_sheet

        report = transfer_sheet(args.report, source, rig, REPORT_TARGETS)
    emit(args, f"transferred {total} shapes in {res.seconds:.2f} s (factor {res.seconds_factor:.2f} s); "
               f"{flips} flipped triangles" + (f" (the source has {src_flips})" if src_flips is not None else "")
               + f"\nwrote {out}" + (f" and {corr_path}" if corr_path else "") + (f" and {report}" if report else ""))
    return {"output": str(out), "targets": list(rig.names), "shapes": total, "seconds": res.seconds,
            "seconds_factor": res.seconds_factor, "seconds_per_target": res.seconds_per_target,
            "flipped_triangles": flips, "source_flipped_triangles": src_flips,
            "flipped_per_target": res.flipped_triangles, "degenerate_triangles": res.degenerate_triangles,
            "correspondence": None if corr_path is None else str(corr_path),
            "registration": registration, "report": None if report is None else str(report)}


__all__ = ["register", "run", "read_mesh"]
