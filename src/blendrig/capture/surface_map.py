"""Where each landmark sits on a rig: a landmark → surface map, found automatically.

A :class:`SurfaceMap` gives landmark l a triangle ``tri[l]`` of the rig and barycentric weights
``bary[l]``; its 3D point on any pose is ``Σ_i bary[l, i] · P[faces[tri[l], i]]``. Because a
blendshape rig is linear in its vertices, those points form a small rig of their own
(:meth:`SurfaceMap.landmark_rig`: same targets, L "vertices"), which
:func:`blendrig.solve.solve_landmarks` fits directly (the ``fit`` driver).

:func:`build_surface_map` needs no hand work: it renders the rig's neutral from a few views
with blendrig's renderer, runs the landmarker on each render, and back-projects every landmark
through the z-buffer onto the mesh (the triangle under the landmark's pixel, screen-space
barycentrics inside the projected triangle, made perspective-correct with the vertices' depths).
A landmark is kept when at least ``min_views`` views saw it on the mesh and their 3D points
agree within ``agree`` of the face's size (landmarks on the silhouette — the jaw line — slide
over the surface with the view and are dropped). Each kept landmark takes the view's hit
nearest the views' median; its reprojection error is measured in every view.

Maps are stored as .npz beside the rig (``RIG.landmarks.npz``) with a fingerprint of the mesh,
so a map is never applied to another mesh. Maps ship for the embedded sample rig and for
MediaPipe's canonical face (``blendrig/data/``, built by ``scripts/build_surface_maps.py``).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, FormatError
from ..rig import Rig
from ..validate import as_array, progress_callback

LAYOUT_POINTS = {"mediapipe478": 478, "ibug68": 68}

__all__ = ["SurfaceMap", "build_surface_map", "fingerprint", "anchors", "skin_triangles", "compare_maps", "map_path_beside", "shipped_map",
           "cache_dir", "content_key", "map_cache_path",
           "DEFAULT_VIEWS", "SHIPPED"]

#: (yaw, pitch) in degrees of the views the automatic map renders: front, left/right, up/down.
DEFAULT_VIEWS = ((0.0, 0.0), (-22.0, 0.0), (22.0, 0.0), (0.0, -14.0), (0.0, 14.0))
#: Shipped maps inside blendrig/data: name -> file.
SHIPPED = {"sample": "sample_rig_mediapipe478.npz", "canonical": "canonical_face_mediapipe478.npz"}
KIND = "surface_map"


ANCHORS = 64


def fingerprint(rig: Rig) -> str:
    """The rig's mesh topology: vertex and triangle counts and a short hash of the triangles
    (the neutral's shape is checked by :meth:`SurfaceMap.matches` with a tolerance, so a rig
    that went through float32 and back still matches)."""
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    h = hashlib.sha1(np.asarray(rig.faces, np.int64).tobytes())
    return f"{rig.V}:{rig.M}:{h.hexdigest()[:16]}"


def anchors(rig: Rig) -> np.ndarray:
    """(64, 3) neutral positions at evenly spaced vertices: the shape a map was made on."""
    ids = np.linspace(0, rig.V - 1, ANCHORS).astype(np.int64)
    return np.asarray(rig.neutral, np.float64)[ids]


@dataclass(frozen=True, eq=False)
class SurfaceMap:
    """Landmarks on a mesh.

    Attributes
    ----------
    layout : str                  the landmark layout (``"mediapipe478"``, ``"ibug68"``)
    tri : (L,) int64              triangle of each landmark, -1 where unmapped
    bary : (L, 3) float64         barycentric weights in that triangle
    spread : (L,) float64         largest distance of a view's point from the views' median (rig units)
    reprojection_px : (L,) float64   mean reprojection error over the views (pixels at the render size)
    fingerprint : str             :func:`fingerprint` of the mesh it belongs to
    source : str                  how it was made
    anchors : (64, 3) or None     :func:`anchors` of the neutral it was made on
    """

    layout: str
    tri: np.ndarray
    bary: np.ndarray
    spread: np.ndarray
    reprojection_px: np.ndarray
    fingerprint: str
    source: str = ""
    anchors: np.ndarray | None = None

    def __post_init__(self) -> None:
        tri = np.asarray(self.tri, np.int64).reshape(-1)
        L = len(tri)
        object.__setattr__(self, "tri", tri)
        object.__setattr__(self, "bary", as_array(self.bary, "bary", (L, 3)))
        object.__setattr__(self, "spread", as_array(self.spread, "spread", (L,), finite=False))
        object.__setattr__(self, "reprojection_px",
                           as_array(self.reprojection_px, "reprojection_px", (L,), finite=False))
        if self.anchors is not None:
            object.__setattr__(self, "anchors", as_array(self.anchors, "anchors", (ANCHORS, 3)))

    @property
    def valid(self) -> np.ndarray:
        """(L,) bool: landmarks that have a place on the mesh."""
        return self.tri >= 0

    @property
    def ids(self) -> np.ndarray:
        """Indices of the mapped landmarks."""
        return np.flatnonzero(self.valid)

    def matches(self, rig: Rig) -> bool:
        """Whether this map belongs to ``rig``'s mesh: the same triangles, and the same neutral
        within 1e-4 of its bounding-box diagonal."""
        if fingerprint(rig) != self.fingerprint:
            return False
        if self.anchors is None:
            return True
        P = np.asarray(rig.neutral)
        tol = 1e-4 * float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
        return bool(np.all(np.abs(anchors(rig) - self.anchors) <= tol))

    def check(self, rig: Rig) -> None:
        """Raise unless this map belongs to ``rig``'s mesh."""
        if not self.matches(rig):
            why = ("other triangles" if fingerprint(rig) != self.fingerprint
                   else "the same triangles in another shape")
            raise BlendrigError(f"this landmark map belongs to another mesh ({why}); "
                                "build one with `blendrig capture map RIG`")

    def points(self, rig: Rig, positions=None) -> np.ndarray:
        """3D points (..., L, 3) of the landmarks on ``positions`` (..., V, 3) (default the
        neutral); NaN for unmapped landmarks."""
        P = np.asarray(rig.neutral if positions is None else positions, np.float64)
        out = np.full(P.shape[:-2] + (len(self.tri), 3), np.nan)
        ok = self.valid
        corners = np.asarray(rig.faces)[self.tri[ok]]  # (L', 3)
        out[..., ok, :] = np.einsum("li,...lij->...lj", self.bary[ok], P[..., corners, :])
        return out

    def landmark_rig(self, rig: Rig) -> Rig:
        """The mapped landmarks as a rig of their own: L' vertices, the rig's targets, limits
        and mutes (exact for a linear rig: a point's delta is the barycentric mix of its
        triangle's deltas)."""
        self.check(rig)
        if rig.inbetweens or rig.combinations:
            rig = rig.replace(inbetweens=(), combinations=())
        ok = self.valid
        corners = np.asarray(rig.faces)[self.tri[ok]]
        w = self.bary[ok]
        neutral = np.einsum("li,lij->lj", w, np.asarray(rig.neutral, np.float64)[corners])
        deltas = np.einsum("li,klij->klj", w, np.asarray(rig.deltas, np.float64)[:, corners])
        return Rig(neutral, deltas, rig.names, np.zeros((0, 3), np.int64), limits=rig.limits,
                   muted=rig.muted, units=rig.units)

    def vertex_ids(self, rig: Rig) -> np.ndarray:
        """(L,) the vertex nearest each landmark's point (its triangle's largest weight), -1 unmapped."""
        out = np.full(len(self.tri), -1, np.int64)
        ok = self.valid
        corners = np.asarray(rig.faces)[self.tri[ok]]
        out[ok] = corners[np.arange(len(corners)), np.argmax(self.bary[ok], axis=1)]
        return out

    def to_ibug68(self) -> "SurfaceMap":
        """This MediaPipe map's 68 iBUG points (:data:`blendrig.capture.layout68.MEDIAPIPE_68`):
        the map of a 68-point tracker on the same mesh."""
        if self.layout == "ibug68":
            return self
        if self.layout != "mediapipe478":
            raise BlendrigError(f"only a mediapipe478 map gives an ibug68 one; this is {self.layout}")
        from .layout68 import MEDIAPIPE_68

        i = np.asarray(MEDIAPIPE_68, np.int64)
        return SurfaceMap("ibug68", self.tri[i], self.bary[i], self.spread[i], self.reprojection_px[i],
                          self.fingerprint, self.source + "; its iBUG-68 points", self.anchors)

    def summary(self) -> dict:
        """Counts and errors for a report (JSON-ready)."""
        ok = self.valid
        rep = self.reprojection_px[ok]
        return {"layout": self.layout, "landmarks": int(len(self.tri)), "mapped": int(ok.sum()),
                "reprojection_px_mean": float(np.mean(rep)) if rep.size else None,
                "reprojection_px_median": float(np.median(rep)) if rep.size else None,
                "spread_median": float(np.median(self.spread[ok])) if ok.any() else None,
                "source": self.source}

    def save(self, path) -> Path:
        """Write the map as .npz (atomically)."""
        from ..io.npz import save_npz

        return save_npz(path, {"kind": np.array(KIND), "layout": np.array(self.layout),
                               "tri": self.tri, "bary": self.bary, "spread": self.spread,
                               "reprojection_px": self.reprojection_px,
                               "fingerprint": np.array(self.fingerprint), "source": np.array(self.source),
                               **({"anchors": self.anchors} if self.anchors is not None else {})})

    @classmethod
    def load(cls, path) -> "SurfaceMap":
        """Read a map written by :meth:`save` (a FormatError naming the file otherwise)."""
        from ..io.npz import load_npz
        from .landmarks import LAYOUTS

        data = load_npz(path)
        if str(data.get("kind", "")) != KIND:
            raise FormatError(path, f"not a landmark map (kind {str(data.get('kind', 'missing'))!r}, "
                                    f"expected {KIND!r})")
        try:
            layout = str(data["layout"])
            m = cls(layout, data["tri"], data["bary"], data["spread"], data["reprojection_px"],
                    str(data["fingerprint"]), str(data.get("source", "")), data.get("anchors"))
        except (KeyError, BlendrigError, ValueError, TypeError) as exc:
            raise FormatError(path, f"a damaged landmark map ({exc})") from None
        if layout not in LAYOUTS or len(m.tri) != LAYOUTS[layout]:
            raise FormatError(path, f"landmark layout {layout!r} with {len(m.tri)} points is not one of "
                                    f"{', '.join(f'{k} ({v})' for k, v in LAYOUTS.items())}")
        return m


