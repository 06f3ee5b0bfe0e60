"""Write any avatar .glb/.gltf as a VRM avatar (.vrm: VRM 1.0, ``VRMC_vrm``, or VRM 0.x, the
``VRM`` extension), keeping the whole file; read a .vrm back with :func:`blendrig.io.gltf.vrm_read.read_vrm`.

:func:`write_vrm` copies the source as it is — every mesh, material, texture, skin, normal,
animation, extension and extra, buffer 0 byte for byte (a .gltf's external files embedded) — and
adds the VRM extension to the JSON:

* **expressions**: the presets of :mod:`blendrig.io.gltf.vrm_presets` (visemes, blinks, gaze,
  emotions) as morph-target binds on every mesh whose targets spell the recipe's ARKit channels;
  a preset the avatar has no target for is left out (``VrmWrite.skipped`` names it);
* **humanoid**: bones found by node name (:mod:`blendrig.io.gltf.vrm_humanoid`: Ready Player Me,
  Mixamo, VRoid); a required bone the avatar lacks (a face-only head has no arms) is added as an
  empty node under its humanoid parent, so VRM clients load the file (``fill_bones=False`` makes
  it an error instead); ``VrmWrite.added_bones`` names them;
* **look-at**: "bone" when the avatar has both eye bones (the eyes turn up to 30° for a 30°
  gaze), else — or when its eye-look targets turn the eye meshes themselves — "expression" (the
  lookUp/Down/Left/Right presets at weight 1 for a 30° gaze);
  its origin is the midpoint of the eyes in the head bone's space;
* **meta**: name (default the file's stem), authors (default the file's ``asset.copyright``,
  else "unknown"), licence (default VRM's own licence URL for 1.0,
  "Redistribution_Prohibited" for 0.x) and the most restrictive permissions.

VRM 0.x weights are 0..100 (1.0's are 0..1): the writer scales them. VRM 0.x avatars face -z
(UniVRM's convention; 1.0 faces +z, as glTF): the 0.x writer puts the scene's roots (except
skinned-mesh nodes, whose transform glTF ignores) under one new node turned 180° about y, and
:func:`~blendrig.io.gltf.vrm_read.read_vrm` turns a 0.x file back, so a rig reads the same from
either version.

A .vrm source (1.0 or 0.x) is converted: its own expressions (presets and custom ones; a
preset ``presets=`` names is rebuilt from the recipe instead), humanoid bones, name, authors
and licence carry over (a 0.x licence name that is no URL cannot be 1.0's licenseUrl: said in
``VrmWrite.notes``), and the scene is turned when the facing changes.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import BlendrigError, FormatError
from ...names import canonical, split_half
from .container import check_extensions, read_container, write_glb
from .read import _guard
from .edit_anim import target_names
from .nodes import world_matrices
from .write import _Builder
from .vrm_humanoid import REQUIRED_V0, REQUIRED_V1, add_placeholders, map_humanoid
from .vrm_presets import PRESETS, V0_FROM_V1, read_presets_csv, recipes

__all__ = ["write_vrm", "save_vrm", "VrmWrite", "LOOK_DEGREES", "VERSIONS"]

VERSIONS = (0, 1)
#: The gaze (degrees) that gives a full eye turn (bone look-at) or weight 1 (expression look-at).
LOOK_DEGREES = 30.0
V1_LICENSE = "https://vrm.dev/licenses/1.0/"
V0_LICENSES = ("Redistribution_Prohibited", "CC0", "CC_BY", "CC_BY_NC", "CC_BY_SA", "CC_BY_NC_SA", "CC_BY_ND",
               "CC_BY_NC_ND", "Other")


@dataclass
class VrmWrite:
    """What :func:`write_vrm` wrote: ``path``, ``version`` (0 or 1), ``presets`` ({preset:
    number of morph binds}), ``skipped`` ({preset: why}), ``humanoid`` ({bone: node name}),
    ``added_bones`` (empty nodes added for required bones), ``look_at`` ("bone" or
    "expression"), ``embedded`` (external uris now inside the file), ``notes`` (lines worth
    saying: what a conversion between VRM versions could not carry)."""

    path: Path
    version: int
    presets: dict = field(default_factory=dict)
    skipped: dict = field(default_factory=dict)
    humanoid: dict = field(default_factory=dict)
    added_bones: list = field(default_factory=list)
    look_at: str = "expression"
    embedded: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def missing_line(self) -> str | None:
        """One line naming the required humanoid bones the avatar lacked, or None."""
        if not self.added_bones:
            return None
        return (f"note: {self.path.name}: no node for the required humanoid bone(s) {', '.join(self.added_bones)}; "
                "added as empty nodes so VRM clients load it")


def _morph_table(doc: dict) -> dict[int, list[str]]:
    """{mesh index: its morph target names} for meshes with targets."""
    out = {}
    for mi, m in enumerate(doc.get("meshes", []) or []):
        prims = m.get("primitives") or []
        n = len((prims[0].get("targets") or [])) if prims and isinstance(prims[0], dict) else 0
        if n:
            out[mi] = target_names(m, n)
    return out


def _channel_of(name: str) -> set[str]:
    """The ARKit channels a morph target name spells (a half of a centre channel spells it too)."""
    out = {name}
    c = canonical(name)
    if c is not None:
        out.add(c)
    h = split_half(name)
    if h is not None:
        out.add(h[0])
    return out


def _build_binds(doc: dict, book: dict) -> tuple[dict[str, dict[tuple[int, int], float]], dict[str, str]]:
    """``({preset: {(mesh, morph index): weight}}, {preset: why skipped})``."""
    table = _morph_table(doc)
    spells = {(mi, k): _channel_of(n) for mi, names in table.items() for k, n in enumerate(names)}
    binds, skipped = {}, {}
    for preset, rec in book.items():
        b: dict[tuple[int, int], float] = {}
        for channel, w in rec.items():
            for key, chans in spells.items():
                if channel in chans:
                    b[key] = min(1.0, b.get(key, 0.0) + float(w))
        if b:
            binds[preset] = b
        else:
            skipped[preset] = f"the avatar has none of its targets ({', '.join(list(rec)[:4])})"
    return binds, skipped


def _meta(doc: dict, src: Path, version: int, name, authors, license) -> dict:
    asset = doc.get("asset") if isinstance(doc.get("asset"), dict) else {}
    name = name or src.stem
    if authors is None:
        cr = asset.get("copyright")
        authors = [cr] if isinstance(cr, str) and cr.strip() else ["unknown"]
    elif isinstance(authors, str):
        authors = [authors]
    if not (isinstance(name, str) and name.strip()):
        raise BlendrigError(f"name must be a non-empty string; got {name!r}")
    if not (isinstance(authors, (list, tuple)) and authors and all(isinstance(a, str) and a.strip() for a in authors)):
        raise BlendrigError(f"authors must be one or more non-empty names; got {authors!r}")
    if version == 1:
        lic = license or V1_LICENSE
        if not isinstance(lic, str) or not lic.strip():
            raise BlendrigError(f"license must be a URL (VRM 1.0's licenseUrl); got {lic!r}")
        return {"name": name, "authors": list(authors),
                "licenseUrl": lic, "avatarPermission": "onlyAuthor", "allowExcessivelyViolentUsage": False,
                "allowExcessivelySexualUsage": False, "commercialUsage": "personalNonProfit",
                "allowPoliticalOrReligiousUsage": False, "allowAntisocialOrHateUsage": False,
                "creditNotation": "required", "allowRedistribution": False, "modification": "prohibited"}
    lic = license or "Redistribution_Prohibited"
    other = ""
    if lic not in V0_LICENSES:
        if not (isinstance(lic, str) and "://" in lic):
            raise BlendrigError(f"license for VRM 0.x must be one of {', '.join(V0_LICENSES)} or a URL; got {lic!r}")
        lic, other = "Other", lic
    return {"title": name, "version": "1.0", "author": ", ".join(authors), "contactInformation": "", "reference": "",
            "allowedUserName": "OnlyAuthor", "violentUssageName": "Disallow", "sexualUssageName": "Disallow",
            "commercialUssageName": "Disallow", "otherPermissionUrl": "", "licenseName": lic,
            "otherLicenseUrl": other}


def _look_origin(world: dict, bones: dict[str, int], real: set) -> np.ndarray:
    """The midpoint of the eyes in the head bone's space (6 cm above it without eyes)."""
    head = bones["head"]
    eyes = [bones[b] for b in ("leftEye", "rightEye") if b in bones and b in real]
    if not eyes:
        return np.array([0.0, 0.06, 0.0])
    mid = np.mean([world[e][:3, 3] for e in eyes], axis=0)
    return np.linalg.solve(world[head], np.append(mid, 1.0))[:3]


