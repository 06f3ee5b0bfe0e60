"""``blendrig convert AVATAR OUT.vrm``: the VRM options of convert and the conversion itself
(:func:`blendrig.io.gltf.vrm.write_vrm`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import UserError, emit, note
from ._paths import existing_path

GLTF = (".glb", ".gltf", ".vrm")
_FLAGS = ("vrm", "presets", "vrm_name", "vrm_author", "vrm_license", "strict_humanoid")


def add_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("VRM (OUT ends in .vrm)")
    g.add_argument("--vrm", type=int, choices=(1, 0), help="the VRM version to write: 1 (VRMC_vrm, default) or 0 (VRM 0.x)")
    g.add_argument("--presets", type=existing_path, metavar="CSV",
                   help="a CSV preset,target,weight whose rows replace the built-in recipes of the presets they name")
    g.add_argument("--vrm-name", metavar="NAME", help="the avatar's name in the VRM meta (default: OUT's stem)")
    g.add_argument("--vrm-author", metavar="NAME", action="append",
                   help="an author for the VRM meta (repeat for several; default: the file's asset.copyright, else 'unknown')")
    g.add_argument("--vrm-license", metavar="URL|NAME",
                   help="the licence: a URL (1.0's licenseUrl; default VRM's own licence) or a 0.x licenseName")
    g.add_argument("--strict-humanoid", action="store_true",
                   help="fail when a required humanoid bone has no node, instead of adding an empty one")


def check(args: argparse.Namespace) -> bool:
    """True when OUT is a .vrm; a VRM option without one is a usage error."""
    if Path(args.output).suffix.lower() == ".vrm":
        return True
    given = [f"--{f.replace('_', '-')}" for f in _FLAGS
             if getattr(args, f, None) is not None and getattr(args, f, None) is not False]
    if given:
        raise UserError(f"{', '.join(given)}: VRM options need an OUT ending in .vrm; got {args.output}")
    return False


def convert(args: argparse.Namespace, rig, changed: dict) -> dict:
    """Write ``rig`` (read from args.input) as the VRM avatar args.output."""
    import tempfile

    from ..io.gltf.vrm import save_vrm, write_vrm

    out = Path(args.output)
    opts = dict(version=1 if args.vrm is None else args.vrm, presets=args.presets, name=args.vrm_name or out.stem,
                authors=args.vrm_author, license=args.vrm_license, fill_bones=not args.strict_humanoid)
    src = args.input
    if src.suffix.lower() in GLTF:
        if changed or args.units:  # the targets renamed (or rescaled) on a copy, then made VRM
            from ..io.gltf.edit import edit_gltf

            with tempfile.TemporaryDirectory(prefix="blendrig-vrm-") as tmp:
                glb = Path(tmp) / (src.stem + ".glb")
                edit_gltf(src, glb, rig=rig, renames=changed)
                res = write_vrm(glb, out, **opts)
        else:
            res = write_vrm(src, out, **opts)
    else:
        res = save_vrm(rig, out, **opts)
    if res.skipped:
        note(args, f"note: presets left out (the avatar has none of their targets): {', '.join(res.skipped)}")
    if res.missing_line():
        note(args, res.missing_line())
    for line in res.notes:
        note(args, f"note: {line}")
    if res.embedded:
        note(args, f"note: embedded {len(res.embedded)} external file(s): {', '.join(res.embedded)}")
    emit(args, f"wrote {out}: VRM {'1.0' if res.version == 1 else '0.x'}, {len(res.presets)} expression presets "
               f"({', '.join(res.presets)}), {len(res.humanoid) - len(res.added_bones)} humanoid bones found, "
               f"look-at by {res.look_at}; everything else of {src.name} kept")
    return {"output": str(out), "vertices": rig.V, "targets": rig.K, "names": list(rig.names),
            "vrm": {"version": "1.0" if res.version == 1 else "0.x", "presets": res.presets,
                    "skipped": res.skipped, "humanoid": res.humanoid, "added_bones": res.added_bones,
                    "look_at": res.look_at}}



def morph_targets_only(args: argparse.Namespace, rig):
    """A rig read from a .vrm without its expression targets (each the sum of its binds, so
    a solve would split a blink between eyeBlink_L and blinkLeft): solved on its own morph
    targets, with one note saying so; any other rig as it is."""
    exprs = [n for n in rig.names if "vrm_expression" in rig.target_flags(n)]
    if not exprs:
        return rig
    note(args, f"note: solving for the file's {rig.K - len(exprs)} morph targets; its {len(exprs)} VRM "
               "expressions are sums of them (a VRM client sets them from the morph targets' curves too)")
    return rig.without_targets(exprs)
