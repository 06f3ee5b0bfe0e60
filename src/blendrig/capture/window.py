"""The live preview window of a capture: the picture with its landmarks beside the rig's pose.

Tk (Python's own ``tkinter``, no further package): one window updated from the capture loop
(no thread of its own, so nothing races the capture), the picture scaled to the preview height
with the landmarks drawn on it, and the rig rendered by blendrig's renderer with the head pose
applied. Closing the window ends the take the way the end of a video does: every frame so far
is written. Where no display exists (no ``$DISPLAY`` on Linux) it says so, and ``--preview DIR``
writes the same pictures as PNG frames instead.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig

__all__ = ["PreviewWindow", "display_available", "compose"]


def display_available() -> bool:
    """Whether a window can be opened here (a display, and Tk in this Python)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        import tkinter  # noqa: F401
    except ImportError:
        return False
    return True


def compose(image: np.ndarray, points, pose: np.ndarray) -> np.ndarray:
    """The picture (H, W, 3) scaled to the height of ``pose`` (S, S, 3), its landmarks (L, 2)
    drawn as green dots, and the pose to its right: (S, S·W/H + S, 3) uint8."""
    S = pose.shape[0]
    H, W = image.shape[:2]
    Wn = max(1, int(round(W * S / H)))
    rows = np.minimum((np.arange(S) * H / S).astype(int), H - 1)
    cols = np.minimum((np.arange(Wn) * W / Wn).astype(int), W - 1)
    left = np.ascontiguousarray(image[rows][:, cols])  # nearest-neighbour: no filter needed here
    if points is not None:
        p = np.asarray(points, np.float64) * (S / H)
        x = np.clip(np.round(p[:, 0]).astype(int), 0, Wn - 1)
        y = np.clip(np.round(p[:, 1]).astype(int), 0, S - 1)
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            left[np.minimum(y + dy, S - 1), np.minimum(x + dx, Wn - 1)] = (40, 230, 90)
    return np.hstack([left, pose]).astype(np.uint8)


class PreviewWindow:
    """A window showing every ``every``-th frame: the picture, its landmarks and the rig's pose.

    Parameters
    ----------
    rig : Rig
        The rig being driven.
    size : int
        Height of the window's pictures in pixels.
    every : int
        Show every N-th frame (the others only keep the window responsive).
    title : str

    Raises
    ------
    BlendrigError
        No display here, or Tk cannot open one.
    """

    def __init__(self, rig: Rig, *, size: int = 320, every: int = 1, title: str = "blendrig capture"):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        if int(size) != size or size < 16:
            raise BlendrigError(f"size must be an integer >= 16; got {size!r}")
        if not display_available():
            raise BlendrigError("no display to open a preview window on ($DISPLAY is not set, or this Python "
                                "has no tkinter); use --preview DIR to write the preview frames as PNG")
        import tkinter

        try:
            self._root = tkinter.Tk()
        except tkinter.TclError as exc:
            raise BlendrigError(f"cannot open a preview window: {exc}") from None
        self._tk = tkinter
        self._root.title(title)
        self._label = tkinter.Label(self._root)
        self._label.pack()
        self._root.protocol("WM_DELETE_WINDOW", self._on_close)
        self.rig, self.size, self.every = rig, int(size), max(1, int(every))
        self.closed = False
        self.shown = 0
        self._camera = None

    def _on_close(self) -> None:
        self.closed = True

    def show(self, index: int, image, obs, weights, angles) -> bool:
        """Show frame ``index`` (the picture (H, W, 3) RGB, its observation or None, the
        weights and head angles recorded for it). False once the user has closed the window."""
        if self.closed:
            return False
        try:
            if index % self.every == 0:
                from ..render import Camera
                from .pipeline import render_pose

                if self._camera is None:
                    self._camera = Camera.fit(self.rig.neutral, "front", margin=0.15)
                pose = render_pose(self.rig, weights, angles, self._camera, self.size)
                pic = compose(np.asarray(image), None if obs is None else obs.points, pose)
                h, w = pic.shape[:2]
                photo = self._tk.PhotoImage(data=b"P6 %d %d 255\n" % (w, h) + pic.tobytes(), format="PPM")
                self._label.configure(image=photo)
                self._label.image = photo  # Tk keeps no reference of its own
                self.shown += 1
            self._root.update()
        except self._tk.TclError:  # the window went away under us
            self.closed = True
        return not self.closed

    def close(self) -> None:
        root, self._root = getattr(self, "_root", None), None
        if root is not None:
            try:
                root.destroy()
            except Exception:  # noqa: BLE001 - already gone with its display
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
