"""Pinhole intrinsics and the projection of camera-space points: blendrig's one camera convention.

Camera space follows OpenCV: x right, y down, z forward (the viewing direction), so a point in
front of the camera has z > 0. Pixels: u to the right, v down, in pixels, with the *centre* of
the top-left pixel at (0, 0) — pixel column i, row j is centred on (i, j), and an image W pixels
wide spans u ∈ [−0.5, W − 0.5]. A point (x, y, z) lands at

    u = fx · x / z + cx,        v = fy · y / z + cy,        K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]

A pose takes model coordinates into camera space: a :class:`blendrig.transform.Similarity`
(scale 1 for a rigid pose), so model point X is seen at ``intrinsics.project(pose(X))``.
Rotation vectors convert through :func:`blendrig.transform.rotation_from_vector` (scipy's
``Rotation``); :func:`blendrig.transform.skew` is the derivative both pose fitters use.

Users: :func:`blendrig.solve.solve_landmarks` and :meth:`blendrig.select.LocalModel.fit_points`
take ``camera=`` as anything :meth:`Intrinsics.of` accepts; :meth:`blendrig.render.Camera.intrinsics`
and :meth:`~blendrig.render.Camera.pose` give the renderer's camera in this convention, so a
rendered picture can be fitted with the camera it was rendered with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import BlendrigError, ShapeError

__all__ = ["Intrinsics"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (no skew, no lens distortion).

    Attributes
    ----------
    fx, fy : float
        Focal lengths in pixels (> 0).
    cx, cy : float
        Principal point in pixels (the convention of the module docstring: pixel centres at
        integers).

    Build one from any accepted form with :meth:`of`: a 4-sequence ``(fx, fy, cx, cy)``, a 3×3
    matrix ``K`` or an Intrinsics.
    """

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        try:
            vals = [float(getattr(self, n)) for n in ("fx", "fy", "cx", "cy")]
        except (TypeError, ValueError):
            raise BlendrigError(f"Intrinsics needs four numbers fx, fy, cx, cy; got {self.fx!r}, "
                                f"{self.fy!r}, {self.cx!r}, {self.cy!r}") from None
        for n, v in zip(("fx", "fy", "cx", "cy"), vals):
            object.__setattr__(self, n, v)
        _check_values("Intrinsics", *vals)

    # ------------------------------------------------------------------ construction
    @classmethod
    def of(cls, camera, name: str = "camera") -> "Intrinsics":
        """``camera`` as Intrinsics: ``(fx, fy, cx, cy)``, a 3×3 ``K`` or an Intrinsics.

        ``name`` is the argument's name in error messages.
        """
        if isinstance(camera, Intrinsics):
            return camera
        if camera is None or isinstance(camera, (str, bytes)):
            raise BlendrigError(f"{name} must be (fx, fy, cx, cy), a 3x3 intrinsic matrix K or an "
                                f"Intrinsics; got {camera!r}")
        try:
            a = np.asarray(camera, dtype=np.float64)
        except (TypeError, ValueError):
            raise BlendrigError(f"{name} must be (fx, fy, cx, cy), a 3x3 intrinsic matrix K or an "
                                f"Intrinsics; got {camera!r:.80}") from None
        if a.shape == (4,):
            _check_values(name, *a)
            return cls(*a)
        if a.shape == (3, 3):
            if not np.isfinite(a).all():
                raise BlendrigError(f"{name}: K must be finite; got {a.tolist()}")
            if a[1, 0] != 0 or a[2, 0] != 0 or a[2, 1] != 0 or a[2, 2] != 1:
                raise BlendrigError(f"{name}: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; got "
                                    f"{a.tolist()}")
            if a[0, 1] != 0:
                raise BlendrigError(f"{name}: K has skew K[0, 1] = {a[0, 1]:g}; blendrig cameras have "
                                    "none (K[0, 1] must be 0)")
            _check_values(name, a[0, 0], a[1, 1], a[0, 2], a[1, 2])
            return cls(a[0, 0], a[1, 1], a[0, 2], a[1, 2])
        raise ShapeError(f"{name} must be (fx, fy, cx, cy) (shape (4,)) or a 3x3 intrinsic matrix K; "
                         f"got shape {a.shape}")

    @classmethod
    def from_fov(cls, fov: float, width: int, height: int) -> "Intrinsics":
        """Square pixels, the principal point at the image centre, vertical field of view ``fov``
        degrees over ``height`` pixels (what :class:`blendrig.render.Camera` renders)."""
        if not (0.0 < float(fov) < 180.0):
            raise BlendrigError(f"fov must be in (0, 180) degrees; got {fov!r}")
        w, h = _size(width, "width"), _size(height, "height")
        f = 0.5 * h / math.tan(math.radians(float(fov)) / 2)
        # pixel centres at integers: the image centre is at (w - 1) / 2, (h - 1) / 2
        return cls(f, f, 0.5 * w - 0.5, 0.5 * h - 0.5)

    # ------------------------------------------------------------------ use
    @property
    def matrix(self) -> np.ndarray:
        """K (3, 3) float64 (a new array)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def as_tuple(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)``."""
        return (self.fx, self.fy, self.cx, self.cy)

    def project(self, points) -> np.ndarray:
        """Pixels (…, 2) of camera-space points (…, 3) (z > 0 in front of the camera).

        A point with z ≤ 0 has no meaningful pixel; it is projected all the same (inf or a
        mirrored position), so check ``z > 0`` where it can happen.
        """
        return self._project(_points(points, "points"))

    def jacobian(self, points) -> np.ndarray:
        """d pixel / d point (…, 2, 3) at camera-space points (…, 3)."""
        return self._jacobian(_points(points, "points"))

    def normalized(self, pixels) -> np.ndarray:
        """Normalized image coordinates (x / z, y / z) (…, 2) of pixels (…, 2)."""
        p = np.asarray(pixels, dtype=np.float64)
        if p.ndim < 1 or p.shape[-1] != 2:
            raise ShapeError(f"pixels must have shape (..., 2); got {p.shape}")
        return (p - (self.cx, self.cy)) / (self.fx, self.fy)

    # unvalidated forms for the fitters' inner loops
    def _project(self, P: np.ndarray) -> np.ndarray:
        z = P[..., 2]
        return np.stack([self.fx * P[..., 0] / z + self.cx, self.fy * P[..., 1] / z + self.cy], axis=-1)

    def _jacobian(self, P: np.ndarray) -> np.ndarray:
        z = P[..., 2]
        J = np.zeros(P.shape[:-1] + (2, 3))
        J[..., 0, 0] = self.fx / z
        J[..., 0, 2] = -self.fx * P[..., 0] / z ** 2
        J[..., 1, 1] = self.fy / z
        J[..., 1, 2] = -self.fy * P[..., 1] / z ** 2
        return J


def _check_values(name: str, fx, fy, cx, cy) -> None:
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)):
        raise BlendrigError(f"{name}: fx, fy, cx, cy must be finite; got ({fx:g}, {fy:g}, {cx:g}, {cy:g})")
    if not (fx > 0 and fy > 0):
        raise BlendrigError(f"{name}: the focal lengths fx, fy must be > 0 (pixels); got fx={fx:g}, fy={fy:g}")


def _size(value, name: str) -> int:
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = 0
    if n != value or n < 1:
        raise BlendrigError(f"{name} must be a positive number of pixels; got {value!r}")
    return n


def _points(points, name: str) -> np.ndarray:
    P = np.asarray(points, dtype=np.float64)
    if P.ndim < 1 or P.shape[-1] != 3:
        raise ShapeError(f"{name} must have shape (..., 3) (camera-space points); got {P.shape}")
    return P
