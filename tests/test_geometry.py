"""Mesh helpers: consistent triangulation and vertex normals."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import ShapeError, evaluate
from blendrig.geometry import face_normals, triangulate, vertex_normals


def _uv_sphere(n_lat=12, n_lon=16, radius=2.0, centre=(1.0, -3.0, 0.5)):
    """A UV sphere wound counter-clockwise seen from outside (so face normals point outward)."""
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    pts = np.concatenate([ring, [[0, 0, 1], [0, 0, -1]]])
    north, south = len(ring), len(ring) + 1
    at = lambda i, j: i * n_lon + j % n_lon  # noqa: E731
    polys = []
    for i in range(n_lat - 2):
        for j in range(n_lon):
            # (i, j) -> south (i+1, j) -> south-east -> east: south x east points outward
            polys.append((at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)))
    for j in range(n_lon):
        polys.append((north, at(0, j), at(0, j + 1)))
        polys.append((south, at(n_lat - 2, j + 1), at(n_lat - 2, j)))
    faces, _ = triangulate(polys)
    return pts * radius + centre, faces, pts


def test_triangulate_fans_quads_consistently():
    faces, ids = triangulate([(0, 1, 2, 3), (3, 2, 4, 5)])
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3], [3, 2, 4], [3, 4, 5]])
    np.testing.assert_array_equal(ids, [0, 0, 1, 1])


def test_triangulate_mixed_polygons_keeps_their_ids():
    faces, ids = triangulate([(0, 1, 2), (2, 1, 3, 4, 5), (5, 6, 7, 8)])
    np.testing.assert_array_equal(faces, [[0, 1, 2], [2, 1, 3], [2, 3, 4], [2, 4, 5], [5, 6, 7], [5, 7, 8]])
    np.testing.assert_array_equal(ids, [0, 1, 1, 1, 2, 2])
    with pytest.raises(ShapeError, match="polygon 1 has 2 corners; faces need at least 3"):
        triangulate([(0, 1, 2), (0, 1)])


def test_sphere_vertex_normals_point_outward():
    p, faces, unit = _uv_sphere()
    n = vertex_normals(p, faces)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)
    cos = np.sum(n * unit, axis=1)
    assert cos.min() > 0.99, cos.min()
    # every face normal points away from the centre too
    fn = face_normals(p, faces)
    centres = p[faces].mean(axis=1) - (1.0, -3.0, 0.5)
    assert np.all(np.sum(fn * centres, axis=1) > 0)


def test_reversed_winding_flips_the_normals():
    p, faces, unit = _uv_sphere()
    n = vertex_normals(p, faces[:, ::-1])
    assert np.sum(n * unit, axis=1).max() < -0.99


def test_plane_normals_and_isolated_vertices():
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]], float)
    n = vertex_normals(p, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(n[:4], np.tile([0, 0, 1.0], (4, 1)), atol=1e-15)
    np.testing.assert_array_equal(n[4], 0)  # on no face: a zero normal, no NaN


def test_batch_normals_equal_per_frame_normals(grid_rig):
    frames = evaluate(grid_rig, np.random.default_rng(0).uniform(size=(5, grid_rig.K)))
    batch = vertex_normals(frames, grid_rig.faces)
    assert batch.shape == frames.shape
    for t in range(5):
        np.testing.assert_allclose(batch[t], vertex_normals(frames[t], grid_rig.faces), atol=1e-14)


def test_normals_are_area_weighted():
    # vertex 0 is shared by a large triangle facing +z and a small one facing +x
    p = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0.1, 0], [0, 0, 0.1]], float)
    n = vertex_normals(p, [[0, 1, 2], [0, 3, 4]])
    areas = np.array([8.0, 0.005])
    want = np.array([areas[1], 0, areas[0]])
    np.testing.assert_allclose(n[0], want / np.linalg.norm(want), atol=1e-12)


def test_bad_positions_and_faces_are_refused():
    with pytest.raises(ShapeError, match=r"positions must have shape \(V, 3\) or \(T, V, 3\); got \(4, 2\)"):
        vertex_normals(np.zeros((4, 2)), [[0, 1, 2]])
    with pytest.raises(ShapeError, match=r"faces must have shape \(M, 3\); got \(1, 4\)"):
        vertex_normals(np.zeros((4, 3)), [[0, 1, 2, 3]])
    with pytest.raises(ShapeError, match=r"faces must index vertices 0..3; got values 0..4"):
        vertex_normals(np.zeros((4, 3)), [[0, 1, 4]])
    with pytest.raises(ShapeError, match="positions contains 1 NaN"):
        vertex_normals(np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]])


def test_many_frames_take_the_compiled_pass_with_the_same_sums(monkeypatch):
    # a batch large enough for the compiled kernel gives bit-identical normals to the array
    # path (the same face-order sums), zero on a vertex of no face, unit length elsewhere
    import blendrig.geometry as geo

    rng = np.random.default_rng(3)
    V, M, T = 400, 700, 12
    faces = rng.integers(0, V - 1, size=(M, 3))          # vertex V-1 is on no face
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    P = rng.normal(size=(T, V, 3))
    monkeypatch.setattr(geo, "NUMBA_WORK", 1)
    fast = vertex_normals(P, faces)
    monkeypatch.setattr(geo, "NUMBA_WORK", 10 ** 12)
    slow = vertex_normals(P, faces)
    assert np.array_equal(fast, slow)
    used = np.zeros(V, bool)
    used[faces.ravel()] = True
    assert not used[V - 1] and np.all(fast[:, ~used] == 0)
    assert np.allclose(np.linalg.norm(fast[:, used], axis=2), 1.0)
