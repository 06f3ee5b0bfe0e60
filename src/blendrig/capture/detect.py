"""Face detection: Viola–Jones (paper 004 §2.1), run every N frames, the landmarks' box between.

:class:`FaceDetector` is OpenCV's Haar cascade (``haarcascade_frontalface_default.xml``, which
ships inside the opencv wheel), run on a grey picture scaled to at most ``detect_width`` pixels
across (the cascade's cost grows with the pixel count; a face fills many more than its 24×24
window at that size). :class:`FaceTracker` runs it on every ``every``-th frame only; between
detections the box comes from the landmarks of the frame before (:meth:`FaceTracker.follow`),
which is how the paper's tracker moves from frame to frame. With several faces the largest wins.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import BlendrigError
from ._common import box_of_points, cv2_module

__all__ = ["FaceDetector", "FaceTracker", "box_of_points", "CASCADE"]

CASCADE = "haarcascade_frontalface_default.xml"


class FaceDetector:
    """OpenCV's frontal-face Haar cascade.

    Parameters
    ----------
    detect_width : int
        Pictures wider than this are scaled down to it before detection (boxes come back in
        the picture's own pixels).
    min_size : float
        Smallest face, as a fraction of the scaled picture's shorter side (a face driving a
        rig fills much of the picture; the cascade's cost grows fast as this shrinks).
    scale_factor : float
        Step between the cascade's scales (1.2: about half the cost of OpenCV's 1.1).
    """

    def __init__(self, detect_width: int = 320, min_size: float = 0.2, scale_factor: float = 1.2):
        cv2 = cv2_module()
        if not (isinstance(detect_width, (int, np.integer)) and detect_width >= 48):
            raise BlendrigError(f"detect_width must be an integer >= 48 pixels; got {detect_width!r}")
        if not (0 < float(min_size) < 1):
            raise BlendrigError(f"min_size must be a fraction in (0, 1); got {min_size!r}")
        path = Path(cv2.data.haarcascades) / CASCADE
        self._cascade = cv2.CascadeClassifier(str(path))
        if self._cascade.empty():
            raise BlendrigError(f"OpenCV's face cascade {path} is missing or unreadable; reinstall "
                                "opencv-python (the [capture] extra)")
        self._cv2 = cv2
        self.detect_width = int(detect_width)
        self.min_size = float(min_size)
        if not (1.0 < float(scale_factor) <= 2.0):
            raise BlendrigError(f"scale_factor must be in (1, 2]; got {scale_factor!r}")
        self.scale_factor = float(scale_factor)

    def detect(self, image) -> np.ndarray:
        """Faces in ``image`` ((H, W) grey or (H, W, 3) RGB uint8): (N, 4) boxes x, y, w, h in
        pixels, largest first."""
        cv2 = self._cv2
        a = np.asarray(image)
        if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
            raise BlendrigError(f"image must be an (H, W) or (H, W, 3) uint8 array; got shape "
                                f"{a.shape}, dtype {a.dtype}")
        gray = a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
        f = min(1.0, self.detect_width / gray.shape[1])
        small = cv2.resize(gray, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else gray
        small = cv2.equalizeHist(small)
        side = max(24, int(self.min_size * min(small.shape)))
        found = self._cascade.detectMultiScale(small, scaleFactor=self.scale_factor, minNeighbors=5,
                                               minSize=(side, side))
        boxes = np.asarray(found, dtype=np.float64).reshape(-1, 4) / f
        return boxes[np.argsort(-boxes[:, 2] * boxes[:, 3], kind="stable")]


class FaceTracker:
    """Viola–Jones every ``every`` frames, the landmarks' own box in between.

    Call :meth:`box` per frame, then :meth:`follow` with that frame's landmarks (or None when
    none were found). Counts: ``detections`` (cascade runs), ``several`` (frames where the
    cascade saw more than one face; the largest is used).
    """

    def __init__(self, detector: FaceDetector | None = None, every: int = 10, margin: float = 0.15):
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise BlendrigError(f"every must be an integer >= 1 (frames between detections); got {every!r}")
        self.detector = detector or FaceDetector()
        self.every = int(every)
        self.margin = float(margin)
        self._box = None
        self._age = 0
        self.detections = 0
        self.several = 0

    def box(self, image) -> np.ndarray | None:
        """The face box (x, y, w, h) for this frame, or None where the cascade finds none."""
        # the cascade runs every `every` frames, with or without a face: while there is none the
        # landmarker looks at the whole picture in between, and its points bring the box back
        if self._age >= self.every or (self._box is None and self.detections == 0):
            found = self.detector.detect(image)
            self.detections += 1
            self._age = 0
            if len(found) > 1:
                self.several += 1
            self._box = found[0] if len(found) else None
        self._age += 1
        return None if self._box is None else self._box.copy()

    def follow(self, points) -> None:
        """Track: the next frame's box is the box of these landmarks ((L, 2) pixels); None (no
        face) leaves the next frames without a box until the cascade's next turn."""
        if points is None:
            self._box = None
            return
        self._box = box_of_points(points, self.margin)

    def reset(self) -> None:
        self._box, self._age = None, self.every  # the next frame runs the cascade
