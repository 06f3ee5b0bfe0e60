"""Edit an existing .glb/.gltf in place: replace or add morph targets and the weight animation.

The JSON document is edited as plain dicts and new data is appended to buffer 0, so everything
blendrig does not touch — materials, textures, images, samplers, skins, nodes, other meshes,
other animations and channels, extensions, extras, unknown fields — survives unchanged, and
compressed (EXT_meshopt_compression) bufferViews stay compressed. Accessors and bufferViews that
nothing references any more are left in place: dropping them would renumber every later index.

What is written:

* the targets of the rig whose deltas differ from the file's (beyond float32 round-off) and the
  rig's new targets, as plain float32 accessors with NORMAL deltas recomputed from the shapes;
  unchanged targets keep their accessors (their bytes stay identical);
* ``extras.targetNames``, ``extras.blendrig``, ``mesh.weights`` and the ``weights`` of the nodes
  that show the mesh;
* with ``animation=``, the "weights" channels of those nodes (in the first animation that has
  one; otherwise a new animation); every other weights channel on those nodes is remapped to the
  new target order (targets it did not know get weight 0).

Targets the file has and the rig lacks are kept, as base targets after the rig's. The neutral,
faces and uvs are the file's: update_gltf never rewrites base geometry.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..animation.curves import Animation
from ..errors import BlendrigError, FormatError, UnsupportedError
from ..evaluate import basis, expand_weights, expanded_names
from ..rig import Rig
from .glb import check_extensions, read_accessor, read_container, write_glb, write_gltf_json
from .gltf import _guard
from .gltf_nodes import node_parents, world_matrices
from .gltf_write import FORMAT_VERSION, _Builder, animation_samples, json_safe, target_normals

__all__ = ["update_gltf"]


# --------------------------------------------------------------------------- scene graph
def _mesh_nodes(doc: dict, mi: int) -> list[int]:
    return [i for i, n in enumerate(doc.get("nodes", []) or []) if n.get("mesh") == mi]


def _display_names(doc: dict, mesh_node: dict[int, int]) -> list[str]:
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


def _match_parts(doc: dict, rig: Rig, mesh, display: list[str]) -> dict[int, dict]:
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


# --------------------------------------------------------------------------- targets
def _target_names(mesh: dict, n: int) -> list[str]:
    ex = mesh.get("extras") if isinstance(mesh.get("extras"), dict) else {}
    names = ex.get("targetNames")
    if isinstance(names, list) and len(names) == n:
        return [str(x) for x in names]
    return [f"target_{i}" for i in range(n)]


class _MeshEdit:
    """The new target list of one mesh and how the old target indices map onto it."""

    def __init__(self, names: list[str], old_names: list[str], base: list[str]):
        self.names = names
        self.base = base
        pos = {n: i for i, n in enumerate(names)}
        self.old_to_new = np.array([pos[n] for n in old_names], dtype=np.int64)
        self.changed = self.old_to_new.tolist() != list(range(len(old_names))) or len(names) != len(old_names)


def _pieces(doc, acc, mi: int, assign: dict, full: Rig) -> list:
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


def _update_mesh(doc, acc, b: _Builder, mi: int, pieces: list, linear: np.ndarray, sparse) -> _MeshEdit:
    mesh = doc["meshes"][mi]
    prims = mesh["primitives"]
    accs = doc["accessors"]
    extras = mesh.get("extras", {})
    if not isinstance(extras, dict):
        raise UnsupportedError(None, f"meshes[{mi}].extras is not an object; cannot record targetNames in it")
    old_ex = extras.get("blendrig") if isinstance(extras.get("blendrig"), dict) else {}
    prig = next(pc[0] for pc in pieces if pc is not None)  # every part has the same targets and rules
    n_old = len(prims[0].get("targets") or [])
    old_names = _target_names(mesh, n_old)
    rig_terms = list(expanded_names(prig))
    file_only = [n for n in old_names if n not in set(rig_terms)]
    base = list(prig.names) + file_only
    names = base + rig_terms[prig.K:]
    edit = _MeshEdit(names, old_names, base)
    Ainv_T = np.linalg.inv(linear).T  # world-space deltas -> the node's local space
    term_of = {n: i for i, n in enumerate(rig_terms)}
    old_of = {n: i for i, n in enumerate(old_names)}
    for p, pc in zip(prims, pieces):
        count = int(accs[p["attributes"]["POSITION"]]["count"])
        p_old = p.get("targets") or []
        others = {k: accs[v]["type"] for k, v in (p_old[0] if p_old else {}).items() if k != "POSITION"}
        if "NORMAL" in p["attributes"]:
            others.setdefault("NORMAL", "VEC3")
        if pc is None:  # a primitive no part covers: zeros for the new targets
            p["targets"] = [dict(p_old[old_of[n]]) if n in old_of else
                            {"POSITION": b.zeros(count, "VEC3", bounds=True), **{k: b.zeros(count, t) for k, t in others.items()}}
                            for n in names]
            continue
        part, sl = pc
        D = basis(part)[1:].reshape(len(rig_terms), part.V, 3)[:, sl] @ Ainv_T
        p0 = np.asarray(acc(p["attributes"]["POSITION"]), dtype=np.float64)
        tol = 2e-7 * max(float(np.abs(p0).max(initial=0.0)), 1e-30)
        write = []
        for n in names:
            if n not in term_of:
                continue
            if n in old_of and p_old[old_of[n]].get("POSITION") is not None:
                old = np.asarray(acc(p_old[old_of[n]]["POSITION"]), dtype=np.float64)
                if old.shape == D[term_of[n]].shape and np.allclose(old, D[term_of[n]], rtol=0, atol=tol):
                    continue  # unchanged: keep the file's accessor and its bytes
            write.append(n)
        normals = {}
        if write and "NORMAL" in p["attributes"] and p.get("mode", 4) == 4:
            faces = (np.asarray(acc(p["indices"]), dtype=np.int64).reshape(-1, 3)
                     if p.get("indices") is not None else np.arange(count - count % 3).reshape(-1, 3))
            _, nd = target_normals(p0, np.stack([D[term_of[n]] for n in write]), faces)
            normals = dict(zip(write, nd))
        new_targets = []
        for n in names:
            t = dict(p_old[old_of[n]]) if n in old_of else {}
            if n in write:
                t["POSITION"] = b.morph(D[term_of[n]], sparse=sparse, bounds=True)
                if n in normals:
                    t["NORMAL"] = b.morph(normals[n], sparse=sparse, bounds=False)
                for k, typ in others.items():
                    if k not in t or (k == "NORMAL" and n not in normals):
                        t[k] = b.zeros(count, typ)
            new_targets.append(t)
        p["targets"] = new_targets
    # weights: the rig's defaults for its terms, the file's old values for the rest
    dw = dict(zip(rig_terms, expand_weights(prig, prig.default_weights)))
    old_w = mesh.get("weights") if isinstance(mesh.get("weights"), list) and len(mesh["weights"]) == n_old else [0.0] * n_old
    mesh["weights"] = [float(dw[n]) if n in dw else float(old_w[old_of[n]]) for n in names]
    for ni in _mesh_nodes(doc, mi):
        node = doc["nodes"][ni]
        if isinstance(node.get("weights"), list) and len(node["weights"]) == n_old:
            node["weights"] = [float(dw[n]) if n in dw else float(node["weights"][old_of[n]]) for n in names]
    extras["targetNames"] = names
    if len(prims) == 1 and pieces[0] is not None:
        # the blendrig description covers one primitive (the reader merges primitives otherwise)
        extras["blendrig"] = _extras(prig, b, names, base, pieces[0][1], old_ex, count)
    mesh["extras"] = extras
    return edit


def _extras(prig: Rig, b: _Builder, names, base, vmap, old_ex: dict, count: int) -> dict:
    at = {n: i for i, n in enumerate(names)}
    default = (prig.limits[:, 0] == 0) & (prig.limits[:, 1] == 1)
    ex: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "part": prig.parts[0].name,
        "targets": base,
        "inbetweens": [{"target": x.target, "weight": float(x.weight), "index": at[x.name]} for x in prig.inbetweens],
        "combinations": [{"members": list(c.members), "method": c.method, "index": at[c.name]} for c in prig.combinations],
        "limits": {n: [float(lo), float(hi)] for n, (lo, hi), d in zip(prig.names, prig.limits, default) if not d},
        "muted": [n for n, m in zip(prig.names, prig.muted) if m],
        "masks": {n: b.accessor(m[vmap].astype(np.float32)) for n, m in zip(prig.names, prig.masks) if m is not None},
        "units": prig.units,
        "source_vertices": prig.V,
        "metadata": json_safe(prig.metadata_document(), "rig.metadata"),
    }
    same = old_ex.get("vertex_map") is not None and prig.V == old_ex.get("source_vertices")
    ex["vertex_map"] = old_ex["vertex_map"] if same else b.accessor(vmap.astype(np.uint32))
    if "polygon_ids" in old_ex:
        ex["polygon_ids"] = old_ex["polygon_ids"]
    return ex


# --------------------------------------------------------------------------- animation
def _remap_channels(doc, acc, b: _Builder, edits: dict[int, _MeshEdit], skip: set) -> None:
    """Rewrite the outputs of weights channels on edited meshes' nodes for the new target order."""
    node_edit = {ni: e for mi, e in edits.items() if e.changed for ni in _mesh_nodes(doc, mi)}
    for ai, anim in enumerate(doc.get("animations", []) or []):
        for ci, ch in enumerate(anim.get("channels", [])):
            tgt = ch.get("target", {})
            if (ai, ci) in skip or tgt.get("path") != "weights" or tgt.get("node") not in node_edit:
                continue
            e = node_edit[tgt["node"]]
            s = anim["samplers"][ch["sampler"]]
            old = np.asarray(acc(s["output"]), dtype=np.float64).reshape(-1)
            n_old = len(e.old_to_new)
            rows = old.reshape(-1, n_old) if n_old else np.zeros((old.size, 0))
            new = np.zeros((rows.shape[0], len(e.names)))
            new[:, e.old_to_new] = rows
            _point(anim, ci, {**s, "output": b.accessor(new.reshape(-1).astype(np.float32))})


