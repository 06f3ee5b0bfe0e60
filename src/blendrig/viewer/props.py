"""A glb's meshes that are not the rig's: drawn still beside its parts (eyes, teeth, a body).

:func:`blendrig.load` reads the meshes that carry the rig's morph targets as its parts; a file's
other meshes (facecap's eyeballs and teeth have no targets) would leave the page a head with
empty eye sockets. :func:`scene_props` places every other primitive the way the whole-scene
renderer does (:func:`blendrig.io.gltf.scene.load_scene` and ``pose_scene``: node world
matrices, skinned meshes by their skeleton at rest, meshes with other targets at the file's
default weights), in the rig's units, and checks that the same placement puts the rig's own
meshes on the rig's neutral: then the extra meshes sit where they belong relative to it. A
skeleton that rests a few mm off its skin's bind pose puts the rig's skinned meshes off the rig
(which holds them as they are): then every mesh is placed at the bind pose instead
(:func:`bind_pose_nodes`), and a note says so. A take's node
motion (facecap's eye rotations and head motion) moves them rigidly frame by frame
(:mod:`.motion`); ``sources`` says which of the scene's primitives each one is.
"""

from __future__ import annotations

import io
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import BlendrigError
from ..rig import UNITS, Rig

__all__ = ["Props", "scene_props", "GLTF_SUFFIXES"]

GLTF_SUFFIXES = (".glb", ".gltf", ".vrm")  # a .vrm is a glb
#: The rig's own meshes placed by the scene must land on its neutral within this share of its
#: bounding box's diagonal (float32 files, a rig written in cm and read back).
PLACE_TOLERANCE = 1e-4


@dataclass
class Props:
    """The static meshes of one rig: per mesh its name, base colour (RGB in [0, 1], or None:
    the page's colour for the name), positions (V, 3), normals (V, 3) and faces (M, 3); and
    where the file gives them, per mesh its texture coordinates (V, 2, v up, or None) and the
    index of its base-colour image in ``images`` (RGBA; -1: none); per mesh the index of its
    primitive in the file's scene (:func:`blendrig.io.gltf.scene.load_scene`) in ``sources``."""

    names: list
    colors: list
    positions: list
    normals: list
    faces: list
    uvs: list = field(default_factory=list)
    textures: list = field(default_factory=list)
    images: list = field(default_factory=list)
    sources: list = field(default_factory=list)
    cache: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    def layout(self) -> tuple[list, list[np.ndarray]]:
        """(per mesh {name, V, M, color, texture, layout: offsets into :meth:`data`}, the arrays)."""
        if "layout" not in self.cache:
            meshes, chunks, at = [], [], 0
            n_mesh = len(self.names)
            uvs = self.uvs or [None] * n_mesh
            textures = self.textures or [-1] * n_mesh
            for name, color, p, n, f, uv, k in zip(self.names, self.colors, self.positions, self.normals, self.faces,
                                                   uvs, textures):
                offsets = {}
                arrays = [("positions", p.astype(np.float32)), ("normals", n.astype(np.float32)),
                          ("faces", f.astype(np.uint32))]
                if uv is not None and k >= 0:
                    arrays.append(("uv", uv.astype(np.float32)))
                for key, a in arrays:
                    a = np.ascontiguousarray(a).ravel()
                    offsets[key] = [at, int(a.size), "uint32" if a.dtype == np.uint32 else "float32"]
                    chunks.append(a)
                    at += a.nbytes
                meshes.append({"name": name, "V": int(len(p)), "M": int(len(f)), "color": color,
                               "texture": int(k) if "uv" in offsets else -1, "layout": offsets})
            self.cache["layout"] = (meshes, chunks)
        return self.cache["layout"]

    def png(self, k: int) -> bytes:
        """Image ``k`` as PNG bytes (encoded once)."""
        return png_bytes(self.images, k, self.cache)

    def describe(self) -> list:
        return self.layout()[0]

    def data(self) -> bytes:
        """The meshes' arrays back to back (little-endian float32 / uint32)."""
        if "bytes" not in self.cache:
            self.cache["bytes"] = packed(self.layout()[1])
        return self.cache["bytes"]


_SCENES: dict = {}


