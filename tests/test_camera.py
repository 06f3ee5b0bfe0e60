"""One camera convention: Intrinsics, rotation vectors and skew matrices, the renderer's camera
in the same convention, and a rendered picture fitted with the camera that rendered it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from blendrig.camera import Intrinsics
from blendrig.errors import BlendrigError, ShapeError
from blendrig.evaluate import evaluate
from blendrig.render import Camera, render_image
from blendrig.transform import Similarity, rotation_angle, rotation_from_vector, rotation_vector, skew


# ------------------------------------------------------------------ Intrinsics
def test_intrinsics_forms_matrix_and_projection():
    K = np.array([[900.0, 0, 310], [0, 950, 245], [0, 0, 1]])
    a = Intrinsics.of((900, 950, 310, 245))
    assert a == Intrinsics.of(K) == Intrinsics.of(a) == Intrinsics(900, 950, 310, 245)
    assert Intrinsics.of(a) is a and a.as_tuple() == (900.0, 950.0, 310.0, 245.0)
    np.testing.assert_array_equal(a.matrix, K)
    P = np.array([[0.1, -0.2, 2.0], [0.0, 0.0, 5.0]])
    uv = a.project(P)
    h = P @ K.T
    np.testing.assert_allclose(uv, h[:, :2] / h[:, 2:], rtol=1e-14)
    np.testing.assert_allclose(uv[1], [310, 245])  # the optical axis hits the principal point
    np.testing.assert_allclose(a.normalized(uv), P[:, :2] / P[:, 2:], rtol=1e-12)
    # the Jacobian against central differences
    J = a.jacobian(P)
    eps = 1e-6
    num = np.stack([(a.project(P + eps * e) - a.project(P - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
    np.testing.assert_allclose(J, num, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("bad, kind, match", [
    ((900, 0, 1, 1), BlendrigError, r"camera: the focal lengths fx, fy must be > 0 \(pixels\); got fx=900, fy=0"),
    ((900, 900, np.inf, 1), BlendrigError, r"camera: fx, fy, cx, cy must be finite"),
    ((900, 900, 1), ShapeError, r"camera must be \(fx, fy, cx, cy\) \(shape \(4,\)\) or a 3x3 .*got shape \(3,\)"),
    ([[900, 0, 1], [0, 900, 1], [0, 0, 2]], BlendrigError, r"camera: K must be \[\[fx, 0, cx\], \[0, fy, cy\], \[0, 0, 1\]\]"),
    ([[900, 3, 1], [0, 900, 1], [0, 0, 1]], BlendrigError, r"camera: K has skew K\[0, 1\] = 3"),
    ("K", BlendrigError, r"camera must be \(fx, fy, cx, cy\), a 3x3 intrinsic matrix K or an Intrinsics; got 'K'"),
    (None, BlendrigError, r"camera must be .*got None"),
])
def test_intrinsics_errors_name_the_argument(bad, kind, match):
    with pytest.raises(kind, match=match):
        Intrinsics.of(bad)
    with pytest.raises(BlendrigError, match=match.replace("camera", "K_video", 1)):
        Intrinsics.of(bad, "K_video")


def test_intrinsics_from_fov_and_bad_sizes():
    k = Intrinsics.from_fov(90.0, 640, 480)
    assert k.fx == k.fy == pytest.approx(240.0) and (k.cx, k.cy) == (319.5, 239.5)
    with pytest.raises(BlendrigError, match=r"fov must be in \(0, 180\) degrees; got 180"):
        Intrinsics.from_fov(180, 10, 10)
    with pytest.raises(BlendrigError, match=r"width must be a positive number of pixels; got 0"):
        Intrinsics.from_fov(30, 0, 10)
    with pytest.raises(ShapeError, match=r"points must have shape \(\.\.\., 3\)"):
        k.project(np.zeros((4, 2)))


# ------------------------------------------------------------------ rotations
def test_rotation_vectors_and_skew():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 3))
    np.testing.assert_allclose(rotation_from_vector(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-15)
    assert rotation_from_vector(v[0]).shape == (3, 3)
    np.testing.assert_allclose(rotation_from_vector(np.zeros(3)), np.eye(3))
    small = v[:2] / np.linalg.norm(v[:2], axis=1, keepdims=True) * np.array([[1.0], [2.5]])
    np.testing.assert_allclose(rotation_vector(rotation_from_vector(small)), small, atol=1e-12)
    a, b = rng.normal(size=(2, 4, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b), atol=1e-15)
    # dy/dδ of y = exp([δ]×) R x at δ = 0 is −[y]× (what both pose fitters use)
    y = rng.normal(size=3)
    eps = 1e-6
    num = np.stack([(rotation_from_vector(eps * e) @ y - rotation_from_vector(-eps * e) @ y) / (2 * eps)
                    for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(-skew(y), num, atol=1e-9)
    with pytest.raises(ShapeError, match=r"rotvec must have shape \(\.\.\., 3\); got \(2, 2\)"):
        rotation_from_vector(np.zeros((2, 2)))


# ------------------------------------------------------------------ the renderer's camera
CAMERAS = [
    Camera.fit(np.array([[-1.0, -1, -0.2], [1, 1, 0.3]]), "front"),
    Camera.fit(np.array([[-1.0, -1, -0.2], [1, 1, 0.3]]), "three-quarter", fov=40),
    Camera((0.3, 2.0, 4.0), (0.1, -0.2, 0.0), up=(0.2, 1.0, 0.1), fov=33),
]


@pytest.mark.parametrize("cam", CAMERAS)
@pytest.mark.parametrize("size", [(64, 48), (37, 91)])
def test_intrinsics_and_pose_give_the_rasterizers_pixels(cam, size):
    W, H = size
    X = np.random.default_rng(1).uniform(-1, 1, (50, 3))
    sx, sy, _, depth, ok = cam.project(X, W, H)
    assert ok.all()
    pose = cam.pose()
    assert isinstance(pose, Similarity) and float(pose.scale) == 1.0
    assert np.linalg.det(pose.rotation) == pytest.approx(1.0)
    Y = pose(X)
    np.testing.assert_allclose(Y[:, 2], depth, rtol=1e-12)  # z forward: the depth in front
    uv = cam.intrinsics(W, H).project(Y)
    # the rasterizer puts pixel centres at +0.5, blendrig.camera at integers
    np.testing.assert_allclose(uv, np.stack([sx, sy], 1) - 0.5, atol=1e-9)
    np.testing.assert_allclose(pose.apply(np.array([cam.eye]))[0], 0.0, atol=1e-12)


def test_orthographic_camera_is_weak_perspective():
    cam = Camera.fit(np.array([[-1.0, -1, -0.2], [1, 1, 0.3]]), "three-quarter", projection="orthographic")
    W, H = 80, 60
    X = np.random.default_rng(2).uniform(-1, 1, (20, 3))
    sx, sy, *_ = cam.project(X, W, H)
    s = H / (2 * cam.height)
    uv = s * cam.pose()(X)[:, :2] + [W / 2 - 0.5, H / 2 - 0.5]
    np.testing.assert_allclose(uv, np.stack([sx, sy], 1) - 0.5, atol=1e-9)
    with pytest.raises(BlendrigError, match="orthographic Camera has no pinhole intrinsics.*weak_perspective=True"):
        cam.intrinsics(W, H)
    with pytest.raises(BlendrigError, match=r"height must be a positive number of pixels; got -3"):
        CAMERAS[0].intrinsics(10, -3)


def _markers(points, cam, side):
    """A small square facing the camera at each point (two triangles each)."""
    right, up, _ = cam.axes()
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * (side / 2)
    quad = corners[:, :1, None] * right + corners[:, 1:, None] * up  # (4, 1, 3)
    V = (points[None] + quad).transpose(1, 0, 2).reshape(-1, 3)
    base = 4 * np.arange(len(points))[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    return V, faces


def test_a_rendered_picture_is_fitted_with_the_camera_that_rendered_it(make_rig):
    """Landmarks drawn as tiny markers by the rasterizer sit where the camera's intrinsics and
    pose project them, and solve_landmarks with that camera recovers the planted weights and
    the head pose (camera pose composed with the head's own motion)."""
    from scipy import ndimage

    from blendrig.solve.landmarks import solve_landmarks

    rig = make_rig(nx=6, ny=6, K=3, seed=3)
    w_true = np.array([0.7, 0.25, 0.5])
    head = Similarity(Rotation.from_euler("xyz", [8, -12, 5], degrees=True).as_matrix(),
                      np.array([0.2, -0.1, 0.3]), 1.0)
    posed = head(evaluate(rig, w_true))
    ids = np.arange(rig.V)
    cam = Camera.fit(posed, "three-quarter", fov=30)
    W, H = 320, 240
    K, pose = cam.intrinsics(W, H), cam.pose()
    want = K.project(pose(posed[ids]))
    depth = pose(posed[ids])[:, 2].mean()
    V, F = _markers(posed[ids], cam, side=6.0 * depth / K.fy)  # about 6 pixels wide
    img = render_image(V, F, camera=cam, size=(W, H), colors=np.zeros((len(V), 3)), ambient=1.0,
                       specular=0.0, shading="flat")
    ink = 1.0 - img.mean(axis=2) / 255.0
    labels, n = ndimage.label(ink > 0)
    assert n == len(ids)  # every marker drawn, none merged
    # ink-weighted centroids, in pixel-index coordinates (centre of pixel (i, j) at (i, j))
    found = np.array(ndimage.center_of_mass(ink, labels, np.arange(1, n + 1)))[:, ::-1]
    order = np.argmin(np.linalg.norm(found[:, None] - want[None], axis=2), axis=0)
    got = found[order]
    err = got - want
    # each centroid within the 2x supersampling's quantization; on average a few hundredths of a
    # pixel (a half-pixel convention slip would show as 0.5, a flipped axis as tens of pixels)
    assert np.abs(err).max() < 0.35
    assert np.abs(err.mean(axis=0)).max() < 0.05

    res = solve_landmarks(rig, got, ids, camera=K, l2=1e-6)
    np.testing.assert_allclose(res.weights, w_true, atol=0.01)
    expected = pose.compose(head)
    assert rotation_angle(res.head_pose.rotation @ expected.rotation.T) < 0.2
    np.testing.assert_allclose(res.head_pose.translation, expected.translation,
                               atol=0.01 * np.linalg.norm(expected.translation))
    assert res.rmse_px < 0.3