def compare_maps(rig: Rig, a: SurfaceMap, b: SurfaceMap) -> dict:
    """How far apart two maps of one mesh put the landmarks both place: distances in rig units
    (median, 90th percentile, max) and as a fraction of the neutral's bounding-box diagonal."""
    a.check(rig)
    b.check(rig)
    if a.layout != b.layout:
        raise BlendrigError(f"the maps are of different layouts ({a.layout}, {b.layout})")
    both = a.valid & b.valid
    d = np.linalg.norm(a.points(rig)[both] - b.points(rig)[both], axis=1)
    diag = float(np.linalg.norm(np.ptp(np.asarray(rig.neutral), axis=0)))
    if not d.size:
        return {"common": 0, "median": None, "p90": None, "max": None, "median_of_diagonal": None}
    return {"common": int(both.sum()), "only_first": int((a.valid & ~b.valid).sum()),
            "only_second": int((b.valid & ~a.valid).sum()), "median": float(np.median(d)),
            "p90": float(np.percentile(d, 90)), "max": float(d.max()),
            "median_of_diagonal": float(np.median(d) / diag)}


def cache_dir() -> Path:
    """blendrig's cache folder: ``$XDG_CACHE_HOME/blendrig`` (``~/.cache/blendrig`` when the
    variable is unset or not an absolute path, as the XDG base directory rules say)."""
    import os

    base = os.environ.get("XDG_CACHE_HOME", "")
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".cache"
    return root / "blendrig"


