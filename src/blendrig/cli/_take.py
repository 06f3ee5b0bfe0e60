"""``blendrig convert`` of takes: a take (plain or Live Link CSV, animation .npz, a glb/gltf's
animation) written as another take format, every curve and channel kept, its names converted
on request and its translation channels scaled to other units."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import UserError, emit, note

#: Suffixes a take is written to (USD takes are the USD writer's).
TAKE_OUTPUTS = (".csv", ".npz", ".usd", ".usda", ".usdc", ".usdz")


def _length_channels(anim) -> list[str]:
    from ..animation.keys import channel_kind

    return [n for n in anim.channels if channel_kind(n) == "position"]


def convert_take(args: argparse.Namespace) -> dict:
    from ..animation import Animation
    from ..io import load_weights, save_weights
    from ..names import convert_names
    from ..rig import UNITS

    out = Path(args.output)
    suffix = out.suffix.lower()
    if suffix not in TAKE_OUTPUTS:
        raise UserError(f"{args.input.name} is a take: write it as .csv, .npz or USD (to bake it into a "
                        f"rig's glb, use `blendrig eval RIG {args.input.name} -o {out.name}`)")
    if getattr(args, "neutral", None) is not None:
        raise UserError("--neutral names the neutral of an OBJ/PLY folder; a take has none")
    anim = load_weights(args.input)
    names = anim.names
    renamed = 0
    if args.names:
        names = tuple(convert_names(anim.names, args.names))
        renamed = sum(a != b for a, b in zip(anim.names, names))
        note(args, f"renamed {renamed} of {anim.K} curves to the {args.names} convention")
    units = args.from_units or anim.units
    channels = dict(anim.channels)
    lengths = _length_channels(anim)
    if args.units and args.units != units:
        if lengths and units not in UNITS:
            raise UserError(f"{args.input.name}: the units of its channels {', '.join(lengths[:3])} are unknown; "
                            f"give them with --from-units {{{','.join(UNITS)}}} to convert to {args.units}")
        f = UNITS[units] / UNITS[args.units] if units in UNITS else 1.0
        channels = {k: (np.asarray(v) * f if k in lengths else v) for k, v in channels.items()}
        units = args.units
    source_angles = getattr(args, "from_angles", None) or "livelink"
    target_angles = getattr(args, "angles", None) or source_angles
    converted = []
    if target_angles != source_angles:
        from ..animation.rotations import ROTATION_CHANNELS, convert_channels

        channels = convert_channels(channels, source_angles, target_angles)
        converted = [n for names in ROTATION_CHANNELS.values() for n in names if n in channels]
        if converted:
            note(args, f"note: {', '.join(converted[:3])}{' ...' if len(converted) > 3 else ''} written in the "
                       f"{target_angles} convention (from {source_angles}); blendrig reads angles as Live Link's: "
                       f"read this file back with --from-angles {target_angles}")
    tang = {}
    if anim.interpolation == "cubicspline":
        tang = {"in_tangents": anim.in_tangents, "out_tangents": anim.out_tangents}
    take = Animation(anim.times, anim.weights, names, channels, anim.interpolation, units=units, **tang)
    if suffix == ".csv" and anim.interpolation == "cubicspline":
        note(args, f"note: {out.name}: a CSV holds no spline tangents: the {anim.T} keys are written, "
                   "read back as linear (write .npz to keep the spline)")
    written = save_weights(take, out)
    emit(args, f"wrote {written}: a take of {take.T} keys, {take.K} curves, {len(take.channels)} channels"
               + (f", units {units}" if units else ""))
    return {"output": str(written), "kind": "take", "frames": take.T, "curves": take.K,
            "channels": list(take.channels), "names": list(take.names), "units": units,
            "interpolation": take.interpolation, "renamed": renamed, "angles": target_angles,
            "converted_angles": converted}


def scene_drops(src: Path, rig, out: Path, why: str | None = None) -> str | None:
    """One line naming what of a glb/gltf ``src`` a rebuilt ``out`` (a rig .npz, an OBJ/PLY
    folder, a rebuilt glb) does not hold: the meshes outside the rig, materials, textures,
    skins, animations; None when nothing is lost. ``why``: the line's opening (default: what a
    rebuilt file holds)."""
    import warnings

    from ..io.gltf.info import describe_gltf

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = describe_gltf(src, [p.name for p in rig.parts])
    parts = []
    outside = [m["name"] or f"meshes[{m['index']}]" for m in d["meshes"] if not m.get("in_rig")]
    if outside:
        parts.append(f"{len(outside)} mesh(es) outside the rig ({', '.join(outside[:4])}{' ...' if len(outside) > 4 else ''})")
    for key, label in (("materials", "material(s)"), ("images", "texture image(s)"), ("skins", "skin(s)"),
                       ("animations", "animation(s)")):
        if d.get(key):
            parts.append(f"{len(d[key])} {label}")
    if not parts:
        return None
    if why is not None:
        return f"note: {why}: not written from {src.name}: " + ", ".join(parts)
    return (f"note: {out.name} holds the rig's meshes and targets only: not written from {src.name}: "
            + ", ".join(parts) + " (write .glb/.gltf to keep the file whole)")


def usd_scene_drops(src: Path, rig, out: Path) -> str | None:
    """One line naming what of a USD stage ``src`` a rig written to ``out`` does not hold: its
    meshes outside the rig, materials, textures, skinned meshes' skin weights, the take of its
    SkelAnimation; None when nothing is lost."""
    from ..io.usd import pxr

    u = pxr()
    from pxr import UsdShade

    u.UsdShade = UsdShade
    stage = u.Usd.Stage.Open(str(src))
    if stage is None:
        return None
    prims = list(stage.Traverse())
    kept = {p.name for p in rig.parts}
    meshes = [p.GetName() for p in prims if p.IsA(u.UsdGeom.Mesh)]
    outside = [m for m in meshes if m not in kept]
    parts = []
    if outside:
        parts.append(f"{len(outside)} mesh(es) outside the rig ({', '.join(outside[:4])}{' ...' if len(outside) > 4 else ''})")
    materials = sum(p.IsA(u.UsdShade.Material) for p in prims)
    textures = sum(p.IsA(u.UsdShade.Shader) and u.UsdShade.Shader(p).GetIdAttr().Get() == "UsdUVTexture" for p in prims)
    skinned = 0
    for p in prims:
        if p.IsA(u.UsdGeom.Mesh):
            ji = u.UsdSkel.BindingAPI(p).GetJointIndicesPrimvar()
            skinned += bool(ji and ji.HasValue())
    frames = 0
    for p in prims:
        if p.IsA(u.UsdSkel.Animation):
            a = u.UsdSkel.Animation(p)
            frames = max(frames, len(a.GetBlendShapeWeightsAttr().GetTimeSamples()),
                         len(a.GetRotationsAttr().GetTimeSamples()))
    for n, label in ((materials, "material(s)"), (textures, "texture(s)"), (skinned, "skinned mesh(es)' skin weights")):
        if n:
            parts.append(f"{n} {label}")
    if frames > 1:
        parts.append(f"its animation, a take of {frames} frames (blendrig convert {src.name} take.csv writes it)")
    if not parts:
        return None
    return f"note: {out.name} holds the rig's meshes and targets only: not written from {src.name}: " + ", ".join(parts)


__all__ = ["TAKE_OUTPUTS", "convert_take", "scene_drops", "usd_scene_drops"]