def _shapes_turn_eyes(src: Path) -> bool:
    """Whether the avatar's eye-look targets turn both eye meshes themselves (then the look-at is
    by expression: turning the eye bones as well would turn the eyes twice)."""
    from .motion import eye_shape_turns

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        turns = eye_shape_turns(src)
    return bool(turns.get("LeftEye")) and bool(turns.get("RightEye"))


def _placeholder(node: dict) -> bool:
    return isinstance(node.get("extras"), dict) and "blendrig" in node["extras"] and "mesh" not in node


def _overrides(presets) -> dict:
    if presets is None:
        return {}
    return read_presets_csv(presets) if isinstance(presets, (str, Path)) else dict(presets)


def _source_vrm(doc: dict, src: Path) -> dict:
    """What a .vrm source brings: version (None for plain glTF), expression binds
    ({name: {(mesh, index): weight}}), humanoid bones, meta."""
    from .vrm_read import expression_binds, humanoid_nodes, vrm_extension

    found = vrm_extension(doc, src)
    if found is None:
        return {"version": None, "binds": {}, "bones": {}, "meta": None}
    version, table = expression_binds(doc, src)
    binds = {}
    for name, lst in table.items():
        b: dict = {}
        for mi, k, w in lst:
            b[(mi, k)] = min(1.0, b.get((mi, k), 0.0) + w)
        if b:
            binds[name] = b
    meta = found[1].get("meta")
    return {"version": version, "binds": binds, "bones": humanoid_nodes(doc, src),
            "meta": meta if isinstance(meta, dict) else None}


