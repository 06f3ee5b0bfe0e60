"""Headless rendering of frames, grids, comparisons and error heat maps to PNG.

No display and no GPU: a z-buffer triangle rasterizer written with numba (see
:mod:`blendrig._raster`) draws each frame at 2x the requested size and box-filters it down
(anti-aliasing). Shading is smooth (per-pixel interpolated vertex normals, i.e. Phong) or flat
(face normals), lit by a light just above and to the left of the eye (Lambert + ambient + a
mild highlight), with optional per-vertex colours: RGB, or scalars through a matplotlib colour
map (heat maps). Titles and colour bars are composed with matplotlib's ``Figure`` on an Agg
canvas (no pyplot, so no global state leaks between calls).

Conventions: models look down +z with y up (ICT in cm, facecap in m), so the default "front"
camera sits on +z looking along -z, and the subject's left (+x) is on the image's right.

>>> from blendrig.render import Camera, render_image, save_png      # doctest: +SKIP
>>> cam = Camera.fit(frames, view="front")           # one framing for a whole performance
>>> save_png(render_image(frames[0], rig.faces, camera=cam), "f0.png")
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ._raster import downsample, rasterize, shade
from ._validate import as_array, check_choice
from .errors import BlendrigError, ShapeError

__all__ = [
    "Camera", "render_image", "render_frame", "render_grid", "render_comparison", "render_rig",
    "save_png", "VIEWS",
]

# direction from the target toward the eye for each preset (models face +z, y up)
VIEWS = {
    "front": (0.0, 0.0, 1.0),
    # 40 degrees around y toward the subject's left (+x)
    "three-quarter": (math.sin(math.radians(40)), 0.0, math.cos(math.radians(40))),
    "side": (1.0, 0.0, 0.0),  # the subject's left profile
}
PROJECTIONS = ("perspective", "orthographic")
SHADINGS = ("smooth", "flat")
BASE_COLOR = (0.78, 0.76, 0.74)
# the light in camera coordinates (x right, y up, z toward the viewer): a head-light nudged up-left
LIGHT_CAMERA = (-0.35, 0.45, 1.0)
SUPERSAMPLE = 2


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


# ------------------------------------------------------------------ validation helpers
def _check_mesh(positions, faces) -> tuple[np.ndarray, np.ndarray]:
    p = as_array(positions, "positions", (None, 3))
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ShapeError(f"faces must have shape (M, 3); got {f.shape}")
    if f.dtype.kind not in "iu":
        if f.dtype.kind != "f" or not np.all(np.isfinite(f)) or not np.all(f == np.round(f)):
            raise ShapeError(f"faces must hold integer vertex indices; got dtype {f.dtype}")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= len(p)):
        bad = int(f.max() if f.max() >= len(p) else f.min())
        raise BlendrigError(f"faces index {bad} out of range for {len(p)} vertices (valid: 0..{len(p) - 1})")
    return p, f


def _check_colors(colors, V: int, name: str = "colors"):
    """None, scalars (V,) or RGB (V,3) in [0,1] (uint8 RGB is scaled by 1/255)."""
    if colors is None:
        return None
    raw = np.asarray(colors)
    if raw.shape == (V,):
        return as_array(raw, name, (V,))
    if raw.shape == (V, 3):
        c = as_array(raw, name, (V, 3))
        return c / 255.0 if raw.dtype == np.uint8 else np.clip(c, 0.0, 1.0)
    raise ShapeError(f"{name} must have shape ({V},) (scalars) or ({V}, 3) (RGB) for V={V} vertices; got {raw.shape}")


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError):
        raise BlendrigError(f"size must be (width, height) in pixels; got {size!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise BlendrigError(f"size must be (width, height) between 1 and 16384 pixels; got {size!r}")
    return w, h


def _rgb(color, name: str) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64)
    if c.shape != (3,) or not np.isfinite(c).all():
        raise ShapeError(f"{name} must be an RGB triple; got {color!r}")
    return c / 255.0 if c.max() > 1.0 else c


def _value_range(arrays, vmin, vmax) -> tuple[float, float]:
    vals = [a for a in arrays if a is not None and a.ndim == 1]
    lo = float(vmin) if vmin is not None else (min(float(a.min()) for a in vals) if vals else 0.0)
    hi = float(vmax) if vmax is not None else (max(float(a.max()) for a in vals) if vals else 1.0)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise BlendrigError(f"vmin and vmax must be finite; got {lo}, {hi}")
    if hi < lo:
        raise BlendrigError(f"vmax must be >= vmin; got vmin={lo}, vmax={hi}")
    if hi == lo:  # a constant field still needs a non-empty scale
        pad = abs(lo) * 1e-6 or 1e-6
        lo, hi = lo - pad, hi + pad
    return lo, hi


def _lut(cmap: str, n: int = 256) -> np.ndarray:
    import matplotlib

    try:
        cm = matplotlib.colormaps[cmap]
    except KeyError:
        raise BlendrigError(f"cmap {cmap!r} is not a matplotlib colour map (try 'magma', 'viridis', 'coolwarm')") from None
    return cm(np.linspace(0.0, 1.0, n))[:, :3]


# ------------------------------------------------------------------ rendering
def render_image(
    positions,
    faces,
    *,
    camera: Camera | None = None,
    view: str = "front",
    colors=None,
    cmap: str = "magma",
    vmin: float | None = None,
    vmax: float | None = None,
    shading: str = "smooth",
    size: Sequence[int] = (512, 512),
    background=(1.0, 1.0, 1.0),
    base_color=BASE_COLOR,
    ambient: float | None = None,
    specular: float = 0.12,
) -> np.ndarray:
    """Render one mesh to an RGB image.

    Parameters
    ----------
    positions : (V, 3) float
    faces : (M, 3) int
    camera : Camera, optional
        Default: ``Camera.fit(positions, view, aspect=width/height)``.
    view : str
        The preset used when no camera is given: "front", "three-quarter" or "side".
    colors : (V,) or (V, 3), optional
        Scalars mapped through ``cmap`` over [vmin, vmax] (default their min and max), or RGB
        in [0, 1] (uint8 accepted). Interpolated across triangles before colour mapping.
    shading : {"smooth", "flat"}
    size : (width, height) in pixels
    background, base_color : RGB in [0, 1] (or 0-255)
    ambient : float, optional
        Share of light that ignores orientation; default 0.2 (0.5 with colours, so heat-map
        colours stay close to the colour bar's).
    specular : float
        Strength of the highlight.

    Returns
    -------
    (H, W, 3) uint8
    """
    p, f = _check_mesh(positions, faces)
    check_choice(shading, "shading", SHADINGS)
    width, height = _check_size(size)
    c = _check_colors(colors, len(p))
    if camera is None:
        camera = Camera.fit(p, view, aspect=width / height)
    elif not isinstance(camera, Camera):
        raise BlendrigError(f"camera must be a blendrig.render.Camera; got {type(camera).__name__}")
    bg, base = _rgb(background, "background"), _rgb(base_color, "base_color")
    amb = (0.5 if c is not None else 0.2) if ambient is None else float(ambient)
    if not (0.0 <= amb <= 1.0):
        raise BlendrigError(f"ambient must be in [0, 1]; got {ambient}")
    scalars = c if (c is not None and c.ndim == 1) else None
    lut = _lut(cmap) if scalars is not None else None
    vrange = _value_range([scalars], vmin, vmax) if scalars is not None else (0.0, 1.0)

    s = SUPERSAMPLE
    W, H = width * s, height * s
    sx, sy, zkey, w, ok = camera.project(p, W, H)
    face_id, bary = rasterize(sx, sy, zkey, ok, f, H, W)
    right, upv, back = camera.axes()
    light = np.asarray(LIGHT_CAMERA) @ np.stack([right, upv, back])
    light /= np.linalg.norm(light)
    normals = None
    if shading == "smooth":
        from .geometry import vertex_normals

        normals = vertex_normals(p, f)
    img = shade(
        face_id, bary, p, f, w,
        eye=np.asarray(camera.eye), light=light, normals=normals,
        albedo=c if (c is not None and c.ndim == 2) else base,
        scalars=scalars, lut=lut, vrange=vrange, ambient=amb, specular=float(specular),
        shininess=24.0, background=bg,
        orthographic_dir=back if camera.projection == "orthographic" else None,
    )
    return np.rint(downsample(img, s) * 255).astype(np.uint8)


def save_png(image, path) -> "Path":
    """Write an (H, W, 3) or (H, W, 4) uint8 image as PNG, atomically (old file kept on failure)."""
    from pathlib import Path

    from PIL import Image

    from .io.atomic import atomic_path

    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype != np.uint8:
        raise ShapeError(f"image must be a (H, W, 3) or (H, W, 4) uint8 array; got shape {a.shape}, dtype {a.dtype}")
    with atomic_path(path, suffix=".png.tmp") as tmp:
        Image.fromarray(a).save(tmp, format="PNG")
    return Path(path)




# the annotated compositions live in _compose (kept apart to keep modules small)
from ._compose import render_comparison, render_frame, render_grid, render_rig  # noqa: E402
