"""The paper's landmark tracker: a cascade of regression trees on pixel-difference features.

Paper 004 (Cho et al.), sec. 2.2: a face box (Viola-Jones) places the mean shape; each
regressor of a cascade reads the intensity difference of pixel pairs indexed in the current
shape's local frame ("the selected pixels are indexed by the same local coordinate"), drops them
down regression trees, and adds the leaves' delta shapes. Trees are grown by *correlation-based
feature selection*: at each node the target Delta S = S_true - S_current is projected on a random
direction, and the pixel pair whose difference correlates most with that projection is the
node's feature; its threshold is the one that best splits the residuals. Boosting (each tree
fits what the trees before it left, shrunk), the pixel pool per stage and the correlation of a
difference from per-pixel covariances follow Cao et al. 2012 (the paper's [10]); leaves and
pixels living in the mean shape's frame follow Kazemi & Sullivan 2014.

Everything happens on a square crop around the box, resized to ``crop`` pixels and normalized to
zero mean, unit variance (so a change of exposure does not move the features): the crop costs
one ``cv2.warpAffine`` of the region it reads, the rest one numba call.

Training (:meth:`LandmarkTracker.train`) takes frames with 68 points a teacher gave them
(MediaPipe through :mod:`blendrig.capture.layout68`, or a rig's own landmarks on renders, see
:func:`rig_frames`) and their boxes, and augments each frame ``augment`` times with a random
shift, scale and roll of the crop (and a mirror image), so that the cascade learns to correct the
box's errors.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, FormatError, ShapeError
from ..atomic import atomic_path
from ..validate import check_memory, json_values, progress_callback
from . import layout68

__all__ = ["LandmarkTracker", "box_from_shape", "rig_frames", "nme", "FORMAT_VERSION"]

FORMAT_VERSION = 1


def _cv2():
    try:
        import cv2
    except ImportError:  # pragma: no cover - the capture extra
        from ..errors import MissingDependencyError
        raise MissingDependencyError("opencv-python", "capture") from None
    return cv2


def _gray(image, name: str = "image") -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = _cv2().cvtColor(np.ascontiguousarray(a[..., :3]).astype(np.uint8, copy=False), _cv2().COLOR_RGB2GRAY)
    if a.ndim != 2 or a.size == 0:
        raise ShapeError(f"{name} must be a grey (H, W) or colour (H, W, 3) image; got shape {a.shape}")
    if a.dtype != np.uint8:
        if a.dtype.kind == "f" and a.size and float(np.nanmax(a)) <= 1.0:
            a = a * 255.0
        a = np.clip(np.nan_to_num(a), 0, 255).astype(np.uint8)
    return a


def _check_box(box, name: str = "box") -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,) or not np.isfinite(b).all() or b[2] <= 1 or b[3] <= 1:
        raise ShapeError(f"{name} must be (x, y, width, height) with width, height > 1 pixel; "
                         f"got {np.asarray(box).tolist()}")
    return b


def box_from_shape(shape68, *, grow: float = 0.0) -> np.ndarray:
    """The bounding box (x, y, width, height) of 68 points (``grow``: a fraction added per side).

    Use it for boxes that follow the landmarks between detections; train and track with boxes
    from the same source.
    """
    s = np.asarray(shape68, dtype=np.float64)
    if s.shape != (layout68.N_POINTS, 2) or not np.isfinite(s).all():
        raise ShapeError(f"shape68 must be a finite (68, 2) array; got {s.shape}")
    lo, hi = s.min(axis=0), s.max(axis=0)
    size = hi - lo
    return np.array([lo[0] - grow * size[0], lo[1] - grow * size[1],
                     size[0] * (1 + 2 * grow), size[1] * (1 + 2 * grow)])


def nme(predicted, truth) -> np.ndarray:
    """Mean point distance over the inter-ocular distance (outer eye corners) of ``truth``, per
    frame: (T, 68, 2), (T, 68, 2) -> (T,)."""
    p, t = np.asarray(predicted, float), np.asarray(truth, float)
    if p.shape != t.shape or p.shape[-2:] != (68, 2):
        raise ShapeError(f"predicted and truth must both have shape (T, 68, 2); got {p.shape}, {t.shape}")
    return np.linalg.norm(p - t, axis=-1).mean(axis=-1) / layout68.interocular(t)


def _crop_matrix(box, crop: int, margin: float, roll: float = 0.0, zoom: float = 1.0, shift=(0.0, 0.0)):
    """2x3 affine image -> crop: the square around the box centre (side = the box's larger side
    x (1 + 2 margin) / zoom), rolled by ``roll`` radians, its centre moved by ``shift`` x side."""
    x, y, w, h = box
    side = max(w, h) * (1.0 + 2.0 * margin) / zoom
    cx, cy = x + w / 2 + shift[0] * side, y + h / 2 + shift[1] * side
    s = crop / side
    c, n = s * np.cos(roll), s * np.sin(roll)
    return np.array([[c, -n, crop / 2 - (c * cx - n * cy)], [n, c, crop / 2 - (n * cx + c * cy)]])


def _warp(gray, A, crop: int) -> np.ndarray:
    cv2 = _cv2()
    # warp only the part of the picture the crop reads (its corners mapped back, 2 px to spare):
    # the same pixels, without OpenCV visiting the whole frame
    a, b, tx, ty = float(A[0, 0]), float(A[1, 0]), float(A[0, 2]), float(A[1, 2])
    det = a * a + b * b
    xs, ys = [], []
    for u, v in ((0.0, 0.0), (crop, 0.0), (0.0, crop), (crop, crop)):
        du, dv = u - tx, v - ty
        xs.append((a * du + b * dv) / det)
        ys.append((-b * du + a * dv) / det)
    H, W = gray.shape
    x0 = max(0, min(math.floor(min(xs)) - 2, W - 1))
    y0 = max(0, min(math.floor(min(ys)) - 2, H - 1))
    x1 = max(x0 + 1, min(math.ceil(max(xs)) + 3, W))
    y1 = max(y0 + 1, min(math.ceil(max(ys)) + 3, H))
    B = A.copy()
    B[0, 2] += a * x0 - b * y0
    B[1, 2] += b * x0 + a * y0
    return cv2.warpAffine(gray[y0:y1, x0:x1], B, (crop, crop), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


def _apply(A, pts) -> np.ndarray:
    return pts @ A[:, :2].T + A[:, 2]


class LandmarkTracker:
    """A trained cascade (see the module docstring); make one with :meth:`train` or :meth:`load`.

    Attributes
    ----------
    mean : (68, 2) float32
        The mean shape in crop pixels, where every prediction starts.
    crop, margin : int, float
        The crop's size in pixels and the margin around the box (fraction of its side).
    params : dict
        The training settings (stages, trees, depth, pixels, ...).
    """

    def __init__(self, mean, anchors, offsets, feat_m, feat_n, thresholds, leaves, *, crop: int,
                 margin: float, params: dict | None = None, layout: str = layout68.LAYOUT):
        self.mean = np.ascontiguousarray(mean, dtype=np.float32)
        self.anchors = np.ascontiguousarray(anchors, dtype=np.int64)
        self.offsets = np.ascontiguousarray(offsets, dtype=np.float32)
        self.feat_m = np.ascontiguousarray(feat_m, dtype=np.int64)
        self.feat_n = np.ascontiguousarray(feat_n, dtype=np.int64)
        self.thresholds = np.ascontiguousarray(thresholds, dtype=np.float32)
        self.leaves = np.ascontiguousarray(leaves, dtype=np.float32)
        T, K, nodes = self.thresholds.shape
        if (self.mean.shape != (68, 2) or self.anchors.shape[0] != T or self.offsets.shape[:2] != self.anchors.shape
                or self.feat_m.shape != (T, K, nodes) or self.feat_n.shape != (T, K, nodes)
                or self.leaves.shape != (T, K, nodes + 1, 136)):
            raise ShapeError("LandmarkTracker arrays do not agree in shape (a damaged model?)")
        self.crop, self.margin = int(crop), float(margin)
        self.params = dict(params or {})
        self.layout = str(layout)

    def __repr__(self) -> str:
        T, K, nodes = self.thresholds.shape
        return f"LandmarkTracker(stages={T}, trees={K}, depth={int(np.log2(nodes + 1))}, crop={self.crop})"

    # ------------------------------------------------------------------ prediction
    def predict(self, gray, box) -> np.ndarray:
        """The 68 points of the face in ``box``.

        Parameters
        ----------
        gray : (H, W) uint8 (or (H, W, 3) RGB)
        box : (4,) float
            (x, y, width, height) in pixels, from the same source as the training boxes.

        Returns
        -------
        (68, 2) float
            Points in the image's pixels.
        """
        from ._ert_kernels import predict_one

        img, b = _gray(gray, "gray"), _check_box(box)
        A = _crop_matrix(b, self.crop, self.margin)
        shape = self.mean.copy()
        predict_one(_warp(img, A, self.crop), self.mean, self.anchors, self.offsets, self.feat_m,
                    self.feat_n, self.thresholds, self.leaves, shape)
        # the crop has no roll here: image = (crop - t) / s
        s = A[0, 0]
        return (shape.astype(np.float64) - A[:, 2]) / s

    # ------------------------------------------------------------------ training
    @classmethod
    def train(cls, images, shapes68, boxes, *, stages: int = 10, trees: int = 60, depth: int = 4,
              pixels: int = 300, augment: int = 12, shrinkage: float = 0.1, crop: int = 96,
              margin: float = 0.15, roll: float = 25.0, zoom: float = 0.3, shift: float = 0.18,
              flip: bool = True, locality: float = 0.0, seed: int = 0, progress=None) -> "LandmarkTracker":
        """Train a cascade from frames labelled with 68 points.

        Parameters
        ----------
        images : sequence of N (H, W) uint8 images (or RGB)
        shapes68 : (N, 68, 2) float
            The teacher's points per frame, in image pixels.
        boxes : (N, 4) float
            Face boxes (x, y, width, height), as the tracker will be given them.
        stages, trees, depth : int
            Cascade length, trees per stage, levels per tree (2**depth - 1 features per tree).
        pixels : int
            Candidate pixels sampled per stage (pairs among them are the features).
        augment : int
            Crops per frame, each with a random roll (up to ``roll`` degrees), zoom (up to
            +-``zoom``), shift (up to ``shift`` of the side); one more unperturbed. With
            ``flip`` every crop also gives its mirror image. Wide ranges matter: on a real video
            (benchmarks/bench_tracker.py) they are what keeps the tracker on faces turned further
            than in its training frames, and its own box from drifting.
        shrinkage : float
            Each tree adds this share of its leaves' mean residual.
        locality : float
            When > 0, a pixel pair's correlation is weighed by exp(-distance / (locality x the
            mean face's width)), favouring near pairs; 0 is the paper's plain correlation.
        progress : callable(done, total, message=None), optional
            Called after each stage.

        Returns
        -------
        LandmarkTracker
        """
        from . import _ert_kernels as K

        progress = progress_callback(progress)
        if isinstance(images, np.ndarray) and images.ndim in (3, 4):
            images = list(images)
        try:
            N = len(images)
        except TypeError:
            raise ShapeError(f"images must be a sequence of images; got {type(images).__name__}") from None
        shapes = np.asarray(shapes68, dtype=np.float64)
        bx = np.asarray(boxes, dtype=np.float64)
        if shapes.shape != (N, 68, 2) or not np.isfinite(shapes).all():
            raise ShapeError(f"shapes68 must be a finite ({N}, 68, 2) array (one per image); got {shapes.shape}")
        if bx.shape != (N, 4):
            raise ShapeError(f"boxes must have shape ({N}, 4) (one per image); got {bx.shape}")
        for name, v, lo in (("stages", stages, 1), ("trees", trees, 1), ("depth", depth, 1),
                            ("pixels", pixels, 2), ("augment", augment, 0), ("crop", crop, 16)):
            if int(v) != v or v < lo:
                raise BlendrigError(f"{name} must be an integer >= {lo}; got {v!r}")
        for name, v, top in (("roll", roll, 90.0), ("zoom", zoom, 0.5), ("shift", shift, 0.5),
                             ("margin", margin, 2.0), ("locality", locality, np.inf)):
            if not (np.isfinite(float(v)) or top == np.inf) or not 0 <= float(v) <= top:
                raise BlendrigError(f"{name} must be in [0, {top}]; got {v!r}")
        if N < 2 or not 0 < shrinkage <= 1 or depth > 10:
            raise BlendrigError(f"train needs at least 2 images, 0 < shrinkage <= 1, depth <= 10; got "
                                f"{N} images, shrinkage={shrinkage}, depth={depth}")
        per = (int(augment) + 1) * (2 if flip else 1)
        # the crops (float32), pixel values and covariances per stage, residuals: the peak
        check_memory(N * per * (4 * crop * crop + 4 * 2 * pixels + 8 * 3 * 136) + 8 * pixels ** 2,
                     f"training the tracker on {N} frames x {per} augmented crops")
        rng = np.random.default_rng(seed)
        M = N * per
        crops = np.empty((M, crop, crop), np.float32)
        truth = np.empty((M, 68, 2), np.float32)
        mirror = list(layout68.MIRROR_68)
        m = 0
        for i in range(N):
            img, b = _gray(images[i], f"images[{i}]"), _check_box(bx[i], f"boxes[{i}]")
            for r in range(int(augment) + 1):
                jit = (0.0, 1.0, (0.0, 0.0)) if r == 0 else (
                    np.radians(rng.uniform(-roll, roll)), 1.0 + rng.uniform(-zoom, zoom),
                    tuple(rng.uniform(-shift, shift, 2)))
                A = _crop_matrix(b, crop, margin, *jit)
                K.normalize_crop(_warp(img, A, crop), crops[m])
                truth[m] = _apply(A, shapes[i])
                m += 1
                if flip:  # the mirror image: x -> crop - 1 - x, left and right points swapped
                    crops[m] = crops[m - 1][:, ::-1]
                    truth[m] = truth[m - 1][mirror]
                    truth[m, :, 0] = crop - 1 - truth[m, :, 0]
                    m += 1
        M = len(crops)
        mean = truth.mean(axis=0)
        current = np.repeat(mean[None], M, axis=0)
        n_nodes = 2 ** depth - 1
        lo, hi = mean.min(axis=0), mean.max(axis=0)
        pad = 0.1 * (hi - lo)
        decay = 0.0 if not locality > 0 else 1.0 / (float(locality) * float(hi[0] - lo[0]))
        T_, K_ = int(stages), int(trees)
        anchors = np.zeros((T_, pixels), np.int64)
        offsets = np.zeros((T_, pixels, 2), np.float32)
        fm = np.zeros((T_, K_, n_nodes), np.int64)
        fn = np.zeros((T_, K_, n_nodes), np.int64)
        th = np.zeros((T_, K_, n_nodes), np.float32)
        leaves = np.zeros((T_, K_, n_nodes + 1, 136), np.float32)
        sims = np.zeros((M, 2))
        leaf_of = np.zeros(M, np.int64)
        for t in range(T_):
            # candidate pixels around the mean face, each tied to its nearest landmark
            pts = rng.uniform(lo - pad, hi + pad, (pixels, 2)).astype(np.float32)
            anchors[t] = np.argmin(((pts[:, None] - mean[None]) ** 2).sum(-1), axis=1)
            offsets[t] = pts - mean[anchors[t]]
            K.similarity(mean, current, sims)
            rho = np.zeros((M, pixels), np.float32)
            K.sample_pixels(crops, current, sims, anchors[t], offsets[t], rho)
            centred = rho - rho.mean(axis=0)
            cov = (centred.T.astype(np.float64) @ centred) / M
            var = np.ascontiguousarray(np.diag(cov))
            del centred
            # residual in the mean frame: the inverse of each sample's similarity applied to Delta S
            a, b = sims[:, 0:1], sims[:, 1:2]
            det = a ** 2 + b ** 2
            d = truth - current
            resid = np.empty((M, 68, 2), np.float32)
            resid[:, :, 0] = (a * d[:, :, 0] + b * d[:, :, 1]) / det
            resid[:, :, 1] = (-b * d[:, :, 0] + a * d[:, :, 1]) / det
            resid = resid.reshape(M, 136)
            acc = np.zeros((M, 136), np.float32)
            for k in range(K_):
                dirs = rng.standard_normal((n_nodes, 136))
                dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
                K.grow_tree(rho, resid, depth, dirs, var, cov, pts, decay, float(shrinkage), fm[t, k], fn[t, k],
                            th[t, k], leaves[t, k], leaf_of)
                K.apply_tree_leaves(resid, leaves[t, k], leaf_of, acc)
            acc = acc.reshape(M, 68, 2)
            current = current + np.stack([a * acc[:, :, 0] - b * acc[:, :, 1],
                                          b * acc[:, :, 0] + a * acc[:, :, 1]], axis=2).astype(np.float32)
            if progress is not None:
                progress(t + 1, T_, f"stage {t + 1}: error {float(np.abs(truth - current).mean()):.3f} px")
        params = {"stages": T_, "trees": K_, "depth": int(depth), "pixels": int(pixels), "augment": int(augment),
                  "shrinkage": float(shrinkage), "roll": float(roll), "zoom": float(zoom), "shift": float(shift),
                  "flip": bool(flip), "locality": float(locality), "seed": int(seed), "frames": N, "samples": M,
                  "train_error_px": float(np.linalg.norm(truth - current, axis=2).mean())}
        return cls(mean, anchors, offsets, fm, fn, th, leaves, crop=crop, margin=margin, params=params)

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """Write the tracker as ``.npz`` (atomically); returns the path."""
        path = Path(path)
        with atomic_path(path, suffix=".npz.tmp") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, kind=np.array("blendrig-landmark-tracker"), version=np.array(FORMAT_VERSION),
                         layout=np.array(self.layout), mean=self.mean, anchors=self.anchors, offsets=self.offsets,
                         feat_m=self.feat_m, feat_n=self.feat_n, thresholds=self.thresholds, leaves=self.leaves,
                         crop=np.array(self.crop), margin=np.array(self.margin),
                         params=np.array(json.dumps(json_values(self.params, "params"))))
        return path

    @classmethod
    def load(cls, path) -> "LandmarkTracker":
        """Read a tracker written by :meth:`save`; one for another landmark layout is refused."""
        path = Path(path)
        data = layout68.read_model(path, "blendrig-landmark-tracker", "landmark tracker",
                                   "blendrig capture train-landmarks", FORMAT_VERSION)
        try:
            params = json.loads(str(data["params"])) if "params" in data else {}
            return cls(data["mean"], data["anchors"], data["offsets"], data["feat_m"], data["feat_n"],
                       data["thresholds"], data["leaves"], crop=int(data["crop"]), margin=float(data["margin"]),
                       params=params, layout=layout68.LAYOUT)
        except (KeyError, ShapeError, ValueError) as exc:
            raise FormatError(path, f"damaged tracker file ({exc})") from None


def rig_frames(rig, weights, poses=None, *, size: int = 256, landmarks=None, render: bool = True):
    """Frames of a rig with known 68 points: planted truth for the tracker and the classifier.

    Parameters
    ----------
    rig : Rig
    weights : (T, K) float
        The rig's weights per frame.
    poses : (T, 3) float, optional
        Head rotation per frame as a rotation vector in degrees (x: nod, y: turn, z: roll),
        about the centre of the face; default none.
    size : int
        Square image size in pixels.
    landmarks : (68,) int, optional
        The rig's vertex of each iBUG point; default ``rig.metadata["landmarks_multipie68"]``
        (the embedded sample rig has them).
    render : bool
        False gives the points only (no images: fast).

    Returns
    -------
    images : (T, size, size) uint8 or None
        Grey renders (one camera framing the neutral face for every frame).
    shapes : (T, 68, 2) float
        The landmark vertices projected into those images (pixels).
    """
    from ..evaluate import evaluate
    from ..render import render_image
    from ..render.camera import Camera
    from ..transform import rotation_from_vector

    ids = landmarks if landmarks is not None else rig.metadata.get("landmarks_multipie68")
    if ids is None:
        raise BlendrigError("the rig has no metadata['landmarks_multipie68']; pass landmarks= (68 vertex ids)")
    from ..validate import vertex_ids
    ids = vertex_ids(ids, "landmarks", rig.V)
    if len(ids) != 68:
        raise ShapeError(f"landmarks must hold 68 vertex ids; got {len(ids)}")
    W = np.asarray(weights, dtype=np.float64)
    if W.ndim != 2 or W.shape[1] != rig.K:
        raise ShapeError(f"weights must have shape (T, {rig.K}); got {W.shape}")
    T = len(W)
    rot = np.zeros((T, 3)) if poses is None else np.asarray(poses, dtype=np.float64)
    if rot.shape != (T, 3) or not np.isfinite(rot).all():
        raise ShapeError(f"poses must be a finite ({T}, 3) array of rotation vectors in degrees; got {rot.shape}")
    face = rig.parts[0]
    keep = [p for p in rig.parts if "teeth" not in p.name.lower() and "gum" not in p.name.lower()]
    faces = np.concatenate([rig.faces[p.faces] for p in keep])
    centre = rig.neutral[face.vertices].mean(axis=0)
    cam = Camera.fit(rig.neutral[face.vertices], "front", margin=0.12)
    images = np.zeros((T, size, size), np.uint8) if render else None
    shapes = np.zeros((T, 68, 2))
    # points only: evaluate just the landmark vertices (the rig restricted to them)
    small, at = (rig, ids) if render else (rig.subset(ids), np.searchsorted(np.unique(ids), ids))
    for t in range(T):
        P = evaluate(small, W[t])
        R = rotation_from_vector(np.radians(rot[t]))
        P = (P - centre) @ R.T + centre
        sx, sy, *_ = cam.project(P[at], size, size)
        shapes[t] = np.stack([sx, sy], axis=1) - 0.5  # pixel centres at integers, as OpenCV's
        if render:
            img = render_image(P, faces, camera=cam, size=(size, size))
            images[t] = _gray(img)
    return images, shapes
