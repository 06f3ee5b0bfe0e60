"""Non-rigid registration of a source neutral onto a target mesh of another topology, and the
triangle correspondence deformation transfer needs (Sumner & Popović 2004 §5).

1. A similarity from the marker pairs (Umeyama's closed form) puts the source on the target.
2. Iterative closest points with a smoothness term: per-vertex displacements ``d`` minimize
   ``alpha * sum_edges |d_i - d_j|^2 + sum_data |x_i + d_i - c_i|^2 + beta * sum_markers |x_m + d_m - y_m|^2``
   (c_i the closest target point, kept only where it is inside the target's outline, near,
   and facing the same way), with ``alpha`` lowered step by step (stiff first, then closer).
3. Each target triangle copies the registered source triangle nearest its centroid that faces
   the same way; each target vertex gets its closest point on the registered source.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from ..errors import BlendrigError, ShapeError
from ..geometry import face_normals, vertex_normals
from ..solve.rigid import procrustes
from .correspondence import MIN_MARKERS, Correspondence
from .gradients import components

__all__ = ["similarity_from_markers", "register", "correspond", "units_from_scale"]

# stiffness schedule (edge weight against unit data weights), stiff to loose
STIFFNESS = (30.0, 10.0, 3.0, 1.0, 0.5)
ITERATIONS_PER_STIFFNESS = 2
MARKER_WEIGHT = 100.0  # "strong" constraints: markers pull a hundred times a data point
# target surface samples per triangle edge (corners, edge midpoints, centre): coarse, for the
# nearest-triangle search only; the closest point itself is exact on those triangles
SAMPLES = 2


def units_from_scale(source_units: str | None, scale: float) -> str | None:
    """The units a target is in, from the scale that maps a source in ``source_units`` onto it
    (a registration's similarity, or the ratio of the two faces' sizes): the unit of m, cm, mm
    whose ratio to the source's is nearest ``scale`` (in log scale), when that is within a factor
    of 3 of it; otherwise (or when the source's units are unknown) the source's units.

    >>> units_from_scale("m", 1000.0), units_from_scale("m", 1.3), units_from_scale("cm", 10.0)
    ('mm', 'm', 'mm')
    """
    from ..rig import UNITS

    if source_units not in UNITS or not (np.isfinite(scale) and scale > 0):
        return source_units
    ratios = {u: UNITS[source_units] / m for u, m in UNITS.items()}  # numbers per source number
    best = min(ratios, key=lambda u: abs(np.log10(scale / ratios[u])))
    return best if abs(np.log10(scale / ratios[best])) < np.log10(3.0) else source_units


def similarity_from_markers(P, Q):
    """``(s, R, t)`` with ``Q ≈ s R P + t`` in least squares (Umeyama 1991, through
    :func:`blendrig.solve.rigid.procrustes`; markers that all coincide keep scale 1)."""
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    spread = len(P) > 0 and bool(((P - P.mean(0)) ** 2).sum() > 0)
    H = procrustes(P, Q, scale=spread)
    return float(H.scale), np.array(H.rotation), np.array(H.translation)


def _normals(pos, faces):
    """(unit face normals (M, 3), unit vertex normals (V, 3)) from :mod:`blendrig.geometry`."""
    n = face_normals(pos, faces)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300), vertex_normals(pos, faces)


def _surface_samples(pos, faces, n=SAMPLES):
    """Points on every triangle (barycentric grid), their triangle, and whether it touches the
    outline (a triangle with a boundary edge)."""
    ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
    bary = np.array([(i / n, j / n, 1 - (i + j) / n) for i, j in ij])
    pts = np.einsum("sc,mcd->msd", bary, pos[faces]).reshape(-1, 3)
    tri = np.repeat(np.arange(len(faces)), len(bary))
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, inv, count = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    boundary_edge = (count[inv.ravel()] == 1).reshape(3, -1).T
    return pts, tri, boundary_edge.any(axis=1)


def _closest(tree, samples, sample_tri, pos, faces, X, reach, k: int = 4):
    """Closest points of X on the target surface: the triangles of the ``k`` nearest samples,
    then the exact closest point on those. Returns (points, triangle, distance, found); points
    farther than ``reach`` from every sample are not found (their distance is inf)."""
    _, j = tree.query(X, k=k, distance_upper_bound=reach)
    found = j[:, 0] < len(samples)
    j = np.where(j < len(samples), j, j[:, :1])
    j = np.where(found[:, None], j, 0)
    tri, bary, dist = _closest_on_triangles(X, pos, faces, sample_tri[j])
    pts = np.einsum("vc,vcd->vd", bary, pos[faces[tri]])
    return pts, tri, np.where(found, dist, np.inf), found


def _edge_laplacian(V, faces):
    e = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    m = len(e)
    B = sp.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[np.arange(m), np.arange(m)], np.r_[e[:, 0], e[:, 1]])),
                      shape=(m, V))
    return (B.T @ B).tocsc()


def register(source_pos, source_faces, target_pos, target_faces, pairs):
    """The source neutral deformed onto the target: ``(positions (V, 3), info dict)``.

    ``pairs`` (P, 2): source and target vertex ids of the markers. ``info``: the similarity's
    scale, the marker RMS distance after the similarity and after registration, the RMS and 95th
    percentile distance of the fitted source vertices to the target surface, how many vertices
    were fitted, the target's size (bounding-box diagonal) for scale, the search reach, and
    ``registered`` (V,) bool: the vertices of the pieces that were registered."""
    src = np.asarray(source_pos, float)
    sf = np.asarray(source_faces, np.int64)
    tgt = np.asarray(target_pos, float)
    tf = np.asarray(target_faces, np.int64)
    pairs = np.asarray(pairs, np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or len(pairs) < MIN_MARKERS:
        raise BlendrigError(f"too few markers: {len(pairs)} pairs; at least {MIN_MARKERS} are needed")
    if pairs[:, 0].max() >= len(src) or pairs[:, 1].max() >= len(tgt) or pairs.min() < 0:
        raise BlendrigError(f"marker ids out of range: the source has {len(src)} vertices, the target {len(tgt)}")
    n_pieces = components(len(tgt), tf)[0]
    if n_pieces != 1:
        raise ShapeError(f"the target mesh is in {n_pieces} disconnected pieces; registration needs one "
                         "connected surface (transfer each piece on its own, or join them)")
    s, R, t = similarity_from_markers(src[pairs[:, 0]], tgt[pairs[:, 1]])
    # only the source pieces that hold a marker are registered (ICT's face and head, not its
    # teeth or eyeballs): the others keep the similarity
    _, label = components(len(src), sf)
    keep = np.isin(label, np.unique(label[pairs[:, 0]]))
    ids = np.flatnonzero(keep)
    new = np.full(len(src), -1)
    new[ids] = np.arange(len(ids))
    sub_faces = new[sf[keep[sf].all(axis=1)]]
    X_all = src @ (s * R).T + t
    X_sub, info = _register_piece(X_all[ids], sub_faces, tgt, tf, new[pairs[:, 0]], tgt[pairs[:, 1]], s, R)
    X_all[ids] = X_sub
    info["registered"] = keep
    return X_all, info


def _register_piece(X0, sf, tgt, tf, marker_ids, Y, s, R):
    """ICP with stiffness annealing of the similarity-aligned source X0 (see the module
    docstring); markers ``marker_ids`` (vertex ids of X0) go to ``Y``."""
    pairs = np.stack([marker_ids, np.zeros_like(marker_ids)], axis=1)
    V = len(X0)
    diag = float(np.linalg.norm(tgt.max(0) - tgt.min(0)))
    marker_rms0 = float(np.sqrt(((X0[pairs[:, 0]] - Y) ** 2).sum(1).mean()))
    samples, sample_tri, on_rim = _surface_samples(tgt, tf)
    tree = cKDTree(samples)
    tn, _ = _normals(tgt, tf)
    K = _edge_laplacian(V, sf)
    d = np.zeros_like(X0)
    reach = max(3.0 * marker_rms0, 0.05 * diag)
    for alpha in STIFFNESS:
        for _ in range(ITERATIONS_PER_STIFFNESS):
            X = X0 + d
            _, vn = _normals(X, sf)
            # the bound: a nearest-neighbour search from far away (the back of the head onto a
            # face mask) visits much of the tree; those points get no data term anyway
            target, tri, dist, found = _closest(tree, samples, sample_tri, tgt, tf, X, reach)
            ok = found & (dist < reach) & ~on_rim[tri] & (np.einsum("vi,vi->v", vn, tn[tri]) > 0.5)
            w = ok.astype(float)
            wm = np.zeros(V)
            np.add.at(wm, pairs[:, 0], MARKER_WEIGHT)
            goal = np.zeros_like(X0)
            goal[ok] = target[ok] - X0[ok]
            goal[pairs[:, 0]] = Y - X0[pairs[:, 0]]
            weight = np.where(wm > 0, wm, w)
            # 1e-6: pieces with no data and no marker (teeth, eyeballs far from the target) stay
            # where the similarity put them instead of making the system singular
            A = (alpha * K + sp.diags(weight + 1e-6)).tocsc()
            d = splu(A).solve(weight[:, None] * goal)
    X = X0 + d
    _, _, dist, _ = _closest(tree, samples, sample_tri, tgt, tf, X, reach)
    info = {"scale": s, "marker_rms_similarity": marker_rms0,
            "marker_rms": float(np.sqrt(((X[pairs[:, 0]] - Y) ** 2).sum(1).mean())),
            "surface_rms": float(np.sqrt(np.mean(dist[ok] ** 2))) if ok.any() else float("nan"),
            "surface_p95": float(np.percentile(dist[ok], 95)) if ok.any() else float("nan"),
            "fitted_vertices": int(ok.sum()), "target_diagonal": diag, "reach": reach, "rotation": R}
    return X, info


def _closest_on_triangles(points, pos, faces, cand):
    """For each point (n, 3) and its candidate triangles (n, c): the best triangle, barycentric
    coordinates of the closest point (projection onto the plane, clamped to the triangle) and
    its distance."""
    a, b, c = pos[faces[cand, 0]], pos[faces[cand, 1]], pos[faces[cand, 2]]  # (n, c, 3)
    p = points[:, None, :]
    e0, e1, ep = b - a, c - a, p - a
    d00 = np.einsum("ncd,ncd->nc", e0, e0)
    d01 = np.einsum("ncd,ncd->nc", e0, e1)
    d11 = np.einsum("ncd,ncd->nc", e1, e1)
    d20 = np.einsum("ncd,ncd->nc", ep, e0)
    d21 = np.einsum("ncd,ncd->nc", ep, e1)
    den = np.where(np.abs(d00 * d11 - d01 ** 2) > 1e-300, d00 * d11 - d01 ** 2, 1e-300)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1 - v - w, v, w], axis=-1), 0, None)
    bary /= np.maximum(bary.sum(-1, keepdims=True), 1e-300)
    q = bary[..., 0:1] * a + bary[..., 1:2] * b + bary[..., 2:3] * c
    dist = np.linalg.norm(q - p, axis=-1)
    best = np.argmin(dist, axis=1)
    r = np.arange(len(points))
    return cand[r, best], bary[r, best], dist[r, best]


def correspond(source_pos, source_faces, target_pos, target_faces, pairs, *, candidates: int = 12):
    """Register the source onto the target and build the :class:`Correspondence`:
    ``(correspondence, info)`` (``info`` as :func:`register`'s, plus the mean distance from the
    target vertices to their source points)."""
    sf = np.asarray(source_faces, np.int64)
    tf = np.asarray(target_faces, np.int64)
    tgt = np.asarray(target_pos, float)
    X, info = register(source_pos, sf, tgt, tf, pairs)
    fn, _ = _normals(X, sf)
    tn, _ = _normals(tgt, tf)
    # candidates: source triangles on the registered surface (all three corners near the target)
    bound = max(3 * info["surface_p95"], 1e-3 * info["target_diagonal"])
    samples, sample_tri, _ = _surface_samples(tgt, tf)
    dist_v = _closest(cKDTree(samples), samples, sample_tri, tgt, tf, X, info["reach"])[2]
    # only registered pieces: an eyeball left at the similarity may lie near the target's eye
    # (MediaPipe closes the eye with a sheet) but does not blink
    near = ((dist_v < bound) & info.pop("registered"))[sf].all(axis=1)
    pool = np.flatnonzero(near)
    if pool.size == 0:
        raise BlendrigError("registration left no source triangle near the target; check the marker pairs")
    cent = X[sf[pool]].mean(axis=1)
    tree = cKDTree(cent)
    k = min(candidates, pool.size)
    _, j = tree.query(tgt[tf].mean(axis=1), k=k)
    j = j.reshape(len(tf), k)
    facing = np.einsum("mkd,md->mk", fn[pool[j]], tn) > 0.3
    first = np.where(facing.any(axis=1), np.argmax(facing, axis=1), 0)
    triangles = pool[j[np.arange(len(tf)), first]]
    _, jv = tree.query(tgt, k=k)
    vt, bary, dv = _closest_on_triangles(tgt, X, sf, pool[jv.reshape(len(tgt), k)])
    R = info.pop("rotation")
    info["vertex_distance_mean"] = float(dv.mean())
    info["vertex_distance_max"] = float(dv.max())
    return Correspondence(triangles, vt, bary, R, len(X), len(sf)), info
