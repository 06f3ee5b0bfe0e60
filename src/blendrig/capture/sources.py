"""Where frames come from: a webcam, a video file, a folder of images, or arrays in memory.

Every source yields :class:`Frame` objects (RGB uint8 pixels, an index, a time in seconds) and
counts what it could not use: ``failed`` frames that did not decode (skipped, the take goes on)
and ``stopped`` when a camera stopped delivering before it was closed. Times are the video's own
(``CAP_PROP_POS_MSEC``) when it has them and they increase, the wall clock for a camera, and
``index / fps`` for images and arrays.

OpenCV (``cv2``, the ``[capture]`` extra) is imported on first use; arrays need nothing.
"""

from __future__ import annotations

import glob
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..errors import BlendrigError, FormatError
from ._common import cv2_module, quiet_native_stderr

__all__ = ["Frame", "Source", "VideoSource", "CameraSource", "ImageFolderSource", "ArraySource",
           "open_source", "NoCameraError", "CameraStopped", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
# A camera that returns nothing this many times in a row has stopped (a cable pulled, another
# program took it); a video that fails this many reads in a row has ended, however it claims.
MAX_CONSECUTIVE_FAILURES = 30


class NoCameraError(BlendrigError):
    """No camera could be opened; the message lists what was tried."""


class CameraStopped(BlendrigError):
    """A camera stopped delivering frames before the capture was ended."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One picture of a take.

    Attributes
    ----------
    index : int            position in the source (failed frames included)
    time : float           seconds from the start of the take
    image : (H, W, 3) uint8 array, RGB
    """

    index: int
    time: float
    image: np.ndarray

    @property
    def gray(self) -> np.ndarray:
        """(H, W) uint8 luminance (ITU-R BT.601 weights, as OpenCV's)."""
        g = self.image.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        return np.clip(np.rint(g), 0, 255).astype(np.uint8)


class Source:
    """Base of the sources: iterate for :class:`Frame` objects; use as a context manager.

    Attributes
    ----------
    name : str             what the source is (for messages)
    fps : float            the nominal frame rate (30 where unknown)
    read : int             frames delivered so far
    failed : int           frames that did not decode (skipped)
    stopped : bool         a live source stopped before :meth:`close`
    live : bool            frames arrive in real time (a camera)
    """

    live = False

    def __init__(self, name: str, fps: float | None):
        self.name = name
        self.fps = float(fps) if fps and np.isfinite(fps) and fps > 0 else 30.0
        self.read = 0
        self.failed = 0
        self.stopped = False

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:
        """Release the device or file (idempotent)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _rgb(bgr: np.ndarray) -> np.ndarray:
    cv2 = cv2_module()
    if bgr.ndim == 2:
        return cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
    if bgr.shape[2] == 4:
        return cv2.cvtColor(bgr, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # one pass, several times numpy's reversed copy


class _Capture(Source):
    """What a video file and a camera share: an OpenCV ``VideoCapture``."""

    def __init__(self, name: str, cap, fps):
        super().__init__(name, fps)
        self._cap = cap

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class VideoSource(_Capture):
    """The frames of a video file, with the file's own timestamps.

    Raises
    ------
    FormatError
        The file cannot be opened as a video (the message names it).
    """

    def __init__(self, path):
        cv2 = cv2_module()
        p = Path(path)
        if not p.is_file():
            raise BlendrigError(f"video {p} does not exist or is not a file")
        with quiet_native_stderr():  # FFmpeg's own complaints about a damaged file
            cap = cv2.VideoCapture(str(p))
        if not cap.isOpened():
            cap.release()
            raise FormatError(p, "cannot be opened as a video (unknown format, damaged, or empty)")
        self.path = p
        self.count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        super().__init__(str(p), cap, cap.get(cv2.CAP_PROP_FPS))

    def __iter__(self) -> Iterator[Frame]:
        cv2 = cv2_module()
        index, misses, last = 0, 0, -np.inf
        while self._cap is not None:
            ok, bgr = self._cap.read()
            if not ok or bgr is None or bgr.size == 0:
                # past the announced end, or a run of failures: the file is over (a container's
                # frame count is an estimate, so misses at the very end are no decode failures)
                if index >= self.count or misses >= MAX_CONSECUTIVE_FAILURES:
                    return
                misses += 1
                index += 1
                continue
            self.failed += misses  # frames that failed between two good ones
            misses = 0
            t = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if not (np.isfinite(t) and t > last):
                t = index / self.fps  # a container without (increasing) timestamps
            last = t
            self.read += 1
            yield Frame(index, float(t), _rgb(bgr))
            index += 1


def _camera_devices() -> list[str]:
    return sorted(glob.glob("/dev/video*"))


class CameraSource(_Capture):
    """Live frames of camera ``index`` (OpenCV), timed by the wall clock from the first frame.

    Raises
    ------
    NoCameraError
        The camera cannot be opened; the message lists the backends and devices tried.
    """

    live = True

    def __init__(self, index: int = 0):
        cv2 = cv2_module()
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
            raise BlendrigError(f"camera must be a device number >= 0; got {index!r}")
        tried = []
        cap = None
        with quiet_native_stderr():  # OpenCV warns on fd 2 for every backend it tries
            cap = self._first_that_opens(cv2, int(index), tried)
        if cap is None:
            devices = _camera_devices()
            seen = f"video devices present: {', '.join(devices)}" if devices else \
                "no /dev/video* device exists on this machine"
            raise NoCameraError(f"no camera could be opened: tried {'; '.join(tried)}; {seen}")
        super().__init__(f"camera {index}", cap, cap.get(cv2.CAP_PROP_FPS))

    @staticmethod
    def _first_that_opens(cv2, index: int, tried: list):
        for label, api in (("V4L2", getattr(cv2, "CAP_V4L2", None)), ("any backend", cv2.CAP_ANY)):
            if api is None:
                continue
            c = cv2.VideoCapture(index, api)
            if c.isOpened():
                ok, _ = c.read()
                if ok:
                    return c
                tried.append(f"camera {index} via {label} (opened, but gave no frame)")
            else:
                tried.append(f"camera {index} via {label}")
            c.release()
        return None

    def __iter__(self) -> Iterator[Frame]:
        index, misses, start = 0, 0, None
        while self._cap is not None:
            ok, bgr = self._cap.read()
            if not ok or bgr is None or bgr.size == 0:
                misses += 1
                self.failed += 1
                if misses >= MAX_CONSECUTIVE_FAILURES:
                    self.stopped = True
                    return
                continue
            now = time.monotonic()
            start = now if start is None else start
            misses = 0
            self.read += 1
            yield Frame(index, now - start, _rgb(bgr))
            index += 1


class ImageFolderSource(Source):
    """The images of a folder in name order (PNG, JPEG, BMP, TIFF, WebP), at ``fps``.

    A file that does not decode (damaged, or larger than OpenCV's pixel limit) is counted in
    ``failed`` and skipped.
    """

    def __init__(self, folder, fps: float = 30.0):
        p = Path(folder)
        if not p.is_dir():
            raise BlendrigError(f"images must be a folder of pictures; {p} is not a folder")
        self.files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if not self.files:
            raise BlendrigError(f"{p} holds no images (looked for {', '.join(IMAGE_SUFFIXES)})")
        super().__init__(str(p), fps)

    def __iter__(self) -> Iterator[Frame]:
        cv2 = cv2_module()
        for i, f in enumerate(self.files):
            # imdecode of the bytes, not imread: a non-ASCII path and a damaged file both give None
            try:
                data = np.fromfile(f, dtype=np.uint8)
            except OSError:
                data = np.zeros(0, np.uint8)
            try:
                bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
            except cv2.error:  # over OpenCV's pixel limit (CV_IO_MAX_IMAGE_PIXELS): skipped as corrupt
                bgr = None
            if bgr is None:
                self.failed += 1
                continue
            self.read += 1
            yield Frame(i, i / self.fps, _rgb(bgr))


class ArraySource(Source):
    """Frames from memory: (T, H, W, 3) uint8 RGB (or a sequence of such images), at ``fps`` or
    at ``times``.

    ``realtime=True`` delivers them as a camera would: each frame not before its time from the
    first (``live`` is then True), and a frame whose time has passed while the previous one was
    worked on is skipped, as a camera drops what nobody read (``skipped``). ``arrivals[i]`` is
    the ``time.perf_counter()`` at which frame i was handed over (the latency benchmark's
    clock)."""

    def __init__(self, images, *, fps: float = 30.0, times: Sequence[float] | None = None,
                 name: str = "arrays", realtime: bool = False):
        imgs = list(images)
        for i, im in enumerate(imgs):
            a = np.asarray(im)
            if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
                raise BlendrigError(f"images[{i}] must be an (H, W, 3) uint8 RGB array; got shape "
                                    f"{a.shape}, dtype {a.dtype}")
        if times is not None:
            times = np.asarray(times, dtype=np.float64)
            if times.shape != (len(imgs),) or not np.all(np.diff(times) > 0):
                raise BlendrigError(f"times must be {len(imgs)} strictly increasing seconds; got shape "
                                    f"{times.shape}")
        self._images, self._times = imgs, times
        super().__init__(name, fps)
        self.realtime = bool(realtime)
        self.live = self.realtime
        self.arrivals: dict[int, float] = {}
        self.skipped = 0

    def __iter__(self) -> Iterator[Frame]:
        start = None
        for i, im in enumerate(self._images):
            t = float(self._times[i]) if self._times is not None else i / self.fps
            if self.realtime:
                now = time.perf_counter()
                if start is None:
                    start = now - t
                nxt = (float(self._times[i + 1]) if self._times is not None else (i + 1) / self.fps) \
                    if i + 1 < len(self._images) else None
                if nxt is not None and now - start >= nxt:  # its time and the next one's have passed
                    self.skipped += 1
                    continue
                if now - start < t:
                    time.sleep(t - (now - start))
                self.arrivals[i] = time.perf_counter()
            self.read += 1
            yield Frame(i, t, np.ascontiguousarray(im))


def open_source(*, camera: int | None = None, video=None, images=None, fps: float = 30.0) -> Source:
    """The one source named: ``camera`` (a device number), ``video`` (a file) or ``images`` (a
    folder; ``fps`` sets their times)."""
    given = [k for k, v in (("camera", camera), ("video", video), ("images", images)) if v is not None]
    if len(given) != 1:
        raise BlendrigError(f"give exactly one of camera, video, images; got {given or 'none'}")
    if camera is not None:
        return CameraSource(camera)
    if video is not None:
        return VideoSource(os.fspath(video))
    return ImageFolderSource(images, fps=fps)