def content_key(rig: Rig) -> str:
    """A key of the rig's mesh content: its triangles and its neutral (as float32, so a rig that
    went through a float32 file and back keys the same)."""
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    h = hashlib.sha1(f"{rig.V}:{rig.M}:".encode())
    h.update(np.ascontiguousarray(rig.faces, np.int64).tobytes())
    h.update(np.ascontiguousarray(rig.neutral, np.float32).tobytes())
    return h.hexdigest()[:24]


def map_cache_path(rig: Rig) -> Path:
    """Where the landmark map of ``rig`` is kept when no path is given:
    ``$XDG_CACHE_HOME/blendrig/landmark-maps/<content key>.npz`` (never beside the user's file)."""
    return cache_dir() / "landmark-maps" / f"{content_key(rig)}.npz"


def map_path_beside(rig_path) -> Path:
    """Where the map of the rig file ``rig_path`` is kept: ``RIG.landmarks.npz`` beside it."""
    p = Path(rig_path)
    return p.with_name(p.name.rstrip("/") + ".landmarks.npz")


def shipped_map(name: str) -> SurfaceMap:
    """A map shipped inside blendrig (``"sample"``: the embedded sample rig; ``"canonical"``:
    MediaPipe's canonical face, landmark i on vertex i)."""
    from importlib import resources

    from ..validate import check_choice

    check_choice(name, "map name", tuple(SHIPPED))
    ref = resources.files("blendrig.data").joinpath(SHIPPED[name])
    with resources.as_file(ref) as p:
        if not Path(p).is_file():
            raise BlendrigError(f"the shipped map {SHIPPED[name]} is missing; rebuild it with "
                                "`python scripts/build_surface_maps.py`")
        return SurfaceMap.load(p)


