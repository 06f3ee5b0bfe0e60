"""``blendrig info RIG``: what a rig holds, and its animation when the file has one;
``blendrig info TAKE``: what a take holds (frames, rate, curves, channels and their ranges)."""

from __future__ import annotations

import argparse

import numpy as np

from ._common import UserError, add_command, add_neutral_option, emit, existing_path, load_rig, note

# A target "moves" a vertex when it displaces it by more than this fraction of the neutral's
# bounding-box diagonal (the definition).
MOVED_TOLERANCE = 1e-4


def register(subparsers) -> None:
    p = add_command(
        subparsers, "info", run,
        summary="describe a rig (sizes, parts, targets, how much each moves) or a take (curves, channels)",
        description="""
            Describe a rig file: vertices and triangles (all parts together), the parts, the
            target names with the fraction of vertices each one moves (by more than 1e-4 of the
            bounding-box diagonal), in-betweens, combination shapes and units. For a glb/gltf
            it also lists every mesh of the file (with and without morph targets, skinned or
            not, and which the rig was read from), the materials and textures, the skeleton,
            every animation and the extensions (the file is in metres, glTF's unit), and the
            "weights" animation's length and weight range; an animation that cannot be read is
            an error (exit 2), as it is for `eval`.

            RIG is a .glb/.gltf, a rig .npz, an OBJ or PLY folder (a set: the neutral and its
            targets) or one .obj/.ply file (that one mesh; --set reads the file as the neutral of
            its folder's set); --neutral names the neutral of a folder where no file name says
            "neutral".

            A TAKE (a plain or Live Link CSV, an animation .npz) is described as a take: its
            frames, rate, duration and interpolation, every weight curve and every channel (head
            and eye rotations in radians, translations in the take's units) with its range;
            with --rig RIG, which curves drive which of the rig's targets and which match none.
            A glb/gltf with an animation gets the same take lines under its rig's.
        """,
        examples=[
            "blendrig info face.glb",
            "blendrig info ../shared/data/ict-facekit/ --neutral generic_neutral_mesh.obj",
            "blendrig info ../shared/data/livelinkface/alex_rom_3.csv --rig face.glb",
            "blendrig info scans/ --neutral base.obj",
            "blendrig info face.npz --json | tail -1 | python -m json.tool",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder, or a take")
    add_neutral_option(p)
    p.add_argument("--set", action="store_true", dest="as_set",
                   help="read a .obj/.ply file as the neutral of its folder's set (neutral and targets)")
    p.add_argument("--rig", metavar="RIG", type=existing_path, dest="match_rig",
                   help="with a TAKE: the rig its curves are matched to")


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
        "combination_inbetweens": [c.inbetween_name(w) for c in rig.combinations for w, _ in c.inbetweens],
        "correctives": [{"name": c.name, "drivers": list(c.drivers), "poses": len(c.poses), "kernel": c.kernel,
                         "width": c.width, "affine": c.affine} for c in rig.correctives],
        "units": rig.units,
        "bounding_box": {"min": lo.tolist(), "max": hi.tolist(), "diagonal": diagonal},
        "uvs": rig.uvs is not None,
        "muted": [n for n, m in zip(rig.names, rig.muted) if m],
        "masked": [n for n, m in zip(rig.names, rig.masks) if m is not None],
        # a hybrid rig's driven joints (paper 001 §3.4), or null
        "skin": None if rig.skin is None else [
            {"joint": j.name, "target": j.target, "knots": list(j.knots), "degrees": list(j.degrees),
             "parent": j.parent, "vertices": int(np.count_nonzero(rig.skin.weights[:, i]))}
            for i, j in enumerate(rig.skin.joints)],
    }


def file_take(path):
    """The take a rig file holds: a glTF file's weights animation, a USD stage's SkelAnimation
    (its blend-shape weights and channels); None when it holds none."""
    import warnings

    suffix = path.suffix.lower()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # load_rig already warned about the file's extensions
        if suffix in (".glb", ".gltf", ".vrm"):  # a .vrm is a glb
            from ..io.gltf.read import read_animation_or_none

            return read_animation_or_none(path)
        if suffix in (".usd", ".usda", ".usdc", ".usdz"):
            from ..errors import FormatError
            from ..io.usd import read_usd_animation

            try:
                anim = read_usd_animation(path)
            except FormatError as exc:  # no SkelAnimation with blend shapes: no take
                if "has no blendShapes" in str(exc) or "SkelAnimation" in str(exc):
                    return None
                raise
            return anim if anim.T > 1 else None
    return None


def describe_animation(path) -> dict | None:
    """Length and weight range of the file's "weights" animation, or None when it has none; a
    broken one raises (FormatError naming the file and field), as it does for ``eval``."""
    anim = file_take(path)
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


TAKE_SUFFIXES = (".csv",)


def is_take(path) -> bool:
    """:func:`blendrig.io.take.is_take_file`."""
    from ..io.take import is_take_file

    return is_take_file(path)


def describe_take(anim, rig=None) -> dict:
    """The facts ``info TAKE`` reports about an Animation (and its match to ``rig``)."""
    from ..animation.keys import channel_kind

    def rng(v):
        v = np.asarray(v, np.float64)
        ok = v[np.isfinite(v)]
        return (float(ok.min()), float(ok.max())) if ok.size else (None, None)

    unit = {"angle": "rad", "position": anim.units or "(units unknown)", "other": ""}
    curves = []
    for k, name in enumerate(anim.names):
        lo, hi = rng(anim.weights[:, k])
        curves.append({"name": name, "min": lo, "max": hi})
    channels = []
    for name, v in anim.channels.items():
        lo, hi = rng(v)
        kind = channel_kind(name)
        # a glb take's node channels: quaternion components, translations in metres (glTF's)
        units = "quaternion" if ".rotation." in name else ("m" if ".translation." in name else unit[kind])
        channels.append({"name": name, "kind": kind, "units": units, "min": lo, "max": hi,
                         "missing": int((~np.isfinite(np.asarray(v, float))).sum())})
    out = {"frames": anim.T, "fps": anim.fps, "duration": anim.duration, "start": float(anim.times[0]),
           "interpolation": anim.interpolation, "units": anim.units, "curves": curves,
           "channels": channels}
    if rig is not None:
        from ..names import map_names

        m = map_names(anim.names, rig.names)
        drives: dict[str, list[str]] = {}
        for a, b in m.pairs:
            drives.setdefault(a, []).append(b)
        out["match"] = {"rig_targets": rig.K, "matched": drives,
                        "unmatched_curves": list(m.unmatched_source),
                        "targets_without_curve": list(m.unmatched_target)}
    return out


def format_take(r: dict, label: str = "take") -> list[str]:
    fps = f", {r['fps']:.3f} fps" if r["fps"] else ""
    lines = [f"{label:<14}{r['frames']} frames over {r['duration']:.3f} s{fps}, {r['interpolation']}"
             + (f", units {r['units']}" if r.get("units") else "")]
    lines.append(f"curves        {len(r['curves'])}")
    if r["curves"]:
        width = max(len(c["name"]) for c in r["curves"])
        for c in r["curves"]:
            lines.append(f"  {c['name']:<{width}}  {c['min']:.4g} .. {c['max']:.4g}")
    lines.append(f"channels      {len(r['channels'])}" + ("" if r["channels"] else " (none)"))
    if r["channels"]:
        width = max(len(c["name"]) for c in r["channels"])
        for c in r["channels"]:
            span = "all missing" if c["min"] is None else f"{c['min']:.4g} .. {c['max']:.4g} {c['units']}".rstrip()
            miss = f" ({c['missing']} frames missing)" if c["missing"] and c["min"] is not None else ""
            lines.append(f"  {c['name']:<{width}}  {span}{miss}")
    if "match" in r:
        m = r["match"]
        lines.append(f"rig match     {len(m['matched'])} of {len(r['curves'])} curves drive "
                     f"{m['rig_targets'] - len(m['targets_without_curve'])} of the rig's {m['rig_targets']} targets")
        for n, targets in m["matched"].items():
            if targets != [n]:
                lines.append(f"  {n} -> {', '.join(targets)}")
        if m["unmatched_curves"]:
            lines.append(f"  curves matching no target: {', '.join(m['unmatched_curves'])}")
        if m["targets_without_curve"]:
            lines.append(f"  targets without a curve: {', '.join(m['targets_without_curve'])}")
    return lines


def _run_take(args) -> dict:
    from ..io import load_weights

    anim = load_weights(args.rig)
    rig = load_rig(args.match_rig) if args.match_rig is not None else None
    result = {"take": str(args.rig), **describe_take(anim, rig)}
    emit(args, "\n".join(format_take(result)))
    return result


def _one_mesh(args):
    """``info one.obj``: that mesh alone, with a note on how to read its folder's set."""
    from ..io import load
    from ..io._folder import find_rig_files

    suffix = args.rig.suffix.lower()
    rig = load(args.rig, targets=[])
    try:
        others = len(find_rig_files(args.rig, suffix).targets)
    except Exception:  # noqa: BLE001 - the note is a hint; the mesh itself was read
        others = 0
    if others:
        note(args, f"note: {args.rig.name} is read as one mesh; its folder holds {others} more "
                   f"{suffix} file(s): `blendrig info {args.rig.parent}/ --neutral {args.rig.name}` "
                   f"(or --set) reads them as its targets")
    return rig


def run(args: argparse.Namespace) -> dict:
    if args.match_rig is not None and not is_take(args.rig) and args.rig.suffix.lower() not in (".glb", ".gltf", ".vrm"):
        raise UserError(f"--rig matches a take's curves to a rig; {args.rig.name} is not a take "
                        "(a .csv, an animation .npz or a glb/gltf with an animation)")
    if is_take(args.rig):
        if args.neutral is not None or args.as_set:
            raise UserError(f"--neutral and --set read a rig's folder; {args.rig.name} is a take")
        return _run_take(args)
    suffix = args.rig.suffix.lower()
    if args.as_set and not (args.rig.is_file() and suffix in (".obj", ".ply")):
        raise UserError(f"--set reads a .obj/.ply file as the neutral of its folder; {args.rig} is not one "
                        "(a folder is read as a set already)")
    if args.rig.is_file() and suffix in (".obj", ".ply") and args.neutral is None and not args.as_set:
        rig = _one_mesh(args)
    else:
        rig = load_rig(args.rig, args.neutral)
    result = {"rig": str(args.rig), **describe(rig), "animation": describe_animation(args.rig)}
    if result["animation"] is not None:
        anim = file_take(args.rig)
        match = load_rig(args.match_rig) if args.match_rig is not None else None
        result["take"] = describe_take(anim, match)
    if args.rig.suffix.lower() in (".glb", ".gltf", ".vrm"):
        from ..io.gltf.info import describe_gltf

        result["scene"] = describe_gltf(args.rig, [p.name for p in rig.parts])
    vrm = rig.metadata.get("vrm") if args.rig.suffix.lower() == ".vrm" else None
    if vrm:
        result["vrm"] = {"version": vrm.get("version"), "expressions": sorted(vrm.get("expressions") or {}),
                         "humanoid": dict(vrm.get("humanoid") or {}), "look_at": vrm.get("look_at")}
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
    if r.get("combination_inbetweens"):
        lines.append(f"  in-betweens {', '.join(r['combination_inbetweens'])}")
    if r.get("correctives"):
        lines.append("correctives   " + ", ".join(
            f"{c['name']} ({c['kernel']}, width {c['width']:g}, {c['poses']} poses over {'+'.join(c['drivers'])})"
            for c in r["correctives"]))
    if r.get("skin"):
        lines.append("driven joints " + ", ".join(
            f"{j['joint']} by {j['target']} ({', '.join(f'{d:g}° at {k:g}' for k, d in zip(j['knots'], j['degrees']))}; "
            f"{j['vertices']} vertices)" for j in r["skin"]))
    if r.get("vrm"):
        v = r["vrm"]
        lines.append(f"vrm           {v['version']}: {len(v['expressions'])} expressions "
                     f"({', '.join(v['expressions'])}), {len(v['humanoid'])} humanoid bones, look-at {v['look_at']}")
    if r.get("scene"):
        from ..io.gltf.info import format_scene

        lines.extend(format_scene(r["scene"]))
    a = r["animation"]
    if a is None:
        lines.append("weights anim  none")
    else:
        fps = f", {a['fps']:.2f} fps" if a["fps"] else ""
        lines.append(f"weights anim  {a['frames']} keys over {a['duration']:.3f} s{fps}, {a['curves']} curves, "
                     f"{a['interpolation']}, weights {a['weight_min']:.3f} .. {a['weight_max']:.3f}")
        t = r.get("take")
        if t is not None:
            lines.append(f"channels      {len(t['channels'])}" + ("" if t["channels"] else " (none)"))
            for c in t["channels"]:
                span = "all missing" if c["min"] is None else f"{c['min']:.4g} .. {c['max']:.4g} {c['units']}".rstrip()
                lines.append(f"  {c['name']}  {span}")
            if "match" in t:
                lines.extend(ln for ln in format_take(t) if ln.startswith(("rig match", "  ")) and
                             not any(ln.startswith(f"  {c['name']}  ") for c in t["curves"] + t["channels"]))
    lines.append(f"targets       {len(r['targets'])}" + ("" if r["targets"] else " (none)"))
    if r["targets"]:
        width = max(len(n) for n in r["targets"])
        lines.append(f"  {'name':<{width}}  moves")
        for name in r["targets"]:
            flags = (" (muted)" if name in r["muted"] else "") + (" (masked)" if name in r["masked"] else "")
            lines.append(f"  {name:<{width}}  {100 * r['moved_fraction'][name]:5.1f}%{flags}")
    return "\n".join(lines)
