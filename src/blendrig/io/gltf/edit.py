"""Edit an existing .glb/.gltf in place: replace or add morph targets and the weight animation.

The JSON document is edited as plain dicts and new data is appended to buffer 0, so everything
blendrig does not touch — materials, textures, images, samplers, skins, nodes, other meshes,
other animations and channels, extensions, extras, unknown fields — survives unchanged, and
compressed (EXT_meshopt_compression) bufferViews stay compressed. Accessors and bufferViews that
nothing references any more are left in place: dropping them would renumber every later index.

What is written:

* the targets of the rig whose deltas differ from the file's (beyond float32 round-off) and the
  rig's new targets, as plain float32 accessors; their NORMAL deltas are computed on the file's
  own authored normals (copies of a vertex are welded only where those agree, so hard edges stay
  hard: :func:`blendrig.io.gltf.keep.authored_normal_deltas`), and a changed target keeps its
  TANGENT delta; unchanged targets keep their accessors (their bytes stay identical). The base
  NORMAL and TANGENT attributes are never rewritten;
* ``extras.targetNames``, ``extras.blendrig``, ``mesh.weights`` and the ``weights`` of the nodes
  that show the mesh;
* with ``animation=``, the "weights" channels of those nodes and of other meshes whose targets
  carry the rig's names (in the first animation that has one; otherwise a new animation), and
  the head and eye rotation channels of the nodes they bind to (:mod:`.gltf_motion`); every
  other weights channel on the edited nodes is remapped to the new target order (targets it did
  not know get weight 0). Other animations are kept as they are.

glTF is in metres: a rig in cm or mm is scaled on write and its units recorded
(``extras.blendrig.units``, with ``file_units: "m"``) so that the blendrig reader gives it back
in them. A .gltf's external images and buffers are embedded in the edited file.

Targets the file has and the rig lacks are kept, as base targets after the rig's. The neutral,
faces and uvs are the file's: update_gltf never rewrites base geometry.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ...animation.curves import Animation
from ...errors import BlendrigError, FormatError, UnsupportedError
from ...evaluate import basis, expand_weights, expanded_names
from ...rig import UNITS, Rig
from .container import check_extensions, read_accessor, read_container, write_glb, write_gltf_json
from .read import _guard
from .nodes import mesh_placement, world_matrices
from .edit_anim import MotionReport, mesh_nodes as _mesh_nodes, remap_channels, target_names as _target_names, write_animation
from .edit_parts import display_names, match_parts, pieces
from .keep import authored_normal_deltas
from .write import FORMAT_VERSION, _Builder, check_float32, json_safe

__all__ = ["update_gltf", "edit_gltf", "copy_gltf", "write_rig_onto", "GltfEditResult"]


# --------------------------------------------------------------------------- targets
class _MeshEdit:
    """The new target list of one mesh and how the old target indices map onto it."""

    def __init__(self, names: list[str], old_names: list[str], base: list[str]):
        self.names = names
        self.base = base
        pos = {n: i for i, n in enumerate(names)}
        self.old_to_new = np.array([pos[n] for n in old_names], dtype=np.int64)
        self.changed = self.old_to_new.tolist() != list(range(len(old_names))) or len(names) != len(old_names)


def _update_mesh(doc, acc, b: _Builder, mi: int, pieces: list, linear: np.ndarray, sparse, renames: dict,
                 units) -> _MeshEdit:
    mesh = doc["meshes"][mi]
    prims = mesh["primitives"]
    accs = doc["accessors"]
    extras = mesh.get("extras", {})
    if not isinstance(extras, dict):
        raise UnsupportedError(None, f"meshes[{mi}].extras is not an object; cannot record targetNames in it")
    old_ex = extras.get("blendrig") if isinstance(extras.get("blendrig"), dict) else {}
    prig = next(pc[0] for pc in pieces if pc is not None)  # every part has the same targets and rules
    n_old = len(prims[0].get("targets") or [])
    old_names = [renames.get(n, n) for n in _target_names(mesh, n_old)]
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
            n_auth = np.asarray(acc(p["attributes"]["NORMAL"]), dtype=np.float64)
            nd = authored_normal_deltas(p0, n_auth, np.stack([D[term_of[n]] for n in write]), faces)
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
        extras["blendrig"] = _extras(prig, b, names, base, pieces[0][1], old_ex, count, units)
    mesh["extras"] = extras
    return edit


def _extras(prig: Rig, b: _Builder, names, base, vmap, old_ex: dict, count: int, units) -> dict:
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
        "units": units,
        "file_units": "m",
        "source_vertices": prig.V,
        "metadata": json_safe(prig.metadata_document(), "rig.metadata"),
    }
    same = old_ex.get("vertex_map") is not None and prig.V == old_ex.get("source_vertices")
    ex["vertex_map"] = old_ex["vertex_map"] if same else b.accessor(vmap.astype(np.uint32))
    if "polygon_ids" in old_ex:
        ex["polygon_ids"] = old_ex["polygon_ids"]
    from .write import _corrective_extras

    _corrective_extras(prig, ex, at)
    return ex


# --------------------------------------------------------------------------- entry point
@dataclass
class GltfEditResult:
    """What :func:`edit_gltf` wrote: ``path``, and ``motion`` (a
    :class:`~blendrig.io.gltf.edit_anim.MotionReport`: the head/eye parts bound to nodes, those
    that could not bind and why, the other meshes animated by target name), ``embedded`` (the
    external uris now inside the file) and ``scaled`` (the factor applied to reach metres)."""

    path: Path
    motion: MotionReport
    embedded: list
    scaled: float


def update_gltf(src, dst, *, rig: Rig | None = None, animation: Animation | None = None,
                mesh: str | int | Sequence[str | int] | None = None, sparse="auto",
                bind: Mapping[str, str | int | None] | None = None, motion: bool = True,
                renames: Mapping[str, str] | None = None) -> Path:
    """Write ``src`` to ``dst`` with the rig's morph targets and/or a new weight animation.

    Everything else of ``src`` is kept (see the module docstring); :func:`edit_gltf` takes the
    same arguments and also says what it bound and embedded.

    Parameters
    ----------
    src, dst : str or Path
        .glb or .gltf files; ``dst`` may equal ``src`` (the write is atomic: a failure leaves an
        existing ``dst`` as it was). The format of ``dst`` follows its suffix. Images and buffers
        that ``src`` names by relative uri are embedded, so ``dst`` is whole wherever it lies.
    rig : Rig, optional
        Targets in model space (as :func:`blendrig.io.gltf.read.read_gltf` returns them: node world
        transform applied); each part goes to the mesh of the same name (mesh, node or
        ``extras.blendrig.part`` name). The part's vertex count must equal the mesh's (or its
        ``source_vertices`` when the file has a blendrig vertex map). A rig in cm or mm is
        scaled to metres, glTF's unit (its units are recorded for the blendrig reader).
    animation : Animation, optional
        Replaces the "weights" channels of the edited meshes' nodes (derived weights over all
        morph targets, as :func:`blendrig.io.gltf.write.write_gltf` writes them), and sets those
        of other meshes whose targets carry some of the rig's names (a teeth mesh with
        jawOpen). Its head and eye channels (:mod:`blendrig.animation.rotations`) become rotation
        (and translation) channels of the nodes they bind to (:mod:`blendrig.io.gltf.motion`).
        Without ``rig``, the rig (its parts and rules) is read from ``src``.
    mesh : str, int or sequence, optional
        The file mesh(es) to edit, by name or index; with a one-part rig, that part goes there.
    sparse : "auto", True or False
        As in :func:`~blendrig.io.gltf.write.write_gltf`, for the accessors written.
    bind : mapping, optional
        Part or channel name -> node name or index (None: leave unbound), over the search by name.
    motion : bool
        Write the head and eye channels (default True).
    renames : mapping, optional
        Old target name -> new name, applied to the file's targets first (a rig renamed with
        :meth:`Rig.renamed` then keeps the file's accessors).

    Returns
    -------
    Path
        ``dst``.
    """
    return edit_gltf(src, dst, rig=rig, animation=animation, mesh=mesh, sparse=sparse, bind=bind,
                     motion=motion, renames=renames).path


def edit_gltf(src, dst, *, rig: Rig | None = None, animation: Animation | None = None,
              mesh=None, sparse="auto", bind=None, motion: bool = True, renames=None) -> GltfEditResult:
    """:func:`update_gltf`, returning a :class:`GltfEditResult` (what was bound, embedded, scaled)."""
    src, dst = Path(src), Path(dst)
    if dst.suffix.lower() not in (".glb", ".gltf", ".vrm"):  # .vrm: a VRM avatar (a glb) edited
        raise BlendrigError(f"{dst}: update_gltf writes .glb, .gltf or .vrm; got suffix {dst.suffix or '(none)'!r}")
    if rig is None and animation is None and not renames:
        raise BlendrigError("update_gltf needs rig= and/or animation=; nothing to update")
    if rig is not None and not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if animation is not None and not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    if sparse not in ("auto", True, False):
        raise BlendrigError(f"sparse must be 'auto', True or False; got {sparse!r}")
    if renames is not None and not (isinstance(renames, Mapping) and all(isinstance(k, str) and isinstance(v, str) for k, v in renames.items())):
        raise BlendrigError(f"renames must map old target names to new ones (str -> str); got {renames!r}")
    doc, buffers = read_container(src)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # textures blendrig cannot decode are passed through untouched
        check_extensions(doc, src)
    if not doc.get("meshes"):
        raise FormatError(src, "the file has no meshes to edit")
    full = rig
    if full is None:
        from .read import read_gltf

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            full = read_gltf(src)
        if renames:  # a rename alone: the file's own rig under the new names
            rig = full = full.renamed({a: b for a, b in renames.items() if a in full.names})
    scaled, units = 1.0, full.units
    if rig is not None:
        if rig.units in UNITS and rig.units != "m":
            scaled = UNITS[rig.units]
            rig = rig.in_units("m")  # glTF is in metres
        check_float32(rig, "glTF")
        full = rig
    if animation is not None:
        check_float32(animation, "glTF")
    with _guard(src):  # a malformed document gives a FormatError naming the file
        blob, report, embedded = _edit(src, doc, list(buffers) or [b""], rig, full, animation, mesh, sparse,
                                       bind, motion, dict(renames or {}), units)
    if dst.suffix.lower() in (".glb", ".vrm"):
        doc["buffers"][0].pop("uri", None)
        write_glb(dst, doc, bytes(blob))
    else:
        write_gltf_json(dst, doc, bytes(blob))
    return GltfEditResult(dst, report, embedded, scaled)


def copy_gltf(src, dst) -> GltfEditResult:
    """``src`` written as ``dst`` (.glb <-> .gltf) with nothing changed but the container: the JSON
    as it was, buffer 0 as the BIN chunk or a data URI, external images and buffers embedded."""
    from .keep import embed_external

    src, dst = Path(src), Path(dst)
    if dst.suffix.lower() not in (".glb", ".gltf"):
        raise BlendrigError(f"{dst}: copy_gltf writes .glb or .gltf; got suffix {dst.suffix or '(none)'!r}")
    doc, buffers = read_container(src)
    if not doc.get("buffers"):
        doc["buffers"] = [{"byteLength": 0}]
    blob = bytearray(buffers[0] if buffers else b"")
    with _guard(src):
        embedded = embed_external(doc, _Builder(doc, blob), src)
    doc["buffers"][0]["byteLength"] = len(blob)
    if dst.suffix.lower() == ".glb":
        doc["buffers"][0].pop("uri", None)
        write_glb(dst, doc, bytes(blob))
    else:
        write_gltf_json(dst, doc, bytes(blob))
    return GltfEditResult(dst, MotionReport(), embedded, 1.0)


def write_rig_onto(source, rig: Rig, out, *, mesh=None, sparse="auto") -> Path:
    """Write ``rig`` (read from ``source`` and edited: personalized, renamed targets kept by
    name) onto a copy of the glTF file ``source`` at ``out``: only the targets that changed, the
    new ones and the target names are written; every other node, mesh, material, texture, skin,
    animation and extension of ``source`` is kept (:func:`update_gltf`).

    Use it wherever a command writes a rig that came from a .glb/.gltf back to .glb/.gltf.
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    return update_gltf(source, out, rig=rig, mesh=mesh, sparse=sparse)


