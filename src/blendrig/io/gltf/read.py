"""Read a rig and its weight animation from glTF 2.0 (.glb / .gltf).

Meshes become parts: by default every mesh that carries the same morph targets as the mesh
with the most of them (``mesh=`` picks by name); each triangle primitive is a part named after
its mesh (``name/<i>`` when a mesh has several). Positions are put in model space by the world
matrix of the node that instances the mesh (quantized files, KHR_mesh_quantization, need it),
deltas by its linear part. Units are metres. UVs (TEXCOORD_0, with the material's
KHR_texture_transform when present) become per-corner uvs with v up (blendrig keeps OBJ's
convention; glTF's origin is the top-left corner).

A file written by blendrig carries ``mesh.extras.blendrig`` (see :mod:`blendrig.io.gltf.write`):
then the extra morph targets become in-betweens and combinations again, split vertices are
merged back through ``vertex_map``, the stored (masked) deltas are unmasked, and limits, mute
flags, masks, units, polygon ids and metadata are restored. A foreign file keeps its vertices.
"""

from __future__ import annotations

import contextlib
import warnings
from pathlib import Path

import numpy as np

from ...animation.curves import Animation
from ...errors import BlendrigError, FormatError, UnsupportedError
from ...rig import UNITS, Part, Rig
from .container import check_extensions, read_accessor, read_container
from .nodes import mesh_placement, node_parents, numbers, world_matrices

__all__ = ["read_gltf", "read_animation", "read_animation_or_none", "read_accessor"]

_OPTIONS = ("apply_transforms",)
_INT_NAMES = {5120: "BYTE", 5121: "UNSIGNED_BYTE", 5122: "SHORT", 5123: "UNSIGNED_SHORT", 5125: "UNSIGNED_INT"}


@contextlib.contextmanager
def _guard(path):
    """Turn any slip on malformed JSON (a string where a list belongs, ...) into a FormatError."""
    try:
        yield
    except BlendrigError:
        raise
    except (TypeError, KeyError, IndexError, AttributeError, ValueError, OverflowError,
            ZeroDivisionError, RecursionError, MemoryError) as exc:
        raise FormatError(path, f"malformed glTF ({type(exc).__name__}: {exc})") from None


