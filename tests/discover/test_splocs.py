"""SPLOCS (paper 001 §8.3) on a planted sequence: localized components are found where they
were planted, the fit is good, PCA's are global; graph geodesics and support maps; errors."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.discover import splocs
from blendrig.discover.compare import best_matches, locality, pca_basis, reconstruction_rmse
from blendrig.discover.geodesic import edge_graph, geodesic_distances, heat_distances, support_weights
from blendrig.errors import BlendrigError, ShapeError


def _grid(n=16):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    pos = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            faces += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
    return pos, np.array(faces)


@pytest.fixture(scope="module")
def planted():
    pos, faces = _grid()
    centers = np.array([[0.2, 0.2], [0.8, 0.25], [0.5, 0.8]])
    bumps = np.zeros((3, len(pos), 3))
    for k, c in enumerate(centers):
        r = np.linalg.norm(pos[:, :2] - c, axis=1)
        bumps[k, :, 2] = np.clip(1 - r / 0.2, 0, None) * 0.1  # a bump of radius 0.2, height 0.1
    rng = np.random.default_rng(0)
    W = np.clip(rng.normal(0.3, 0.4, (120, 3)), 0, 1)
    frames = pos + np.einsum("tk,kvc->tvc", W, bumps) + rng.normal(0, 1e-4, (120, len(pos), 3))
    return pos, faces, bumps, W, frames


def test_geodesics_on_a_grid_and_support_maps():
    pos, faces = _grid(11)
    g = edge_graph(pos, faces)
    d = geodesic_distances(g, [0])[0]
    # along the grid lines the edge path is exact; diagonally it is within the zig-zag bound
    assert d[10] == pytest.approx(1.0) and d[120] == pytest.approx(np.sqrt(2), rel=1e-9)
    assert np.all(d >= np.linalg.norm(pos - pos[0], axis=1) - 1e-12)
    assert np.isinf(geodesic_distances(g, [0], limit=0.25)[0]).sum() > 100
    np.testing.assert_allclose(support_weights([0.0, 0.1, 0.3, 0.5, 9], 0.1, 0.5), [0, 0, 0.5, 1, 1])
    # the heat method is close to the straight-line distance on a flat grid, the edge graph
    # overestimates it across the diagonals it zig-zags over
    pos, faces = _grid(21)
    src = [0, 10 * 21 + 10]
    true = np.linalg.norm(pos[None] - pos[src][:, None], axis=2)
    heat = heat_distances(pos, faces, src)
    graph = geodesic_distances(edge_graph(pos, faces), src)
    assert np.abs(heat - true).max() < 0.06 < np.abs(graph - true).max()
    assert heat[0, 0] == 0.0 and heat[1, src[1]] == 0.0
    with pytest.raises(BlendrigError, match="d_min < d_max"):
        support_weights([0.0], 0.5, 0.1)


def _split(pos, faces, scale=1.0):
    """Every face with its own three vertices (a flat-shaded glb's mesh), positions scaled."""
    return pos[faces.ravel()] * scale, np.arange(3 * len(faces)).reshape(-1, 3), faces.ravel()


@pytest.mark.parametrize("scale", [1.0, 0.005])
def test_copies_of_a_vertex_are_one_point_of_the_surface(scale):
    """A mesh whose faces share no vertex (a flat-shaded export), small (metres: a face's mass
    ~1e-5), has the welded mesh's distances at every copy, by heat and by the edge graph: it
    neither factors as singular nor falls apart into its faces."""
    from blendrig.discover.geodesic import Geodesics

    pos, faces = _grid(11)
    sp, sf, orig = _split(pos, faces, scale)
    src_split = [0, int(np.flatnonzero(orig == 60)[0])]   # a corner and the centre, one copy each
    for method in ("heat", "graph"):
        welded = Geodesics(pos * scale, faces, method)([0, 60])
        split = Geodesics(sp, sf, method)(src_split)
        np.testing.assert_allclose(split, welded[:, orig], rtol=1e-9, atol=1e-12 * scale)
        assert np.isfinite(split).all()
    with pytest.raises(BlendrigError, match="sources must be vertex indices"):
        Geodesics(sp, sf)([len(sp)])


def test_planted_components_are_found_local_and_fit(planted):
    pos, faces, bumps, W, frames = planted
    res = splocs(frames, faces, 3, rest=pos, d_min=0.1, d_max=0.25, sparsity=0.05, iterations=8)
    assert res.rmse < 2e-3  # the bumps move 0.1 at most; the noise is 1e-4 per coordinate
    m = best_matches(res.components, bumps, ["a", "b", "c"])
    assert sorted(x["target"] for x in m) == ["a", "b", "c"]
    assert min(x["similarity"] for x in m) > 0.95
    size = np.linalg.norm(np.ptp(pos, axis=0))
    loc = locality(res.components, faces, pos, 0.25 * size)
    assert loc.min() > 0.97
    assert res.weights.min() >= 0 and res.weights.max() <= 1 + 1e-9
    # PCA of the same frames fits as well but its components are not local
    p = pca_basis(frames, 3, rest=pos)
    assert reconstruction_rmse(p, frames) < 2e-3
    assert locality(p.components, faces, pos, 0.25 * size).min() < loc.min()
    rig = res.to_rig(faces, units="cm")
    assert rig.K == 3 and rig.names[0] == "component_00" and tuple(rig.limits[0]) == (0.0, 1.0)
    np.testing.assert_allclose(res.reconstruct(), frames, atol=0.02)


def test_ica_comparison(planted, require):
    import importlib.util

    require(importlib.util.find_spec("sklearn") is not None,
            "the ICA comparison needs scikit-learn (the [capture] extra)")
    from blendrig.discover.compare import ica_basis

    pos, faces, bumps, W, frames = planted
    ica = ica_basis(frames, 3)
    p = pca_basis(frames, 3)
    # ICA is a rotation of the PCA subspace: the same reconstruction
    assert reconstruction_rmse(ica, frames) == pytest.approx(reconstruction_rmse(p, frames), rel=1e-3)


def test_errors(planted):
    pos, faces, bumps, W, frames = planted
    with pytest.raises(ShapeError, match="at least 2 frames"):
        splocs(frames[:1], faces, 1)
    with pytest.raises(BlendrigError, match="n_components=5 is more than the 4 frames allow"):
        splocs(frames[:4], faces, 5)
    with pytest.raises(BlendrigError, match="n_components must be a positive integer"):
        splocs(frames, faces, 0)
    with pytest.raises(BlendrigError, match="d_min < d_max"):
        splocs(frames, faces, 2, d_min=0.3, d_max=0.1)
    with pytest.raises(ShapeError, match="NaN"):
        splocs(np.where(np.arange(frames.size).reshape(frames.shape) == 5, np.nan, frames), faces, 2)