def _edit(src: Path, doc: dict, buffers: list, rig, full: Rig, animation, mesh, sparse, bind, motion,
          renames: dict, units):
    """Apply the edits to ``doc`` (in place); return the new buffer 0, the motion report and the
    embedded uris."""
    from .keep import embed_external

    if not doc.get("buffers"):
        doc["buffers"] = [{"byteLength": 0}]
    blob = bytearray(buffers[0])
    cache: dict = {}
    acc = lambda i: read_accessor(doc, buffers, i, path=src, cache=cache)  # noqa: E731 - decoded views shared
    b = _Builder(doc, blob)
    world, mesh_node = world_matrices(doc.get("nodes", []) or [], doc, src)
    assign = match_parts(doc, full, mesh, display_names(doc, mesh_node))
    edits: dict[int, _MeshEdit] = {}
    for mi, parts in assign.items():
        if rig is None:  # animation only: the targets stay as they are
            names = _target_names(doc["meshes"][mi], len(doc["meshes"][mi]["primitives"][0].get("targets") or []))
            edits[mi] = _MeshEdit(names, names, names)
            continue
        linear = mesh_placement(doc.get("nodes", []) or [], world, mesh_node[mi])[:3, :3] if mi in mesh_node else np.eye(3)
        if abs(np.linalg.det(linear)) < 1e-300:
            raise UnsupportedError(src, f"the node of meshes[{mi}] has a singular transform; its targets cannot be written back")
        edits[mi] = _update_mesh(doc, acc, b, mi, pieces(doc, acc, mi, parts, full), linear, sparse, renames, units)
    for mi, m in enumerate(doc["meshes"]):  # other meshes' targets follow a rename by name
        names = (m.get("extras") or {}).get("targetNames") if isinstance(m.get("extras"), dict) else None
        if renames and mi not in edits and isinstance(names, list) and any(n in renames for n in names):
            m["extras"]["targetNames"] = [renames.get(n, n) for n in names]
    if renames or (rig is not None and (rig.skin is not None or any(
            isinstance(n.get("extras"), dict) and "blendrig" in n["extras"] for n in doc.get("nodes", []) or []))):
        from .skin import sync_drivers  # a hybrid rig's joint drivers (extras.blendrig.driver)

        sync_drivers(doc, acc, rig, renames, src)
    report = MotionReport()
    replaced: set = set()
    if animation is not None:
        replaced, report = write_animation(doc, b, full, edits, animation, motion=motion, bind=bind, path=src)
    remap_channels(doc, acc, b, edits, replaced)
    embedded = embed_external(doc, b, src)
    doc["buffers"][0]["byteLength"] = len(blob)
    return blob, report, embedded