class _File:
    """One parsed glTF file: document, buffers, and a cache of decoded views."""

    def __init__(self, path):
        self.path = Path(path)
        self.doc, self.buffers = read_container(self.path)
        check_extensions(self.doc, self.path)
        self.cache: dict = {}
        self.meshes = self.list("meshes")
        self.nodes = self.list("nodes")

    def list(self, key: str) -> list:
        v = self.doc.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise FormatError(self.path, f"{key} must be a list of objects")
        return v

    def acc(self, index) -> np.ndarray:
        return read_accessor(self.doc, self.buffers, index, path=self.path, cache=self.cache)

    def floats(self, index, width: int, where: str) -> np.ndarray:
        a = np.asarray(self.acc(index), dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != width:
            raise FormatError(self.path, f"{where} must be a VEC{width} accessor; accessors[{index}] has shape {a.shape[1:]}")
        if not np.isfinite(a).all():
            raise FormatError(self.path, f"{where} (accessors[{index}]) holds NaN or infinite values")
        return a

    def check_quantized(self, index, where: str) -> None:
        """Integer positions are KHR_mesh_quantization's; without it glTF allows FLOAT only."""
        accs = self.doc.get("accessors")
        a = accs[index] if isinstance(accs, list) and isinstance(index, int) and 0 <= index < len(accs) else None
        ctype = a.get("componentType") if isinstance(a, dict) else None
        used = self.doc.get("extensionsUsed") or []
        if ctype in _INT_NAMES and "KHR_mesh_quantization" not in (used if isinstance(used, list) else []):
            raise FormatError(self.path, f"{where} (accessors[{index}]) is {_INT_NAMES[ctype]}"
                                         f"{' normalized' if a.get('normalized') else ''}; glTF allows FLOAT positions "
                                         "unless the file uses KHR_mesh_quantization (extensionsUsed does not list it)")

    # -- meshes
    def prims(self, mi: int) -> list:
        prims = self.meshes[mi].get("primitives")
        if not isinstance(prims, list) or not prims or not all(isinstance(p, dict) for p in prims):
            raise FormatError(self.path, f"meshes[{mi}].primitives must be a non-empty list of objects")
        return prims

    def n_targets(self, mi: int) -> int:
        prims = self.prims(mi)
        if not all(isinstance(p.get("targets", []), list) for p in prims):
            raise FormatError(self.path, f"meshes[{mi}]: primitive targets must be lists")
        counts = {len(p.get("targets") or []) for p in prims}
        if len(counts) != 1:
            raise FormatError(self.path, f"meshes[{mi}]: every primitive must have the same number of morph targets; got {sorted(counts)}")
        return counts.pop()

    def extras(self, mi: int) -> dict | None:
        ex = self.meshes[mi].get("extras")
        br = ex.get("blendrig") if isinstance(ex, dict) else None
        if br is None:
            return None
        if not isinstance(br, dict):
            raise FormatError(self.path, f"meshes[{mi}].extras.blendrig must be an object")
        if br.get("format_version") != 1:
            raise UnsupportedError(self.path, f"meshes[{mi}].extras.blendrig.format_version is {br.get('format_version')!r}; this blendrig reads 1")
        return br

    def morph_names(self, mi: int) -> list[str]:
        n = self.n_targets(mi)
        ex = self.meshes[mi].get("extras")
        given = ex.get("targetNames") if isinstance(ex, dict) else None
        if not (isinstance(given, list) and len(given) == n and all(isinstance(s, str) for s in given)):
            given = [f"target_{i}" for i in range(n)]
        seen: dict[str, int] = {}
        out = []
        for s in given:  # keep names unique: a repeat gets ".1", ".2", ...
            out.append(s if s not in seen else f"{s}.{seen[s]}")
            seen[s] = seen.get(s, 0) + 1
        return out

    def base_names(self, mi: int) -> list[str]:
        br = self.extras(mi)
        if br is None:
            return self.morph_names(mi)
        t = br.get("targets")
        if not isinstance(t, list) or not all(isinstance(s, str) for s in t) or len(t) > self.n_targets(mi):
            raise FormatError(self.path, f"meshes[{mi}].extras.blendrig.targets must list at most {self.n_targets(mi)} names")
        return t


def _mesh_names(f: _File, mesh_node: dict[int, int]) -> list[str]:
    """A display name per mesh: blendrig part name, mesh name, node name, named ancestor, mesh_<i>."""
    parents = node_parents(f.nodes)
    names = []
    for mi, mesh in enumerate(f.meshes):
        br = f.extras(mi)
        name = br.get("part") if br else None
        name = name if isinstance(name, str) else mesh.get("name")
        ni = mesh_node.get(mi)
        while not isinstance(name, str) and ni is not None:
            name = f.nodes[ni].get("name")
            ni = parents.get(ni)
        names.append(name if isinstance(name, str) and name else f"mesh_{mi}")
    return names


def _select(f: _File, mesh, display: list[str]) -> list[int]:
    with_targets = [mi for mi in range(len(f.meshes)) if f.n_targets(mi) > 0]
    if mesh is None:
        if not with_targets:  # a static model: every mesh, no targets
            return list(range(len(f.meshes)))
        ref = max(with_targets, key=f.n_targets)
        key = sorted(f.morph_names(ref))
        return [mi for mi in with_targets if sorted(f.morph_names(mi)) == key]
    wanted = [mesh] if isinstance(mesh, str) else list(mesh)
    chosen = []
    for w in wanted:
        hits = [mi for mi in range(len(f.meshes)) if w in (display[mi], f.meshes[mi].get("name"))]
        if not hits:
            raise BlendrigError(f"{f.path}: no mesh named {w!r}; meshes are {', '.join(map(repr, display)) or '(none)'}")
        chosen.extend(h for h in hits if h not in chosen)
    key = sorted(f.morph_names(chosen[0]))
    odd = [display[mi] for mi in chosen if sorted(f.morph_names(mi)) != key]
    if odd:
        raise BlendrigError(f"{f.path}: meshes {', '.join(odd)} have other morph targets than {display[chosen[0]]!r}; pick meshes that share them")
    return chosen


def _triangles(f: _File, prim: dict, count: int, where: str, points_ok: bool) -> np.ndarray | None:
    mode = prim.get("mode", 4)
    if prim.get("indices") is not None:
        idx = np.asarray(f.acc(prim["indices"]))
        if idx.ndim != 1 or idx.dtype.kind not in "ui":
            raise FormatError(f.path, f"{where}.indices must be a SCALAR integer accessor")
        idx = idx.astype(np.int64)
    else:
        idx = np.arange(count)
    if idx.size and (idx.min() < 0 or idx.max() >= count):
        raise FormatError(f.path, f"{where}.indices must lie in 0..{count - 1}; got up to {int(idx.max())}")
    if mode == 4:
        if idx.size % 3:
            raise FormatError(f.path, f"{where}: a TRIANGLES primitive needs a multiple of 3 indices; got {idx.size}")
        return idx.reshape(-1, 3)
    if mode in (5, 6) and idx.size >= 3:  # strip / fan: triangle i of (v_i, v_i+1, v_i+2) / (v_0, v_i+1, v_i+2)
        i = np.arange(idx.size - 2)
        if mode == 5:
            a, b = np.where(i % 2 == 0, idx[i], idx[i + 1]), np.where(i % 2 == 0, idx[i + 1], idx[i])
            return np.column_stack([a, b, idx[i + 2]])
        return np.column_stack([np.full(i.size, idx[0]), idx[i + 1], idx[i + 2]])
    if mode == 0 and points_ok:
        return np.zeros((0, 3), np.int64)
    return None


def _uv_transform(f: _File, prim: dict, uv: np.ndarray) -> np.ndarray:
    """Apply the material's KHR_texture_transform for TEXCOORD_0 (offset · rotation · scale)."""
    try:
        info = f.doc["materials"][prim["material"]]["pbrMetallicRoughness"]["baseColorTexture"]
        tt = info["extensions"]["KHR_texture_transform"]
    except (KeyError, IndexError, TypeError):
        return uv
    if not isinstance(tt, dict) or tt.get("texCoord", info.get("texCoord", 0)) != 0:
        return uv
    where = "KHR_texture_transform"
    off = numbers(tt.get("offset", [0, 0]), 2, f"{where}.offset", f.path)
    s = numbers(tt.get("scale", [1, 1]), 2, f"{where}.scale", f.path)
    r = numbers([tt.get("rotation", 0.0)], 1, f"{where}.rotation", f.path)[0]
    R = np.array([[np.cos(r), np.sin(r)], [-np.sin(r), np.cos(r)]])
    return (uv * s) @ R.T + off


def _read_mesh(f: _File, mi: int, matrix: np.ndarray, merge: bool) -> list[dict]:
    """Each triangle primitive as {positions, faces (local), uvs per corner | None, deltas}."""
    L, t = matrix[:3, :3], matrix[:3, 3]
    out = []
    for pi, prim in enumerate(f.prims(mi)):
        where = f"meshes[{mi}].primitives[{pi}]"
        attrs = prim.get("attributes")
        if not isinstance(attrs, dict) or "POSITION" not in attrs:
            raise FormatError(f.path, f"{where}.attributes must have a POSITION accessor")
        f.check_quantized(attrs["POSITION"], f"{where}.attributes.POSITION")
        pos = f.floats(attrs["POSITION"], 3, f"{where}.attributes.POSITION")
        faces = _triangles(f, prim, pos.shape[0], where, merge)
        if faces is None:
            warnings.warn(f"{f.path}: {where} has mode {prim.get('mode')}, not triangles; skipped", stacklevel=4)
            continue
        targets = prim.get("targets") or []
        deltas = np.zeros((len(targets), pos.shape[0], 3))
        for k, tg in enumerate(targets):
            if not isinstance(tg, dict):
                raise FormatError(f.path, f"{where}.targets[{k}] must be an object")
            if tg.get("POSITION") is not None:
                f.check_quantized(tg["POSITION"], f"{where}.targets[{k}].POSITION")
                d = f.floats(tg["POSITION"], 3, f"{where}.targets[{k}].POSITION")
                if d.shape[0] != pos.shape[0]:
                    raise FormatError(f.path, f"{where}.targets[{k}].POSITION has {d.shape[0]} elements; POSITION has {pos.shape[0]}")
                deltas[k] = d
        uvs = None
        if attrs.get("TEXCOORD_0") is not None:
            uv = f.floats(attrs["TEXCOORD_0"], 2, f"{where}.attributes.TEXCOORD_0")
            if uv.shape[0] != pos.shape[0]:
                raise FormatError(f.path, f"{where}.attributes.TEXCOORD_0 has {uv.shape[0]} elements; POSITION has {pos.shape[0]}")
            uv = _uv_transform(f, prim, uv)
            uvs = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)[faces]
        out.append({"positions": pos @ L.T + t, "faces": faces, "uvs": uvs, "deltas": deltas @ L.T, "prim": pi,
                    "prims": [pi]})
    if merge and len(out) > 1:
        base = np.cumsum([0] + [p["positions"].shape[0] for p in out])
        uvs = [p["uvs"] if p["uvs"] is not None else np.zeros((len(p["faces"]), 3, 2)) for p in out]
        out = [{"positions": np.concatenate([p["positions"] for p in out]),
                "faces": np.concatenate([p["faces"] + b for p, b in zip(out, base)]),
                "uvs": None if all(p["uvs"] is None for p in out) else np.concatenate(uvs),
                "deltas": np.concatenate([p["deltas"] for p in out], axis=1), "prim": 0,
                "prims": [p["prim"] for p in out]}]
    return out


