"""The viewing camera of the renderer: eye, target, up, field of view; framing a mesh.

Conventions: models look down +z with y up (ICT in cm, facecap in m), so the default "front"
camera sits on +z looking along -z, and the subject's left (+x) is on the image's right.
:meth:`Camera.intrinsics` and :meth:`Camera.pose` give the same camera in the computer-vision
convention of :mod:`blendrig.camera` (pixels, x right, y down, z forward, pixel centres at
integers), so a landmark fit can use the camera a picture was rendered with::

    K, pose = camera.intrinsics(W, H), camera.pose()
    K.project(pose(X))  ==  Camera.project(X, W, H)[:2] - 0.5     # the rasterizer's pixels

(:meth:`Camera.project` keeps the rasterizer's own coordinates, pixel centres at +0.5.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..camera import Intrinsics
from ..errors import BlendrigError, ShapeError
from ..transform import Similarity
from ..validate import as_array, check_choice

__all__ = ["Camera", "VIEWS", "PROJECTIONS"]

# direction from the target toward the eye for each preset (models face +z, y up)
VIEWS = {
    "front": (0.0, 0.0, 1.0),
    # 40 degrees around y toward the subject's left (+x)
    "three-quarter": (math.sin(math.radians(40)), 0.0, math.cos(math.radians(40))),
    "side": (1.0, 0.0, 0.0),  # the subject's left profile
}
PROJECTIONS = ("perspective", "orthographic")


def _vec3(value, name: str) -> tuple[float, float, float]:
    a = as_array(value, name, (3,))
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class Camera:
    """A pinhole (or orthographic) camera looking from ``eye`` at ``target``.

    Parameters
    ----------
    eye, target : (3,) float
        Camera position and the point at the image centre, in model units.
    up : (3,) float
        World direction that appears upward in the image (default +y).
    fov : float
        Vertical field of view in degrees (perspective).
    projection : {"perspective", "orthographic"}
    height : float, optional
        Orthographic only: half the visible height in model units.

    Use :meth:`fit` to frame a bounding box; fit once to all frames of a performance so every
    frame shares the same framing.
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 25.0
    projection: str = "perspective"
    height: float | None = None

    def __post_init__(self) -> None:
        for name in ("eye", "target", "up"):
            object.__setattr__(self, name, _vec3(getattr(self, name), f"Camera.{name}"))
        check_choice(self.projection, "Camera.projection", PROJECTIONS)
        if not (0.0 < float(self.fov) < 180.0):
            raise BlendrigError(f"Camera.fov must be in (0, 180) degrees; got {self.fov}")
        object.__setattr__(self, "fov", float(self.fov))
        if self.projection == "orthographic":
            if self.height is None or not (float(self.height) > 0 and math.isfinite(float(self.height))):
                raise BlendrigError(f"Camera.height must be a positive number for an orthographic camera; got {self.height}")
            object.__setattr__(self, "height", float(self.height))
        fwd = np.subtract(self.target, self.eye)
        if np.linalg.norm(fwd) == 0:
            raise BlendrigError(f"Camera.eye and Camera.target must differ; both are {self.eye}")
        if np.linalg.norm(np.cross(fwd, self.up)) <= 1e-9 * np.linalg.norm(fwd) * np.linalg.norm(self.up):
            raise BlendrigError(f"Camera.up {self.up} must not be parallel to the view direction {tuple(fwd)}")

    @classmethod
    def fit(
        cls,
        points,
        view: str | Sequence[float] = "front",
        *,
        projection: str = "perspective",
        fov: float = 25.0,
        margin: float = 0.05,
        aspect: float = 1.0,
        up: Sequence[float] = (0.0, 1.0, 0.0),
    ) -> "Camera":
        """Frame the axis-aligned bounding box of ``points`` (any (..., 3) array: one frame, a
        (T,V,3) performance, or just the box corners ``[lo, hi]``).

        ``view`` is a preset (``"front"``, ``"three-quarter"``, ``"side"``) or a direction from
        the box centre toward the eye. The distance is the smallest at which all eight corners
        fit inside the image of width/height ``aspect`` with ``margin`` (a fraction) to spare.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim < 1 or p.shape[-1] != 3 or p.size == 0:
            raise ShapeError(f"points must have shape (..., 3) with at least one point; got {p.shape}")
        p = p.reshape(-1, 3)
        if not np.isfinite(p).all():
            raise ShapeError("points contains NaN or inf values; all values must be finite")
        if isinstance(view, str):
            check_choice(view, "view", tuple(VIEWS))
            back = np.array(VIEWS[view])
        else:
            back = np.array(_vec3(view, "view"))
            if np.linalg.norm(back) == 0:
                raise BlendrigError("view must be a preset name or a non-zero direction; got (0, 0, 0)")
        check_choice(projection, "projection", PROJECTIONS)
        if not (margin >= 0 and aspect > 0):
            raise BlendrigError(f"margin must be >= 0 and aspect > 0; got margin={margin}, aspect={aspect}")
        back = back / np.linalg.norm(back)
        lo, hi = p.min(axis=0), p.max(axis=0)
        center = (lo + hi) / 2
        extent = float(np.linalg.norm(hi - lo)) or 1.0
        right, upv, back = _basis(back, np.asarray(up, dtype=np.float64))
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - center
        cx, cy, cz = corners @ right, corners @ upv, corners @ back
        if projection == "orthographic":
            half = max(np.abs(cy).max(), np.abs(cx).max() / aspect, 1e-3 * extent) * (1 + margin)
            eye = center + back * (cz.max() + extent)
            return cls(tuple(eye), tuple(center), tuple(up), fov, projection, float(half))
        tv = math.tan(math.radians(fov) / 2) / (1 + margin)
        th = tv * aspect
        # eye at distance D along `back`: a corner at depth D - z needs |x| <= th (D - z), |y| <= tv (D - z)
        dist = float(np.max(np.maximum(cz + np.abs(cx) / th, cz + np.abs(cy) / tv)))
        dist = max(dist, float(cz.max()) + 1e-3 * extent)
        return cls(tuple(center + back * dist), tuple(center), tuple(up), fov, projection, None)

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit (right, up, back) vectors of the image plane; ``back`` points toward the eye."""
        return _basis(np.subtract(self.eye, self.target), np.asarray(self.up))

    def intrinsics(self, width: int, height: int) -> Intrinsics:
        """The pinhole intrinsics of this camera over a ``width`` × ``height`` picture, in the
        convention of :mod:`blendrig.camera` (square pixels, principal point at the centre).

        An orthographic camera has none: its pixels are ``s * pose(X)[:2] + (cx, cy)`` with
        ``s = height / (2 * Camera.height)`` and ``(cx, cy) = (width / 2 - 0.5, height / 2 - 0.5)``
        (weak perspective: fit with ``solve_landmarks(..., weak_perspective=True)``).
        """
        if self.projection == "orthographic":
            raise BlendrigError(
                "an orthographic Camera has no pinhole intrinsics: its pixels are s * pose(X)[:2] + "
                "(cx, cy) with s = height / (2 * Camera.height) pixels per unit; fit its pictures "
                "with weak_perspective=True")
        return Intrinsics.from_fov(self.fov, width, height)

    def pose(self) -> Similarity:
        """Model → camera space in the convention of :mod:`blendrig.camera` (x right, y down,
        z forward): rotation rows (right, −up, −back), translation ``−R @ eye``, scale 1."""
        right, upv, back = self.axes()
        R = np.stack([right, -upv, -back])
        return Similarity(R, -R @ np.asarray(self.eye), 1.0)

    def project(self, positions: np.ndarray, width: int, height: int):
        """Pixel coordinates ``sx, sy`` (V,), a depth key (smaller is nearer, affine in screen
        space), the depth used for perspective-correct interpolation, and an in-front mask."""
        right, upv, back = self.axes()
        rel = positions - np.asarray(self.eye)
        x, y, d = rel @ right, rel @ upv, -(rel @ back)  # d: distance in front of the eye
        aspect = width / height
        if self.projection == "orthographic":
            nx, ny = x / (self.height * aspect), y / self.height
            zkey, w, ok = d, np.ones_like(d), np.ones(d.shape, dtype=bool)
        else:
            near = 1e-6 * float(np.linalg.norm(np.subtract(self.eye, self.target)))
            ok = d > near
            ds = np.where(ok, d, 1.0)
            f = 1.0 / math.tan(math.radians(self.fov) / 2)
            nx, ny = f * x / (ds * aspect), f * y / ds
            zkey, w = -1.0 / ds, ds  # 1/d is affine in screen space
        return (nx + 1) * 0.5 * width, (1 - ny) * 0.5 * height, zkey, w, ok


def _basis(back: np.ndarray, up: np.ndarray):
    back = back / np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    return right, np.cross(back, right), back