def _carried_meta(source: dict, version: int, name, authors, license, res: VrmWrite):
    """The converted .vrm's own name, authors and licence, where not given."""
    m = source["meta"]
    if source["version"] == 1:
        name = name or m.get("name")
        authors = authors or m.get("authors")
        lic = m.get("licenseUrl")
    else:
        name = name or m.get("title")
        a = m.get("author")
        authors = authors or ([x.strip() for x in a.split(",") if x.strip()] if isinstance(a, str) else None) or None
        lic = m.get("otherLicenseUrl") if m.get("licenseName") == "Other" else m.get("licenseName")
    if license is None and isinstance(lic, str) and lic:
        if version == 1 and "://" not in lic:
            res.notes.append(f"the 0.x licence {lic!r} is no 1.0 licence URL: VRM's own licence is written "
                             "(give another with license= / --vrm-license)")
        else:
            license = lic
    return name, authors, license


def _turn_around(doc: dict) -> None:
    """Put the scene's roots under one node turned 180° about y (VRM 0.x faces -z, 1.0 +z)."""
    nodes = doc.setdefault("nodes", [])
    scenes = doc.get("scenes") or [{"nodes": [i for i in range(len(nodes))
                                              if i not in {c for n in nodes for c in n.get("children", [])}]}]
    doc["scenes"] = scenes
    s = doc.get("scene", 0)
    roots = scenes[s].get("nodes", [])
    keep = [r for r in roots if "skin" in nodes[r] and "mesh" in nodes[r]]
    moved = [r for r in roots if r not in keep]
    if not moved:
        return
    nodes.append({"name": "vrm0_facing", "rotation": [0.0, 1.0, 0.0, 0.0], "children": moved,
                  "extras": {"blendrig": "VRM 0.x avatars face -z: the scene turned 180 degrees about y"}})
    scenes[s]["nodes"] = keep + [len(nodes) - 1]


