"""Render a whole glTF scene: every mesh, base-colour textures and material colours, skinned
meshes posed by their skeleton, head and eye nodes posed by a take (import from
``blendrig.render``).

The camera frames the face by default: the box of the meshes with morph targets (all meshes
when none has any), over every frame shown, so a full-body avatar shows its face. ``up`` turns a
model whose up axis is not +y (a Z-up export, a scan in a camera's y-down frame) upright:

==========  ===============  ==============================
``up``      front (toward     e.g.
            the camera)
==========  ===============  ==============================
``+y``      +z               glTF (always), ICT, facecap
``-y``      −z               a scan in OpenCV camera space
``+z``      −y               Blender, 3ds Max exports
``-z``      +y
``+x``      +z
``-x``      +z
==========  ===============  ==============================
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import BlendrigError
from ..geometry import vertex_normals
from .camera import Camera
from .image import BASE_COLOR, LIGHT_CAMERA, SUPERSAMPLE, _check_size, _rgb
from .textured import downsample_u8, pack_textures, rasterize_alpha, shade_textured

__all__ = ["UP_AXES", "up_rotation", "assemble", "render_assembled", "render_scene", "scene_focus", "render_weights"]

UP_AXES = ("+y", "-y", "+z", "-z", "+x", "-x")
_ROT = {
    "+y": np.eye(3),
    "-y": np.diag([1.0, -1.0, -1.0]),                          # 180° about x
    "+z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),      # z -> y, -y -> z
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),      # -z -> y, y -> z
    "+x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),      # x -> y (90° about z)
    "-x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),      # -x -> y (-90° about z)
}


def up_rotation(up: str) -> np.ndarray:
    """The rotation (3, 3) that stands a model with up axis ``up`` upright (+y up, front +z)."""
    key = up if up.startswith(("+", "-")) else "+" + up
    if key not in _ROT:
        raise BlendrigError(f"up must be one of {', '.join(UP_AXES)} (or x, y, z); got {up!r}")
    return _ROT[key]


def assemble(scene, posed, *, up: str = "+y", front: str = "+z") -> dict:
    """One triangle soup of every posed primitive: positions, normals (authored, else computed),
    uvs, faces, a material per face, which faces are single-sided (``face_cull``: glTF culls
    their back, and a mirroring node flips their winding) and ``focus`` (vertices of meshes with
    morph targets). ``front``: the way the model faces, "+z" (glTF) or "-z" (a VRM 0.x avatar,
    turned 180° about y so that the views name the same sides)."""
    from ..io.gltf.nodes import world_matrices

    if front not in ("+z", "-z"):
        raise BlendrigError(f"front must be '+z' or '-z'; got {front!r}")
    R = up_rotation(up) @ (np.diag([-1.0, 1.0, -1.0]) if front == "-z" else np.eye(3))
    world, _ = world_matrices(scene.doc.get("nodes", []) or [], scene.doc, scene.path)
    P, N, U, F, FM, CULL, focus = [], [], [], [], [], [], []
    base = 0
    n_mat = len(scene.materials)
    for pr, (pos, nrm) in zip(scene.primitives, posed):
        if nrm is None:
            nrm = vertex_normals(pos, pr.faces)
        P.append(pos @ R.T)
        N.append(nrm @ R.T)
        U.append(pr.uvs if pr.uvs is not None else np.zeros((len(pos), 2)))
        F.append(pr.faces + base)
        FM.append(np.full(len(pr.faces), pr.material if pr.material >= 0 else n_mat, np.int64))
        single = pr.material >= 0 and not scene.materials[pr.material].double_sided
        mirrored = pr.skin is None and np.linalg.det(world[pr.node][:3, :3]) < 0
        CULL.append(np.full(len(pr.faces), (-1.0 if mirrored else 1.0) if single else 0.0))
        focus.append(np.full(len(pos), bool(pr.target_names)))
        base += len(pos)
    colors = np.array([m.color for m in scene.materials] + [list(BASE_COLOR) + [1.0]], dtype=np.float64).reshape(-1, 4)
    usable = [img is not None for img in scene.images]
    index = np.cumsum(usable) - 1
    tex = np.array([index[m.texture] if m.texture >= 0 and usable[m.texture] else -1 for m in scene.materials] + [-1], np.int64)
    cut = np.array([(m.cutoff if m.alpha_mode == "MASK" else 0.5 if m.alpha_mode == "BLEND" else 0.0)
                    for m in scene.materials] + [0.0])
    flat, table = pack_textures([img for img in scene.images if img is not None])
    cat = lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape)  # noqa: E731
    return {"positions": cat(P, (0, 3)), "normals": cat(N, (0, 3)), "uvs": cat(U, (0, 2)),
            "faces": cat(F, (0, 3)).astype(np.int64), "face_mat": cat(FM, (0,)).astype(np.int64),
            "face_cull": cat(CULL, (0,)),
            "focus": cat(focus, (0,)).astype(bool), "colors": colors, "tex": tex, "cut": cut,
            "flat": flat, "table": table}


def scene_focus(frames: Sequence[dict]) -> np.ndarray:
    """The points a default camera frames: the morph meshes' vertices of every frame (else all)."""
    pts = [a["positions"][a["focus"]] if a["focus"].any() else a["positions"] for a in frames]
    return np.concatenate(pts)


