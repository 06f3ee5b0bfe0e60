"""Geodesic distances on a triangle mesh for SPLOCS' support maps (paper 001 §8.3;
Neumann et al. 2013).

* graph: shortest paths along the mesh edges (Dijkstra); they over-estimate the true geodesic
  by the zig-zag of the edge graph (up to ~8 % across a regular grid's diagonals);
* heat: the heat method (Crane, Weischedel & Wardetzky 2013): diffuse heat from the source for
  a short time t = h² (h the mean edge length), normalize its gradient to a unit field X, and
  recover the distance φ from the Poisson equation Δφ = ∇·X. Smooth, nearly isotropic; one
  sparse factorization serves every source.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..validate import as_array

__all__ = ["edge_graph", "geodesic_distances", "heat_distances", "Geodesics", "support_weights"]


def edge_graph(positions, faces):
    """The mesh's edges as a symmetric scipy CSR matrix of edge lengths (V, V)."""
    from scipy.sparse import coo_matrix

    P = as_array(positions, "positions", (None, 3))
    F = np.asarray(faces)
    if F.ndim != 2 or F.shape[1] != 3 or F.dtype.kind not in "iu":
        raise ShapeError(f"faces must be an (M, 3) integer array; got {F.shape} of {F.dtype}")
    if F.size and (F.min() < 0 or F.max() >= len(P)):
        raise BlendrigError(f"faces index vertices outside 0..{len(P) - 1}")
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = e[e[:, 0] != e[:, 1]]
    length = np.linalg.norm(P[e[:, 0]] - P[e[:, 1]], axis=1)
    # a zero-length edge would vanish from a sparse matrix: keep it connected
    length = np.maximum(length, 1e-12)
    V = len(P)
    g = coo_matrix((np.concatenate([length, length]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                          np.concatenate([e[:, 1], e[:, 0]]))), shape=(V, V))
    return g.tocsr()


def geodesic_distances(graph, sources, limit: float = np.inf) -> np.ndarray:
    """(S, V) edge-path distances from each source vertex (inf beyond ``limit`` or unreachable)."""
    from scipy.sparse.csgraph import dijkstra

    src = np.atleast_1d(np.asarray(sources, dtype=np.int64))
    return dijkstra(graph, directed=False, indices=src, limit=float(limit))


def support_weights(distances, d_min: float, d_max: float) -> np.ndarray:
    """SPLOCS' penalty weights Λ = clip((d − d_min) / (d_max − d_min), 0, 1): no penalty near
    the centre, the full penalty beyond d_max (the support maps of Neumann et al. 2013)."""
    if not (0 <= d_min < d_max):
        raise BlendrigError(f"need 0 <= d_min < d_max; got d_min={d_min!r}, d_max={d_max!r}")
    d = np.asarray(distances, dtype=np.float64)
    return np.clip((d - d_min) / (d_max - d_min), 0.0, 1.0)


def _cotan_parts(P: np.ndarray, F: np.ndarray):
    """Per-face corner cotangents (M, 3), doubled areas (M,), unit normals (M, 3)."""
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    n = np.cross(b - a, c - a)
    area2 = np.maximum(np.linalg.norm(n, axis=1), 1e-300)
    cot = np.empty((len(F), 3))
    for i, (p, q, r) in enumerate(((a, b, c), (b, c, a), (c, a, b))):
        u, v = q - p, r - p
        cot[:, i] = (u * v).sum(axis=1) / area2  # cot of the angle at corner i: (u·v) / |u×v|
    return cot, area2, n / area2[:, None]