def write_vrm(src, dst, *, version: int = 1, presets=None, name: str | None = None, authors=None,
              license: str | None = None, fill_bones: bool = True) -> VrmWrite:
    """Write the avatar ``src`` (.glb/.gltf, or a .vrm to convert) as the VRM file ``dst``.

    Parameters
    ----------
    src, dst : str or Path
        ``dst`` ends in .vrm and is not ``src``; the write is atomic.
    version : {1, 0}
        VRM 1.0 (``VRMC_vrm``) or VRM 0.x (``VRM``).
    presets : dict or path, optional
        Recipes overriding :data:`blendrig.io.gltf.vrm_presets.DEFAULT_RECIPES` ({preset: {target:
        weight 0..1}}, or a CSV ``preset,target,weight``).
    name, authors, license : optional
        The avatar's meta (see the module docstring for the defaults).
    fill_bones : bool
        Add empty nodes for the required humanoid bones the avatar lacks (default); False makes
        a missing one a BlendrigError.

    Returns
    -------
    VrmWrite
    """
    from .keep import embed_external

    src, dst = Path(src), Path(dst)
    if version not in VERSIONS or isinstance(version, bool):
        raise BlendrigError(f"version must be 1 (VRM 1.0) or 0 (VRM 0.x); got {version!r}")
    if not isinstance(fill_bones, bool):
        raise BlendrigError(f"fill_bones must be True or False; got {fill_bones!r}")
    if dst.suffix.lower() != ".vrm":
        raise BlendrigError(f"{dst}: write_vrm writes a .vrm file; got suffix {dst.suffix or '(none)'!r}")
    if dst.exists() and src.exists() and dst.resolve() == src.resolve():
        raise BlendrigError(f"{dst}: the output is the input; write the VRM to another file")
    book = recipes(presets)
    doc, buffers = read_container(src)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # textures blendrig cannot decode are passed through untouched
        check_extensions(doc, src)
    if not _morph_table(doc) and not doc.get("meshes"):
        raise FormatError(src, "the file has no meshes: no avatar to write as VRM")
    res = VrmWrite(dst, version)
    with _guard(src):
        source = _source_vrm(doc, src)  # a .vrm converted: its expressions, bones and meta carry over
        for key in ("VRM", "VRMC_vrm"):  # ... and its old extension is replaced
            (doc.get("extensions") or {}).pop(key, None)
        doc["extensionsUsed"] = [e for e in doc.get("extensionsUsed", []) or [] if e not in ("VRM", "VRMC_vrm")]
        binds, res.skipped = _build_binds(doc, book)
        asked = set(_overrides(presets))
        for name_, b in source["binds"].items():
            if name_ not in asked:
                binds[name_] = b
                res.skipped.pop(name_, None)
        if source["bones"]:
            bones = dict(source["bones"])
            real = {b for b, i in bones.items() if not _placeholder(doc["nodes"][i])}
        else:
            bones = {b: i for b, (i, _) in map_humanoid(doc, version).items()}
            real = set(bones)
        if source["meta"] is not None:
            name, authors, license = _carried_meta(source, version, name, authors, license, res)
        required = REQUIRED_V1 if version == 1 else REQUIRED_V0
        missing = [b for b in required if b not in bones]
        if missing and not fill_bones:
            raise BlendrigError(f"{src}: no node for the required humanoid bone(s) {', '.join(missing)}; "
                                "name them as Mixamo, Ready Player Me or VRoid do, or let empty nodes stand in")
        res.added_bones = add_placeholders(doc, bones, required)
        nodes = doc["nodes"]
        res.humanoid = {b: nodes[i].get("name") or f"nodes[{i}]" for b, i in bones.items()}
        res.look_at = "bone" if {"leftEye", "rightEye"} <= real and not _shapes_turn_eyes(src) else "expression"
        if (version == 0) != (source["version"] == 0):  # 0.x faces -z, 1.0 and glTF +z
            _turn_around(doc)
        world, mesh_node = world_matrices(nodes, doc, src)
        origin = _look_origin(world, bones, real)
        meta = _meta(doc, src, version, name, authors, license)
        binds = {p: {k: w for k, w in b.items() if k[0] in mesh_node} for p, b in binds.items()}
        res.skipped.update({p: "its targets are on meshes no node of the scene shows" for p, b in binds.items() if not b})
        res.presets = {p: len(b) for p, b in binds.items() if b}
        res.presets = {**{p: res.presets[p] for p in PRESETS if p in res.presets},
                       **{p: n for p, n in res.presets.items() if p not in PRESETS}}
        ext = (_v1(binds, bones, res.look_at, origin, meta, mesh_node) if version == 1
               else _v0(binds, bones, res.look_at, origin, meta))
        doc.setdefault("extensions", {})["VRMC_vrm" if version == 1 else "VRM"] = ext
        doc["extensionsUsed"].append("VRMC_vrm" if version == 1 else "VRM")
        if not doc.get("buffers"):
            doc["buffers"] = [{"byteLength": 0}]
        blob = bytearray(buffers[0] if buffers else b"")
        res.embedded = embed_external(doc, _Builder(doc, blob), src)
        doc["buffers"][0]["byteLength"] = len(blob)
        doc["buffers"][0].pop("uri", None)
    write_glb(dst, doc, bytes(blob))
    return res


