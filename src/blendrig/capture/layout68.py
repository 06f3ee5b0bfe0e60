"""The iBUG / Multi-PIE 68-point layout as a subset of MediaPipe's face mesh.

The paper's tracker and classifier (paper 004, sec. 2.2-2.3) work on 68 facial feature points
(D = 2 x 68 = 136). MediaPipe's Face Landmarker gives 478 points (the 468 of the canonical face
mesh plus 10 iris points). :data:`MEDIAPIPE_68` picks, for each of the 68 points, the mesh
vertex that plays its part, so MediaPipe can label frames for the tracker (the teacher) and feed
the expression classifier.

How the table was made (once, by hand-run code, not at import): the embedded sample rig carries
the 68 points as ICT vertex ids (``metadata["landmarks_multipie68"]``). Twelve renders of it
(random expressions, up to 15 degrees of head turn) went through MediaPipe; each of the 68
projected rig points took the mesh vertex nearest to it on average, chosen per mirror pair so
that the table is left/right symmetric on the canonical face (a pair (a, b) takes the vertex m
minimizing err(a, m) + err(b, mirror(m)); a midline point takes a midline vertex). The mean
distance was 3.4 px on 384 px renders (brows 5-8 px: ICT puts them on the upper brow edge).
Where two vertices fitted within 0.5 px (the inner eye corners, the inner lip corners) the one
on the corner of MediaPipe's own eye / lip contour was kept (133/362, 78/308).

Index order (iBUG): 0-16 jaw from the subject's right to left, 17-21 right brow (outer to
inner), 22-26 left brow (inner to outer), so both run left to right in the image, 27-30 nose
bridge top to tip, 31-35 nose base right to left, 36-41 right eye, 42-47 left eye (clockwise
in the image from the outer / inner corner), 48-59 outer lip, 60-67 inner lip. "Right" is the
subject's right, on the image's left in a frontal view. ``tests/capture/test_emotion.py``
checks the table against the canonical face (symmetry under x -> -x, the order of the
contours).
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError, unparsable

__all__ = ["read_model", "MEDIAPIPE_68", "MIRROR_68", "GROUPS", "LAYOUT", "N_POINTS", "from_mediapipe",
           "interocular", "mirror_points"]

#: Name of this layout, stored in model files so a file made for another layout is refused.
LAYOUT = "ibug68-mediapipe-v1"
N_POINTS = 68

#: MediaPipe mesh vertex for each iBUG point, in iBUG order.
MEDIAPIPE_68: tuple[int, ...] = (
    # jaw 0-16
    127, 234, 93, 215, 172, 150, 149, 171, 152, 396, 378, 379, 397, 435, 323, 454, 356,
    # right brow 17-21, left brow 22-26
    71, 68, 105, 66, 107, 336, 296, 334, 298, 301,
    # nose bridge 27-30, nose base 31-35
    168, 6, 195, 4, 98, 97, 2, 326, 327,
    # right eye 36-41, left eye 42-47
    33, 160, 158, 133, 153, 163, 362, 385, 387, 263, 390, 380,
    # outer lip 48-59
    61, 40, 37, 0, 267, 270, 291, 321, 314, 17, 84, 91,
    # inner lip 60-67
    78, 81, 13, 311, 308, 402, 14, 178,
)

#: The iBUG point that mirrors each point (left <-> right); midline points map to themselves.
MIRROR_68: tuple[int, ...] = tuple(
    list(range(16, -1, -1))                      # jaw
    + list(range(26, 16, -1))                    # brows
    + [27, 28, 29, 30, 35, 34, 33, 32, 31]       # nose
    + [45, 44, 43, 42, 47, 46, 39, 38, 37, 36, 41, 40]  # eyes
    + [54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55]  # outer lip
    + [64, 63, 62, 61, 60, 67, 66, 65]           # inner lip
)

#: Named point groups (slices into the 68).
GROUPS: dict[str, slice] = {
    "jaw": slice(0, 17), "right_brow": slice(17, 22), "left_brow": slice(22, 27),
    "nose_bridge": slice(27, 31), "nose_base": slice(31, 36), "right_eye": slice(36, 42),
    "left_eye": slice(42, 48), "outer_lip": slice(48, 60), "inner_lip": slice(60, 68),
}

_INDEX = np.asarray(MEDIAPIPE_68, dtype=np.intp)


def from_mediapipe(points) -> np.ndarray:
    """The 68 iBUG points out of MediaPipe landmarks.

    Parameters
    ----------
    points : (..., 468 or 478, 2 or 3) float
        MediaPipe's mesh points (pixels or normalized; any leading batch shape).

    Returns
    -------
    (..., 68, 2) float
        The x, y of the 68 points in the same units (z, when given, is dropped).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 2 or p.shape[-2] not in (468, 478) or p.shape[-1] not in (2, 3):
        raise ShapeError(f"points must have shape (..., 468 or 478, 2 or 3) (MediaPipe's face mesh); "
                         f"got {p.shape}")
    if not np.isfinite(p).all():
        raise ShapeError(f"points contains {int(np.count_nonzero(~np.isfinite(p)))} NaN or inf values")
    return p[..., _INDEX, :2].copy()


def _check68(lm, name: str) -> np.ndarray:
    a = np.asarray(lm, dtype=np.float64)
    if a.ndim < 2 or a.shape[-2:] != (N_POINTS, 2):
        raise ShapeError(f"{name} must have shape (..., 68, 2) (iBUG 68 points); got {a.shape}")
    return a


def interocular(lm68) -> np.ndarray:
    """Distance between the outer eye corners (points 36 and 45), the 300-W normaliser.

    Parameters
    ----------
    lm68 : (..., 68, 2)

    Returns
    -------
    (...) float
    """
    a = _check68(lm68, "lm68")
    return np.linalg.norm(a[..., 36, :] - a[..., 45, :], axis=-1)


def mirror_points(lm68) -> np.ndarray:
    """The 68 points of the mirrored face (x -> -x, then left and right swapped): what the
    points of a horizontally flipped image are. (..., 68, 2) -> (..., 68, 2)."""
    a = _check68(lm68, "lm68")
    out = a[..., list(MIRROR_68), :].copy()
    out[..., 0] = -out[..., 0]
    return out


def read_model(path, kind: str, what: str, command: str, version: int) -> dict:
    """The arrays of a model file of this layout (an emotion model, a tracker): ``kind`` is the
    file's ``kind`` field, ``what`` its name in messages, ``command`` the one that retrains it.
    Refuses (FormatError) a missing or unreadable file, another kind, another landmark layout
    and a format newer than ``version``."""
    from pathlib import Path

    from ..errors import FormatError

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise FormatError(path, "no such file") from None
    except (OSError, ValueError, EOFError, AttributeError, TypeError, *unparsable()) as exc:
        raise FormatError(path, f"not a blendrig {what} (.npz): {exc}") from None
    layout = str(data.get("layout", LAYOUT))
    if layout != LAYOUT:
        raise FormatError(path, f"the {what.split()[-1]} was trained on landmark layout {layout!r}; this "
                                f"blendrig reads {LAYOUT!r}: retrain it with `{command}`")
    if str(data.get("kind", "")) != kind:
        raise FormatError(path, f"not a blendrig {what} (no kind={kind!r})")
    if int(data.get("version", -1)) > version:
        raise FormatError(path, f"{what.split()[-1]} format {int(data['version'])} is newer than this "
                                f"blendrig reads ({version})")
    return data
