"""The textured, multi-material rasterizer behind :func:`blendrig.render.scene.render_scene`
(private).

Like :mod:`.raster`, two numba stages with the same z-buffer and edge functions:

1. :func:`rasterize_alpha` keeps the nearest triangle per pixel, skipping pixels where an
   alpha-tested material (glTF ``MASK``, and ``BLEND`` drawn as a mask at 0.5: a one-pass
   z-buffer cannot sort translucent layers) has alpha below its cutoff;
2. :func:`shade_textured` colours each pixel with its material's base colour factor times the
   bilinearly sampled base-colour texture (REPEAT wrapping, perspective-correct uvs), lit like
   :mod:`.raster` (Lambert + ambient + a Blinn-Phong highlight, two-sided).

Textures are packed into one flat RGBA array (``pack_textures``) so one kernel reads them all.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .raster import lighting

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


@njit(cache=True, inline="always")
def _sample(flat, table, t, u, v, out):  # pragma: no cover - numba
    off, w, h = table[t, 0], table[t, 1], table[t, 2]
    x = (u - np.floor(u)) * w - 0.5
    y = (v - np.floor(v)) * h - 0.5
    x0 = int(np.floor(x))
    y0 = int(np.floor(y))
    fx = x - x0
    fy = y - y0
    for c in range(4):
        out[c] = 0.0
    for dy in range(2):
        yy = (y0 + dy) % h
        wy = fy if dy == 1 else 1.0 - fy
        for dx in range(2):
            xx = (x0 + dx) % w
            wx = fx if dx == 1 else 1.0 - fx
            k = off + yy * w + xx
            for c in range(4):
                out[c] += wx * wy * flat[k, c]


@njit(cache=True)
def _raster(sx, sy, zkey, ok, w, faces, face_mat, face_cull, uvs, mat_tex, mat_color, mat_cut, flat, table,
            face_id, bary, zbuf):  # pragma: no cover - numba
    H, W = zbuf.shape
    texel = np.zeros(4)
    for f in range(faces.shape[0]):
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        if not (ok[i0] and ok[i1] and ok[i2]):
            continue
        x0 = sx[i0]
        y0 = sy[i0]
        x1 = sx[i1]
        y1 = sy[i1]
        x2 = sx[i2]
        y2 = sy[i2]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or not np.isfinite(area):
            continue
        # a single-sided face seen from behind: counter-clockwise (front) faces have a negative
        # area in y-down pixels; face_cull is -1 where a mirroring transform flipped the winding
        if face_cull[f] * area > 0.0:
            continue
        inv = 1.0 / area
        m = face_mat[f]
        cut = mat_cut[m]
        tex = mat_tex[m]
        xmin = max(int(np.floor(min(x0, min(x1, x2)))), 0)
        xmax = min(int(np.ceil(max(x0, max(x1, x2)))), W - 1)
        ymin = max(int(np.floor(min(y0, min(y1, y2)))), 0)
        ymax = min(int(np.ceil(max(y0, max(y1, y2)))), H - 1)
        z0 = zkey[i0]
        z1 = zkey[i1]
        z2 = zkey[i2]
        for py in range(ymin, ymax + 1):
            cy = py + 0.5
            for px in range(xmin, xmax + 1):
                cx = px + 0.5
                l0 = ((x1 - cx) * (y2 - cy) - (x2 - cx) * (y1 - cy)) * inv
                if l0 < 0.0:
                    continue
                l1 = ((x2 - cx) * (y0 - cy) - (x0 - cx) * (y2 - cy)) * inv
                if l1 < 0.0:
                    continue
                l2 = 1.0 - l0 - l1
                if l2 < 0.0:
                    continue
                z = l0 * z0 + l1 * z1 + l2 * z2
                if z >= zbuf[py, px]:
                    continue
                if cut > 0.0:  # alpha test
                    a = mat_color[m, 3]
                    if tex >= 0:
                        b0 = l0 / w[i0]
                        b1 = l1 / w[i1]
                        b2 = l2 / w[i2]
                        s = b0 + b1 + b2
                        u = (b0 * uvs[i0, 0] + b1 * uvs[i1, 0] + b2 * uvs[i2, 0]) / s
                        v = (b0 * uvs[i0, 1] + b1 * uvs[i1, 1] + b2 * uvs[i2, 1]) / s
                        _sample(flat, table, tex, u, v, texel)
                        a *= texel[3]
                    if a < cut:
                        continue
                zbuf[py, px] = z
                face_id[py, px] = f
                bary[py, px, 0] = l0
                bary[py, px, 1] = l1
                bary[py, px, 2] = l2


def rasterize_alpha(sx, sy, zkey, ok, w, faces, face_mat, uvs, mat_tex, mat_color, mat_cut, flat, table,
                    height: int, width: int, face_cull=None):
    """Visibility with alpha-tested materials: ``face_id (H,W)`` (-1 empty), barycentrics (H,W,3).

    ``mat_cut[m] > 0`` marks an alpha-tested material (its cutoff); ``w`` is each vertex's view
    depth (perspective-correct uvs for the alpha texture); ``face_cull`` (M,) is 1 for a
    single-sided face (culled when seen from behind, glTF's ``doubleSided: false``), -1 for one
    whose winding a mirroring node flipped, 0 for a double-sided one (default: all 0).
    """
    if face_cull is None:
        face_cull = np.zeros(len(faces))
    face_id = np.full((height, width), -1, dtype=np.int64)
    bary = np.zeros((height, width, 3), dtype=np.float64)
    zbuf = np.full((height, width), np.inf, dtype=np.float64)
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    _raster(f64(sx), f64(sy), f64(zkey), np.ascontiguousarray(ok, dtype=np.bool_), f64(w),
            np.ascontiguousarray(faces, dtype=np.int64), np.ascontiguousarray(face_mat, dtype=np.int64),
            f64(face_cull), f64(uvs), np.ascontiguousarray(mat_tex, dtype=np.int64), f64(mat_color), f64(mat_cut),
            flat, table, face_id, bary, zbuf)
    return face_id, bary


@njit(cache=True)
def _shade(face_id, bary, positions, faces, w, normals, uvs, face_mat, mat_tex, mat_color, flat, table,
           eye, light, ortho, view_dir, ambient, specular, shininess, out):  # pragma: no cover - numba
    H, W = face_id.shape
    texel = np.zeros(4)
    for py in range(H):
        for px in range(W):
            f = face_id[py, px]
            if f < 0:
                continue
            i0 = faces[f, 0]
            i1 = faces[f, 1]
            i2 = faces[f, 2]
            b0 = bary[py, px, 0] / w[i0]
            b1 = bary[py, px, 1] / w[i1]
            b2 = bary[py, px, 2] / w[i2]
            s = b0 + b1 + b2
            b0 /= s
            b1 /= s
            b2 /= s
            nx = b0 * normals[i0, 0] + b1 * normals[i1, 0] + b2 * normals[i2, 0]
            ny = b0 * normals[i0, 1] + b1 * normals[i1, 1] + b2 * normals[i2, 1]
            nz = b0 * normals[i0, 2] + b1 * normals[i1, 2] + b2 * normals[i2, 2]
            k, spec = lighting(nx, ny, nz, b0, b1, b2, i0, i1, i2, positions, eye, light, ortho,
                               view_dir, ambient, specular, shininess)
            m = face_mat[f]
            t = mat_tex[m]
            if t >= 0:
                u = b0 * uvs[i0, 0] + b1 * uvs[i1, 0] + b2 * uvs[i2, 0]
                v = b0 * uvs[i0, 1] + b1 * uvs[i1, 1] + b2 * uvs[i2, 1]
                _sample(flat, table, t, u, v, texel)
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
