"""``blendrig info RIG``: what a rig holds, and its animation when the file has one."""

from __future__ import annotations

import argparse

import numpy as np

from ._common import add_command, add_neutral_option, emit, existing_path, load_rig

# A target "moves" a vertex when it displaces it by more than this fraction of the neutral's
# bounding-box diagonal (the definition).
MOVED_TOLERANCE = 1e-4


def register(subparsers) -> None:
    p = add_command(
        subparsers, "info", run,
        summary="describe a rig: sizes, parts, targets, how much each moves, its animation",
        description="""
            Describe a rig file: vertices and triangles (all parts together), the parts, the
            target names with the fraction of vertices each one moves (by more than 1e-4 of the
            bounding-box diagonal), in-betweens, combination shapes and units. For a glb/gltf
            it also lists every mesh of the file (with and without morph targets, skinned or
            not, and which the rig was read from), the materials and textures, the skeleton,
            every animation and the extensions (the file is in metres, glTF's unit), and the
            "weights" animation's length and weight range; an animation that cannot be read is
            an error (exit 2), as it is for `eval`.

            RIG is a .glb/.gltf, a rig .npz, an OBJ folder (or its neutral OBJ) or a PLY folder;
            --neutral names the neutral of a folder where no file name says "neutral".
        """,
        examples=[
            "blendrig info face.glb",
            "blendrig info ../shared/data/ict-facekit/generic_neutral_mesh.obj",
            "blendrig info scans/ --neutral base.obj",
            "blendrig info face.npz --json | tail -1 | python -m json.tool",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(p)


def describe(rig) -> dict:
    """The facts ``info`` reports about ``rig`` (without the animation)."""
    lo, hi = rig.neutral.min(axis=0), rig.neutral.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo))
    limit = MOVED_TOLERANCE * diagonal
    moved = {}
    for k, name in enumerate(rig.names):
        length = np.linalg.norm(rig.deltas[k], axis=1)
        if rig.masks[k] is not None:  # what the target moves once its vertex mask applies
            length = length * np.abs(rig.masks[k])
        moved[name] = round(float(np.count_nonzero(length > limit)) / rig.V, 6)
    return {
        "vertices": rig.V,
        "triangles": rig.M,
        "parts": [{"name": p.name, "vertices": p.vertex_stop - p.vertex_start,
                   "triangles": p.face_stop - p.face_start} for p in rig.parts],
        "targets": list(rig.names),
        "moved_fraction": moved,
        "inbetweens": [b.name for b in rig.inbetweens],
        "combinations": [{"name": c.name, "members": list(c.members), "method": c.method}
                         for c in rig.combinations],
        "units": rig.units,
        "bounding_box": {"min": lo.tolist(), "max": hi.tolist(), "diagonal": diagonal},
        "uvs": rig.uvs is not None,
        "muted": [n for n, m in zip(rig.names, rig.muted) if m],
        "masked": [n for n, m in zip(rig.names, rig.masks) if m is not None],
    }


def describe_animation(path) -> dict | None:
    """Length and weight range of the file's "weights" animation, or None when it has none; a
    broken one raises (FormatError naming the file and field), as it does for ``eval``."""
    import warnings

    from ..io.gltf import read_animation_or_none

    if path.suffix.lower() not in (".glb", ".gltf"):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # load_rig already warned about the file's extensions
        anim = read_animation_or_none(path)
    if anim is None:  # a rig without a weights animation is no error for `info`
        return None
    w = anim.weights
    return {
        "frames": anim.T,
        "duration": anim.duration,
        "fps": anim.fps,
        "curves": anim.K,
        "interpolation": anim.interpolation,
        "weight_min": float(w.min()) if w.size else None,
        "weight_max": float(w.max()) if w.size else None,
    }


def run(args: argparse.Namespace) -> dict:
    rig = load_rig(args.rig, args.neutral)
    result = {"rig": str(args.rig), **describe(rig), "animation": describe_animation(args.rig)}
    if args.rig.suffix.lower() in (".glb", ".gltf"):
        from ..io.gltf_info import describe_gltf

        result["scene"] = describe_gltf(args.rig, [p.name for p in rig.parts])
    emit(args, format_table(result))
    return result


def format_table(r: dict) -> str:
    """The human-readable report."""
    parts = ", ".join(f"{p['name']} ({p['vertices']} v, {p['triangles']} tri)" for p in r["parts"])
    lines = [
        f"rig           {r['rig']}",
        f"vertices      {r['vertices']}",
        f"triangles     {r['triangles']}",
        f"units         {r['units'] or 'unknown'}",
        f"uvs           {'yes' if r['uvs'] else 'no'}",
        f"parts         {len(r['parts'])}: {parts}",
        f"in-betweens   {', '.join(r['inbetweens']) or 'none'}",
        "combinations  " + (", ".join(f"{c['name']} ({c['method']})" for c in r["combinations"]) or "none"),
    ]
    if r.get("scene"):
        from ..io.gltf_info import format_scene

        lines.extend(format_scene(r["scene"]))
    a = r["animation"]
    if a is None:
        lines.append("weights anim  none")
    else:
        fps = f", {a['fps']:.2f} fps" if a["fps"] else ""
        lines.append(f"weights anim  {a['frames']} keys over {a['duration']:.3f} s{fps}, {a['curves']} curves, "
                     f"{a['interpolation']}, weights {a['weight_min']:.3f} .. {a['weight_max']:.3f}")
    lines.append(f"targets       {len(r['targets'])}" + ("" if r["targets"] else " (none)"))
    if r["targets"]:
        width = max(len(n) for n in r["targets"])
        lines.append(f"  {'name':<{width}}  moves")
        for name in r["targets"]:
            flags = (" (muted)" if name in r["muted"] else "") + (" (masked)" if name in r["masked"] else "")
            lines.append(f"  {name:<{width}}  {100 * r['moved_fraction'][name]:5.1f}%{flags}")
    return "\n".join(lines)
