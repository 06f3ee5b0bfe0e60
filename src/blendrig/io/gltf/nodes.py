"""The glTF node hierarchy: local TRS / matrix transforms and world matrices."""

from __future__ import annotations

import numpy as np

from ...errors import FormatError

__all__ = ["node_parents", "world_matrices", "local_matrix", "quaternion_matrix", "numbers"]


def _children(nodes: list, i: int, path) -> list[int]:
    ch = nodes[i].get("children", [])
    if not isinstance(ch, list) or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c < len(nodes) for c in ch):
        raise FormatError(path, f"nodes[{i}].children must list node indices in 0..{len(nodes) - 1}; got {ch!r}")
    return ch


def node_parents(nodes: list, path=None) -> dict[int, int]:
    """{child: parent}; a node with two parents is a FormatError."""
    parents: dict[int, int] = {}
    for i in range(len(nodes)):
        for c in _children(nodes, i, path):
            if c in parents or c == i:
                raise FormatError(path, f"nodes[{c}] has more than one parent (or is its own child)")
            parents[c] = i
    return parents


def quaternion_matrix(q) -> np.ndarray:
    """3×3 rotation of a unit quaternion (x, y, z, w) — glTF's order."""
    x, y, z, w = q / (np.linalg.norm(q) or 1.0)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def numbers(v, n: int | None, where: str, path) -> np.ndarray:
    """``v`` as a (n,) float array of finite numbers (any length when n is None), else FormatError."""
    ok = isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    a = np.asarray(v, dtype=np.float64) if ok else np.zeros(0)
    if not ok or (n is not None and a.shape != (n,)) or not np.isfinite(a).all():
        raise FormatError(path, f"{where} must be {n if n is not None else 'a list of'} finite numbers; got {str(v)[:80]}")
    return a


def _vec(node: dict, key: str, n: int, default, where: str, path) -> np.ndarray:
    return numbers(node.get(key, default), n, f"{where}.{key}", path)


def local_matrix(node: dict, where: str = "node", path=None) -> np.ndarray:
    """The node's 4×4 local transform: ``matrix`` (column-major) or T · R · S."""
    if "matrix" in node:
        return _vec(node, "matrix", 16, None, where, path).reshape(4, 4).T
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(_vec(node, "rotation", 4, [0, 0, 0, 1], where, path)) * _vec(node, "scale", 3, [1, 1, 1], where, path)
    m[:3, 3] = _vec(node, "translation", 3, [0, 0, 0], where, path)
    return m


def mesh_placement(nodes: list, world: dict, i: int) -> np.ndarray:
    """The matrix that places node ``i``'s mesh in the model: its world matrix, or the identity
    for a skinned mesh, whose node transform glTF 2.0 (§3.7.3) says to ignore: its vertices are
    in the space its inverse bind matrices expect, and only the joints move them."""
    skin = nodes[i].get("skin") if isinstance(nodes[i], dict) else None
    if isinstance(skin, int) and not isinstance(skin, bool):
        return np.eye(4)
    return world[i]


def world_matrices(nodes: list, doc: dict, path=None) -> tuple[dict[int, np.ndarray], dict[int, int]]:
    """World matrices of all nodes, and for each mesh the first node that instances it.

    Nodes are walked depth-first from the default scene's roots, then from any other root, so
    a mesh shown by the scene gets the scene's node.
    """
    parents = node_parents(nodes, path)
    n_meshes = len(doc.get("meshes") or []) if isinstance(doc.get("meshes"), list) else 0
    for i, node in enumerate(nodes):
        mi = node.get("mesh")
        if mi is not None and (isinstance(mi, bool) or not isinstance(mi, int) or not 0 <= mi < n_meshes):
            raise FormatError(path, f"nodes[{i}].mesh is {mi!r}, but the file has {n_meshes} meshes "
                                    f"(meshes[0..{n_meshes - 1}])" if n_meshes else f"nodes[{i}].mesh is {mi!r}, but the file has no meshes")
    roots: list[int] = []
    scenes = doc.get("scenes")
    if isinstance(scenes, list) and scenes:
        s = doc.get("scene", 0)
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < len(scenes) or not isinstance(scenes[s], dict):
            raise FormatError(path, f"scene must index scenes (0..{len(scenes) - 1}); got {s!r}")
        sn = scenes[s].get("nodes", [])
        if not isinstance(sn, list) or not all(isinstance(r, int) and not isinstance(r, bool) and 0 <= r < len(nodes) for r in sn):
            raise FormatError(path, f"scenes[{s}].nodes must list node indices; got {sn!r}")
        roots = [r for r in sn if r not in parents]
    roots += [i for i in range(len(nodes)) if i not in parents and i not in roots]
    world: dict[int, np.ndarray] = {}
    mesh_node: dict[int, int] = {}
    stack = [(r, np.eye(4)) for r in reversed(roots)]
    while stack:
        i, parent = stack.pop()
        if i in world:
            continue
        world[i] = parent @ local_matrix(nodes[i], f"nodes[{i}]", path)
        mi = nodes[i].get("mesh")
        if isinstance(mi, int) and not isinstance(mi, bool) and mi not in mesh_node:
            mesh_node[mi] = i
        stack.extend((c, world[i]) for c in reversed(_children(nodes, i, path)))
    return world, mesh_node