# ---------------------------------------------------------------------------- building
def view_camera(rig_neutral: np.ndarray, yaw: float, pitch: float, *, margin: float = 0.2):
    """The renderer's camera looking at the mesh from (yaw, pitch) degrees off the front."""
    from ..render import Camera

    y, p = math.radians(yaw), math.radians(pitch)
    direction = (math.sin(y) * math.cos(p), math.sin(p), math.cos(y) * math.cos(p))
    return Camera.fit(rig_neutral, direction, margin=margin)


def skin_triangles(rig: Rig) -> np.ndarray:
    """(M,) bool: the triangles of the rig's skin — its part with the most triangles when it has
    several (eyeballs, teeth and tongue are other parts), else every triangle."""
    ok = np.ones(rig.M, bool)
    if len(rig.parts) > 1:
        big = max(rig.parts, key=lambda p: p.face_stop - p.face_start)
        ok[:] = False
        ok[big.faces] = True
    return ok


def _hits(P: np.ndarray, faces: np.ndarray, camera, size: int, pixels: np.ndarray,
          allowed: np.ndarray, snap: int = 3):
    """Back-project (L, 2) landmark pixels (centres at integers) onto the mesh seen by
    ``camera``: triangle ids (L,) (-1: no surface there) and perspective-correct barycentrics.

    ``allowed`` is a (M,) mask of the triangles a landmark may land on, or None. A landmark whose pixel shows another triangle
    (an eyelid landmark over the eyeball) moves to the nearest allowed pixel within ``snap``."""
    from ..render.raster import rasterize

    sx, sy, zkey, w, ok = camera.project(P, size, size)
    face_id, _ = rasterize(sx, sy, zkey, ok, faces, size, size)
    L = len(pixels)
    tri = np.full(L, -1, np.int64)
    bary = np.zeros((L, 3))
    u, v = pixels[:, 0] + 0.5, pixels[:, 1] + 0.5  # the rasterizer's pixel centres are at +0.5
    finite = np.isfinite(u) & np.isfinite(v)
    col = np.clip(np.floor(np.where(finite, u, 0)).astype(int), 0, size - 1)
    row = np.clip(np.floor(np.where(finite, v, 0)).astype(int), 0, size - 1)
    f = np.where(finite, face_id[row, col], -1)
    if allowed is not None:
        for l in np.flatnonzero((f >= 0) & ~allowed[np.maximum(f, 0)]):
            r0, r1 = max(row[l] - snap, 0), min(row[l] + snap + 1, size)
            c0, c1 = max(col[l] - snap, 0), min(col[l] + snap + 1, size)
            win = face_id[r0:r1, c0:c1]
            good = (win >= 0) & allowed[np.maximum(win, 0)]
            if not good.any():
                f[l] = -1
                continue
            rr, cc = np.nonzero(good)
            j = np.argmin((rr + r0 - row[l]) ** 2 + (cc + c0 - col[l]) ** 2)
            row[l], col[l] = rr[j] + r0, cc[j] + c0
            f[l] = face_id[row[l], col[l]]
            u[l], v[l] = col[l] + 0.5, row[l] + 0.5
    hit = f >= 0
    c = faces[f[hit]]
    ax, ay = sx[c], sy[c]  # (n, 3) screen corners
    # screen-space barycentrics of the landmark inside its triangle
    x0, y0 = ax[:, 0], ay[:, 0]
    d1x, d1y, d2x, d2y = ax[:, 1] - x0, ay[:, 1] - y0, ax[:, 2] - x0, ay[:, 2] - y0
    det = d1x * d2y - d2x * d1y
    det = np.where(np.abs(det) < 1e-12, 1e-12, det)
    px, py = u[hit] - x0, v[hit] - y0
    b1 = (px * d2y - d2x * py) / det
    b2 = (d1x * py - px * d1y) / det
    b = np.clip(np.stack([1 - b1 - b2, b1, b2], axis=1), 0.0, None)
    b /= np.maximum(b.sum(axis=1, keepdims=True), 1e-12)
    # perspective-correct: screen weights over depth, renormalized
    bw = b / w[c]
    bw /= bw.sum(axis=1, keepdims=True)
    tri[hit], bary[hit] = f[hit], bw
    return tri, bary


