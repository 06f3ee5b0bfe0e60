"""What a glTF file holds, for ``blendrig info``: every mesh (with or without morph targets,
skinned or not), materials, textures, skins, animations, cameras, extensions and units.

Read from the JSON and accessor headers only (counts, bounds), so a large avatar is described
without decoding its geometry or images; an image's size is read from its header with Pillow.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np

from ...errors import FormatError
from .container import read_accessor, view_bytes

__all__ = ["describe_gltf", "format_scene"]


def _n(x) -> int:
    return len(x) if isinstance(x, list) else 0


def _image_info(doc, buffers, i, path) -> dict:
    img = doc["images"][i]
    mime = img.get("mimeType") or ("uri" in img and str(img["uri"]).rsplit(".", 1)[-1]) or "?"
    out = {"index": i, "name": img.get("name"), "mime": mime, "width": None, "height": None, "decodable": False}
    if "ktx2" in str(mime):
        out["why"] = "KTX2 (KHR_texture_basisu): blendrig cannot decode it; renders use the material colour"
        return out
    try:
        if img.get("bufferView") is not None:
            raw = bytes(view_bytes(doc, buffers, img["bufferView"], path=path))
        elif str(img.get("uri", "")).startswith("data:"):
            import base64

            raw = base64.b64decode(str(img["uri"]).split(",", 1)[1])
        else:
            from urllib.parse import unquote

            raw = (Path(path).parent / unquote(str(img.get("uri", "")))).read_bytes()
        from PIL import Image

        with Image.open(io.BytesIO(raw)) as im:
            out.update(width=im.width, height=im.height, decodable=True, bytes=len(raw))
    except FormatError:
        raise
    except Exception as exc:  # Pillow's decoder errors, a missing file
        out["why"] = f"{type(exc).__name__}: {exc}"
    return out


def describe_gltf(path, rig_parts=()) -> dict:
    """The scene facts ``info`` reports (see the module docstring); ``rig_parts`` (the rig's part
    names, ``mesh`` or ``mesh/<primitive>``) marks the meshes the rig was read from."""
    from .read import _File, _guard, _mesh_names
    from .nodes import world_matrices

    p = Path(path)
    with _guard(p), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = _File(p)
        doc, buffers = f.doc, f.buffers
        _, mesh_node = world_matrices(f.nodes, doc, p)
        display = _mesh_names(f, mesh_node)
        accs = doc.get("accessors") or []
        skinned = {n.get("mesh") for n in f.nodes if "skin" in n and "mesh" in n}
        meshes = []
        for mi, m in enumerate(f.meshes):
            prims = f.prims(mi)
            V = sum(int(accs[pr["attributes"]["POSITION"]]["count"]) for pr in prims if "POSITION" in (pr.get("attributes") or {}))
            tri = 0
            for pr in prims:
                cnt = int(accs[pr["indices"]]["count"]) if pr.get("indices") is not None else int(accs[pr["attributes"]["POSITION"]]["count"])
                mode = pr.get("mode", 4)
                tri += cnt // 3 if mode == 4 else max(cnt - 2, 0) if mode in (5, 6) else 0
            mats = sorted({pr.get("material") for pr in prims if isinstance(pr.get("material"), int)})
            attrs = sorted({k for pr in prims for k in (pr.get("attributes") or {})})
            meshes.append({
                "index": mi, "name": display[mi], "primitives": len(prims), "vertices": V, "triangles": tri,
                "targets": f.n_targets(mi), "skinned": mi in skinned, "in_rig": any(q == display[mi] or q.startswith(display[mi] + "/") for q in rig_parts),
                "materials": [(doc["materials"][k].get("name") or f"materials[{k}]") for k in mats if k < _n(doc.get("materials"))],
                "attributes": attrs, "instances": sum(1 for n in f.nodes if n.get("mesh") == mi),
            })
        textures = doc.get("textures") or []
        materials = []
        for k, m in enumerate(doc.get("materials") or []):
            pbr = m.get("pbrMetallicRoughness") or {}
            info = pbr.get("baseColorTexture")
            tex = info.get("index") if isinstance(info, dict) else None
            src = None
            if isinstance(tex, int) and 0 <= tex < len(textures):
                src = textures[tex].get("source")
                if src is None:
                    src = next((e.get("source") for e in (textures[tex].get("extensions") or {}).values() if isinstance(e, dict)), None)
            materials.append({"name": m.get("name") or f"materials[{k}]", "base_color": list(pbr.get("baseColorFactor", [1, 1, 1, 1])),
                              "base_color_image": src, "alpha_mode": m.get("alphaMode", "OPAQUE"),
                              "extensions": sorted(m.get("extensions") or {})})
        images = [_image_info(doc, buffers, i, p) for i in range(_n(doc.get("images")))]
        skins = []
        for s in doc.get("skins") or []:
            joints = [j for j in s.get("joints") or [] if isinstance(j, int) and 0 <= j < len(f.nodes)]
            skins.append({"name": s.get("name"), "joints": len(joints),
                          "joint_names": [f.nodes[j].get("name") or f"nodes[{j}]" for j in joints]})
        anims = []
        for ai, a in enumerate(doc.get("animations") or []):
            paths: dict[str, int] = {}
            for c in a.get("channels") or []:
                pth = (c.get("target") or {}).get("path", "?")
                paths[pth] = paths.get(pth, 0) + 1
            ends = []
            for s in a.get("samplers") or []:
                acc = accs[s["input"]] if isinstance(s.get("input"), int) and 0 <= s["input"] < len(accs) else {}
                if isinstance(acc.get("max"), list) and acc["max"]:
                    ends.append((float(acc["min"][0]), float(acc["max"][0])))
                else:
                    t = np.asarray(read_accessor(doc, buffers, s["input"], path=p), dtype=np.float64)
                    ends.append((float(t.min()), float(t.max())) if t.size else (0.0, 0.0))
            anims.append({"name": a.get("name") or f"animations[{ai}]", "channels": _n(a.get("channels")), "paths": paths,
                          "duration": (max(e for _, e in ends) - min(s for s, _ in ends)) if ends else 0.0})
    return {"meshes": meshes, "materials": materials, "images": images, "skins": skins, "animations": anims,
            "nodes": len(f.nodes), "cameras": _n(doc.get("cameras")), "units": "m", "up": "+y",
            "extensions_used": list(doc.get("extensionsUsed") or []),
            "extensions_required": list(doc.get("extensionsRequired") or [])}


def format_scene(s: dict) -> list[str]:
    """The scene part of ``info``'s table."""
    lines = [f"file units    m (glTF's unit), up +y, {s['nodes']} nodes, {s['cameras']} camera(s)",
             f"meshes        {len(s['meshes'])} ({sum(m['targets'] > 0 for m in s['meshes'])} with morph targets, "
             f"{sum(m['skinned'] for m in s['meshes'])} skinned)"]
    width = max((len(m["name"]) for m in s["meshes"]), default=4)
    for m in s["meshes"]:
        flags = ", ".join(x for x in (f"{m['targets']} targets" if m["targets"] else "no targets",
                                      "skinned" if m["skinned"] else "", "in the rig" if m["in_rig"] else "") if x)
        lines.append(f"  {m['name']:<{width}}  {m['vertices']:>7} v {m['triangles']:>7} tri  {flags}"
                     + (f"  [{', '.join(m['materials'])}]" if m["materials"] else ""))
    lines.append(f"materials     {len(s['materials'])}" + (": " + ", ".join(m["name"] for m in s["materials"]) if s["materials"] else ""))
    imgs = []
    for im in s["images"]:
        size = f"{im['width']}x{im['height']}" if im["width"] else "not decodable"
        imgs.append(f"{im.get('name') or 'images[%d]' % im['index']} ({im['mime']}, {size})")
    lines.append(f"textures      {len(s['images'])}" + (": " + ", ".join(imgs) if imgs else ""))
    for sk in s["skins"]:
        names = ", ".join(str(n) for n in sk["joint_names"][:12]) + (" ..." if sk["joints"] > 12 else "")
        lines.append(f"skeleton      {sk.get('name') or 'skin'}: {sk['joints']} joints ({names})")
    if not s["skins"]:
        lines.append("skeleton      none")
    for a in s["animations"]:
        paths = ", ".join(f"{n} {k}" for k, n in sorted(a["paths"].items()))
        lines.append(f"animation     {a['name']}: {a['duration']:.3f} s, {a['channels']} channels ({paths})")
    ext = s["extensions_used"]
    lines.append("extensions    " + (", ".join(e + (" (required)" if e in s["extensions_required"] else "") for e in ext) or "none"))
    return lines