def _point(anim: dict, ci: int, sampler: dict) -> None:
    """Give channel ``ci`` the sampler: edit its own in place, or add one when it is shared."""
    ch = anim["channels"][ci]
    si = ch["sampler"]
    if sum(c.get("sampler") == si for c in anim["channels"]) == 1:
        anim["samplers"][si] = sampler
    else:
        anim["samplers"].append(sampler)
        ch["sampler"] = len(anim["samplers"]) - 1


def _write_animation(doc, b: _Builder, rig: Rig, edits: dict[int, _MeshEdit], animation: Animation) -> set:
    times, out, interp = animation_samples(rig, animation)
    terms = list(expanded_names(rig))
    T = times.shape[0]
    values = out.reshape(T, -1, len(terms))  # (T, 1 or 3, K_all)
    t_acc = b.accessor(times, bounds=True)
    by_order: dict[tuple, int] = {}
    anims = doc.setdefault("animations", [])
    node_edit = {ni: e for mi, e in edits.items() for ni in _mesh_nodes(doc, mi)}
    if not node_edit:
        raise BlendrigError(f"no node shows the edited meshes {sorted(edits)}; a weights animation needs one")
    home = next((ai for ai, a in enumerate(anims) for c in a.get("channels", [])
                 if c.get("target", {}).get("path") == "weights" and c.get("target", {}).get("node") in node_edit), None)
    if home is None:
        anims.append({"name": "blendrig weights", "samplers": [], "channels": []})
        home = len(anims) - 1
    anim = anims[home]
    replaced = set()
    for ni, e in node_edit.items():
        key = tuple(e.names)
        if key not in by_order:
            col = {n: i for i, n in enumerate(terms)}
            cols = np.zeros((T, values.shape[1], len(e.names)))
            for j, n in enumerate(e.names):
                if n in col:
                    cols[:, :, j] = values[:, :, col[n]]
            by_order[key] = b.accessor(cols.reshape(-1).astype(np.float32))
        sampler = {"input": t_acc, "output": by_order[key], "interpolation": interp}
        hit = [ci for ci, c in enumerate(anim["channels"]) if c.get("target", {}).get("path") == "weights" and c.get("target", {}).get("node") == ni]
        if hit:
            old = anim["samplers"][anim["channels"][hit[0]]["sampler"]]
            _point(anim, hit[0], {**{k: v for k, v in old.items() if k not in ("input", "output", "interpolation")}, **sampler})
            replaced.add((home, hit[0]))
        else:
            anim["samplers"].append(sampler)
            anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": ni, "path": "weights"}})
            replaced.add((home, len(anim["channels"]) - 1))
    return replaced


