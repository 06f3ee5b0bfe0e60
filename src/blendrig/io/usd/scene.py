"""A whole glTF scene as a USD stage: every mesh, its materials and textures, the skeleton and
skin weights as UsdSkel, and a take as a SkelAnimation (blend-shape weights and joint motion).

Layout (the rig's own layout, :mod:`blendrig.io.usd`, plus the rest of the scene)::

    /Rig                  SkelRoot (default prim); customData blendrig: the rig's facts, its
                          parts (so :func:`blendrig.io.usd.read_usd` gives back the glb's rig)
      /Skel               Skeleton: every node of the glTF file is a joint (paths follow the node
                          hierarchy), restTransforms its local TRS, bindTransforms the inverse of
                          the skin's inverse bind matrix (a skin joint) or its world matrix at rest
        /Anim             SkelAnimation: blendShapes + blendShapeWeights (every target name of
                          every mesh), translations / rotations / scales of the joints the take
                          moves (the head and eyes of a Live Link take, a glb take's nodes)
      /Looks/<material>   UsdPreviewSurface: base colour (factor and texture), metallic,
                          roughness, normal and emissive maps, opacity
      /<mesh>             Mesh per glTF primitive: points, triangles, normals, st, material,
                          skel:jointIndices / jointWeights (elementSize 4) for a skinned mesh; a
                          mesh that is not skinned is bound rigidly (elementSize 1) to the joint
                          of its own node, so it follows its node as in glTF; its morph targets
                          are BlendShapes (the rig's meshes are written as :mod:`.usd_write`
                          writes a rig, with their authored normals and skin)

Skinning follows glTF 2.0 §3.7.3: a skinned mesh's points are in the space its inverse bind
matrices map from, so ``geomBindTransform`` is the identity for a mesh read as it is (and the
inverse of its node's world matrix for a rig part, whose points the glTF reader placed in the
world). The Skeleton prim has no transform: skeleton space is the glTF world.

Textures: PNG and JPEG images are written beside the file (``<name>_textures/``) or into the
.usdz package; KTX2 (KHR_texture_basisu) and WebP images have no place in USD and are named in
:attr:`SceneReport.dropped` (their material keeps its colour), as are cameras, lights, the
material extensions. Cameras become UsdGeom.Camera prims.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import BlendrigError
from ...rig import UNITS, Rig
from .base import check_suffix, diagnostics, export_stage, new_stage, prim_names, pxr

__all__ = ["write_usd_scene", "SceneReport"]

_MIME_SUFFIX = {"image/png": ".png", "image/jpeg": ".jpg"}


@dataclass
class SceneReport:
    """What :func:`write_usd_scene` wrote, and what it could not (one phrase each)."""

    path: Path
    meshes: list = field(default_factory=list)
    skinned: list = field(default_factory=list)
    materials: list = field(default_factory=list)
    textures: list = field(default_factory=list)
    joints: int = 0
    animated_joints: list = field(default_factory=list)
    frames: int = 0
    dropped: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    renames: dict = field(default_factory=dict)
    cameras: list = field(default_factory=list)

    def dropped_line(self) -> str | None:
        """One line naming what the USD file does not hold, or None."""
        if not self.dropped:
            return None
        return f"not written to {self.path.name} (USD has no place for it): " + "; ".join(self.dropped)


def _unkept_rig(rig: Rig, report: "SceneReport") -> None:
    """What of the rig itself USD cannot drive: combination in-betweens, pose correctives and the
    weights that turn driven joints (their shapes, skeleton and skin are written, the rules not)."""
    lost = [c.inbetween_name(w) for c in rig.combinations for w, _ in c.inbetweens]
    lost += [f"pose corrective {c.name}" for c in rig.correctives]
    if rig.skin is not None:
        lost += [f"joint {j.name}'s driver {j.target}" for j in rig.skin.joints]
    if lost:
        report.dropped.append(f"{', '.join(lost[:5])}" + (f" and {len(lost) - 5} more" if len(lost) > 5 else "")
                              + " (blend shapes and joints are written, not what drives them; .glb, .gltf "
                              "and .npz keep it)")


def _gf(u, M: np.ndarray):
    """A Gf.Matrix4d of a column-vector 4x4 matrix (USD's matrices act on row vectors)."""
    return u.Gf.Matrix4d(*[float(x) for x in np.asarray(M, dtype=np.float64).T.ravel()])


def _scaled(M: np.ndarray, f: float) -> np.ndarray:
    out = np.array(M, dtype=np.float64)
    out[:3, 3] *= f
    return out


def _joint_paths(u, nodes: list, parents: dict) -> tuple[list[int], list[str]]:
    """Nodes in an order with parents first, and their joint paths (``Hips/Spine/...``)."""
    roots = [i for i in range(len(nodes)) if i not in parents]
    order, paths, taken = [], {}, set()
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        raw = nodes[i].get("name") if isinstance(nodes[i].get("name"), str) and nodes[i].get("name") else f"node_{i}"
        name = prim_names(u, [raw], taken)[0]
        paths[i] = f"{paths[parents[i]]}/{name}" if i in parents else name
        order.append(i)
        stack.extend(reversed(nodes[i].get("children", []) or []))
    return order, [paths[i] for i in order]


def _image_bytes(doc, buffers, i, src: Path) -> tuple[bytes | None, str, str | None]:
    """(bytes, suffix, why not) of image ``i``."""
    from ..gltf.container import view_bytes

    img = doc["images"][i]
    mime = str(img.get("mimeType") or "")
    uri = str(img.get("uri", "") or "")
    if not mime and uri and not uri.startswith("data:"):
        mime = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".ktx2": "image/ktx2",
                ".webp": "image/webp"}.get(Path(uri).suffix.lower(), "")
    if mime.startswith("data:"):
        mime = ""
    if uri.startswith("data:"):
        mime = mime or uri[5:].split(";", 1)[0]
    if mime not in _MIME_SUFFIX:
        kind = "KTX2" if "ktx2" in mime else "WebP" if "webp" in mime else (mime or "unknown format")
        return None, "", f"a {kind} image"
    try:
        if img.get("bufferView") is not None:
            raw = bytes(view_bytes(doc, buffers, img["bufferView"], path=src))
        elif uri.startswith("data:"):
            import base64

            raw = base64.b64decode(uri.split(",", 1)[1])
        else:
            from urllib.parse import unquote

            raw = (src.parent / unquote(uri)).read_bytes()
    except (OSError, ValueError, IndexError) as exc:
        return None, "", f"unreadable ({type(exc).__name__}: {exc})"
    return raw, _MIME_SUFFIX[mime], None


