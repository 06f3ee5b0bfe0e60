"""Weights and head pose from 2D landmarks: model-based tracking of video (paper 001 §5.2).

A landmark l sits on rig vertex v_l. For weights w and head pose (R, t, s) its camera-space
point is ``P_l = s R (b0_l + Σ_k w_k d_kl) + t`` and its pixel is

* perspective (s = 1; the pinhole camera of :mod:`blendrig.camera`: x right, y down, z forward,
  pixel centres at integers): ``u = fx P_x / P_z + cx``,  ``v = fy P_y / P_z + cy``;
* weak perspective (scaled orthographic): ``[u, v] = [P_x, P_y]`` with s in pixels per rig unit
  and t = (t_x, t_y, 0) in pixels — linear in w for a fixed pose, as the paper notes.

The head pose of every frame is a :class:`blendrig.transform.Similarity` (``LandmarkResult.
head_pose``), the one head-pose type of blendrig's results; a picture rendered with
:class:`blendrig.render.Camera` is fitted with ``camera=cam.intrinsics(W, H)`` and its head
pose comes out as ``cam.pose()`` composed with the head's motion in the model frame.

"The perspective nonlinearity requires the use of nonlinear optimization" (§5.2): each frame
minimizes ``Σ_l |proj_l − p_l|² + l2 |w − w_prior|²`` (pixels²) subject to the slider limits
with Levenberg–Marquardt. Every step linearizes the projection (rotation updated by an
axis-angle increment, R ← exp([δ]×) R) and solves the damped, box-constrained linear problem
exactly with the batched QP solver of :mod:`blendrig.solve.bounded` (so the weights stay inside
their limits at every iterate). Frame t starts from frame t−1's solution; the first frame's pose
comes from a closed-form scaled-orthographic fit of the landmarks.

With 68 landmarks and ~50 targets the weights are not all determined by the points; the L2 term
(toward zero or a given pose) picks the smallest-change solution, and it is the face — not each
weight — that is recovered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics
from ..validate import as_array, nonnegative, progress_callback, vertex_ids
from ..errors import BlendrigError, ShapeError
from ..transform import Similarity
from ..evaluate import basis
from ..rig import Rig
from .bounds import resolve_bounds
from ..threads import serial
from ._lmfit import _fit_frame, _initial_pose, _Model

__all__ = ["solve_landmarks", "project_landmarks", "LandmarkResult", "FrameFitter", "DEFAULT_L2"]

# Default L2 weight (pixels² per weight²): a unit weight change costs as much as a 1-pixel
# misfit of one landmark, small next to what a target moves a landmark at video scale.
DEFAULT_L2 = 1.0
MIN_POINTS = 4


@dataclass(frozen=True, eq=False)
class LandmarkResult:
    """What :func:`solve_landmarks` returns (rows of skipped frames are NaN).

    Attributes
    ----------
    weights : (T, K) array
    head_pose : Similarity
        A batch of T (one for a single frame's points): model → camera. Perspective: rotation
        R, translation t in the rig's units, scale 1 (camera space of :mod:`blendrig.camera`).
        Weak perspective: ``[u, v] = head_pose(X)[:2]``, i.e. scale s in pixels per rig unit and
        translation (t_x, t_y, 0) in pixels.
    rmse_px : (T,) array
        Root mean square reprojection error over the frame's valid landmarks, in pixels.
    iterations : (T,) int array
    converged : (T,) bool array
    skipped : (S,) int array
        Frames with fewer than 4 valid landmarks.
    names : tuple of str
    model : "perspective" or "weak_perspective"
    """

    weights: np.ndarray
    head_pose: Similarity
    rmse_px: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    skipped: np.ndarray
    names: tuple[str, ...]
    model: str


def _camera(camera, weak: bool) -> Intrinsics | None:
    if weak:
        if camera is not None:
            raise BlendrigError("give camera (perspective) or weak_perspective=True, not both")
        return None
    if camera is None:
        raise BlendrigError("perspective fitting needs camera=(fx, fy, cx, cy) in pixels (or a 3x3 K, "
                            "or an Intrinsics); or pass weak_perspective=True")
    return Intrinsics.of(camera, "camera")


def _ids(vertex_ids_, V: int) -> np.ndarray:
    return vertex_ids(vertex_ids_, "vertex_ids", V)


def project_landmarks(rig: Rig, weights, vertex_ids, rotations=None, translations=None, *,
                      camera=None, scales=None, head_pose=None) -> np.ndarray:
    """Pixels of the landmarks for given weights and poses: (T, L, 2) (or (L, 2) for one frame).

    Parameters
    ----------
    rig : Rig
        A linear rig.
    weights : (T, K) or (K,) array
    vertex_ids : (L,) int array
    rotations, translations : (T, 3, 3) / (3, 3) and (T, 3) / (3,) arrays
        The head pose (model → camera), or give ``head_pose`` instead.
    camera : (fx, fy, cx, cy), 3x3 K or Intrinsics, optional
        Perspective projection; without it, weak perspective with ``scales`` (T,) and pixel
        translations.
    scales : (T,) array, optional
        Weak perspective only (pixels per rig unit).
    head_pose : Similarity, optional
        The pose as :attr:`LandmarkResult.head_pose` gives it (one or T transforms), in place
        of rotations, translations and scales. Perspective needs its scale to be 1.

    See the module docstring for the formulas.
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    ids = _ids(vertex_ids, rig.V)
    W = np.asarray(weights, dtype=np.float64)
    single = W.ndim == 1
    W = as_array(W[None] if single else W, "weights", (None, rig.K))
    T = W.shape[0]
    weak = camera is None
    cam = _camera(camera, weak)
    if isinstance(rotations, Similarity) and head_pose is None:
        rotations, head_pose = None, rotations
    if head_pose is not None:
        if not isinstance(head_pose, Similarity):
            raise BlendrigError(f"head_pose must be a Similarity; got {type(head_pose).__name__}")
        if rotations is not None or translations is not None or scales is not None:
            raise BlendrigError("give head_pose or rotations/translations/scales, not both")
        rotations, translations = head_pose.rotation, head_pose.translation
        scales = head_pose.scale
        if not weak and not np.allclose(scales, 1.0):
            raise BlendrigError(f"a perspective head_pose has scale 1; got scale {np.ravel(scales)[:3]}")
    if rotations is None or translations is None:
        raise BlendrigError("project_landmarks needs rotations and translations (or head_pose)")
    R = np.broadcast_to(as_array(rotations, "rotations", (None,) * np.ndim(rotations)), (T, 3, 3))
    t = np.broadcast_to(as_array(translations, "translations", (None,) * np.ndim(translations)), (T, 3))
    if weak:
        if scales is None:
            raise BlendrigError("weak perspective needs scales (or give camera for perspective)")
        s = np.broadcast_to(np.asarray(scales, dtype=np.float64), (T,))
    X = evaluate_points(rig, W, ids)
    Y = np.einsum("tij,tlj->tli", R, X)
    if weak:
        out = s[:, None, None] * Y[..., :2] + t[:, None, :2]
    else:
        out = cam._project(Y + t[:, None])
    return out[0] if single else out


def evaluate_points(rig: Rig, W: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Model positions of vertices ``ids`` for weights W (T, K) of a linear rig: (T, L, 3)."""
    b0, D = _landmark_basis(rig, ids)
    return b0 + np.einsum("ljk,tk->tlj", D, W)


def _landmark_basis(rig: Rig, ids: np.ndarray):
    if rig.inbetweens or rig.combinations:
        raise BlendrigError("landmark fitting needs a linear rig; this one has in-betweens or "
                            "combination shapes (drop them with rig.replace(inbetweens=(), "
                            "combinations=()) to fit the base targets)")
    B = basis(rig, np.float64)
    D = B[1:1 + rig.K].reshape(rig.K, rig.V, 3)[:, ids].transpose(1, 2, 0)  # (L, 3, K)
    muted = np.asarray(rig.muted, bool)
    if muted.any():
        D = D.copy()
        D[:, :, muted] = 0.0
    return np.asarray(rig.neutral, dtype=np.float64)[ids], np.ascontiguousarray(D)


class FrameFitter:
    """:func:`solve_landmarks` one frame at a time, set up once: the live path (a capture driver
    calls :meth:`fit` per video frame with that frame's prior, and no per-call set-up or
    validation of the rig is repeated). The parameters are those of :func:`solve_landmarks`;
    ``bounds`` may also be a (lo, hi) pair of (K,) arrays.
    """

    def __init__(self, rig: Rig, vertex_ids, *, camera=None, weak_perspective: bool = False,
                 bounds=True, l2: float = DEFAULT_L2, max_iter: int = 50, tol: float = 1e-10):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        self.cam = _camera(camera, bool(weak_perspective))
        self.ids = _ids(vertex_ids, rig.V)
        if isinstance(bounds, tuple) and len(bounds) == 2:
            lo = as_array(bounds[0], "bounds lo", (rig.K,))
            hi = as_array(bounds[1], "bounds hi", (rig.K,))
        else:
            lo, hi = resolve_bounds(rig, bounds)
        self.lo, self.hi = np.ascontiguousarray(lo, np.float64), np.ascontiguousarray(hi, np.float64)
        self.l2 = nonnegative(l2, "l2")
        if int(max_iter) != max_iter or max_iter < 1:
            raise BlendrigError(f"max_iter must be a positive integer; got {max_iter!r}")
        self.max_iter, self.tol = int(max_iter), float(tol)
        self.K = rig.K
        self.b0, self.D = _landmark_basis(rig, self.ids)
        self._model = _Model(self.b0, self.D, self.cam)

    def fit(self, points: np.ndarray, prior: np.ndarray, state=None, start=None):
        """Fit one frame's points (L, 2) (NaN: not seen) toward ``prior`` (K,) from ``state``
        (w, R, t, s) — the previous frame's — or, without one, from the weights ``start``
        (default the clipped prior) and a closed-form pose. Returns ((w, R, t, s), iterations,
        converged, rmse in pixels), or None when fewer than 4 points are seen. Inputs are
        trusted (the caller validated them once)."""
        valid = np.isfinite(points).all(axis=1)
        n_valid = int(valid.sum())
        if n_valid < MIN_POINTS:
            return None
        if n_valid == len(valid):
            model, p = self._model, points
        else:
            model, p = _Model(self.b0[valid], self.D[valid], self.cam), points[valid]
        if state is None:
            w = np.clip(prior if start is None else start, self.lo, self.hi)
            state = (w,) + _initial_pose(model, w, p, self.cam)
        try:
            w, R, t, s, it, ok, r = _fit_frame(model, p, *state, self.lo, self.hi, self.l2, prior,
                                               self.max_iter, self.tol)
        except BlendrigError:  # lost track (landmarks behind the camera): restart the pose
            restart = (state[0],) + _initial_pose(model, state[0], p, self.cam)
            w, R, t, s, it, ok, r = _fit_frame(model, p, *restart, self.lo, self.hi, self.l2, prior,
                                               self.max_iter, self.tol)
        rmse = float(np.sqrt(np.mean(r[0::2] ** 2 + r[1::2] ** 2)))
        return (w, R, t, s), it, ok, rmse


def solve_landmarks(rig: Rig, points, vertex_ids, *, camera=None, weak_perspective: bool = False,
                    bounds=True, l2: float = DEFAULT_L2, l2_target=None, init=None,
                    max_iter: int = 50, tol: float = 1e-10, progress=None) -> LandmarkResult:
    """Fit weights and head pose to 2D landmarks, frame by frame (warm-started).

    Parameters
    ----------
    rig : Rig
        A linear rig.
    points : (T, L, 2) or (L, 2) array
        Landmark pixels; NaN marks a landmark not seen in that frame.
    vertex_ids : (L,) int array
        The rig vertex of each landmark (ICT: ``idx_to_landmark_verts``, 68 points).
    camera : (fx, fy, cx, cy), 3x3 K or Intrinsics, optional
        Pinhole intrinsics in pixels (perspective; the convention of :mod:`blendrig.camera`:
        x right, y down, z forward, pixel centres at integers). For a picture rendered with a
        :class:`blendrig.render.Camera` ``cam`` of W × H pixels: ``cam.intrinsics(W, H)``.
    weak_perspective : bool
        Fit a scaled orthographic projection instead (no camera).
    bounds : True, False or (K, 2) array
        Slider limits (True: the rig's).
    l2 : float
        Weight of ``|w − l2_target|²`` in pixels² per weight² (> 0 keeps under-determined
        targets at the target pose).
    l2_target : (K,) array, optional
        The prior pose (default zeros).
    init : dict, optional
        Start of the first frame: any of ``weights`` (K,), ``rotation`` (3, 3), ``translation``
        (3,), ``scale``, or ``head_pose`` (one Similarity) in place of the last three. Without a
        rotation the pose is estimated in closed form.
    max_iter : int
        Levenberg–Marquardt iterations per frame at most.
    tol : float
        Stop when a step lowers the cost by less than this fraction.
    progress : callable, optional
        ``progress(done, T)`` after each frame (skipped ones included) with the number of frames
        done so far (1, 2, ..., T). It does not change the result. Default: silent.

    Returns
    -------
    LandmarkResult
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    cam = _camera(camera, bool(weak_perspective))
    ids = _ids(vertex_ids, rig.V)
    L, K = len(ids), rig.K
    pts = as_array(points, "points", (None,) * np.ndim(points), finite=False)
    single = pts.ndim == 2
    if single:
        pts = pts[None]
    if pts.ndim != 3 or pts.shape[1:] != (L, 2):
        raise ShapeError(f"points must have shape (T, {L}, 2) to match the {L} vertex_ids; got "
                         f"{np.shape(points)}")
    if np.isinf(pts).any():
        raise BlendrigError("points contain inf; use NaN for a landmark not seen")
    lo, hi = resolve_bounds(rig, bounds)
    l2 = nonnegative(l2, "l2")
    prior = np.zeros(K) if l2_target is None else as_array(l2_target, "l2_target", (K,))
    if int(max_iter) != max_iter or max_iter < 1:
        raise BlendrigError(f"max_iter must be a positive integer; got {max_iter!r}")
    progress_callback(progress)
    init = {} if init is None else dict(init)
    unknown = set(init) - {"weights", "rotation", "translation", "scale", "head_pose"}
    if unknown:
        raise BlendrigError(f"init has unknown key(s) {sorted(unknown)}; allowed: weights, rotation, "
                            "translation, scale, head_pose")
    if "head_pose" in init:
        hp = init.pop("head_pose")
        if not isinstance(hp, Similarity) or hp.batched:
            raise BlendrigError(f"init['head_pose'] must be one Similarity; got {hp!r:.60}")
        if {"rotation", "translation", "scale"} & set(init):
            raise BlendrigError("init: give head_pose or rotation/translation/scale, not both")
        init.update(rotation=hp.rotation, translation=hp.translation, scale=float(hp.scale))
    fitter = FrameFitter(rig, ids, camera=cam, weak_perspective=cam is None, bounds=(lo, hi),
                         l2=l2, max_iter=max_iter, tol=tol)
    T = pts.shape[0]
    out_w = np.full((T, K), np.nan)
    out_R = np.full((T, 3, 3), np.nan)
    out_t = np.full((T, 3), np.nan)
    out_s = np.full(T, np.nan)
    rmse = np.full(T, np.nan)
    iters = np.zeros(T, np.int64)
    conv = np.zeros(T, bool)
    skipped = []
    w = np.clip(as_array(init.get("weights", np.clip(prior, lo, hi)), "init weights", (K,)), lo, hi)
    state = None
    if "rotation" in init:
        R0 = as_array(init["rotation"], "init rotation", (3, 3))
        t0 = as_array(init.get("translation", np.zeros(3)), "init translation", (3,))
        state = (w, R0, t0, float(init.get("scale", 1.0)))
    with serial():
        for f in range(T):
            if progress is not None and f:
                progress(f, T)
            got = fitter.fit(pts[f], prior, state, w)
            if got is None:
                skipped.append(f)
                continue
            state, iters[f], conv[f], rmse[f] = got
            out_w[f], out_R[f], out_t[f], out_s[f] = state
        if progress is not None and T:
            progress(T, T)
    pick = (lambda a: a[0]) if single else (lambda a: a)  # noqa: E731
    if cam is not None:
        out_s[np.isfinite(out_s)] = 1.0  # perspective: a rigid pose
    return LandmarkResult(
        weights=pick(out_w), head_pose=Similarity(pick(out_R), pick(out_t), pick(out_s)),
        rmse_px=pick(rmse), iterations=pick(iters), converged=pick(conv),
        skipped=np.asarray(skipped, np.int64), names=rig.names,
        model="weak_perspective" if cam is None else "perspective")