# --------------------------------------------------------------------------- entry point
def update_gltf(src, dst, *, rig: Rig | None = None, animation: Animation | None = None,
                mesh: str | int | Sequence[str | int] | None = None, sparse="auto") -> Path:
    """Write ``src`` to ``dst`` with the rig's morph targets and/or a new weight animation.

    Parameters
    ----------
    src, dst : str or Path
        .glb or .gltf files; ``dst`` may equal ``src`` (the write is atomic: a failure leaves an
        existing ``dst`` as it was). The format of ``dst`` follows its suffix.
    rig : Rig, optional
        Targets in model space (as :func:`blendrig.io.gltf.read_gltf` returns them: node world
        transform applied); each part goes to the mesh of the same name (mesh, node or
        ``extras.blendrig.part`` name). The part's vertex count must equal the mesh's (or its
        ``source_vertices`` when the file has a blendrig vertex map).
    animation : Animation, optional
        Replaces the "weights" channels of the edited meshes' nodes (derived weights over all
        morph targets, as :func:`blendrig.io.gltf_write.write_gltf` writes them). Without
        ``rig``, the rig (its parts and rules) is read from ``src``.
    mesh : str, int or sequence, optional
        The file mesh(es) to edit, by name or index; with a one-part rig, that part goes there.
    sparse : "auto", True or False
        As in :func:`~blendrig.io.gltf_write.write_gltf`, for the accessors written.

    Returns
    -------
    Path
        ``dst``.
    """
    src, dst = Path(src), Path(dst)
    if dst.suffix.lower() not in (".glb", ".gltf"):
        raise BlendrigError(f"{dst}: update_gltf writes .glb or .gltf; got suffix {dst.suffix or '(none)'!r}")
    if rig is None and animation is None:
        raise BlendrigError("update_gltf needs rig= and/or animation=; nothing to update")
    if rig is not None and not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if sparse not in ("auto", True, False):
        raise BlendrigError(f"sparse must be 'auto', True or False; got {sparse!r}")
    doc, buffers = read_container(src)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # textures blendrig cannot decode are passed through untouched
        check_extensions(doc, src)
    if not doc.get("meshes"):
        raise FormatError(src, "the file has no meshes to edit")
    full = rig
    if full is None:
        from .gltf import read_gltf

        full = read_gltf(src)
    with _guard(src):  # a malformed document gives a FormatError naming the file
        blob = _edit(src, doc, list(buffers) or [b""], rig, full, animation, mesh, sparse)
    if dst.suffix.lower() == ".glb":
        doc["buffers"][0].pop("uri", None)
        write_glb(dst, doc, bytes(blob))
    else:
        write_gltf_json(dst, doc, bytes(blob))
    return dst