def _range(scale: float) -> dict:
    return {"inputMaxValue": LOOK_DEGREES, "outputScale": scale}


def _v1(binds, bones, look, origin, meta, mesh_node) -> dict:
    expressions: dict = {}
    custom: dict = {}
    for preset, b in binds.items():
        if not b:
            continue
        (expressions if preset in PRESETS else custom)[preset] = {
            "morphTargetBinds": [{"node": mesh_node[mi], "index": k, "weight": round(float(w), 6)}
                                 for (mi, k), w in sorted(b.items())],
            "isBinary": False, "overrideBlink": "none", "overrideLookAt": "none", "overrideMouth": "none"}
    scale = LOOK_DEGREES if look == "bone" else 1.0
    return {
        "specVersion": "1.0",
        "meta": meta,
        "humanoid": {"humanBones": {b: {"node": i} for b, i in bones.items()}},
        "lookAt": {"type": look, "offsetFromHeadBone": [round(float(v), 6) for v in origin],
                   "rangeMapHorizontalInner": _range(scale), "rangeMapHorizontalOuter": _range(scale),
                   "rangeMapVerticalDown": _range(scale), "rangeMapVerticalUp": _range(scale)},
        "expressions": {"preset": expressions, "custom": custom},
    }


def _v0(binds, bones, look, origin, meta) -> dict:
    groups = []
    for preset, b in binds.items():
        if not b:
            continue
        v0 = V0_FROM_V1.get(preset, "unknown")
        groups.append({"name": preset, "presetName": v0,
                       "binds": [{"mesh": mi, "index": k, "weight": round(100.0 * float(w), 4)}
                                 for (mi, k), w in sorted(b.items())],
                       "materialValues": [], "isBinary": False})
    scale = LOOK_DEGREES if look == "bone" else 1.0
    degree = {"curve": [0, 0, 0, 1, 1, 1, 1, 0], "xRange": LOOK_DEGREES, "yRange": scale}
    return {
        "exporterVersion": "blendrig", "specVersion": "0.0",
        "meta": meta,
        "humanoid": {"humanBones": [{"bone": b, "node": i, "useDefaultValues": True} for b, i in bones.items()],
                     "armStretch": 0.05, "legStretch": 0.05, "upperArmTwist": 0.5, "lowerArmTwist": 0.5,
                     "upperLegTwist": 0.5, "lowerLegTwist": 0.5, "feetSpacing": 0.0, "hasTranslationDoF": False},
        # Unity's axes: three-vrm and UniVRM read the offset's z negated
        "firstPerson": {"firstPersonBone": bones["head"],
                        "firstPersonBoneOffset": {"x": round(float(origin[0]), 6), "y": round(float(origin[1]), 6),
                                                  "z": round(-float(origin[2]), 6)},
                        "meshAnnotations": [], "lookAtTypeName": "Bone" if look == "bone" else "BlendShape",
                        "lookAtHorizontalInner": degree, "lookAtHorizontalOuter": dict(degree),
                        "lookAtVerticalDown": dict(degree), "lookAtVerticalUp": dict(degree)},
        "blendShapeMaster": {"blendShapeGroups": groups},
        "secondaryAnimation": {"boneGroups": [], "colliderGroups": []},
        "materialProperties": [],
    }


def save_vrm(rig, path, *, source=None, version: int = 1, presets=None, name: str | None = None,
             authors=None, license: str | None = None, fill_bones: bool = True) -> VrmWrite:
    """Write ``rig`` as a VRM avatar: the rig as glTF (:func:`~blendrig.io.gltf.write.write_gltf`),
    or with ``source`` (the .glb/.gltf it was read from) that file with the rig's targets
    written onto it, made VRM by :func:`write_vrm` (the same options)."""
    import tempfile

    from ...rig import Rig

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    with tempfile.TemporaryDirectory(prefix="blendrig-vrm-") as tmp:
        glb = Path(tmp) / (Path(path).stem + ".glb")
        if source is not None:
            from .edit import write_rig_onto

            write_rig_onto(source, rig, glb)
        else:
            from .write import write_gltf

            write_gltf(rig, glb)
        res = write_vrm(glb, path, version=version, presets=presets, name=name or Path(path).stem,
                        authors=authors, license=license, fill_bones=fill_bones)
    return res
