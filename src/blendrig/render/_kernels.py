"""The pixel kernels both rasterizers share (private): the z-buffer with an alpha test, the
perspective-correct barycentrics, texture sampling and the lighting.

:mod:`.raster` (plain meshes: one colour, per-vertex colours or a scalar map) and :mod:`.textured`
(glTF scenes: materials and textures) are two shaders over this one z-buffer; both import it, and
it imports neither. Kernels are compiled once and cached on disk (``cache=True``).

:func:`rasterize_alpha` keeps the nearest triangle per pixel, skipping pixels where an
alpha-tested material (glTF ``MASK``, and ``BLEND`` drawn as a mask at 0.5: a one-pass z-buffer
cannot sort translucent layers) has alpha below its cutoff. Depth is interpolated linearly in
screen space, which is exact for ``-1/d`` under perspective (and for ``d`` itself under an
orthographic camera).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["rasterize_alpha", "perspective_bary", "covered_pixel", "interpolate", "sample_texture", "lighting"]


@njit(cache=True, inline="always")
def perspective_bary(l0, l1, l2, w0, w1, w2):  # pragma: no cover - numba
    """Perspective-correct barycentrics from screen-space ones ``l`` and the corners' view
    depths ``w``: each divided by its depth, then renormalized to sum to one (``w`` all ones
    under an orthographic camera leaves them as they are)."""
    b0 = l0 / w0
    b1 = l1 / w1
    b2 = l2 / w2
    s = b0 + b1 + b2
    return b0 / s, b1 / s, b2 / s


@njit(cache=True, inline="always")
def covered_pixel(face_id, bary, faces, w, py, px):  # pragma: no cover - numba
    """The shaders' per-pixel start: ``(f, i0, i1, i2, b0, b1, b2)``, the triangle at pixel
    (py, px), its corners and the perspective-correct barycentrics there; ``f`` is -1 (and the
    rest zeros) where no triangle covers it."""
    f = face_id[py, px]
    if f < 0:
        return f, 0, 0, 0, 0.0, 0.0, 0.0
    i0 = faces[f, 0]
    i1 = faces[f, 1]
    i2 = faces[f, 2]
    b0, b1, b2 = perspective_bary(bary[py, px, 0], bary[py, px, 1], bary[py, px, 2], w[i0], w[i1], w[i2])
    return f, i0, i1, i2, b0, b1, b2


@njit(cache=True, inline="always")
def interpolate(a, i0, i1, i2, b0, b1, b2, c):  # pragma: no cover - numba
    """Column ``c`` of the per-vertex array ``a`` at barycentrics b of triangle (i0, i1, i2)."""
    return b0 * a[i0, c] + b1 * a[i1, c] + b2 * a[i2, c]


@njit(cache=True, inline="always")
def lighting(nx, ny, nz, b0, b1, b2, i0, i1, i2, positions, eye, light, ortho, view_dir, ambient,
             specular, shininess):  # pragma: no cover - numba
    """(diffuse factor, specular term) at a surface point: the normal (nx, ny, nz), the point
    at barycentrics b of triangle (i0, i1, i2); a light near the eye, Lambert + ambient + a
    Blinn-Phong highlight, two-sided (a normal facing away from the viewer is flipped)."""
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    if nn > 0.0:
        nx /= nn
        ny /= nn
        nz /= nn
    if ortho:
        vx = view_dir[0]
        vy = view_dir[1]
        vz = view_dir[2]
    else:
        vx = eye[0] - interpolate(positions, i0, i1, i2, b0, b1, b2, 0)
        vy = eye[1] - interpolate(positions, i0, i1, i2, b0, b1, b2, 1)
        vz = eye[2] - interpolate(positions, i0, i1, i2, b0, b1, b2, 2)
        vn = np.sqrt(vx * vx + vy * vy + vz * vz)
        if vn > 0.0:
            vx /= vn
            vy /= vn
            vz /= vn
    if nx * vx + ny * vy + nz * vz < 0.0:
        nx = -nx
        ny = -ny
        nz = -nz
    lam = max(nx * light[0] + ny * light[1] + nz * light[2], 0.0)
    hx = light[0] + vx
    hy = light[1] + vy
    hz = light[2] + vz
    hn = np.sqrt(hx * hx + hy * hy + hz * hz)
    spec = 0.0
    if hn > 0.0:
        c = (nx * hx + ny * hy + nz * hz) / hn
        if c > 0.0:
            spec = specular * c ** shininess
    return ambient + (1.0 - ambient) * lam, spec


@njit(cache=True, inline="always")
def sample_texture(flat, table, t, u, v, out):  # pragma: no cover - numba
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
                        b0, b1, b2 = perspective_bary(l0, l1, l2, w[i0], w[i1], w[i2])
                        u = interpolate(uvs, i0, i1, i2, b0, b1, b2, 0)
                        v = interpolate(uvs, i0, i1, i2, b0, b1, b2, 1)
                        sample_texture(flat, table, tex, u, v, texel)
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