def read_scene(path):
    """:func:`blendrig.io.gltf.scene.load_scene` of ``path`` with its images, kept for the
    file as it is (size and mtime): the still meshes and the parts' textures read it once."""
    from ..io.gltf.scene import load_scene

    st = Path(path).stat()
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
    if key not in _SCENES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an undecodable image (KTX2): that mesh keeps its colour
            scene = load_scene(path, images=True)
        _SCENES.clear()  # one file at a time (a session's rig and its compare rigs: read in turn)
        _SCENES[key] = scene
    return _SCENES[key]


def packed(chunks) -> bytes:
    """Arrays back to back, little-endian, as the page reads them (a rig's or the still meshes')."""
    return b"".join(c.astype(c.dtype.newbyteorder("<"), copy=False).tobytes() for c in chunks)


def png_bytes(images: list, k: int, cache: dict) -> bytes:
    """``images[k]`` (RGBA uint8) as PNG bytes, kept in ``cache`` under ("png", k)."""
    if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < len(images):
        raise BlendrigError(f"texture index must be an integer in [0, {len(images)}); got {k!r}")
    key = ("png", k)
    if key not in cache:
        from PIL import Image

        out = io.BytesIO()
        Image.fromarray(images[k], "RGBA").save(out, format="PNG")
        cache[key] = out.getvalue()
    return cache[key]


def own_meshes(scene, rig: Rig) -> set:
    """The mesh indices the rig's parts came from: a part is named after its mesh (``mesh/<i>``
    for one primitive of several), as the scene names its primitives."""
    names = {p.name for p in rig.parts}
    bases = {re.sub(r"/\d+$", "", n) for n in names}
    own = set()
    for pr in scene.primitives:
        if pr.name in names or re.sub(r"/\d+$", "", pr.name) in bases:
            own.add(pr.mesh)
    return own


def _color(scene, material: int):
    """The material's base colour factor when the file gives one (else None)."""
    if material < 0:
        return None
    pbr = (scene.doc.get("materials") or [{}])[material].get("pbrMetallicRoughness") or {}
    if "baseColorFactor" not in pbr:
        return None
    return [float(c) for c in scene.materials[material].color[:3]]


def scene_scale(rig: Rig) -> float:
    """Rig units per glTF scene unit: glTF holds metres; a rig read in other units (a blendrig
    file written from cm) is scaled."""
    return UNITS["m"] / UNITS[rig.units] if rig.units in UNITS else 1.0


def vrm0_turn(rig: Rig) -> np.ndarray | None:
    """The half turn about y that the VRM 0.x reader gives a rig (a 0.x avatar faces -z; the rig
    faces +z as every glTF rig), to carry the file's scene into the rig's frame; None otherwise."""
    vrm = rig.metadata.get("vrm") if hasattr(rig.metadata, "get") else None
    return np.diag([-1.0, 1.0, -1.0, 1.0]) if isinstance(vrm, dict) and vrm.get("version") == "0.x" else None


def scene_props(path, rig: Rig) -> Props | None:
    """The meshes of glTF file ``path`` that ``rig`` (read from it) does not hold, placed in the
    rig's frame and units; None when the file has none, or is no glTF.

    Raises BlendrigError when the file does not read, or when its scene does not put the rig's
    own meshes where the rig has them (then the other meshes would be misplaced).
    """
    from ..geometry import vertex_normals
    from ..io.gltf.scene import pose_scene

    path = Path(path)
    if path.suffix.lower() not in GLTF_SUFFIXES:
        return None
    scene = read_scene(path)
    own = own_meshes(scene, rig)
    if not own or all(pr.mesh in own for pr in scene.primitives):
        return None
    f = scene_scale(rig)
    # the rig's neutral is its meshes without morph weights: so are its own primitives here
    zero = {n: 0.0 for pr in scene.primitives if pr.mesh in own for n in pr.target_names}
    turn = vrm0_turn(rig)

    def pose(*nodes):
        out = pose_scene(scene, zero, *nodes)
        if turn is None:
            return out
        s = turn[:3, :3].diagonal()
        return [(pos * s, None if nrm is None else nrm * s) for pos, nrm in out]

    posed = pose()
    notes = []
    try:
        _check_placement(scene, rig, own, posed, f)
    except BlendrigError as exc:
        # a skeleton that rests off its skin's bind pose (an avatar's joints a few mm from its
        # inverse bind matrices): the rig holds the skinned meshes as they are, at the bind pose
        bind = bind_pose_nodes(scene)
        if bind is None:
            raise
        posed = pose(bind)
        try:
            _check_placement(scene, rig, own, posed, f)
        except BlendrigError:
            raise exc from None
        where = str(exc.args[0]).split(": its scene places ", 1)[-1].split(";")[0]
        notes.append(f"its skeleton at rest places {where}: every mesh is drawn at the skin's bind pose, "
                     "as the rig holds them")
    names, colors, P, N, F, UV, TEX, SRC = [], [], [], [], [], [], [], []
    used: dict = {}
    for i, (pr, (pos, nrm)) in enumerate(zip(scene.primitives, posed)):
        if pr.mesh in own:
            continue
        SRC.append(i)
        pos = pos * f
        names.append(pr.name)
        colors.append(_color(scene, pr.material))
        P.append(pos)
        N.append(nrm if nrm is not None else vertex_normals(pos, pr.faces))
        F.append(pr.faces)
        src = scene.materials[pr.material].texture if 0 <= pr.material < len(scene.materials) else -1
        if pr.uvs is not None and 0 <= src < len(scene.images) and scene.images[src] is not None:
            # glTF's v runs down the image; the page's textures (flipY) take it up, as the rig's
            UV.append(np.stack([pr.uvs[:, 0], 1.0 - pr.uvs[:, 1]], axis=1))
            TEX.append(used.setdefault(src, len(used)))
        else:
            UV.append(None)
            TEX.append(-1)
    images = [np.ascontiguousarray(scene.images[src], dtype=np.uint8) for src in sorted(used, key=used.get)]
    return Props(names, colors, P, N, F, UV, TEX, images, SRC, notes=notes)


