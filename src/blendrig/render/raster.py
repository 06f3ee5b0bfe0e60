"""The z-buffer rasterizer behind :mod:`blendrig.render` (private).

Two stages:

1. :func:`rasterize` (numba, the one z-buffer of :mod:`._kernels` with one plain material): every triangle, in screen space, writes its index and the
   screen-space barycentric coordinates of each pixel centre it covers where it is nearer than
   what the depth buffer holds. Depth is interpolated linearly in screen space, which is exact
   for ``-1/d`` under perspective (and for ``d`` itself under an orthographic camera).
2. :func:`shade` (numba): for covered pixels, perspective-correct barycentrics
   (:func:`._kernels.covered_pixel`) interpolate the
   surface point, the normal (per-vertex for smooth/Phong shading, the face normal for flat) and
   the per-vertex colour or scalar; a light near the eye gives Lambert + ambient + a mild
   Blinn-Phong highlight.

Both kernels are compiled once and cached on disk (``cache=True``); later runs skip compilation.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._kernels import covered_pixel, interpolate, lighting, rasterize_alpha

__all__ = ["rasterize", "shade", "downsample", "lighting"]


def rasterize(sx, sy, zkey, ok, faces, height: int, width: int):
    """Visibility: ``face_id (H,W)`` (-1 where empty) and screen barycentrics ``(H,W,3)``.

    ``sx, sy`` are pixel coordinates (x right, y down, pixel centres at +0.5), ``zkey`` a depth
    key affine in screen space (smaller is nearer), ``ok`` marks vertices in front of the eye;
    a triangle with any vertex not ``ok`` is skipped.
    """
    # one rasterizer for every renderer: the textured one's kernel with one opaque, untextured,
    # double-sided material (its alpha test and culling then never run)
    V = len(sx)
    no_image = (np.zeros((1, 4), np.float32), np.zeros((1, 3), np.int64))
    return rasterize_alpha(sx, sy, zkey, ok, np.ones(V), faces, np.zeros(len(faces), np.int64),
                           np.zeros((V, 2)), np.array([-1]), np.ones((1, 4)), np.zeros(1),
                           *no_image, height, width)


@njit(cache=True)
def _shade_kernel(face_id, bary, positions, faces, w, smooth, normals, eye, light, ortho, view_dir,
                  mode, albedo, vertex_rgb, scalars, lut, lo, hi, ambient, specular, shininess,
                  out):  # pragma: no cover - numba
    H, W = face_id.shape
    nlut = lut.shape[0]
    for py in range(H):
        for px in range(W):
            f, i0, i1, i2, b0, b1, b2 = covered_pixel(face_id, bary, faces, w, py, px)
            if f < 0:
                continue
            if smooth:
                nx = interpolate(normals, i0, i1, i2, b0, b1, b2, 0)
                ny = interpolate(normals, i0, i1, i2, b0, b1, b2, 1)
                nz = interpolate(normals, i0, i1, i2, b0, b1, b2, 2)
            else:
                nx = normals[f, 0]
                ny = normals[f, 1]
                nz = normals[f, 2]
            k, spec = lighting(nx, ny, nz, b0, b1, b2, i0, i1, i2, positions, eye, light, ortho,
                               view_dir, ambient, specular, shininess)
            for ch in range(3):
                if mode == 2:
                    v = b0 * scalars[i0] + b1 * scalars[i1] + b2 * scalars[i2]
                    t = min(max((v - lo) / (hi - lo), 0.0), 1.0)
                    base = lut[int(t * (nlut - 1) + 0.5), ch]
                elif mode == 1:
                    base = interpolate(vertex_rgb, i0, i1, i2, b0, b1, b2, ch)
                else:
                    base = albedo[ch]
                out[py, px, ch] = min(max(base * k + spec, 0.0), 1.0)


def shade(
    face_id: np.ndarray,
    bary: np.ndarray,
    positions: np.ndarray,
    faces: np.ndarray,
    w: np.ndarray,
    *,
    eye: np.ndarray,
    light: np.ndarray,
    normals: np.ndarray | None,
    albedo: np.ndarray,
    scalars: np.ndarray | None,
    lut: np.ndarray | None,
    vrange: tuple[float, float],
    ambient: float,
    specular: float,
    shininess: float,
    background: np.ndarray,
    orthographic_dir: np.ndarray | None,
) -> np.ndarray:
    """Colour every pixel: background where empty, shaded surface elsewhere; float (H,W,3) in [0,1].

    ``w`` (V,) is each vertex's view depth (ones for an orthographic camera), used to make the
    barycentrics perspective-correct. ``normals`` (V,3) gives smooth (Phong) shading; None
    means flat (face normals). ``albedo`` is (3,) or per-vertex (V,3); ``scalars`` (V,) with a
    ``lut`` (n,3) colour map over ``vrange`` replaces the albedo (the scalar is interpolated,
    then mapped). ``light`` is a unit vector toward the light (Lambert + ``ambient`` + a
    Blinn-Phong highlight). ``orthographic_dir`` (unit, toward the eye) replaces the per-point
    view vector of a perspective camera.
    """
    H, W = face_id.shape
    out = np.empty((H, W, 3), dtype=np.float64)
    out[:] = background
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    smooth = normals is not None
    if not smooth:
        p0, p1, p2 = (positions[faces[:, i]] for i in range(3))
        normals = np.cross(p1 - p0, p2 - p0)
    mode = 2 if scalars is not None else (1 if albedo.ndim == 2 else 0)
    dummy3, dummy1 = np.zeros((1, 3)), np.zeros(1)
    _shade_kernel(
        face_id, bary, f64(positions), np.ascontiguousarray(faces, dtype=np.int64), f64(w),
        smooth, f64(normals), f64(eye), f64(light), orthographic_dir is not None,
        f64(orthographic_dir if orthographic_dir is not None else np.zeros(3)),
        mode, f64(albedo if mode == 0 else np.zeros(3)), f64(albedo if mode == 1 else dummy3),
        f64(scalars if mode == 2 else dummy1), f64(lut if mode == 2 else dummy3),
        float(vrange[0]), float(vrange[1]), float(ambient), float(specular), float(shininess), out,
    )
    return out


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter an (H*f, W*f, C) image down to (H, W, C): the supersampling anti-alias."""
    if factor == 1:
        return image
    # summing strided views is several times faster than mean over reshaped axes
    acc = sum(image[i::factor, j::factor] for i in range(factor) for j in range(factor))
    return acc / (factor * factor)