def read_gltf(path, *, mesh: str | list[str] | None = None, **opts) -> Rig:
    """Read a rig from a .glb or .gltf file.

    Parameters
    ----------
    path : str or Path
    mesh : str or list of str, optional
        The mesh(es) to read, by name; default every mesh that carries the same morph targets as
        the mesh with the most targets (all meshes when none has targets).
    apply_transforms : bool, default True
        Put positions in model space with the node world matrices (needed by quantized files).

    Raises
    ------
    FormatError
        Truncated or corrupted files, out-of-range accessors (the message names the file and field).
    UnsupportedError
        A required extension blendrig does not support.
    """
    bad = sorted(set(opts) - set(_OPTIONS))
    if bad:
        raise BlendrigError(f"unknown option(s) {', '.join(bad)} for reading glTF; allowed: {', '.join(_OPTIONS)}")
    p = Path(path)
    with _guard(p):
        f = _File(p)
        return _build_rig(f, mesh, bool(opts.get("apply_transforms", True)))


def _build_rig(f: _File, mesh, apply_transforms: bool) -> Rig:
    from .extras import restore_part, rig_extras

    world, mesh_node = world_matrices(f.nodes, f.doc, f.path)
    display = _mesh_names(f, mesh_node)
    chosen = _select(f, mesh, display)
    if not chosen:
        raise FormatError(f.path, "the file has no meshes")
    ref = chosen[0]
    names = f.base_names(ref)
    order_ref = f.morph_names(ref)
    parts_data = []
    for mi in chosen:
        br = f.extras(mi)
        m = mesh_placement(f.nodes, world, mesh_node[mi]) if apply_transforms and mi in mesh_node else np.eye(4)
        sv = np.linalg.svd(m[:3, :3], compute_uv=False)
        if not sv[-1] > 1e-9 * sv[0]:  # a scale of 0: every vertex on a point (or a plane)
            raise FormatError(f.path, f"nodes[{mesh_node[mi]}] (mesh {display[mi]!r}) has a transform that collapses "
                                      f"the mesh (a scale of 0 on an axis: singular values {sv.round(9).tolist()}); "
                                      "fix the node's scale or matrix")
        prims = _read_mesh(f, mi, m, merge=br is not None)
        perm = [f.morph_names(mi).index(n) for n in order_ref]
        for pd in prims:
            pd["deltas"] = pd["deltas"][perm]
            if br is not None:
                pd = restore_part(f, mi, br, pd, order_ref)
            pd["mesh"], pd["count"] = mi, pd["positions"].shape[0]  # for the skin's weights
            label = display[mi] if len(prims) == 1 and len(f.prims(mi)) == 1 else f"{display[mi]}/{pd['prim']}"
            parts_data.append((label, pd))
    if not parts_data:
        raise FormatError(f.path, "the selected meshes have no triangle primitives")
    V = np.cumsum([0] + [pd["positions"].shape[0] for _, pd in parts_data])
    M = np.cumsum([0] + [pd["faces"].shape[0] for _, pd in parts_data])
    parts = tuple(Part(lab, int(V[i]), int(V[i + 1]), int(M[i]), int(M[i + 1])) for i, (lab, _) in enumerate(parts_data))
    cat = lambda key: np.concatenate([pd[key] for _, pd in parts_data], axis=0)  # noqa: E731
    has_uv = [pd["uvs"] is not None for _, pd in parts_data]
    uvs = None
    if any(has_uv):
        uvs = np.concatenate([pd["uvs"] if pd["uvs"] is not None else np.zeros((pd["faces"].shape[0], 3, 2)) for _, pd in parts_data])
    deltas = np.concatenate([pd["deltas"] for _, pd in parts_data], axis=1)
    faces = np.concatenate([pd["faces"] + V[i] for i, (_, pd) in enumerate(parts_data)]).reshape(-1, 3)
    node = f.nodes[mesh_node[ref]] if ref in mesh_node else {}
    weights = node.get("weights", f.meshes[ref].get("weights"))
    dw = None
    if weights is not None:
        dw = numbers(weights, None, f"meshes[{ref}].weights (or its node's)", f.path)
        if dw.size != len(order_ref):
            raise FormatError(f.path, f"meshes[{ref}].weights has {dw.size} values; the mesh has {len(order_ref)} morph targets")
    kw = rig_extras(f, chosen, parts_data, names, order_ref, deltas, dw) if f.extras(ref) is not None else {
        "deltas": deltas, "default_weights": dw, "units": "m"}
    rig = Rig(cat("positions"), names=tuple(names), faces=faces, uvs=uvs, parts=parts, **kw)
    if any(isinstance(n.get("extras"), dict) and "blendrig" in n["extras"] for n in f.nodes):
        from .skin import read_skin  # a hybrid rig: joints a target drives

        skin = read_skin(f, [pd for _, pd in parts_data], names, mesh_node)
        if skin is not None:
            rig = rig.replace(skin=skin)
    br = f.extras(ref)
    if br is not None and br.get("file_units") == "m" and rig.units in UNITS and rig.units != "m":
        # the file holds metres (glTF's unit); the rig it was written from was in these units
        rig = rig.replace(units="m").in_units(rig.units)
    return rig