class Geodesics:
    """Distances from any vertex of one mesh, by ``method`` "heat" or "graph", with the
    factorizations made once and the rows of sources already asked for kept.

    Copies of a vertex (the same position: a glb splits vertices at UV seams and hard edges, a
    flat-shaded export gives every face its own) are one point of the surface here: distances
    run across the seam, and every copy gets its vertex's.

    ``geo(sources, limit=inf)`` -> (S, V) distances (inf where unreachable or beyond limit).
    """

    def __init__(self, positions, faces, method: str = "heat", *, t: float | None = None):
        from scipy.sparse import coo_matrix, diags
        from scipy.sparse.linalg import splu

        from ..validate import check_choice

        check_choice(method, "geodesic", ("heat", "graph"))
        P = as_array(positions, "positions", (None, 3))
        F = np.asarray(faces, dtype=np.int64)
        edge_graph(P, F)  # validates the faces
        # the welded mesh: one vertex per position (self.weld maps each vertex to its point)
        _, first, weld = np.unique(P, axis=0, return_index=True, return_inverse=True)
        self.weld = weld.reshape(-1)
        P, F = P[first], self.weld[F]
        self.method, self.P, self.F = method, P, F
        self.graph = edge_graph(P, F)  # its reach marks the pieces
        self._rows: dict[int, np.ndarray] = {}
        if method == "graph":
            return
        V = len(P)
        cot, area2, nrm = _cotan_parts(P, F)
        # cotangent Laplacian L (positive semidefinite) and lumped mass matrix M
        rows, cols, vals = [], [], []
        for i, (j, k) in enumerate(((1, 2), (2, 0), (0, 1))):  # the edge opposite corner i
            w = 0.5 * cot[:, i]
            rows += [F[:, j], F[:, k]]
            cols += [F[:, k], F[:, j]]
            vals += [-w, -w]
        L = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(V, V)).tocsr()
        L = L - diags(np.asarray(L.sum(axis=1)).ravel())
        mass = np.bincount(F.ravel(), weights=np.repeat(area2 / 6.0, 3), minlength=V)
        h = float(self.graph.data.mean()) if self.graph.nnz else 1.0
        tt = h * h if t is None else float(t)
        # a vertex of no face has no mass: a floor keeps both systems regular there
        mass = np.maximum(mass, 1e-12 * max(float(mass.mean()), 1e-300))
        self._heat = splu((diags(mass) + tt * L).tocsc())
        # L is singular (a constant on each piece of the mesh): a mass term 1e-9 of L's scale
        # fixes each piece's constant (phi is measured from its source after; pieces the
        # source does not reach are inf). Relative, not absolute: in metres a face's mass is
        # ~1e-5 and an absolute 1e-10 left pivots at round-off (a flat-shaded glb's mesh, every
        # face its own piece, factored as exactly singular)
        scale = float(np.abs(L.diagonal()).mean()) / float(mass.mean())
        self._poisson = splu((L + 1e-9 * scale * diags(mass)).tocsc())
        self._cot, self._area2, self._nrm = cot, area2, nrm

    def _heat_rows(self, src: list[int], reach: np.ndarray) -> np.ndarray:
        P, F = self.P, self.F
        V = len(P)
        if not hasattr(self, "_grad"):
            # per-face pieces that do not depend on the source: the gradient of a hat function
            # (N × e_i / 2A, e_i the edge opposite corner i) and the edges out of each corner
            e = (P[F[:, 2]] - P[F[:, 1]], P[F[:, 0]] - P[F[:, 2]], P[F[:, 1]] - P[F[:, 0]])
            self._grad = [np.cross(self._nrm, e[i]) / self._area2[:, None] for i in range(3)]
            self._corner = [(i, j, k, P[F[:, j]] - P[F[:, i]], P[F[:, k]] - P[F[:, i]])
                            for i, (j, k) in enumerate(((1, 2), (2, 0), (0, 1)))]
        delta = np.zeros((V, len(src)))
        delta[src, np.arange(len(src))] = 1.0
        U = self._heat.solve(delta)  # every source in one sweep
        out = np.empty((len(src), V))
        cot = self._cot
        for s, x in enumerate(src):
            u = U[:, s]
            g = u[F[:, 0], None] * self._grad[0] + u[F[:, 1], None] * self._grad[1] + u[F[:, 2], None] * self._grad[2]
            gn = np.sqrt((g * g).sum(axis=1))
            X = g / -np.where(gn > 0, gn, 1.0)[:, None]
            # divergence at each vertex: ½ Σ cot θ₁ (e₁·X) + cot θ₂ (e₂·X) over its faces
            div = np.zeros(V)
            for i, j, k, e1, e2 in self._corner:
                div += np.bincount(F[:, i], weights=0.5 * (cot[:, k] * (e1 * X).sum(axis=1)
                                                           + cot[:, j] * (e2 * X).sum(axis=1)), minlength=V)
            phi = self._poisson.solve(-div)
            phi = phi - phi[x]
            if np.mean(phi[reach[s]]) < 0:
                phi = -phi
            out[s] = np.where(reach[s], np.maximum(phi, 0.0), np.inf)
        return out

    def __call__(self, sources, limit: float = np.inf) -> np.ndarray:
        src = np.atleast_1d(np.asarray(sources, dtype=np.int64))
        if src.size and (src.min() < 0 or src.max() >= len(self.weld)):
            raise BlendrigError(f"sources must be vertex indices in 0..{len(self.weld) - 1}; "
                                f"got {int(src.min())}..{int(src.max())}")
        src = self.weld[src]
        if self.method == "graph":
            return geodesic_distances(self.graph, src, limit=limit)[:, self.weld]
        todo = [int(x) for x in dict.fromkeys(src.tolist()) if int(x) not in self._rows]
        if todo:
            reach = np.isfinite(geodesic_distances(self.graph, todo))
            for x, row in zip(todo, self._heat_rows(todo, reach)):
                self._rows[x] = row
        out = np.stack([self._rows[int(x)] for x in src])[:, self.weld]
        return np.where(out <= limit, out, np.inf)


def heat_distances(positions, faces, sources, *, t: float | None = None) -> np.ndarray:
    """(S, V) geodesic distances from each source vertex by the heat method (see the module
    notes); vertices the heat cannot reach (another piece of the mesh) are inf."""
    return Geodesics(positions, faces, "heat", t=t)(sources)
