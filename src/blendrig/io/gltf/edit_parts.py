"""Which mesh of a glTF file each part of a rig goes to, and which of its vertices (for
:func:`blendrig.io.gltf.edit.update_gltf`)."""

from __future__ import annotations

import numpy as np

from ...errors import BlendrigError
from ...rig import Rig
from .nodes import node_parents

__all__ = ["display_names", "match_parts", "pieces"]


def display_names(doc: dict, mesh_node: dict[int, int]) -> list[str]:
    """The part name the reader gives each mesh (blendrig part, mesh, node or ancestor name)."""
    nodes = doc.get("nodes", []) or []
    parents = node_parents(nodes)
    out = []
    for mi, m in enumerate(doc["meshes"]):
        ex = m.get("extras") if isinstance(m.get("extras"), dict) else {}
        br = ex.get("blendrig") if isinstance(ex.get("blendrig"), dict) else {}
        name = br.get("part") if isinstance(br.get("part"), str) else m.get("name")
        ni = mesh_node.get(mi)
        while not isinstance(name, str) and ni is not None:
            name = nodes[ni].get("name")
            ni = parents.get(ni)
        out.append(name if isinstance(name, str) and name else f"mesh_{mi}")
    return out


def match_parts(doc: dict, rig: Rig, mesh, display: list[str]) -> dict[int, dict]:
    """{mesh index: {primitive index or None (the whole mesh): part index}}.

    A part named like a mesh covers the whole mesh; ``<mesh>/<i>`` is primitive i of a mesh with
    several (the reader's names). ``mesh=`` restricts the search to the meshes it names; a one-part
    rig whose name matches none of them goes to the one mesh named.
    """
    meshes = doc["meshes"]
    if mesh is not None:
        picked = []
        for w in [mesh] if isinstance(mesh, (str, int)) else list(mesh):
            hits = [mi for mi in range(len(meshes)) if (isinstance(w, int) and not isinstance(w, bool) and w == mi)
                    or w in (display[mi], meshes[mi].get("name"))]
            if not hits:
                raise BlendrigError(f"mesh {w!r} not found; meshes are {', '.join(map(repr, display))}")
            picked += [h for h in hits if h not in picked]
    else:
        picked = list(range(len(meshes)))
    out: dict[int, dict] = {}
    for pi, part in enumerate(rig.parts):
        for mi in picked:
            n_prims = len(meshes[mi].get("primitives") or [])
            if part.name == display[mi]:
                out.setdefault(mi, {})[None] = pi
                break
            if "/" in part.name and part.name.rsplit("/", 1)[0] == display[mi]:
                tail = part.name.rsplit("/", 1)[1]
                if tail.isdigit() and int(tail) < n_prims:
                    out.setdefault(mi, {})[int(tail)] = pi
                    break
    if not out and mesh is not None and len(rig.parts) == 1 and len(picked) == 1:
        out = {picked[0]: {None: 0}}  # a one-part rig sent to the mesh named by mesh=
    if not out:
        raise BlendrigError(f"no mesh of the file matches the rig's parts {[p.name for p in rig.parts]} "
                            f"(meshes are {', '.join(map(repr, display))}); pass mesh=")
    return out


def pieces(doc, acc, mi: int, assign: dict, full: Rig) -> list:
    """Per primitive: (part rig, vertex index into it (count,)) or None when not edited."""
    mesh = doc["meshes"][mi]
    prims = mesh["primitives"]
    accs = doc.get("accessors", [])
    counts = [int(accs[p["attributes"]["POSITION"]]["count"]) for p in prims]
    ex = mesh.get("extras") if isinstance(mesh.get("extras"), dict) else {}
    old_ex = ex.get("blendrig") if isinstance(ex.get("blendrig"), dict) else {}
    out: list = [None] * len(prims)
    for key, pi in assign.items():
        prig = full.part(full.parts[pi].name)
        sizes = counts if key is None else [counts[key]]
        if key is None and len(prims) == 1 and old_ex.get("vertex_map") is not None and prig.V == old_ex.get("source_vertices"):
            out[0] = (prig, np.asarray(acc(old_ex["vertex_map"]), dtype=np.int64).reshape(-1))
            continue
        if prig.V != sum(sizes):
            raise BlendrigError(
                f"part {prig.parts[0].name!r} has {prig.V} vertices but meshes[{mi}]"
                f"{'' if key is None else f'.primitives[{key}]'} has {sum(sizes)} (primitive vertex counts {sizes}); "
                "update_gltf writes targets onto the file's own vertices")
        starts = np.cumsum([0] + sizes)
        for j, pj in enumerate(range(len(prims)) if key is None else [key]):
            out[pj] = (prig, np.arange(starts[j], starts[j + 1]))
    return out
