"""The textured, multi-material rasterizer behind :func:`blendrig.render.scene.render_scene`
(private).

Like :mod:`.raster`, two numba stages over the one z-buffer of :mod:`._kernels`:

1. :func:`rasterize_alpha` (from :mod:`._kernels`) keeps the nearest triangle per pixel, skipping
   pixels where an alpha-tested material has alpha below its cutoff;
2. :func:`shade_textured` colours each pixel with its material's base colour factor times the
   bilinearly sampled base-colour texture (REPEAT wrapping, perspective-correct uvs), lit like
   :mod:`.raster` (the same :func:`._kernels.lighting`).

Textures are packed into one flat RGBA array (``pack_textures``) so one kernel reads them all.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._kernels import covered_pixel, interpolate, lighting, rasterize_alpha, sample_texture

__all__ = ["pack_textures", "rasterize_alpha", "shade_textured", "downsample_u8"]


def pack_textures(images: list) -> tuple[np.ndarray, np.ndarray]:
    """(flat float32 RGBA in [0, 1], table (n, 3) int64 of offset, width, height)."""
    table = np.zeros((max(len(images), 1), 3), np.int64)
    chunks, offset = [], 0
    for i, img in enumerate(images):
        h, w = img.shape[:2]
        table[i] = (offset, w, h)
        chunks.append(img.reshape(-1, 4).astype(np.float32) / 255.0)
        offset += w * h
    flat = np.concatenate(chunks) if chunks else np.zeros((1, 4), np.float32)
    return np.ascontiguousarray(flat), table


@njit(cache=True)
def _shade(face_id, bary, positions, faces, w, normals, uvs, face_mat, mat_tex, mat_color, flat, table,
           eye, light, ortho, view_dir, ambient, specular, shininess, out):  # pragma: no cover - numba
    H, W = face_id.shape
    texel = np.zeros(4)
    for py in range(H):
        for px in range(W):
            f, i0, i1, i2, b0, b1, b2 = covered_pixel(face_id, bary, faces, w, py, px)
            if f < 0:
                continue
            nx = interpolate(normals, i0, i1, i2, b0, b1, b2, 0)
            ny = interpolate(normals, i0, i1, i2, b0, b1, b2, 1)
            nz = interpolate(normals, i0, i1, i2, b0, b1, b2, 2)
            k, spec = lighting(nx, ny, nz, b0, b1, b2, i0, i1, i2, positions, eye, light, ortho,
                               view_dir, ambient, specular, shininess)
            m = face_mat[f]
            t = mat_tex[m]
            if t >= 0:
                u = interpolate(uvs, i0, i1, i2, b0, b1, b2, 0)
                v = interpolate(uvs, i0, i1, i2, b0, b1, b2, 1)
                sample_texture(flat, table, t, u, v, texel)
            else:
                texel[0] = 1.0
                texel[1] = 1.0
                texel[2] = 1.0
            for ch in range(3):
                out[py, px, ch] = min(max(mat_color[m, ch] * texel[ch] * k + spec, 0.0), 1.0)


def shade_textured(face_id, bary, positions, faces, w, normals, uvs, face_mat, mat_tex, mat_color, flat,
                   table, *, eye, light, orthographic_dir, ambient, specular, shininess, background):
    """Colour every pixel (float (H,W,3) in [0,1]); see the module docstring."""
    H, W = face_id.shape
    out = np.empty((H, W, 3), dtype=np.float64)
    out[:] = background
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    _shade(face_id, bary, f64(positions), np.ascontiguousarray(faces, dtype=np.int64), f64(w), f64(normals),
           f64(uvs), np.ascontiguousarray(face_mat, dtype=np.int64), np.ascontiguousarray(mat_tex, dtype=np.int64),
           f64(mat_color), flat, table, f64(eye), f64(light), orthographic_dir is not None,
           f64(orthographic_dir if orthographic_dir is not None else np.zeros(3)), float(ambient),
           float(specular), int(shininess), out)
    return out


@njit(cache=True)
def _down_u8(img, s, out):  # pragma: no cover - numba
    H, W, C = out.shape
    inv = 1.0 / (s * s)
    for y in range(H):
        for x in range(W):
            for c in range(C):
                acc = 0.0
                for dy in range(s):
                    for dx in range(s):
                        acc += img[y * s + dy, x * s + dx, c]
                out[y, x, c] = int(acc * inv * 255.0 + 0.5)


def downsample_u8(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter an (H*f, W*f, 3) float image in [0, 1] to (H, W, 3) uint8 (rounded)."""
    H, W = image.shape[0] // factor, image.shape[1] // factor
    out = np.empty((H, W, image.shape[2]), np.uint8)
    _down_u8(np.ascontiguousarray(image, dtype=np.float64), int(factor), out)
    return out
