"""The low-level pieces the capture stages share: OpenCV on demand, native stderr silenced, the
box around points. Imports nothing of the stages, so sources, detect and landmarks import it
downward (and not each other)."""

from __future__ import annotations

import contextlib
import os
import threading

import numpy as np

from ..errors import BlendrigError, MissingDependencyError

__all__ = ["cv2_module", "quiet_native_stderr", "box_of_points"]


def cv2_module():
    """``import cv2`` or a :class:`MissingDependencyError` naming the ``[capture]`` extra."""
    try:
        import cv2
    except ImportError:
        raise MissingDependencyError("opencv-python", "capture") from None
    return cv2


_QUIET = {"depth": 0, "saved": None}
_QUIET_LOCK = threading.Lock()


@contextlib.contextmanager
def quiet_native_stderr():
    """Silence the C++ start-up chatter of MediaPipe/LiteRT (written straight to fd 2), so a
    command's error stays one line. Safe in several threads at once (two landmarkers' first
    frames): the first to enter saves the real fd 2 and the last to leave puts it back (each
    saving and restoring on its own could leave fd 2 on /dev/null for good, and every later
    note with it)."""
    with _QUIET_LOCK:
        if _QUIET["depth"] == 0:
            try:
                saved = os.dup(2)
            except OSError:
                saved = None
            if saved is not None:
                with open(os.devnull, "w") as null:
                    os.dup2(null.fileno(), 2)
            _QUIET["saved"] = saved
        _QUIET["depth"] += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _QUIET["depth"] -= 1
            if _QUIET["depth"] == 0 and _QUIET["saved"] is not None:
                os.dup2(_QUIET["saved"], 2)
                os.close(_QUIET["saved"])
                _QUIET["saved"] = None


def box_of_points(points, margin: float = 0.0) -> np.ndarray:
    """The (x, y, w, h) box around (L, 2) pixels (NaN ignored), grown by ``margin`` of its size
    on every side."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        raise BlendrigError("box_of_points needs at least one finite point")
    lo, hi = p.min(axis=0), p.max(axis=0)
    size = hi - lo
    lo, size = lo - margin * size, size * (1 + 2 * margin)
    return np.array([lo[0], lo[1], size[0], size[1]])
