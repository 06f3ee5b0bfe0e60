"""2D landmark fitting: planted weights and head poses on the ICT rig, perspective and weak
perspective, under-determined (68 landmarks) and well-posed (400 projected vertices)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from blendrig import evaluate
from blendrig.errors import BlendrigError, ShapeError
from blendrig.solve.landmarks import project_landmarks, solve_landmarks
from blendrig.solve.rigid import rotation_angle

CAMERA = (1000.0, 1000.0, 640.0, 360.0)  # a 1280×720 video camera, pixels


@pytest.fixture(scope="module")
def scene(ict_rig, ict_dir, livelink_csv):
    """Real Live Link poses on the ICT rig (cm), each with its own head pose ~60 cm in front of
    the camera (the face turned toward it, ±15° about every axis)."""
    from blendrig import load_weights
    from blendrig.names import map_names

    anim = load_weights(livelink_csv)
    W = np.clip(map_names(anim.names, ict_rig.names).apply(anim.weights), 0, 1)
    frames = [500, 505, 510, 1500, 2500]
    rng = np.random.default_rng(0)
    facing = Rotation.from_euler("x", 180, degrees=True)  # model +z (the face) toward the camera
    R = np.stack([(Rotation.from_rotvec(np.radians(rng.uniform(-15, 15, 3))) * facing).as_matrix()
                  for _ in frames])
    t = np.column_stack([rng.uniform(-3, 3, len(frames)), rng.uniform(-3, 3, len(frames)),
                         60 + rng.uniform(-5, 5, len(frames))])
    lm = np.array(json.loads((ict_dir / "vertex_indices.json").read_text())["idx_to_landmark_verts"])
    return {"W": W[frames], "R": R, "t": t, "lm": lm, "rng": rng}


def face_error(rig, W_fit, W_true):
    """Per frame: RMS distance between the fitted and the true face, over the RMS expression
    displacement of the true face (0 = the same face, 1 = as wrong as the neutral)."""
    F = evaluate(rig, W_true)
    err = np.sqrt(np.mean(np.sum((evaluate(rig, W_fit) - F) ** 2, -1), 1))
    return err / np.sqrt(np.mean(np.sum((F - rig.neutral) ** 2, -1), 1))


def test_68_landmarks_perspective_recover_pose_and_face(ict_rig, scene):
    W, R, t, lm = scene["W"], scene["R"], scene["t"], scene["lm"]
    pts = project_landmarks(ict_rig, W, lm, R, t, camera=CAMERA)
    assert pts.shape == (5, 68, 2) and 400 < pts[..., 0].mean() < 900  # on screen

    # noiseless: a weak prior, landmarks reproduced exactly, pose and face essentially exact
    res = solve_landmarks(ict_rig, pts, lm, camera=CAMERA, l2=1e-2)
    assert res.model == "perspective" and np.all(res.head_pose.scale == 1)
    assert res.rmse_px.max() < 0.01 and res.converged.all()
    assert rotation_angle(res.head_pose.rotation @ R.transpose(0, 2, 1)).max() < 0.02
    np.testing.assert_allclose(res.head_pose.translation, t, atol=0.01)  # cm
    assert face_error(ict_rig, res.weights, W).max() < 0.05

    # 0.2 px of detector noise, default prior: sub-pixel fit (the noise itself is 0.28 px RMS),
    # pose within a fraction of a degree. 68 points cannot pin 57 targets one by one: the face
    # is compared instead — its error stays a fraction of the expression itself.
    noisy = pts + scene["rng"].normal(scale=0.2, size=pts.shape)
    res = solve_landmarks(ict_rig, noisy, lm, camera=CAMERA)
    assert res.rmse_px.max() < 0.35
    assert rotation_angle(res.head_pose.rotation @ R.transpose(0, 2, 1)).max() < 0.25
    np.testing.assert_allclose(res.head_pose.translation, t, atol=0.15)
    assert face_error(ict_rig, res.weights, W).max() < 0.35
    lo, hi = ict_rig.limits[:, 0], ict_rig.limits[:, 1]
    assert np.all(res.weights >= lo) and np.all(res.weights <= hi)


def test_weak_perspective(ict_rig, scene):
    W, R, lm = scene["W"], scene["R"], scene["lm"]
    s = np.full(len(W), 1000.0 / 60.0)  # pixels per cm
    t = np.column_stack([640 + 30 * np.arange(len(W)), 360 - 10 * np.arange(len(W)), np.zeros(len(W))])
    pts = project_landmarks(ict_rig, W, lm, R, t, scales=s)
    res = solve_landmarks(ict_rig, pts, lm, weak_perspective=True, l2=1e-2)
    assert res.model == "weak_perspective"
    assert res.rmse_px.max() < 0.01
    np.testing.assert_allclose(res.head_pose.scale, s, rtol=1e-3)
    np.testing.assert_allclose(res.head_pose.translation, t, atol=0.2)  # pixels
    assert rotation_angle(res.head_pose.rotation @ R.transpose(0, 2, 1)).max() < 0.02
    assert face_error(ict_rig, res.weights, W).max() < 0.05


def test_well_posed_dense_projection_recovers_the_weights(ict_rig, scene):
    """Four hundred projected vertices (each target's six most-moving ones plus random moving
    ones) determine all 57 weights: they come back closely, not just the face."""
    W, R, t, rng = scene["W"], scene["R"], scene["t"], scene["rng"]
    d = np.linalg.norm(ict_rig.deltas, axis=2)
    top = np.unique(np.argsort(-d, axis=1)[:, :6].ravel())
    moving = np.flatnonzero(d.max(0) > 0.05)
    ids = np.concatenate([top, rng.choice(np.setdiff1d(moving, top), 400 - len(top), replace=False)])
    pts = project_landmarks(ict_rig, W, ids, R, t, camera=CAMERA)
    res = solve_landmarks(ict_rig, pts, ids, camera=CAMERA, l2=1e-3)
    np.testing.assert_allclose(res.weights, W, atol=1e-3)
    res = solve_landmarks(ict_rig, pts + rng.normal(scale=0.05, size=pts.shape), ids,
                          camera=CAMERA, l2=1e-3)
    np.testing.assert_allclose(res.weights, W, atol=0.06)
    assert rotation_angle(res.head_pose.rotation @ R.transpose(0, 2, 1)).max() < 0.05


def test_planted_grid_rig_missing_landmarks_and_init(make_rig):
    rig = make_rig(nx=8, ny=8, K=3, seed=1)
    rng = np.random.default_rng(1)
    W = rng.uniform(0.1, 0.9, (4, 3))
    R = Rotation.from_euler("xyz", rng.uniform(-10, 10, (4, 3)), degrees=True).as_matrix()
    t = np.array([[0.0, 0.0, 8.0]] * 4)
    ids = np.arange(rig.V)
    pts = project_landmarks(rig, W, ids, R, t, camera=CAMERA)
    pts[1, :20] = np.nan  # not seen in frame 1
    pts[2, 3:] = np.nan   # frame 2: only 3 points — skipped
    res = solve_landmarks(rig, pts, ids, camera=CAMERA, l2=1e-6,
                          init={"rotation": R[0], "translation": t[0]})
    np.testing.assert_array_equal(res.skipped, [2])
    assert np.isnan(res.weights[2]).all() and np.isnan(res.rmse_px[2])
    ok = [0, 1, 3]
    np.testing.assert_allclose(res.weights[ok], W[ok], atol=1e-5)
    np.testing.assert_allclose(res.head_pose.rotation[ok], R[ok], atol=1e-6)
    single = solve_landmarks(rig, pts[0], ids, camera=CAMERA, l2=1e-6)
    assert single.weights.shape == (3,) and single.head_pose.rotation.shape == (3, 3)
    assert not single.head_pose.batched


def test_errors(make_rig):
    rig = make_rig()
    pts = np.zeros((2, 3, 2))
    with pytest.raises(BlendrigError, match=r"vertex_ids: entries 2 hold vertex ids 99, outside 0\.\."):
        solve_landmarks(rig, pts, [0, 1, 99], camera=CAMERA)
    with pytest.raises(ShapeError, match=r"points must have shape \(T, 4, 2\)"):
        solve_landmarks(rig, pts, [0, 1, 2, 3], camera=CAMERA)
    with pytest.raises(BlendrigError, match="needs camera="):
        solve_landmarks(rig, pts, [0, 1, 2])
    with pytest.raises(BlendrigError, match="not both"):
        solve_landmarks(rig, pts, [0, 1, 2], camera=CAMERA, weak_perspective=True)
    with pytest.raises(BlendrigError, match=r"camera: the focal lengths fx, fy must be > 0 \(pixels\); got fx=1000, fy=0"):
        solve_landmarks(rig, pts, [0, 1, 2], camera=(1000, 0, 1, 1))
    with pytest.raises(ShapeError, match=r"camera must be \(fx, fy, cx, cy\) \(shape \(4,\)\) or a 3x3 .*got shape \(3,\)"):
        solve_landmarks(rig, pts, [0, 1, 2], camera=(1000, 1000, 1))
    with pytest.raises(BlendrigError, match="init has unknown key"):
        solve_landmarks(rig, pts, [0, 1, 2], camera=CAMERA, init={"pose": 1})
    with pytest.raises(ShapeError, match="vertex_ids must be a non-empty"):
        solve_landmarks(rig, pts, [], camera=CAMERA)


def test_progress_counts_every_frame_and_keeps_the_result(make_rig):
    rig = make_rig(nx=8, ny=8, K=3, seed=2)
    rng = np.random.default_rng(2)
    T = 5
    W = rng.uniform(0.1, 0.9, (T, 3))
    R = Rotation.from_euler("xyz", rng.uniform(-10, 10, (T, 3)), degrees=True).as_matrix()
    t = np.array([[0.0, 0.0, 8.0]] * T)
    ids = np.arange(0, rig.V, 2)
    pts = project_landmarks(rig, W, ids, R, t, camera=CAMERA)
    pts[3, 2:] = np.nan  # a skipped frame is counted too
    calls: list = []
    loud = solve_landmarks(rig, pts, ids, camera=CAMERA, l2=1e-6,
                           progress=lambda done, total, message=None: calls.append((done, total)))
    assert calls == [(1, 5), (2, 5), (3, 5), (4, 5), (5, 5)]
    quiet = solve_landmarks(rig, pts, ids, camera=CAMERA, l2=1e-6)
    for name in ("weights", "rmse_px", "iterations", "converged", "skipped"):
        np.testing.assert_array_equal(getattr(loud, name), getattr(quiet, name))
    np.testing.assert_array_equal(loud.head_pose.matrix(), quiet.head_pose.matrix())
    np.testing.assert_array_equal(loud.skipped, [3])
    calls.clear()
    solve_landmarks(rig, pts[0], ids, weak_perspective=True,
                    progress=lambda done, total, message=None: calls.append((done, total)))
    assert calls == [(1, 1)]
    with pytest.raises(BlendrigError, match=r"progress must be a callable .* or None; got str"):
        solve_landmarks(rig, pts, ids, camera=CAMERA, progress="yes")


# ------------------------------------------------------------------ one camera, one head-pose type
def _grid_scene(make_rig, T=3, seed=6):
    rig = make_rig(nx=8, ny=8, K=3, seed=seed)
    rng = np.random.default_rng(seed)
    W = rng.uniform(0.1, 0.9, (T, 3))
    R = Rotation.from_euler("xyz", rng.uniform(-10, 10, (T, 3)), degrees=True).as_matrix()
    t = np.column_stack([rng.uniform(-0.3, 0.3, (T, 2)), np.full(T, 8.0)])
    ids = np.arange(0, rig.V, 2)
    return rig, W, R, t, ids


def test_camera_as_tuple_matrix_or_intrinsics_gives_one_fit(make_rig):
    from blendrig.camera import Intrinsics

    rig, W, R, t, ids = _grid_scene(make_rig)
    K = np.array([[1000.0, 0, 640], [0, 1000, 360], [0, 0, 1]])
    pts = project_landmarks(rig, W, ids, R, t, camera=K)
    np.testing.assert_array_equal(pts, project_landmarks(rig, W, ids, R, t, camera=CAMERA))
    fits = [solve_landmarks(rig, pts, ids, camera=c, l2=1e-6)
            for c in (CAMERA, K, Intrinsics(*CAMERA), list(CAMERA))]
    for f in fits[1:]:
        np.testing.assert_array_equal(f.weights, fits[0].weights)
        np.testing.assert_array_equal(f.head_pose.matrix(), fits[0].head_pose.matrix())
    np.testing.assert_allclose(fits[0].weights, W, atol=1e-5)
    skewed = K.copy()
    skewed[0, 1] = 2.0
    with pytest.raises(BlendrigError, match=r"camera: K has skew K\[0, 1\] = 2"):
        solve_landmarks(rig, pts, ids, camera=skewed)
    with pytest.raises(BlendrigError, match=r"camera: fx, fy, cx, cy must be finite"):
        solve_landmarks(rig, pts, ids, camera=(1000, 1000, np.nan, 360))


def test_head_pose_is_a_similarity_and_reprojects(make_rig):
    from blendrig.transform import Similarity

    rig, W, R, t, ids = _grid_scene(make_rig)
    pts = project_landmarks(rig, W, ids, R, t, camera=CAMERA)
    res = solve_landmarks(rig, pts, ids, camera=CAMERA, l2=1e-6)
    hp = res.head_pose
    assert isinstance(hp, Similarity) and len(hp) == 3
    np.testing.assert_array_equal(hp.scale, 1.0)
    np.testing.assert_allclose(hp.rotation, R, atol=1e-6)
    np.testing.assert_allclose(hp.translation, t, atol=1e-5)
    # the pose goes straight back into the projection
    np.testing.assert_allclose(project_landmarks(rig, res.weights, ids, hp, camera=CAMERA), pts, atol=1e-6)
    np.testing.assert_allclose(project_landmarks(rig, res.weights, ids, head_pose=hp, camera=CAMERA),
                               pts, atol=1e-6)
    # and starts a fit: from the true pose of frame 0 the first frame needs no closed-form start
    start = solve_landmarks(rig, pts[:1], ids, camera=CAMERA, l2=1e-6, init={"head_pose": hp[0]})
    np.testing.assert_allclose(start.head_pose.rotation, R[:1], atol=1e-6)
    with pytest.raises(BlendrigError, match="not both"):
        project_landmarks(rig, W, ids, hp, t, camera=CAMERA)
    with pytest.raises(BlendrigError, match="perspective head_pose has scale 1"):
        project_landmarks(rig, W, ids, Similarity(R, t, np.full(3, 2.0)), camera=CAMERA)
    with pytest.raises(BlendrigError, match=r"init\['head_pose'\] must be one Similarity"):
        solve_landmarks(rig, pts, ids, camera=CAMERA, init={"head_pose": hp})

    # weak perspective: [u, v] = head_pose(X)[:2], scale in pixels per unit
    s = np.array([100.0, 120.0, 90.0])
    tw = np.column_stack([[300.0, 320, 310], [200.0, 190, 210], np.zeros(3)])
    weak_pts = project_landmarks(rig, W, ids, R, tw, scales=s)
    weak = solve_landmarks(rig, weak_pts, ids, weak_perspective=True, l2=1e-6)
    np.testing.assert_allclose(weak.head_pose.scale, s, rtol=1e-6)
    X = evaluate(rig, weak.weights)[:, ids]
    np.testing.assert_allclose(weak.head_pose.apply(X)[..., :2], weak_pts, atol=1e-5)