def render_assembled(a: dict, camera: Camera, *, size=(512, 512), background=(1.0, 1.0, 1.0),
                     ambient: float = 0.25, specular: float = 0.12) -> np.ndarray:
    """Render an :func:`assemble` result with ``camera``: (H, W, 3) uint8."""
    width, height = _check_size(size)
    s = SUPERSAMPLE
    W, H = width * s, height * s
    p = a["positions"]
    sx, sy, zkey, w, ok = camera.project(p, W, H)
    face_id, bary = rasterize_alpha(sx, sy, zkey, ok, w, a["faces"], a["face_mat"], a["uvs"], a["tex"],
                                    a["colors"], a["cut"], a["flat"], a["table"], H, W, a.get("face_cull"))
    right, upv, back = camera.axes()
    light = np.asarray(LIGHT_CAMERA) @ np.stack([right, upv, back])
    light /= np.linalg.norm(light)
    img = shade_textured(face_id, bary, p, a["faces"], w, a["normals"], a["uvs"], a["face_mat"], a["tex"],
                         a["colors"], a["flat"], a["table"], eye=np.asarray(camera.eye), light=light,
                         orthographic_dir=back if camera.projection == "orthographic" else None,
                         ambient=ambient, specular=specular, shininess=24,
                         background=_rgb(background, "background"))
    return downsample_u8(img, s)


def render_scene(scene, weights: Sequence[dict] | None = None, nodes: Sequence | None = None, *,
                 view: str = "front", up: str = "+y", size=(512, 512), titles=None, columns=None,
                 camera: Camera | None = None, background=(1.0, 1.0, 1.0), front: str = "+z") -> np.ndarray:
    """A still (one frame) or a contact sheet of a :class:`~blendrig.io.gltf.scene.Scene`.

    Parameters
    ----------
    scene : Scene
        From :func:`blendrig.io.gltf.scene.load_scene`.
    weights : list of dict, optional
        Per frame, morph weights by target name (default: one frame at the file's own weights).
    nodes : list, optional
        Per frame, a posed node list (:func:`blendrig.io.gltf.motion.posed_nodes`) or None.
    view, up : camera direction preset, and the model's up axis (see the module docstring).
    size : (width, height) of one frame in pixels.
    titles, columns : the contact sheet's tile titles and columns (several frames).
    camera : Camera, optional
        Default: fitted to the face of every frame (:func:`scene_focus`).
    front : "+z" (glTF, default) or "-z" (a VRM 0.x avatar faces -z)
    """
    from ..io.gltf.scene import pose_scene
    from .compose import compose

    weights = list(weights) if weights is not None else [None]
    nodes = list(nodes) if nodes is not None else [None] * len(weights)
    if len(nodes) != len(weights):
        raise BlendrigError(f"nodes must have one entry per frame ({len(weights)}); got {len(nodes)}")
    width, height = _check_size(size)
    frames = [assemble(scene, pose_scene(scene, w, n), up=up, front=front) for w, n in zip(weights, nodes)]
    if not frames[0]["faces"].size:
        raise BlendrigError(f"{scene.path}: nothing to render (no triangle meshes)")
    if camera is None:
        camera = Camera.fit(scene_focus(frames), view, aspect=width / height, margin=0.12)
    tiles = [render_assembled(a, camera, size=(width, height), background=background) for a in frames]
    if len(tiles) == 1 and not titles:
        return tiles[0]
    ncols = columns or int(np.ceil(np.sqrt(len(tiles))))
    return compose(tiles, min(ncols, len(tiles)), titles=titles, background=np.asarray(_rgb(background, "background")))


def render_weights(rig, weights, titles=None, path=None, *, view: str = "front", size: int = 512,
                   shading: str = "smooth", columns: int | None = None, up: str = "+y"):
    """The rig under weights (K,) as a still, or (N, K) as a contact sheet with ``titles``, all
    framed by one camera (so motion reads as motion across the sheet); written to ``path``
    (.png, .jpg, .jpeg) when given (the path is returned), else the image array."""
    from ..evaluate import evaluate
    from .compose import render_grid
    from .image import render_image, save_image

    frames = evaluate(rig, np.atleast_2d(weights)) @ up_rotation(up).T
    camera = Camera.fit(frames, view)
    if frames.shape[0] == 1 and not titles:
        image = render_image(frames[0], rig.faces, camera=camera, size=(size, size), shading=shading)
    else:
        image = render_grid(frames, rig.faces, titles=titles, camera=camera, ncols=columns,
                            tile_size=(size, size), shading=shading)
    return image if path is None else save_image(image, path)