# --------------------------------------------------------------------------- animations
def read_animation(path, *, index: int | None = None) -> Animation:
    """Read the "weights" animation of the rig's first part as an :class:`Animation`.

    Parameters
    ----------
    index : int, optional
        The animation to read; default the first one with weight channels. Node translation,
        rotation and scale channels of that animation, and of others keyed at the same times,
        are kept as extra channels ``"<node>.<path>.<x|y|z|w>"`` sampled at the weight keys
        (linearly; rotations renormalized).
    """
    from .anim import animation_from_file

    p = Path(path)
    with _guard(p):
        f = _File(p)
        world, mesh_node = world_matrices(f.nodes, f.doc, f.path)
        chosen = _select(f, None, _mesh_names(f, mesh_node))
        anim = animation_from_file(f, chosen, index)
    if anim is None:
        raise FormatError(p, "the file has no animation with 'weights' channels (an empty animation)")
    return anim


def read_animation_or_none(path) -> Animation | None:
    """Like :func:`read_animation`, but None when the file has no weight animation (for ``info``)."""
    from .anim import animation_from_file

    p = Path(path)
    with _guard(p):
        f = _File(p)
        world, mesh_node = world_matrices(f.nodes, f.doc, f.path)
        return animation_from_file(f, _select(f, None, _mesh_names(f, mesh_node)), None)