class _Looks:
    """Materials as UsdPreviewSurface, textures as files in ``tex_dir`` (relative asset paths)."""

    def __init__(self, u, stage, doc, buffers, src: Path, tex_dir: Path, tex_rel: str, report: SceneReport):
        self.u, self.stage, self.doc, self.buffers, self.src = u, stage, doc, buffers, src
        self.tex_dir, self.tex_rel, self.report = tex_dir, tex_rel, report
        self.files: dict[int, str | None] = {}
        self.made: dict[int, object] = {}
        self.taken: set = set()
        self.dropped_images: dict[int, str] = {}

    def _file(self, image: int) -> str | None:
        if image in self.files:
            return self.files[image]
        raw, suffix, why = _image_bytes(self.doc, self.buffers, image, self.src)
        if raw is None:
            self.files[image] = None
            self.dropped_images[image] = why
            return None
        label = self.doc["images"][image].get("name") or f"image_{image}"
        name = prim_names(self.u, [label], self.taken)[0] + suffix
        self.tex_dir.mkdir(parents=True, exist_ok=True)
        (self.tex_dir / name).write_bytes(raw)
        self.files[image] = f"./{self.tex_rel}/{name}"
        self.report.textures.append(name)
        return self.files[image]

    def _texture(self, info, where: str):
        """(asset path, texCoord) of a glTF textureInfo, or None."""
        if not isinstance(info, dict) or not isinstance(info.get("index"), int):
            return None
        textures = self.doc.get("textures") or []
        ti = info["index"]
        if not 0 <= ti < len(textures):
            return None
        t = textures[ti]
        srcs = [t.get("source")] + [e.get("source") for e in (t.get("extensions") or {}).values() if isinstance(e, dict)]
        srcs = [s for s in srcs if isinstance(s, int) and 0 <= s < len(self.doc.get("images") or [])]
        for s in srcs:
            f = self._file(s)
            if f is not None:
                return f
        return None

    def material(self, mi: int, mat_prims: str):
        if mi in self.made:
            return self.made[mi]
        u = self.u
        from pxr import UsdShade

        m = self.doc["materials"][mi]
        label = m.get("name") or f"material_{mi}"
        name = prim_names(u, [label], self.taken)[0]
        path = f"{mat_prims}/{name}"
        mat = UsdShade.Material.Define(self.stage, path)
        sh = UsdShade.Shader.Define(self.stage, f"{path}/Surface")
        sh.CreateIdAttr("UsdPreviewSurface")
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        pbr = m.get("pbrMetallicRoughness") or {}
        color = np.asarray(pbr.get("baseColorFactor", [1, 1, 1, 1]), float)
        F = u.Sdf.ValueTypeNames
        sh.CreateInput("metallic", F.Float).Set(float(pbr.get("metallicFactor", 1.0)))
        sh.CreateInput("roughness", F.Float).Set(float(pbr.get("roughnessFactor", 1.0)))
        em = np.asarray(m.get("emissiveFactor", [0, 0, 0]), float)
        reader = None

        def texture(info, tag, colorspace="sRGB", scale=None, bias=None):
            nonlocal reader
            f = self._texture(info, f"{label}.{tag}")
            if f is None:
                return None
            if reader is None:
                reader = UsdShade.Shader.Define(self.stage, f"{path}/st")
                reader.CreateIdAttr("UsdPrimvarReader_float2")
                reader.CreateInput("varname", F.String).Set("st")
            tex = UsdShade.Shader.Define(self.stage, f"{path}/{tag}")
            tex.CreateIdAttr("UsdUVTexture")
            tex.CreateInput("file", F.Asset).Set(f)
            tex.CreateInput("st", F.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
            tex.CreateInput("wrapS", F.Token).Set("repeat")
            tex.CreateInput("wrapT", F.Token).Set("repeat")
            tex.CreateInput("sourceColorSpace", F.Token).Set(colorspace)
            if scale is not None:
                tex.CreateInput("scale", F.Float4).Set(u.Gf.Vec4f(*[float(x) for x in scale]))
            if bias is not None:
                tex.CreateInput("bias", F.Float4).Set(u.Gf.Vec4f(*[float(x) for x in bias]))
            return tex

        base = texture(pbr.get("baseColorTexture"), "baseColor", scale=color)
        if base is not None:
            sh.CreateInput("diffuseColor", F.Color3f).ConnectToSource(base.ConnectableAPI(), "rgb")
            base.CreateOutput("rgb", F.Float3)
        else:
            sh.CreateInput("diffuseColor", F.Color3f).Set(u.Gf.Vec3f(*[float(x) for x in color[:3]]))
        mode = str(m.get("alphaMode", "OPAQUE"))
        if mode in ("BLEND", "MASK"):
            if base is not None:
                base.CreateOutput("a", F.Float)
                sh.CreateInput("opacity", F.Float).ConnectToSource(base.ConnectableAPI(), "a")
            else:
                sh.CreateInput("opacity", F.Float).Set(float(color[3]))
            if mode == "MASK":
                sh.CreateInput("opacityThreshold", F.Float).Set(float(m.get("alphaCutoff", 0.5)))
        mr = texture(pbr.get("metallicRoughnessTexture"), "metallicRoughness", "raw")
        if mr is not None:  # glTF: roughness in G, metallic in B, times their factors
            mr.CreateInput("scale", F.Float4).Set(u.Gf.Vec4f(1.0, float(pbr.get("roughnessFactor", 1.0)),
                                                             float(pbr.get("metallicFactor", 1.0)), 1.0))
            mr.CreateOutput("g", F.Float)
            mr.CreateOutput("b", F.Float)
            sh.GetInput("roughness").ConnectToSource(mr.ConnectableAPI(), "g")
            sh.GetInput("metallic").ConnectToSource(mr.ConnectableAPI(), "b")
        ninfo = m.get("normalTexture")
        k = float(ninfo.get("scale", 1.0)) if isinstance(ninfo, dict) else 1.0
        nt = texture(ninfo, "normal", "raw", scale=(2 * k, 2 * k, 2, 1), bias=(-k, -k, -1, 0))
        if nt is not None:
            nt.CreateOutput("rgb", F.Float3)
            sh.CreateInput("normal", F.Normal3f).ConnectToSource(nt.ConnectableAPI(), "rgb")
        strength = ((m.get("extensions") or {}).get("KHR_materials_emissive_strength") or {}).get("emissiveStrength", 1.0)
        et = texture(m.get("emissiveTexture"), "emissive", scale=tuple(em * float(strength)) + (1.0,))
        if et is not None:
            et.CreateOutput("rgb", F.Float3)
            sh.CreateInput("emissiveColor", F.Color3f).ConnectToSource(et.ConnectableAPI(), "rgb")
        elif em.any():
            sh.CreateInput("emissiveColor", F.Color3f).Set(u.Gf.Vec3f(*[float(x) for x in em * float(strength)]))
        if isinstance(m.get("occlusionTexture"), dict):
            self.report.dropped.append(f"material {label}'s occlusion map (UsdPreviewSurface's occlusion is "
                                       "not glTF's; left out)")
        other = sorted(set(m.get("extensions") or {}) - {"KHR_materials_emissive_strength"})
        if other:
            self.report.dropped.append(f"material {label}'s {', '.join(other)}")
        self.made[mi] = mat
        self.report.materials.append(str(label))
        return mat


def _rig_parts(scene, rig: Rig) -> dict[str, object]:
    """{rig part name: the scene primitive holding the same vertices (1:1), or None}."""
    by_name = {}
    for pr in scene.primitives:
        by_name.setdefault(pr.name, pr)
    out = {}
    for part in rig.parts:
        pr = by_name.get(part.name)
        n = part.vertex_stop - part.vertex_start
        out[part.name] = pr if pr is not None and pr.positions.shape[0] == n else None
    return out


def _bind_skin(u, mesh_prim, skel_path, joint_idx, weights, geom_bind):
    b = u.UsdSkel.BindingAPI.Apply(mesh_prim)
    b.CreateSkeletonRel().SetTargets([skel_path])
    n = joint_idx.shape[1]
    ji = b.CreateJointIndicesPrimvar(False, n)
    ji.Set(u.Vt.IntArray.FromNumpy(np.ascontiguousarray(joint_idx.reshape(-1), dtype=np.int32)))
    jw = b.CreateJointWeightsPrimvar(False, n)
    jw.Set(u.Vt.FloatArray.FromNumpy(np.ascontiguousarray(weights.reshape(-1), dtype=np.float32)))
    b.CreateGeomBindTransformAttr(_gf(u, geom_bind))
    return b


def _skin_of(pr, scene, index_of: dict, f: float):
    """(joint indices (V, 4) into the skeleton, weights (V, 4)) of a skinned primitive."""
    joints, _ = scene.skins[pr.skin]
    table = np.array([index_of[j] for j in joints], dtype=np.int64)
    w = np.asarray(pr.joint_weights, dtype=np.float64)
    s = w.sum(axis=1, keepdims=True)
    w = np.divide(w, s, out=np.zeros_like(w), where=s > 0)
    return table[pr.joints], w


def _normals_world(n: np.ndarray, L: np.ndarray) -> np.ndarray:
    out = n @ np.linalg.inv(L)  # the inverse transpose, as rows
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def write_usd_scene(source, path, *, rig: Rig | None = None, animation=None, bind=None, fps: float | None = None,
                    key_tol: float | None = None, renames: dict | None = None) -> SceneReport:
    """Write glTF file ``source`` as a whole USD scene (layout: module docstring).

    Parameters
    ----------
    source : str or Path
        A .glb or .gltf.
    path : str or Path
        ``.usda``, ``.usdc``, ``.usd`` or ``.usdz``; written atomically (a ``.usda``/``.usdc``
        writes its textures into the folder ``<stem>_textures`` beside it).
    rig : Rig, optional
        The rig of ``source`` (default :func:`blendrig.io.gltf.read.read_gltf` of it): its meshes are
        written as that rig, so :func:`blendrig.io.usd.read_usd` reads it back.
    animation : Animation, optional
        The take: weight curves over (some of) the rig's targets and its channels (a glb take's
        node channels ``<node>.rotation.x`` ..., a Live Link take's ``HeadYaw`` ... bound as
        ``blendrig eval`` binds them, ``bind`` as its ``--bind``). Default: the take of
        ``source`` (:func:`blendrig.io.gltf.read.read_animation_or_none`).
    fps, key_tol : as for :func:`blendrig.io.usd.write_usd`.
    renames : dict, optional
        Old -> new target names applied to the meshes outside the rig too (``convert --names``).

    Returns
    -------
    SceneReport
        What was written; ``dropped`` names what USD cannot hold (one phrase each), ``notes``
        what the take's head and eye channels could not drive.
    """
    from .. import _as_path
    from ..gltf.read import read_animation_or_none, read_gltf

    src = _as_path(source, "source")
    p = _as_path(path, "path")
    check_suffix(p, "path")
    if src.suffix.lower() not in (".glb", ".gltf"):
        raise BlendrigError(f"source must be a .glb or .gltf file; got {src}")
    if rig is None:
        rig = read_gltf(src)
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if renames is not None and not isinstance(renames, dict):
        raise BlendrigError(f"renames must map old target names to new ones; got {type(renames).__name__}")
    own_take = animation is None
    if own_take:
        animation = read_animation_or_none(src)
        if animation is not None and renames:  # the file's take, under the rig's new names
            import dataclasses

            animation = dataclasses.replace(animation, names=tuple(renames.get(n, n) for n in animation.names))
    report = SceneReport(p)
    report.renames = dict(renames or {})
    with diagnostics(p):
        if p.suffix.lower() == ".usdz":
            with tempfile.TemporaryDirectory() as d:
                stage = _build(src, rig, animation, bind, fps, key_tol, Path(d) / "textures", "textures", report,
                               own_take)
                return _export_usdz(stage, p, Path(d), report)
        from ...atomic import atomic_dir

        rel = f"{p.stem}_textures"
        with tempfile.TemporaryDirectory() as d:
            stage = _build(src, rig, animation, bind, fps, key_tol, Path(d) / rel, rel, report, own_take)
            if report.textures:
                with atomic_dir(p.parent / rel) as tmp:
                    for name in report.textures:
                        (Path(tmp) / name).write_bytes((Path(d) / rel / name).read_bytes())
            export_stage(stage, p)
    return report


def _export_usdz(stage, p: Path, d: Path, report: SceneReport) -> SceneReport:
    from ...atomic import atomic_path

    u = pxr()
    layer = d / "scene.usdc"
    ok = stage.GetRootLayer().Export(str(layer))
    if not ok:
        from ...errors import WriteError

        raise WriteError(p, "USD: the layer was not written")
    with atomic_path(p, suffix=".usdz") as tmp:
        if not u.UsdUtils.CreateNewUsdzPackage(str(layer), str(tmp)):
            from ...errors import FormatError

            raise FormatError(p, "USD could not write the .usdz package")
    return report


def _build(src: Path, rig: Rig, animation, bind, fps, key_tol, tex_dir: Path, tex_rel: str, report: SceneReport,
           own_take: bool = False):
    from ..gltf.container import read_container
    from ..gltf.checks import check_float32
    from ..gltf.nodes import local_matrix, node_parents, world_matrices
    from ..gltf.scene import load_scene
    from .write import _mesh, _rig_document, _shape, _vec3f, rig_shapes

    u = pxr()
    check_float32(rig, "USD")
    scene = load_scene(src, images=False)
    doc = scene.doc
    _, buffers = read_container(src)
    nodes = doc.get("nodes", []) or []
    f = 1.0 / UNITS[rig.units] if rig.units in UNITS else 1.0  # rig units per metre (glTF is metres)
    stage = new_stage(u, UNITS.get(rig.units, 1.0), "Y")
    root = u.UsdSkel.Root.Define(stage, "/Rig")
    stage.SetDefaultPrim(root.GetPrim())

    # the skeleton: every node a joint
    parents = node_parents(nodes, src)
    world, _ = world_matrices(nodes, doc, src)
    order, jpaths = _joint_paths(u, nodes, parents)
    index_of = {ni: k for k, ni in enumerate(order)}
    bind_w = {ni: _scaled(world[ni], f) for ni in order}
    skin_joint: set = set()
    for joints, ibm in scene.skins:  # a joint of two skins: the first one's bind pose
        for j, m in zip(joints, ibm):
            if j in bind_w and j not in skin_joint:
                bind_w[j] = _scaled(np.linalg.inv(m), f)
                skin_joint.add(j)
    skel = u.UsdSkel.Skeleton.Define(stage, "/Rig/Skel")
    skel.CreateJointsAttr(jpaths)
    skel.CreateBindTransformsAttr(u.Vt.Matrix4dArray([_gf(u, bind_w[ni]) for ni in order]))
    skel.CreateRestTransformsAttr(u.Vt.Matrix4dArray([_gf(u, _scaled(local_matrix(nodes[ni]), f)) for ni in order]))
    report.joints = len(order)
    skel_path = skel.GetPath()

    looks = _Looks(u, stage, doc, buffers, src, tex_dir, tex_rel, report)
    taken = {"Skel", "Looks"}
    u.UsdGeom.Scope.Define(stage, "/Rig/Looks")
    from pxr import UsdShade

    def material(mesh_prim, pr):
        if pr is not None and pr.material >= 0:
            UsdShade.MaterialBindingAPI.Apply(mesh_prim).Bind(looks.material(pr.material, "/Rig/Looks"))

    def rigid(ni, W_pts):
        """joint index and geomBindTransform binding points (in space W_pts) to node ni's joint."""
        j = index_of[ni]
        G = bind_w[ni] @ np.linalg.inv(_scaled(world[ni], f)) @ W_pts
        return j, G

    # the rig's meshes, as a rig
    D, shapes = rig_shapes(rig)
    matched = _rig_parts(scene, rig)
    prim_of: list[tuple[str, int]] = []  # (mesh prim path, glTF mesh index)
    used = {id(pr) for pr in matched.values() if pr is not None}
    part_prims = prim_names(u, [pt.name for pt in rig.parts], taken)
    all_names: list[str] = list(rig.names) + [c.name for c in rig.combinations]
    defaults: dict[str, float] = {}
    for part, prim in zip(rig.parts, part_prims):
        mpath = f"/Rig/{prim}"
        _mesh(u, stage, mpath, rig, part, D, shapes, skel_path, "auto", False, None)
        mp = stage.GetPrimAtPath(mpath)
        pr = matched[part.name]
        report.meshes.append(part.name)
        if pr is not None:
            prim_of.append((mpath, pr.mesh))
        if pr is None:
            report.dropped.append(f"the skin and normals of {part.name} (its vertices are blendrig's own welded "
                                  "set, not the primitive's)")
            continue
        # the reader placed the part by its node, or left a skinned one in its bind space (glTF §3.7.3)
        W = np.eye(4) if pr.skin is not None else _scaled(world[pr.node], f)
        mesh = u.UsdGeom.Mesh(mp)
        if pr.normals is not None:
            mesh.CreateNormalsAttr(_vec3f(u, _normals_world(pr.normals, W[:3, :3])))
            mesh.SetNormalsInterpolation(u.UsdGeom.Tokens.vertex)
            if pr.normal_targets is not None:
                _normal_offsets(u, stage, mp, pr, W[:3, :3])
        if pr.skin is not None:
            ji, jw = _skin_of(pr, scene, index_of, f)
            _bind_skin(u, mp, skel_path, ji, jw, np.linalg.inv(W))
            report.skinned.append(part.name)
        else:
            j, G = rigid(pr.node, np.eye(4))
            _bind_skin(u, mp, skel_path, np.full((pr.positions.shape[0], 1), j), np.ones((pr.positions.shape[0], 1)), G)
        material(mp, pr)

    # every other mesh of the scene, as it is
    others = [pr for pr in scene.primitives if id(pr) not in used]
    other_prims = prim_names(u, [pr.name for pr in others], taken)
    for pr, prim in zip(others, other_prims):
        mpath = f"/Rig/{prim}"
        mesh = u.UsdGeom.Mesh.Define(stage, mpath)
        V = pr.positions.shape[0]
        mesh.CreatePointsAttr(_vec3f(u, pr.positions * f))
        mesh.CreateFaceVertexCountsAttr(u.Vt.IntArray.FromNumpy(np.full(pr.faces.shape[0], 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(u.Vt.IntArray.FromNumpy(np.ascontiguousarray(pr.faces.reshape(-1), dtype=np.int32)))
        mesh.CreateSubdivisionSchemeAttr("none")
        mesh.CreateDoubleSidedAttr(bool(pr.material >= 0 and doc["materials"][pr.material].get("doubleSided", False)))
        if pr.normals is not None:
            mesh.CreateNormalsAttr(_vec3f(u, pr.normals))
            mesh.SetNormalsInterpolation(u.UsdGeom.Tokens.vertex)
        if pr.uvs is not None:
            st = u.UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", u.Sdf.ValueTypeNames.TexCoord2fArray,
                                                           u.UsdGeom.Tokens.vertex)
            st.Set(u.Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(
                np.stack([pr.uvs[:, 0], 1.0 - pr.uvs[:, 1]], axis=1), dtype=np.float32)))
        if pr.skin is not None:
            ji, jw = _skin_of(pr, scene, index_of, f)
            b = _bind_skin(u, mesh.GetPrim(), skel_path, ji, jw, np.eye(4))
            report.skinned.append(pr.name)
        else:
            j, G = rigid(pr.node, _scaled(world[pr.node], f))
            b = _bind_skin(u, mesh.GetPrim(), skel_path, np.full((V, 1), j), np.ones((V, 1)), G)
        channels, targets, seen, bs_taken = [], [], set(), set()
        for k, name in enumerate(pr.target_names):
            name = report.renames.get(str(name), str(name))
            if name in seen or k >= pr.targets.shape[0]:
                continue
            seen.add(name)
            d = pr.targets[k] * f
            nd = None if pr.normal_targets is None else pr.normal_targets[k]
            moved = (d != 0).any(axis=1) | ((nd != 0).any(axis=1) if nd is not None else False)
            if not moved.any():
                continue
            sname = prim_names(u, [name], bs_taken)[0]
            _shape(u, stage, f"{mpath}/{sname}", d.astype(np.float32), [],
                   None if nd is None else [nd.astype(np.float32)], "auto", moved)
            channels.append(name)
            targets.append(f"{mpath}/{sname}")
            if name not in all_names:
                all_names.append(name)
                if pr.weights.size > k and pr.weights[k]:
                    defaults[name] = float(pr.weights[k])
        if channels:
            b.CreateBlendShapesAttr(channels)
            b.CreateBlendShapeTargetsRel().SetTargets(targets)
        material(mesh.GetPrim(), pr)
        report.meshes.append(pr.name)
        prim_of.append((mpath, pr.mesh))

    _hold_eye_shapes(u, stage, src, bind, animation, prim_of, report)
    doc_json = _rig_document(rig, [f"/Rig/{x}" for x in part_prims])
    doc_json["scene"] = {"source": src.name, "meshes": report.meshes}
    root.GetPrim().SetCustomData({"blendrig": {"json": json.dumps(doc_json)}})
    for i, why in sorted(looks.dropped_images.items()):
        name = doc["images"][i].get("name") or f"images[{i}]"
        report.dropped.append(f"texture {name} ({why}; its material keeps its colour)")
    _cameras(u, stage, doc, world, f, taken, report)
    _unkept_attributes(doc, report)
    _unkept_rig(rig, report)
    ext = doc.get("extensionsUsed") or []
    lights = [e for e in ext if "lights" in e]
    if lights:
        report.dropped.append("lights (" + ", ".join(lights) + ")")
    if animation is not None:
        _animate(u, stage, skel, rig, animation, all_names, defaults, doc, src, bind, fps, key_tol, order,
                 jpaths, f, report)
        n_anims = len(doc.get("animations") or [])
        if own_take and n_anims > 1:
            report.notes.append(f"the {n_anims} animations of {src.name} are written as one take")
    return stage


def _unkept_attributes(doc, report) -> None:
    """Name the vertex attributes no mesh here carries over: vertex colours, a second UV set,
    skin influences past the fourth."""
    what: dict[str, list] = {}
    for mi, m in enumerate(doc.get("meshes") or []):
        label = m.get("name") or f"meshes[{mi}]"
        for prim in m.get("primitives") or []:
            for key in (prim.get("attributes") or {}):
                if (key.startswith(("COLOR_", "JOINTS_", "WEIGHTS_")) and not key.endswith("_0")) \
                        or key.startswith("COLOR_") or (key.startswith("TEXCOORD_") and key != "TEXCOORD_0"):
                    what.setdefault(key, [])
                    if label not in what[key]:
                        what[key].append(label)
    for key, meshes in sorted(what.items()):
        kind = ("vertex colours" if key.startswith("COLOR_") else "skin influences past the fourth"
                if key.startswith(("JOINTS_", "WEIGHTS_")) else "a second UV set")
        report.dropped.append(f"{kind} ({key}) of {', '.join(meshes[:3])}{' ...' if len(meshes) > 3 else ''}")


def _cameras(u, stage, doc, world, f, taken, report) -> None:
    """glTF cameras as UsdGeom.Camera prims at their nodes' places (apertures in tenths of a unit)."""
    cams = doc.get("cameras") or []
    for ni, node in enumerate(doc.get("nodes", []) or []):
        ci = node.get("camera")
        if not (isinstance(ci, int) and 0 <= ci < len(cams)):
            continue
        c = cams[ci]
        name = prim_names(u, [node.get("name") or c.get("name") or f"camera_{ci}"], taken)[0]
        cam = u.UsdGeom.Camera.Define(stage, f"/Rig/{name}")
        cam.AddTransformOp().Set(_gf(u, _scaled(world[ni], f)))
        if c.get("type") == "orthographic":
            o = c.get("orthographic") or {}
            cam.CreateProjectionAttr("orthographic")
            cam.CreateHorizontalApertureAttr(float(20 * o.get("xmag", 1.0) * f))
            cam.CreateVerticalApertureAttr(float(20 * o.get("ymag", 1.0) * f))
            near, far = o.get("znear", 0.01), o.get("zfar", 100.0)
        else:
            pc = c.get("perspective") or {}
            va = 20.955
            cam.CreateProjectionAttr("perspective")
            cam.CreateVerticalApertureAttr(va)
            cam.CreateHorizontalApertureAttr(float(va * pc.get("aspectRatio", 1.0)))
            cam.CreateFocalLengthAttr(float(0.5 * va / np.tan(0.5 * float(pc.get("yfov", 0.8)))))
            near, far = pc.get("znear", 0.01), pc.get("zfar", 1e6)
        cam.CreateClippingRangeAttr(u.Gf.Vec2f(float(near) * f, float(far if far is not None else 1e6) * f))
        report.cameras.append(name)


def _hold_eye_shapes(u, stage, src, bind, animation, prim_of, report) -> None:
    """``--bind eyes=joints``: the eye joints turn the eyes, so the eye meshes lose the eye-look
    shapes that turn them too (the take's weights drive the face's own eye-look shapes still)."""
    from ...animation.rotations import motion_groups
    from ..gltf.motion import eye_mode, eye_shape_targets

    if animation is None or eye_mode(bind) != "joints":
        return
    if not {"LeftEye", "RightEye"} & set(motion_groups(animation.channels)):
        return
    held = eye_shape_targets(src)
    for mpath, mi in prim_of:
        names = held.get(mi)
        if not names:
            continue
        b = u.UsdSkel.BindingAPI(stage.GetPrimAtPath(mpath))
        shapes = [str(n) for n in (b.GetBlendShapesAttr().Get() or [])]
        targets = list(b.GetBlendShapeTargetsRel().GetTargets())
        keep = [k for k, n in enumerate(shapes) if n not in names]
        for k in range(len(shapes)):
            if k not in keep:
                stage.RemovePrim(targets[k])
        b.GetBlendShapesAttr().Set([shapes[k] for k in keep])
        b.GetBlendShapeTargetsRel().SetTargets([targets[k] for k in keep])
        report.notes.append(f"{mpath.rsplit('/', 1)[-1]}: its eye-look shapes are left out (--bind eyes=joints: "
                            "the eye joint turns it)")


def _normal_offsets(u, stage, mesh_prim, pr, L):
    """normalOffsets of the rig part's BlendShapes from the primitive's NORMAL targets."""
    b = u.UsdSkel.BindingAPI(mesh_prim)
    names = [str(n) for n in (b.GetBlendShapesAttr().Get() or [])]
    rel = b.GetBlendShapeTargetsRel()
    n0 = pr.normals
    for name, tp in zip(names, rel.GetTargets() if rel else []):
        if name not in pr.target_names:
            continue
        k = list(pr.target_names).index(name)
        nd = _normals_world(n0 + pr.normal_targets[k], L) - _normals_world(n0, L)
        bs = u.UsdSkel.BlendShape(stage.GetPrimAtPath(tp))
        idx = bs.GetPointIndicesAttr().Get()
        sel = nd if idx is None else nd[np.asarray(idx, dtype=np.int64)]
        if bs.GetInbetweens():
            continue  # in-betweens would need their own normal offsets: the points carry the shape
        bs.CreateNormalOffsetsAttr(u.Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(sel, dtype=np.float32)))


def _animate(u, stage, skel, rig, animation, all_names, defaults, doc, src, bind, fps, key_tol, order, jpaths, f,
             report):
    from ..gltf.motion import posed_nodes, take_tracks
    from .anim import rig_curves, write_animation

    t, values, extra, interp = rig_curves(rig, animation, key_tol)
    extra_cols = np.array([[defaults.get(n, 0.0) for n in all_names[values.shape[1]:]]] * len(t)).reshape(len(t), -1)
    values = np.concatenate([values, extra_cols], axis=1)
    anim = write_animation(u, stage, "/Rig/Skel/Anim", all_names, t, values, extra,
                           {"interpolation": interp, "derived": [c.name for c in rig.combinations]
                            + all_names[len(rig.names) + len(rig.combinations):]},
                           fps, key_times=animation.times)
    u.UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    report.frames = len(t)
    tracks, notes = take_tracks(doc, extra, bind, src) if extra else ({}, [])
    report.notes.extend(notes)
    driven = _driven_rotations(doc, rig, values, order)
    tracked = [ni for ni in order if ni in tracks or ni in driven]
    if driven:
        report.notes.append(f"the take turns {', '.join(jpaths[order.index(ni)].rsplit('/', 1)[-1] for ni in driven)} "
                            "by its driver, baked into the animation (USD keeps the turn, not the rule)")
    if not tracked:
        return
    rate = stage.GetTimeCodesPerSecond()
    sa = u.UsdSkel.Animation(anim.GetPrim())
    sa.CreateJointsAttr([jpaths[order.index(ni)] for ni in tracked])
    ta, ra, sc = sa.CreateTranslationsAttr(), sa.CreateRotationsAttr(), sa.CreateScalesAttr()
    for i, tc in enumerate((np.asarray(t) * rate).tolist()):
        posed = posed_nodes(doc, tracks, i) if tracks else doc.get("nodes") or []
        tr, ro, sca = [], [], []
        for ni in tracked:
            n = posed[ni]
            tr.append(np.asarray(n.get("translation", [0, 0, 0]), float) * f)
            q = driven[ni][i] if ni in driven else np.asarray(n.get("rotation", [0, 0, 0, 1]), float)
            ro.append(q / (np.linalg.norm(q) or 1.0))
            sca.append(np.asarray(n.get("scale", [1, 1, 1]), float))
        ta.Set(u.Vt.Vec3fArray.FromNumpy(np.asarray(tr, np.float32)), tc)
        ra.Set(u.Vt.QuatfArray([u.Gf.Quatf(float(q[3]), float(q[0]), float(q[1]), float(q[2])) for q in ro]), tc)
        sc.Set(u.Vt.Vec3hArray([u.Gf.Vec3h(*[float(x) for x in s]) for s in sca]), tc)
    report.animated_joints = [jpaths[order.index(ni)].rsplit("/", 1)[-1] for ni in tracked]


def _driven_rotations(doc: dict, rig: Rig, values: np.ndarray, order: list[int]) -> dict[int, np.ndarray]:
    """{node: (T', 4) glTF rotations} of the joints a take's weights turn through the file's
    joint drivers (a hybrid jaw: its rest rotation times its driver's turn, as
    :func:`blendrig.io.gltf.skin.write_joint_channels` bakes them into a glb take); ``values``
    holds the rig's slider weights first (see :func:`blendrig.io.usd.anim.rig_curves`)."""
    from ..gltf.skin import joint_drivers, joint_rotations

    nodes = doc.get("nodes") or []
    out = {}
    for ni, d in joint_drivers(nodes).items():
        if ni in order and d["target"] in rig.names and not rig.muted[rig.index(d["target"])]:
            out[ni] = joint_rotations(nodes[ni], d, values[:, rig.index(d["target"])])
    return out


def write_take_usd(path, rig: Rig, animation, *, source=None, bind=None, fps: float | None = None) -> list[str]:
    """Write a take on its rig as USD, the way every command that writes glb writes it: the whole
    scene of ``source`` when it is a .glb/.gltf (:func:`write_usd_scene`: every mesh, material,
    skin, and the take's weights and head/eye joints), else the rig with the take
    (:func:`blendrig.io.usd.write_usd`: weights, the channels as ``blendrig:channel:*``).
    Returns the lines to print: what USD cannot hold, what the head and eyes could not drive."""
    from . import write_usd

    src = None if source is None else Path(source)
    if src is not None and src.suffix.lower() in (".glb", ".gltf") and src.is_file():
        rep = write_usd_scene(src, path, rig=rig, animation=animation, bind=bind, fps=fps)
        lines = [rep.dropped_line()] if rep.dropped_line() else []
        return lines + [f"note: {n}" for n in rep.notes]
    write_usd(rig, path, animation=animation, fps=fps)
    lines = []
    if animation is not None and animation.channels:
        lines.append(f"note: {Path(path).name} holds the take's channels ({', '.join(list(animation.channels)[:4])}"
                     f"{' ...' if len(animation.channels) > 4 else ''}) as blendrig:channel:* attributes: the rig "
                     "has no head or eye joints to turn")
    return lines
