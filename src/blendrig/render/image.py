"""Render one mesh to an RGB image, and write images as PNG.

Shading is smooth (per-pixel interpolated vertex normals, i.e. Phong) or flat (face normals),
lit by a light just above and to the left of the eye (Lambert + ambient + a mild highlight),
with optional per-vertex colours: RGB, or scalars through a matplotlib colour map (heat maps).
The rasterizer is :mod:`blendrig.render.raster`; the camera :mod:`blendrig.render.camera`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..validate import as_array, check_choice
from .camera import Camera
from .raster import downsample, rasterize, shade

__all__ = ["render_image", "save_png", "save_image", "IMAGE_SUFFIXES", "SHADINGS"]

SHADINGS = ("smooth", "flat")
BASE_COLOR = (0.78, 0.76, 0.74)
# the light in camera coordinates (x right, y up, z toward the viewer): a head-light nudged up-left
LIGHT_CAMERA = (-0.35, 0.45, 1.0)
SUPERSAMPLE = 2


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
        from ..geometry import vertex_normals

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

    from ..atomic import atomic_path

    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype != np.uint8:
        raise ShapeError(f"image must be a (H, W, 3) or (H, W, 4) uint8 array; got shape {a.shape}, dtype {a.dtype}")
    with atomic_path(path, suffix=".png.tmp") as tmp:
        Image.fromarray(a).save(tmp, format="PNG")
    return Path(path)


#: What :func:`save_image` writes, by suffix.
IMAGE_SUFFIXES = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG"}


def save_image(image, path, *, quality: int = 92) -> "Path":
    """Write an (H, W, 3) uint8 image as PNG or JPEG by the path's suffix (.png, .jpg, .jpeg),
    atomically; any other suffix is a BlendrigError listing these."""
    from pathlib import Path

    from PIL import Image

    from ..atomic import atomic_path

    p = Path(path)
    fmt = IMAGE_SUFFIXES.get(p.suffix.lower())
    if fmt is None:
        raise BlendrigError(f"{p}: images are written as {', '.join(IMAGE_SUFFIXES)}; got suffix {p.suffix or '(none)'!r}")
    if fmt == "PNG":
        return save_png(image, p)
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype != np.uint8:
        raise ShapeError(f"image must be a (H, W, 3) or (H, W, 4) uint8 array; got shape {a.shape}, dtype {a.dtype}")
    with atomic_path(p, suffix=p.suffix + ".tmp") as tmp:
        Image.fromarray(a[..., :3]).save(tmp, format="JPEG", quality=int(quality))
    return p
