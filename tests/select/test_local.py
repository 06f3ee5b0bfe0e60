"""Local (patch) blendshape model: patches, fusion, 3D fit, 2D feature-point fit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from blendrig.errors import BlendrigError, ShapeError
from blendrig.select.local import GlobalModel, LocalModel, Patches, make_patches, vertex_uvs
from blendrig.select._points import project
from blendrig.transform import rotation_from_vector as _exp
from blendrig.solve.rigid import aligned_rms

FACE = 9409  # ICT face region (README: vertices [0:9408])


@pytest.fixture(scope="module")
def ict_face(request):
    ict_rig = request.getfixturevalue("ict_rig")
    keep = np.all(ict_rig.faces < FACE, axis=1)
    return dict(X=np.asarray(ict_rig.neutral[:FACE]), D=np.asarray(ict_rig.deltas[:, :FACE]),
                faces=ict_rig.faces[keep], uvs=ict_rig.uvs[keep], names=ict_rig.names)


def _grid(n=12):
    xs = np.linspace(-1, 1, n)
    X, Y = np.meshgrid(xs, xs)
    return np.stack([X.ravel(), Y.ravel(), 0.1 * X.ravel() ** 2], axis=1)


def test_spatial_patches_cover_and_overlap():
    rng = np.random.default_rng(0)  # a scattered cloud: the shared fraction varies smoothly
    X = np.column_stack([rng.uniform(-2, 2, 3000), rng.uniform(-1, 1, 3000), rng.normal(scale=0.05, size=3000)])
    p = make_patches(X, n_patches=18, overlap=0.2)
    assert p.P == 18  # a 6 x 3 grid over the principal axes
    assert np.all(np.bincount(p.index, minlength=len(X)) >= 1)
    assert abs(p.shared_fraction.mean() - 0.2) < 0.05
    assert len(p.pairs) > 0 and all(len(s) > 0 for s in p.shared)
    # fusion rows are convex combinations
    np.testing.assert_allclose(np.asarray(p.fuse.sum(axis=1)).ravel(), 1.0)
    p0 = make_patches(X, n_patches=16, overlap=0.0)
    assert p0.shared_fraction.max() == 0.0


def test_vertex_uvs_take_first_corner():
    faces = np.array([[0, 1, 2], [2, 1, 3]])
    uvs = np.array([[[0, 0], [1, 0], [0, 1]], [[9, 9], [8, 8], [1, 1]]], float)
    Q = vertex_uvs(faces, uvs, 5)
    np.testing.assert_array_equal(Q[:4], [[0, 0], [1, 0], [0, 1], [1, 1]])
    assert np.isnan(Q[4]).all()


def test_empty_patch_and_uncovered_vertex_are_errors():
    X = _grid(4)
    with pytest.raises(BlendrigError, match="patch 1 is empty"):
        Patches.from_members([np.arange(16), []], X)
    with pytest.raises(BlendrigError, match="in no patch"):
        Patches.from_members([np.arange(10)], X)
    with pytest.raises(BlendrigError, match="overlap"):
        make_patches(X, overlap=0.95)


def test_fusion_is_seamless_for_consistent_patches():
    """Patches that agree give back the same mesh (fusion weights sum to 1, no seams)."""
    X = _grid(15)
    rng = np.random.default_rng(0)
    B = X + rng.normal(scale=0.05, size=(3, len(X), 3))
    p = make_patches(X, n_patches=9)
    m = LocalModel(X, B, p)
    a = np.array([0.3, -0.2, 0.7])
    np.testing.assert_allclose(m.evaluate(np.tile(a, (p.P, 1))), X + np.einsum("n,nvc->vc", a, B - X),
                               atol=1e-12)


def test_planted_local_weights_recovered():
    """Each patch its own weights (the local model's extra freedom): the global model cannot."""
    X = _grid(16)
    rng = np.random.default_rng(1)
    B = X + rng.normal(scale=0.05, size=(4, len(X), 3))
    p = make_patches(X, n_patches=4, overlap=0.0)  # disjoint patches: exact per-patch truth
    m = LocalModel(X, B, p)
    A = rng.uniform(0, 1, size=(p.P, 4))
    target = m.evaluate(A)
    fit = m.fit_mesh(target, rigid=False)
    np.testing.assert_allclose(fit.alpha[0], A, atol=1e-4)
    np.testing.assert_allclose(fit.mesh[0], target, atol=1e-5)
    g = GlobalModel(X, B).fit_mesh(target, rigid=False)
    assert np.abs(g.mesh[0] - target).max() > 100 * np.abs(fit.mesh[0] - target).max()


def test_fit_mesh_aligns_a_moved_target():
    X = _grid(14)
    rng = np.random.default_rng(2)
    B = X + rng.normal(scale=0.05, size=(3, len(X), 3))
    m = LocalModel(X, B, make_patches(X, n_patches=9))
    target = X + 0.5 * (B[1] - X)
    R = _exp(np.array([0.2, -0.1, 0.3]))
    moved = 1.5 * target @ R.T + [1.0, 2.0, 3.0]
    fit = m.fit_mesh(moved)
    # the reconstruction comes back in the target's frame; error small against its motion
    assert aligned_rms(fit.mesh[0], moved) < 0.05 * aligned_rms(X, moved)


def test_bad_inputs():
    X = _grid(5)
    p = make_patches(X, n_patches=4)
    with pytest.raises(ShapeError, match="bases"):
        LocalModel(X, np.zeros((2, 7, 3)), p)
    with pytest.raises(ShapeError, match="targets"):
        LocalModel(X, X[None] + 0.1, p).fit_mesh(np.zeros((3, 3)))


def test_ict_uv_patches_and_3d_fit(ict_face):
    face = ict_face
    X, D = face["X"], face["D"]
    p = make_patches(X, faces=face["faces"], uvs=face["uvs"], n_patches=25)
    assert 20 <= p.P <= 25
    assert abs(p.shared_fraction.mean() - 0.2) < 0.05
    ids = [face["names"].index(n) for n in ("jawOpen", "mouthSmile_L", "browInnerUp_L", "eyeBlink_L")]
    m = LocalModel(X, X + D[ids], p)
    target = X + 0.6 * D[ids[0]] + 0.8 * D[ids[1]]
    fit = m.fit_mesh(target, rigid=False)
    assert np.abs(fit.mesh[0] - target).max() < 1e-3  # cm


def _camera_view(target):
    K = np.array([[1500.0, 0, 500], [0, 1500, 500], [0, 0, 1]])
    R = _exp(np.array([0.1, 0.2, 0.0])) @ np.diag([1.0, -1, -1])
    return K, target @ R.T + [1.0, 2.0, 60.0]


def test_ict_2d_fit_well_posed_and_landmarks(ict_face, ict_dir):
    face = ict_face
    X, D = face["X"], face["D"]
    p = make_patches(X, faces=face["faces"], uvs=face["uvs"], n_patches=25)
    names = ("jawOpen", "mouthSmile_L", "mouthSmile_R", "browInnerUp_L", "eyeBlink_L", "mouthPucker")
    ids = [face["names"].index(n) for n in names]
    m = LocalModel(X, X + D[ids], p)
    target = X + 0.6 * D[ids[0]] + 0.8 * D[ids[1]] + 0.5 * D[ids[3]]
    K, cam = _camera_view(target)
    neutral_err = aligned_rms(X, cam, scale=False)
    rng = np.random.default_rng(3)
    v = rng.choice(FACE, 400, replace=False)
    fit = m.fit_points(project(cam[v], K), v, K)
    err = np.sqrt(np.mean(np.sum((fit.mesh - cam) ** 2, axis=1)))
    assert err < 0.05 * neutral_err and fit.rmse_px < 0.5
    lm = np.array(json.loads((ict_dir / "vertex_indices.json").read_text())["idx_to_landmark_verts"])
    fit68 = m.fit_points(project(cam[lm], K), lm, K)
    err68 = aligned_rms(fit68.mesh, cam, scale=False)
    assert err68 < 0.5 * neutral_err  # regularized: much better than the neutral, not exact
    with pytest.raises(ShapeError, match="vertex_ids"):
        m.fit_points(project(cam[lm], K), lm[:10], K)


# ------------------------------------------------------------------ 2D fit: parameters and camera
def _points_scene(lambda_o=7.0):
    """A curved grid seen by a camera: 40 of its vertices as feature points."""
    X = _grid(12)
    X = np.column_stack([X[:, :2], 0.4 * X[:, 0] ** 2 + 0.3 * X[:, 1] ** 2])
    rng = np.random.default_rng(4)
    B = X + rng.normal(scale=0.08, size=(3, len(X), 3))
    m = LocalModel(X, B, make_patches(X, n_patches=9), lambda_o=lambda_o)
    # patches that disagree (each its own weights) and few points: the overlap term matters
    target = m.evaluate(rng.uniform(-0.5, 1.0, (m.patches.P, 3)))
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    R = _exp(np.array([0.1, -0.15, 0.05])) @ np.diag([1.0, -1, -1])
    cam = target @ R.T + [0.1, -0.2, 10.0]
    v = rng.choice(len(X), 40, replace=False)
    return m, project(cam[v], K), v, K, R


def test_fit_points_uses_the_models_own_overlap_weight():
    m, pts, v, K, _ = _points_scene(lambda_o=0.05)
    own = m.fit_points(pts, v, K)
    given = m.fit_points(pts, v, K, lambda_o=0.05)
    paper = m.fit_points(pts, v, K, lambda_o=7.0)
    np.testing.assert_array_equal(own.alpha, given.alpha)
    assert np.abs(own.alpha - paper.alpha).max() > 0.05  # λ_O = 7 is another fit


def test_fit_points_camera_forms_and_head_pose():
    from blendrig.camera import Intrinsics
    from blendrig.transform import Similarity

    m, pts, v, K, R = _points_scene()
    a = m.fit_points(pts, v, K)
    for cam in ((800.0, 800.0, 320.0, 240.0), Intrinsics(800, 800, 320, 240)):
        b = m.fit_points(pts, v, cam)
        np.testing.assert_array_equal(a.alpha, b.alpha)
        np.testing.assert_array_equal(a.mesh, b.mesh)
    # the rigid pose fitted first: a Similarity close to the camera's view of the face
    assert isinstance(a.head_pose, Similarity) and float(a.head_pose.scale) == 1.0
    assert np.degrees(np.arccos(np.clip((np.trace(a.head_pose.rotation @ R.T) - 1) / 2, -1, 1))) < 5
    # a start given as a Similarity is the same as the (R, t) pair
    c = m.fit_points(pts, v, K, initial_pose=a.head_pose)
    d = m.fit_points(pts, v, K, initial_pose=(a.head_pose.rotation, a.head_pose.translation))
    np.testing.assert_array_equal(c.alpha, d.alpha)
    with pytest.raises(BlendrigError, match=r"camera must be \(fx, fy, cx, cy\), a 3x3 intrinsic matrix K"):
        m.fit_points(pts, v, "K")
    with pytest.raises(BlendrigError, match=r"lambda_o must be a finite number >= 0; got -1"):
        m.fit_points(pts, v, K, lambda_o=-1)


def test_l2_regularizes_the_fits():
    m, pts, v, K, _ = _points_scene()
    new = m.fit_points(pts, v, K, l2=3.0)
    assert np.abs(new.alpha - m.fit_points(pts, v, K).alpha).max() > 1e-4  # l2 does act

    X, B, P = m.neutral, m.neutral + m.deltas, m.patches
    target = X + 0.4 * m.deltas[0]
    assert LocalModel(X, B, P, l2=1e-2).l2 == 1e-2
    strong, weak = GlobalModel(X, B, l2=0.5).fit_mesh(target), GlobalModel(X, B).fit_mesh(target)
    assert np.abs(strong.alpha - weak.alpha).max() > 1e-6
    with pytest.raises(BlendrigError, match=r"l2 must be a finite number >= 0; got -1"):
        LocalModel(X, B, P, l2=-1)