def build_surface_map(rig: Rig, landmarker=None, *, views=DEFAULT_VIEWS, size: int = 384,
                      agree: float = 0.02, min_views: int = 2, progress=None) -> SurfaceMap:
    """Find where the landmarker's points sit on ``rig`` (see the module docstring).

    Parameters
    ----------
    rig : Rig
    landmarker : object with ``layout`` and ``detect(image) -> FaceObservation | None``, optional
        Default a :class:`blendrig.capture.landmarks.MediaPipeLandmarker`.
    views : sequence of (yaw, pitch) degrees
        At least ``min_views``.
    size : int
        Square render size in pixels.
    agree : float
        Largest disagreement between the views' 3D points, as a fraction of the neutral's
        bounding-box diagonal.
    min_views : int
        Views that must see a landmark on the mesh.
    progress : callable, optional
        ``progress(done, total)`` per view.

    Returns
    -------
    SurfaceMap

    Raises
    ------
    BlendrigError
        The landmarker found no face in fewer than ``min_views`` renders.
    """
    from ..render import render_image

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    views = [tuple(float(a) for a in v) for v in views]
    if any(len(v) != 2 for v in views):
        raise BlendrigError("views must be (yaw, pitch) pairs in degrees")
    if isinstance(min_views, bool) or not isinstance(min_views, int) or min_views < 1 or len(views) < min_views:
        raise BlendrigError(f"min_views must be an integer in 1..{len(views)} (the views given); got {min_views!r}")
    if not (isinstance(size, int) and 64 <= size <= 4096):
        raise BlendrigError(f"size must be an integer number of pixels in 64..4096; got {size!r}")
    if not (0 < float(agree) < 1):
        raise BlendrigError(f"agree must be a fraction in (0, 1); got {agree!r}")
    progress_callback(progress)
    own = landmarker is None
    if own:
        from .landmarks import MediaPipeLandmarker

        landmarker = MediaPipeLandmarker()
    layout = getattr(landmarker, "layout", "mediapipe478")
    P = np.asarray(rig.neutral, np.float64)
    faces = np.asarray(rig.faces, np.int64)
    skin = skin_triangles(rig)
    n_skin = 468 if layout == "mediapipe478" else LAYOUT_POINTS.get(layout, 68)
    diag = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    per_view = []  # (camera, pixels (L,2), tri (L,), bary (L,3), points (L,3))
    try:
        for i, (yaw, pitch) in enumerate(views):
            cam = view_camera(P, yaw, pitch)
            image = render_image(P, faces, camera=cam, size=(size, size))
            obs = landmarker.detect(image)
            if obs is not None:
                tri, bary = _hits(P, faces, cam, size, obs.points, skin)
                if n_skin < len(tri):  # MediaPipe's iris points belong on the eyeballs
                    tri[n_skin:], bary[n_skin:] = _hits(P, faces, cam, size, obs.points[n_skin:], None)
                X = np.full((len(tri), 3), np.nan)
                hit = tri >= 0
                X[hit] = np.einsum("li,lij->lj", bary[hit], P[faces[tri[hit]]])
                per_view.append((cam, obs.points, tri, bary, X))
            if progress is not None:
                progress(i + 1, len(views))
    finally:
        if own:
            landmarker.close()
    if len(per_view) < min_views:
        raise BlendrigError(f"the landmarker found the face in {len(per_view)} of {len(views)} renders of the "
                            f"rig's neutral; a map needs {min_views} (is the rig a face, seen from +z with y up?)")
    X = np.stack([v[4] for v in per_view])  # (n, L, 3)
    L = X.shape[1]
    seen = np.isfinite(X).all(axis=2)
    count = seen.sum(axis=0)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(X, axis=0)  # (L, 3)
    dist = np.linalg.norm(X - med[None], axis=2)  # NaN where unseen
    spread = np.where(count > 0, np.nanmax(np.where(seen, dist, -np.inf), axis=0), np.nan)
    keep = (count >= min_views) & (spread <= agree * diag)
    best = np.argmin(np.where(seen, dist, np.inf), axis=0)  # the view nearest the median
    tri = np.full(L, -1, np.int64)
    bary = np.zeros((L, 3))
    for l in np.flatnonzero(keep):
        tri[l], bary[l] = per_view[best[l]][2][l], per_view[best[l]][3][l]
    m = SurfaceMap(layout, tri, bary,
                   np.where(count > 0, spread, np.nan), np.full(L, np.nan), fingerprint(rig),
                   f"automatic: {len(per_view)} views at {size} px, agree {agree:g} of the diagonal",
                   anchors(rig))
    # reprojection: the kept point projected into every view that detected the face
    pts = m.points(rig)
    err = np.zeros(L)
    for cam, pix, *_ in per_view:
        sx, sy = cam.project(np.nan_to_num(pts), size, size)[:2]
        err += np.hypot(sx - 0.5 - pix[:, 0], sy - 0.5 - pix[:, 1])
    rep = np.where(keep, err / len(per_view), np.nan)
    return SurfaceMap(m.layout, tri, bary, m.spread, rep, m.fingerprint, m.source, m.anchors)
