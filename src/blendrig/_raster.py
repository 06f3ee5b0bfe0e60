"""The z-buffer rasterizer behind :mod:`blendrig.render` (private).

Two stages:

1. :func:`rasterize` (numba): every triangle, in screen space, writes its index and the
   screen-space barycentric coordinates of each pixel centre it covers where it is nearer than
   what the depth buffer holds. Depth is interpolated linearly in screen space, which is exact
   for ``-1/d`` under perspective (and for ``d`` itself under an orthographic camera).
2. :func:`shade` (numpy): for covered pixels, perspective-correct barycentrics interpolate the
   surface point, the normal (per-vertex for smooth/Phong shading, the face normal for flat) and
   the per-vertex colour or scalar; a light near the eye gives Lambert + ambient + a mild
   Blinn-Phong highlight.

Keeping the per-pixel work in numpy on the small set of covered pixels keeps the numba kernel
tiny (it compiles once and is cached on disk with ``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["rasterize", "shade", "downsample"]


@njit(cache=True)
def _raster_kernel(sx, sy, zkey, ok, faces, face_id, bary, zbuf):  # pragma: no cover - numba
    H, W = zbuf.shape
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
        inv = 1.0 / area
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
                # edge functions divided by the signed area: works for either winding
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
                if z < zbuf[py, px]:
                    zbuf[py, px] = z
                    face_id[py, px] = f
                    bary[py, px, 0] = l0
                    bary[py, px, 1] = l1
                    bary[py, px, 2] = l2


def rasterize(sx, sy, zkey, ok, faces, height: int, width: int):
    """Visibility: ``face_id (H,W)`` (-1 where empty) and screen barycentrics ``(H,W,3)``.

    ``sx, sy`` are pixel coordinates (x right, y down, pixel centres at +0.5), ``zkey`` a depth
    key affine in screen space (smaller is nearer), ``ok`` marks vertices in front of the eye;
    a triangle with any vertex not ``ok`` is skipped.
    """
    face_id = np.full((height, width), -1, dtype=np.int64)
    bary = np.zeros((height, width, 3), dtype=np.float64)
    zbuf = np.full((height, width), np.inf, dtype=np.float64)
    _raster_kernel(
        np.ascontiguousarray(sx, dtype=np.float64),
        np.ascontiguousarray(sy, dtype=np.float64),
        np.ascontiguousarray(zkey, dtype=np.float64),
        np.ascontiguousarray(ok, dtype=np.bool_),
        np.ascontiguousarray(faces, dtype=np.int64),
        face_id, bary, zbuf,
    )
    return face_id, bary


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
    barycentrics perspective-correct. ``normals`` (V,3) gives smooth shading; None means flat
    (face normals). ``albedo`` is (3,) or per-vertex (V,3); ``scalars`` (V,) with a ``lut``
    (n,3) colour map and ``vrange`` replaces the albedo. ``light`` is a unit vector toward the
    light. ``orthographic_dir`` (unit, toward the eye) replaces the per-point view vector.
    """
    H, W = face_id.shape
    image = np.empty((H, W, 3), dtype=np.float64)
    image[:] = background
    covered = face_id >= 0
    if not covered.any():
        return image
    fid = face_id[covered]
    tri = faces[fid]  # (N,3) vertex indices
    lam = bary[covered]
    # perspective-correct interpolation: screen barycentrics divided by depth, renormalized
    b = lam / w[tri]
    b /= b.sum(axis=1, keepdims=True)

    def interp(values):
        return np.einsum("nk,nkc->nc", b, values[tri])

    point = interp(positions)
    if normals is None:
        p0, p1, p2 = positions[tri[:, 0]], positions[tri[:, 1]], positions[tri[:, 2]]
        n = np.cross(p1 - p0, p2 - p0)
    else:
        n = interp(normals)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    if orthographic_dir is None:
        v = eye - point
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
    else:
        v = np.broadcast_to(orthographic_dir, n.shape)
    # two-sided lighting: a normal facing away from the viewer is flipped (open meshes, either winding)
    flip = np.einsum("nc,nc->n", n, v) < 0
    n[flip] *= -1.0
    lambert = np.clip(n @ light, 0.0, None)
    half = light + v
    half = half / np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-300)
    spec = specular * np.clip(np.einsum("nc,nc->n", n, half), 0.0, None) ** shininess

    if scalars is not None:
        lo, hi = vrange
        s = np.einsum("nk,nk->n", b, scalars[tri])
        t = np.clip((s - lo) / (hi - lo), 0.0, 1.0)
        base = lut[np.rint(t * (len(lut) - 1)).astype(np.int64)]
    elif albedo.ndim == 2:
        base = interp(albedo)
    else:
        base = np.broadcast_to(albedo, n.shape)
    color = base * (ambient + (1.0 - ambient) * lambert)[:, None] + spec[:, None]
    image[covered] = np.clip(color, 0.0, 1.0)
    return image


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter an (H*f, W*f, C) image down to (H, W, C): the supersampling anti-alias."""
    if factor == 1:
        return image
    H, W, C = image.shape
    return image.reshape(H // factor, factor, W // factor, factor, C).mean(axis=(1, 3))