def _edit(src: Path, doc: dict, buffers: list, rig, full: Rig, animation, mesh, sparse) -> bytearray:
    """Apply the edits to ``doc`` (in place); return the new buffer 0."""
    if not doc.get("buffers"):
        doc["buffers"] = [{"byteLength": 0}]
    blob = bytearray(buffers[0])
    cache: dict = {}
    acc = lambda i: read_accessor(doc, buffers, i, path=src, cache=cache)  # noqa: E731 - decoded views shared
    b = _Builder(doc, blob)
    world, mesh_node = world_matrices(doc.get("nodes", []) or [], doc, src)
    assign = _match_parts(doc, full, mesh, _display_names(doc, mesh_node))
    edits: dict[int, _MeshEdit] = {}
    for mi, parts in assign.items():
        if rig is None:  # animation only: the targets stay as they are
            names = _target_names(doc["meshes"][mi], len(doc["meshes"][mi]["primitives"][0].get("targets") or []))
            edits[mi] = _MeshEdit(names, names, names)
            continue
        linear = world[mesh_node[mi]][:3, :3] if mi in mesh_node else np.eye(3)
        if abs(np.linalg.det(linear)) < 1e-300:
            raise UnsupportedError(src, f"the node of meshes[{mi}] has a singular transform; its targets cannot be written back")
        edits[mi] = _update_mesh(doc, acc, b, mi, _pieces(doc, acc, mi, parts, full), linear, sparse)
    replaced = _write_animation(doc, b, full, edits, animation) if animation is not None else set()
    _remap_channels(doc, acc, b, edits, replaced)
    doc["buffers"][0]["byteLength"] = len(blob)
    return blob
