"""A glTF file as a whole scene: every mesh instance (with or without morph targets, skinned or
not), its materials, base-colour textures and skeleton, for ``info`` and the renderer.

:func:`load_scene` reads what a player draws: one :class:`Primitive` per (node, primitive) with
positions in the mesh's own space, morph-target deltas, authored normals, TEXCOORD_n and the skin
attributes; materials (base colour factor, base-colour texture, alpha mode); images decoded with
Pillow (PNG, JPEG, WebP; larger than 1024 pixels they are reduced, which a preview never needs).
A texture Pillow cannot decode (KHR_texture_basisu's KTX2) is reported once and its material
colour is used instead. :func:`pose_scene` places every primitive in the scene's space for a
set of morph weights (by target name) and optional node overrides: morph targets first, then
linear-blend skinning with the joints' rest transforms (``J_j · IBM_j``, glTF 2.0 §3.7.3), or
the node's world matrix for a mesh without a skin.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import FormatError
from .container import view_bytes
from .nodes import world_matrices

__all__ = ["Primitive", "Material", "Scene", "load_scene", "pose_scene", "warn_undecoded", "MAX_TEXTURE"]

#: Textures are reduced to at most this many pixels a side when decoded.
MAX_TEXTURE = 1024


@dataclass
class Primitive:
    node: int
    mesh: int
    index: int
    name: str
    positions: np.ndarray          # (V, 3) mesh space
    faces: np.ndarray              # (M, 3)
    normals: np.ndarray | None     # (V, 3) authored
    uvs: np.ndarray | None         # (V, 2) glTF convention (v down), transform applied
    targets: np.ndarray            # (n, V, 3)
    normal_targets: np.ndarray | None
    target_names: list
    weights: np.ndarray            # (n,) default weights
    material: int                  # index into Scene.materials (-1: the default)
    skin: int | None
    joints: np.ndarray | None      # (V, 4)
    joint_weights: np.ndarray | None


@dataclass
class Material:
    name: str
    color: np.ndarray              # (4,) base colour factor
    texture: int                   # index into Scene.images, or -1
    alpha_mode: str
    cutoff: float
    double_sided: bool


@dataclass
class Scene:
    path: Path
    doc: dict
    primitives: list
    materials: list
    images: list                   # (H, W, 4) uint8 or None (not decodable)
    undecoded: list                # image indices that could not be decoded, with why
    skins: list                    # [(joint nodes, ibm (J, 4, 4))]


def _name(doc, key, i, fallback):  # noqa: D103
    items = doc.get(key) or []
    n = items[i].get("name") if 0 <= i < len(items) and isinstance(items[i], dict) else None
    return n if isinstance(n, str) and n else fallback


def _image(doc, buffers, i, path, cache) -> tuple[np.ndarray | None, str | None]:
    img = doc["images"][i]
    mime = img.get("mimeType") or ""
    if "ktx2" in mime or str(img.get("uri", "")).lower().endswith(".ktx2"):
        return None, "a KTX2 (KHR_texture_basisu) image, which Pillow cannot decode"
    try:
        if img.get("bufferView") is not None:
            raw = bytes(view_bytes(doc, buffers, img["bufferView"], path=path, cache=cache))
        else:
            import base64
            from urllib.parse import unquote

            uri = str(img.get("uri", ""))
            raw = base64.b64decode(uri.split(",", 1)[1]) if uri.startswith("data:") else (Path(path).parent / unquote(uri)).read_bytes()
        from PIL import Image

        with Image.open(io.BytesIO(raw)) as im:
            im.thumbnail((MAX_TEXTURE, MAX_TEXTURE))
            return np.ascontiguousarray(np.asarray(im.convert("RGBA"), dtype=np.uint8)), None
    except FormatError:
        raise
    except Exception as exc:  # Pillow's many decoder errors, a missing file
        return None, f"not decodable ({type(exc).__name__}: {exc})"


def _materials(doc, n_images) -> list[Material]:
    out = []
    textures = doc.get("textures") or []
    for i, m in enumerate(doc.get("materials") or []):
        pbr = m.get("pbrMetallicRoughness") or {}
        color = np.asarray(pbr.get("baseColorFactor", [1, 1, 1, 1]), dtype=np.float64)
        tex = -1
        info = pbr.get("baseColorTexture")
        if isinstance(info, dict) and isinstance(info.get("index"), int) and 0 <= info["index"] < len(textures):
            t = textures[info["index"]]
            src = t.get("source")
            if src is None:  # only an extension's source (KHR_texture_basisu, EXT_texture_webp)
                src = next((e.get("source") for e in (t.get("extensions") or {}).values() if isinstance(e, dict)), None)
            tex = src if isinstance(src, int) and 0 <= src < n_images else -1
        out.append(Material(_name(doc, "materials", i, f"materials[{i}]"), color, tex,
                            str(m.get("alphaMode", "OPAQUE")), float(m.get("alphaCutoff", 0.5)), bool(m.get("doubleSided", False))))
    return out


def _uv_transform(doc, prim, uv):
    try:
        info = doc["materials"][prim["material"]]["pbrMetallicRoughness"]["baseColorTexture"]
        tt = info["extensions"]["KHR_texture_transform"]
    except (KeyError, IndexError, TypeError):
        return uv
    off = np.asarray(tt.get("offset", [0, 0]), float)
    s = np.asarray(tt.get("scale", [1, 1]), float)
    r = float(tt.get("rotation", 0.0))
    R = np.array([[np.cos(r), np.sin(r)], [-np.sin(r), np.cos(r)]])
    return (uv * s) @ R.T + off


def load_scene(path, *, images: bool = True) -> Scene:
    """Read every mesh instance, material, texture and skin of a .glb/.gltf (see the module
    docstring). Raises FormatError for malformed files (the message names the file and field).

    ``images=False`` skips decoding the textures (every image None; materials keep their
    colours): for callers that draw colours only, such as the viewer's still meshes."""
    from .read import _guard, _triangles, _File

    p = Path(path)
    with _guard(p), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # texture extensions: warn_undecoded says what is drawn instead
        f = _File(p)
        doc, buffers = f.doc, f.buffers
        cache: dict = {}
        decoded, undecoded = [], []
        for i in range(len(doc.get("images") or [])):
            img, why = _image(doc, buffers, i, p, cache) if images else (None, None)
            decoded.append(img)
            if img is None and why is not None:
                undecoded.append((i, why))
        materials = _materials(doc, len(decoded))
        skins = []
        for si, s in enumerate(doc.get("skins") or []):
            joints = list(s.get("joints") or [])
            if not all(isinstance(j, int) and 0 <= j < len(f.nodes) for j in joints):
                raise FormatError(p, f"skins[{si}].joints must list node indices; got {joints!r}")
            if s.get("inverseBindMatrices") is not None:
                ibm = np.asarray(f.acc(s["inverseBindMatrices"]), dtype=np.float64).reshape(-1, 4, 4)
                if ibm.shape[0] != len(joints):
                    raise FormatError(p, f"skins[{si}].inverseBindMatrices has {ibm.shape[0]} matrices for {len(joints)} joints")
            else:
                ibm = np.tile(np.eye(4), (len(joints), 1, 1))
            skins.append((joints, ibm))
        from .read import _mesh_names

        display = _mesh_names(f, world_matrices(f.nodes, doc, p)[1])
        prims = []
        for ni, node in enumerate(f.nodes):
            mi = node.get("mesh")
            if mi is None:
                continue
            skin = node.get("skin")
            if skin is not None and not (isinstance(skin, int) and 0 <= skin < len(skins)):
                raise FormatError(p, f"nodes[{ni}].skin is {skin!r}, but the file has {len(skins)} skins")
            n_targets = f.n_targets(mi)
            names = f.morph_names(mi)
            mw = f.meshes[mi].get("weights")
            nw = node.get("weights", mw)
            w0 = np.asarray(nw if isinstance(nw, list) and len(nw) == n_targets else [0.0] * n_targets, dtype=np.float64)
            for pi, prim in enumerate(f.prims(mi)):
                where = f"meshes[{mi}].primitives[{pi}]"
                attrs = prim.get("attributes") or {}
                if "POSITION" not in attrs:
                    raise FormatError(p, f"{where}.attributes must have a POSITION accessor")
                f.check_quantized(attrs["POSITION"], f"{where}.attributes.POSITION")
                pos = f.floats(attrs["POSITION"], 3, f"{where}.attributes.POSITION")
                faces = _triangles(f, prim, pos.shape[0], where, False)
                if faces is None:
                    continue  # points and lines: nothing to fill
                V = pos.shape[0]

                def attr(key, width, target=None):
                    src = attrs if target is None else target
                    if src.get(key) is None:
                        return None
                    a = f.floats(src[key], width, f"{where}.attributes.{key}")
                    if a.shape[0] != V:
                        raise FormatError(p, f"{where}.{key} has {a.shape[0]} elements; POSITION has {V}")
                    return a

                tex_set = 0
                mat = prim.get("material", -1)
                mat = mat if isinstance(mat, int) and 0 <= mat < len(materials) else -1
                if mat >= 0:
                    info = ((doc["materials"][mat].get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {})
                    tex_set = int(info.get("texCoord", 0)) if isinstance(info, dict) else 0
                uv = attr(f"TEXCOORD_{tex_set}", 2)
                if uv is not None:
                    uv = _uv_transform(doc, prim, uv)
                tg = prim.get("targets") or []
                D = np.zeros((len(tg), V, 3))
                ND = np.zeros((len(tg), V, 3)) if tg and all(t.get("NORMAL") is not None for t in tg) else None
                for k, t in enumerate(tg):
                    d = attr("POSITION", 3, t)
                    if d is not None:
                        D[k] = d
                    if ND is not None:
                        ND[k] = attr("NORMAL", 3, t)
                joints = weights = None
                if skin is not None and attrs.get("JOINTS_0") is not None and attrs.get("WEIGHTS_0") is not None:
                    joints = np.asarray(f.acc(attrs["JOINTS_0"]), dtype=np.int64).reshape(V, 4)
                    weights = np.asarray(f.acc(attrs["WEIGHTS_0"]), dtype=np.float64).reshape(V, 4)
                    if joints.size and (joints.min() < 0 or joints.max() >= len(skins[skin][0])):
                        raise FormatError(p, f"{where}.attributes.JOINTS_0 indexes joints beyond skins[{skin}]'s {len(skins[skin][0])}")
                label = display[mi]
                prims.append(Primitive(ni, mi, pi, label if len(f.prims(mi)) == 1 else f"{label}/{pi}", pos, faces,
                                       attr("NORMAL", 3), uv, D, ND, names, w0, mat, skin if joints is not None else None,
                                       joints, weights))
    return Scene(p, doc, prims, materials, decoded, undecoded, skins)


def pose_scene(scene: Scene, weights: dict | None = None, nodes: list | None = None):
    """Every primitive in scene space: ``[(positions (V,3), normals (V,3) or None), ...]``.

    ``weights`` maps target names to morph weights (a primitive's own default weights for the
    names it lacks); a key ``(mesh index, morph index)`` sets that one morph target of that mesh
    and wins over its name (a VRM expression's binds name their meshes); ``nodes`` replaces the
    document's node list (a posed copy, see :func:`blendrig.io.gltf.motion.posed_nodes`).
    """
    world, _ = world_matrices(nodes if nodes is not None else scene.doc.get("nodes", []) or [], scene.doc, scene.path)
    joint_mats = [np.stack([world[j] for j in joints]) @ ibm if joints else np.zeros((0, 4, 4))
                  for joints, ibm in scene.skins]
    out = []
    for pr in scene.primitives:
        w = pr.weights
        if weights and pr.target_names:
            w = np.array([weights.get((pr.mesh, i), weights.get(n, w[i])) for i, n in enumerate(pr.target_names)],
                         dtype=np.float64)
        pos = pr.positions + np.tensordot(w, pr.targets, axes=1) if pr.targets.size else pr.positions
        nrm = pr.normals
        if nrm is not None and pr.normal_targets is not None and w.size:
            nrm = nrm + np.tensordot(w, pr.normal_targets, axes=1)
        if pr.skin is not None:
            J = joint_mats[pr.skin]
            M = np.einsum("vk,vkij->vij", pr.joint_weights, J[pr.joints])  # (V, 4, 4)
            pos = np.einsum("vij,vj->vi", M[:, :3, :3], pos) + M[:, :3, 3]
            if nrm is not None:
                nrm = np.einsum("vij,vj->vi", M[:, :3, :3], nrm)
        else:
            W = world[pr.node]
            pos = pos @ W[:3, :3].T + W[:3, 3]
            if nrm is not None:
                nrm = nrm @ np.linalg.inv(W[:3, :3])  # the inverse transpose, as rows
        if nrm is not None:
            length = np.linalg.norm(nrm, axis=1, keepdims=True)
            nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
        out.append((pos, nrm))
    return out


def warn_undecoded(scene: Scene) -> None:
    """One warning naming the textures drawn with their material colour instead."""
    if scene.undecoded:
        what = "; ".join(f"images[{i}]: {why}" for i, why in scene.undecoded[:4])
        warnings.warn(f"{scene.path}: {len(scene.undecoded)} texture image(s) cannot be decoded here ({what}); "
                      "their material colour is drawn instead", stacklevel=3)