def bind_pose_nodes(scene) -> list | None:
    """A copy of the scene's nodes posed at the skin's bind pose: each joint of a skin where its
    inverse bind matrix puts it (its world matrix the inverse of it), every other node following
    its parent; None when the file has no skin. Skinned meshes are then their own positions, and
    a mesh under a joint (hair on the head) moves with that joint."""
    from ..io.gltf.nodes import local_matrix, node_parents

    if not scene.skins:
        return None
    nodes = scene.doc.get("nodes", []) or []
    parents = node_parents(nodes)
    bind = {}
    for joints, ibm in scene.skins:
        for j, m in zip(joints, ibm):
            bind.setdefault(j, np.linalg.inv(m))
    world: dict = {}

    def place(i: int) -> np.ndarray:
        if i not in world:
            p = parents.get(i)
            world[i] = bind[i] if i in bind else (place(p) if p is not None else np.eye(4)) @ local_matrix(nodes[i])
        return world[i]

    out = []
    for i, n in enumerate(nodes):
        p = parents.get(i)
        local = (np.linalg.inv(place(p)) if p is not None else np.eye(4)) @ place(i)
        node = {k: v for k, v in n.items() if k not in ("matrix", "translation", "rotation", "scale")}
        node["matrix"] = [float(x) for x in local.T.ravel()]
        out.append(node)
    return out


def _check_placement(scene, rig: Rig, own: set, posed, f: float) -> None:
    """The rig's parts, placed by the scene, are its neutral (where their vertex counts agree:
    a blendrig file's split vertices are merged in the rig)."""
    parts = {p.name: p for p in rig.parts}
    diag = float(np.linalg.norm(np.ptp(rig.neutral, axis=0))) or 1.0
    for pr, (pos, _) in zip(scene.primitives, posed):
        part = parts.get(pr.name)
        if pr.mesh not in own or part is None or part.vertex_stop - part.vertex_start != len(pos):
            continue
        off = float(np.abs(pos * f - rig.neutral[part.vertex_start:part.vertex_stop]).max())
        if off > PLACE_TOLERANCE * diag:
            raise BlendrigError(f"{scene.path}: its scene places {pr.name} {off:.3g} {rig.units or 'units'} "
                                "away from the rig's; its other meshes are not drawn")


def or_note(read, path, rig: Rig, label: str, errors: list, without: str):
    """``read(path, rig)``, a failure said in ``errors`` (the page's banner) instead of raised:
    the rig is then drawn ``without`` what it reads; None without a path."""
    if path is None:
        return None
    try:
        return read(path, rig)
    except BlendrigError as exc:
        errors.append(f"{label}: drawn without {without}: {exc}")
        return None


def props_or_note(path, rig: Rig, label: str, errors: list) -> Props | None:
    """:func:`scene_props` through :func:`or_note`: the rig drawn without its other meshes."""
    props = or_note(scene_props, path, rig, label, errors, "the file's other meshes")
    if props is not None:
        errors.extend(f"{label}: {n}" for n in props.notes)
    return props
