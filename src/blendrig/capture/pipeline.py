"""The capture loop: source → detect → landmarks → driver → smoothing → outputs, each stage timed.

:func:`run_capture` drives a rig from any :class:`~blendrig.capture.sources.Source`. Per frame
the :class:`~blendrig.capture.detect.FaceTracker` gives a box (Viola–Jones every N frames, the
landmarks' box between), the landmarker its points, the driver the weights and head pose.

Frames without a face hold the last pose for ``hold`` seconds, then ease linearly to the
neutral over ``ease`` seconds (counted: ``no_face``, ``held``, ``eased``). Smoothing is the
existing constant-velocity Kalman filter (``"kalman"``: causal, what a live take gets) or the
RTS smoother (``"rts"``: offline, no lag), applied to the recorded curves when the take ends.

What is recorded is never lost: each frame's row goes to ``OUT.partial.csv`` beside each
output as it comes (flushed); when the take ends — finished, Ctrl-C, a camera that stopped —
the outputs are written atomically from everything recorded (smoothed when asked) and the
partial files removed. Only a killed process leaves a partial file, which holds every frame
so far.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig

__all__ = ["run_capture", "CaptureResult", "Recorder", "STAGES", "HEAD_ANGLES", "OUTPUT_SUFFIXES"]

STAGES = ("decode", "detect", "landmarks", "driver", "smooth", "write")
HEAD_ANGLES = ("HeadYaw", "HeadPitch", "HeadRoll")
OUTPUT_SUFFIXES = (".csv", ".npz", ".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz")


@dataclass
class CaptureResult:
    """What a take gave.

    Attributes
    ----------
    times : (T,) seconds;  weights : (T, K) in ``names`` order;  channels : head angles (T,) each
    found : (T,) bool — a face was found in the frame
    frames, faces_found, no_face, held, eased, several, failed : counts
    stopped : a live source stopped before the end;  closed : the preview window was closed
    seconds : wall time;  stage_seconds : seconds per stage (:data:`STAGES`)
    outputs : paths written
    """

    times: np.ndarray
    weights: np.ndarray
    names: tuple
    channels: dict
    found: np.ndarray
    frames: int = 0
    faces_found: int = 0
    no_face: int = 0
    held: int = 0
    eased: int = 0
    several: int = 0
    failed: int = 0
    stopped: bool = False
    interrupted: bool = False
    closed: bool = False
    seconds: float = 0.0
    stage_seconds: dict = field(default_factory=dict)
    outputs: list = field(default_factory=list)
    #: set by :class:`blendrig.capture.session.Capture`: each network output's counts, the
    #: calibration applied (or made), the filter ("oneeuro", "kalman", "rts" or None)
    live: dict = field(default_factory=dict)
    calibration: object = None
    filter: str | None = None

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def fps_by_stage(self) -> dict:
        """Frames per second each per-frame stage alone would allow (frames / its seconds); the
        smoothing runs once at the end (``stage_seconds["smooth"]``) and the final writing of the
        outputs is in ``"write"``."""
        return {k: (self.frames / v if v > 0 else None) for k, v in self.stage_seconds.items()
                if k != "smooth"}

    def summary(self) -> dict:
        return {"frames": self.frames, "faces_found": self.faces_found, "no_face": self.no_face,
                "held": self.held, "eased": self.eased, "several_faces": self.several,
                "failed_frames": self.failed, "stopped": self.stopped,
                "interrupted": self.interrupted, "window_closed": self.closed, "seconds": self.seconds, "fps": self.fps,
                "fps_by_stage": self.fps_by_stage, "seconds_by_stage": dict(self.stage_seconds),
                "outputs": [str(p) for p in self.outputs], "live_outputs": dict(self.live), "filter": self.filter,
                "calibration": None if self.calibration is None else self.calibration.summary()}


class Recorder:
    """The take's outputs: weight files by suffix (``.csv`` plain, ``.npz``, ``.glb``/``.gltf``
    baked on the rig), a Live Link CSV, and preview PNGs.

    Parameters
    ----------
    rig : Rig
        The rig the weights are for.
    outputs : sequence of paths
    livelink : path, optional
    preview : folder, optional
        ``frame_000000.png`` ... rendered with the head pose applied.
    rig_file : path, optional
        The rig's own .glb/.gltf: a glb output edits it (its materials and nodes kept).
    stream : :class:`blendrig.capture.stream.LiveStream`, optional
        Every recorded frame is also published to it (the caller opens and closes it).
    """

    def __init__(self, rig: Rig, outputs=(), *, livelink=None, preview=None, preview_every: int = 1,
                 preview_size: int = 256, rig_file=None, stream=None):
        self.rig = rig
        self.stream = stream
        self.outputs = [Path(p) for p in outputs]
        for p in self.outputs:
            if p.suffix.lower() not in OUTPUT_SUFFIXES:
                raise BlendrigError(f"{p}: cannot write a capture as {p.suffix or 'no suffix'!r}; use "
                                    f"{', '.join(OUTPUT_SUFFIXES)}")
        self.livelink = Path(livelink) if livelink is not None else None
        self.preview = Path(preview) if preview is not None else None
        if self.preview is not None:
            self.preview.mkdir(parents=True, exist_ok=True)
        self.preview_every = max(1, int(preview_every))
        self.preview_size = int(preview_size)
        self.rig_file = Path(rig_file) if rig_file is not None else None
        self._partials = []
        self._camera = None
        #: one line per thing an output could not hold (the caller prints them)
        self.notes: list[str] = []
        targets = self.outputs + ([self.livelink] if self.livelink else [])
        header = "time," + ",".join(rig.names) + "," + ",".join(HEAD_ANGLES) + ",face\n"
        for p in targets:
            part = p.with_name(p.name + ".partial.csv")
            try:  # an earlier take's partial is its only copy: never replaced
                fh = open(part, "x", encoding="utf-8")
            except FileExistsError:
                self.abandon()
                raise BlendrigError(f"{part} holds an earlier take's frames; recover or move it first "
                                    "(blendrig capture --recover)") from None
            fh.write(header)
            fh.flush()
            self._partials.append((part, fh))

    def add(self, index: int, t: float, w: np.ndarray, angles: np.ndarray, found: bool) -> None:
        """Record one frame (flushed at once)."""
        row = f"{float(t)!r}," + ",".join(map(repr, map(float, w))) + "," + ",".join(map(repr, map(float, angles))) \
            + f",{int(found)}\n"
        for _, fh in self._partials:
            fh.write(row)
            fh.flush()
        if self.stream is not None:
            self.stream.publish(index, t, w, angles, found)
        if self.preview is not None and index % self.preview_every == 0:
            self._render(index, w, angles)

    def _render(self, index: int, w, angles) -> None:
        from ..render import Camera, save_png

        if self._camera is None:
            self._camera = Camera.fit(self.rig.neutral, "front", margin=0.15)
        save_png(render_pose(self.rig, w, angles, self._camera, self.preview_size),
                 self.preview / f"frame_{index:06d}.png")

    def finish(self, times, W, channels) -> list:
        """Write every output from the whole take, atomically; remove the partial files."""
        from ..animation import Animation
        from ..io import save_weights
        from ..io.csv import write_weights_csv

        for _, fh in self._partials:
            fh.close()
        written = []
        if len(times):
            anim = Animation(np.asarray(times), np.asarray(W), self.rig.names, channels=channels)
            for p in self.outputs:
                suffix = p.suffix.lower()
                if suffix in (".glb", ".gltf"):
                    if self.rig_file is not None and self.rig_file.suffix.lower() in (".glb", ".gltf"):
                        from ..io.gltf.edit import edit_gltf

                        # the head pose goes on the head node (else the root of the face), as
                        # `blendrig eval` writes it
                        edit = edit_gltf(self.rig_file, p, animation=anim)
                        for g, why in edit.motion.unbound.items():
                            self.notes.append(f"{p.name}: {g} motion not written: {why}")
                        if edit.motion.dropped:
                            self.notes.append(f"{p.name}: channels not written: {', '.join(edit.motion.dropped)}")
                    else:
                        from ..io.gltf.write import write_gltf

                        if anim.channels:
                            self.notes.append(f"{p.name}: the head pose ({', '.join(anim.channels)}) is not "
                                              "written: a glb rebuilt from the rig has no head node (give a "
                                              "glb/gltf --rig, or write .csv/.npz beside it)")
                        write_gltf(self.rig, p, animation=Animation(anim.times, anim.weights, anim.names))
                elif suffix in (".usd", ".usda", ".usdc", ".usdz"):  # the rig file's whole scene with the take
                    from ..io.usd.scene import write_take_usd

                    for line in write_take_usd(p, self.rig, anim, source=self.rig_file):
                        self.notes.append(f"{p.name}: {line}")
                else:
                    save_weights(anim, p)
                written.append(p)
            if self.livelink is not None:
                write_weights_csv(anim, self.livelink, style="livelink")
                written.append(self.livelink)
        for part, _ in self._partials:  # everything they held is in the outputs now
            part.unlink(missing_ok=True)
        return written

    def abandon(self) -> None:
        """Close the partial files (kept on disk) without writing the outputs."""
        for _, fh in self._partials:
            fh.close()


def render_pose(rig: Rig, w, angles, camera, size: int) -> np.ndarray:
    """The rig posed by weights ``w`` (K,) with the head turned by ``angles`` (yaw, pitch, roll)
    about its centre, rendered (size, size, 3) uint8 through ``camera`` (the preview's picture)."""
    from ..animation.rotations import rotation_matrices
    from ..evaluate import evaluate
    from ..render import render_image

    P = evaluate(rig, np.asarray(w)[None])[0]
    R = rotation_matrices(*(np.array([a]) for a in angles))[0]
    c = rig.neutral.mean(axis=0)
    return render_image((P - c) @ R.T + c, rig.faces, camera=camera, size=(int(size),) * 2)


def _angles(head) -> np.ndarray:
    from ..animation.rotations import angles_from_matrices

    if head is None:
        return np.zeros(3)
    yaw, pitch, roll = angles_from_matrices(np.asarray(head.rotation)[None])
    return np.array([yaw[0], pitch[0], roll[0]])


def run_capture(source, driver, landmarker, *, tracker=None, recorder: Recorder | None = None,
                smooth: str | None = None, hold: float = 0.5, ease: float = 0.5,
                max_frames: int | None = None, on_frame=None, window=None, live=None) -> CaptureResult:
    """Run a take through the stages (see the module docstring).

    Parameters
    ----------
    source : Source
    driver : ArkitDriver, FitDriver or EmotionDriver (``.rig``, ``.step``, ``.reset``)
    landmarker : object with ``detect(image, box) -> FaceObservation | None``, or a list of them
        With several and a file source (not live), frames are read ahead and each landmarker
        works on its own frame in a thread of its own (see :func:`_observe_parallel`).
    tracker : FaceTracker, optional
        Default Viola–Jones every 10 frames.
    recorder : Recorder, optional
        Where the take goes (nothing is written without one).
    smooth : None, "kalman" or "rts"
    hold, ease : float
        Seconds a lost face holds its pose, then takes to ease to the neutral.
    max_frames : int, optional
        Stop after this many frames.
    on_frame : callable, optional
        ``on_frame(result_so_far)`` after every frame (a live fps line).
    window : :class:`blendrig.capture.window.PreviewWindow`, optional
        Shown every frame (the picture, its landmarks and the rig's pose); closing it ends the
        take as the end of the source would.
    live : object, optional
        The per-frame stages between the driver and the record (calibration, the live filter,
        the network outputs: :class:`blendrig.capture.session.LiveStages`):
        ``live.step(index, t, w, angles, found) -> (w, angles)`` on every frame and
        ``live.finish(times, W, A) -> (W, A)`` on the whole take before it is written.

    Returns
    -------
    CaptureResult
        Also when interrupted (Ctrl-C): the outputs are written first, then the
        KeyboardInterrupt goes on with ``result`` attached as ``exc.capture``.
    """
    from .detect import FaceTracker

    rig = driver.rig
    if smooth not in (None, "kalman", "rts"):
        raise BlendrigError(f"smooth must be None, 'kalman' or 'rts'; got {smooth!r}")
    if not (hold >= 0 and ease >= 0):
        raise BlendrigError(f"hold and ease must be >= 0 seconds; got {hold!r}, {ease!r}")
    landmarkers = list(landmarker) if isinstance(landmarker, (list, tuple)) else [landmarker]
    if not landmarkers:
        raise BlendrigError("landmarker: give one landmarker (or a list of them)")
    tracker = tracker or FaceTracker()
    stage = dict.fromkeys(STAGES, 0.0)
    times, rows, heads, found = [], [], [], []
    res = CaptureResult(np.zeros(0), np.zeros((0, rig.K)), rig.names, {}, np.zeros(0, bool))
    last_w, last_a, lost_at = np.zeros(rig.K), np.zeros(3), None
    clock = time.perf_counter
    start = clock()
    if len(landmarkers) > 1 and not getattr(source, "live", False):
        observed = _observe_parallel(source, tracker, landmarkers, stage)
    else:
        observed = _observe(source, tracker, landmarkers[0], stage)
    try:
        while max_frames is None or res.frames < max_frames:
            try:
                frame, obs = next(observed)
            except StopIteration:
                break
            t3 = clock()
            w = head = None
            if obs is not None:
                w, head = driver.step(obs, frame.image.shape[1::-1])
            t4 = clock()
            if w is not None:
                res.faces_found += 1
                last_w, last_a, lost_at = np.asarray(w, np.float64), _angles(head), None
                cur_w, cur_a = last_w, last_a
            else:
                driver.reset()
                res.no_face += 1
                lost_at = frame.time if lost_at is None else lost_at
                gone = frame.time - lost_at
                if gone <= hold:
                    res.held += 1
                    k = 1.0
                else:
                    res.eased += 1
                    k = max(0.0, 1.0 - (gone - hold) / ease) if ease > 0 else 0.0
                cur_w, cur_a = k * last_w, k * last_a
            if live is not None:
                cur_w, cur_a = live.step(frame.index, frame.time, cur_w, cur_a, w is not None)
            times.append(frame.time)
            rows.append(cur_w)
            heads.append(cur_a)
            found.append(w is not None)
            res.frames += 1
            if recorder is not None:
                recorder.add(frame.index, frame.time, cur_w, cur_a, w is not None)
            if window is not None and not window.show(frame.index, frame.image, obs, cur_w, cur_a):
                res.closed = True
                max_frames = res.frames  # the user closed the window: the take ends here
            t5 = clock()
            stage["driver"] += t4 - t3
            stage["write"] += t5 - t4
            res.seconds = clock() - start
            res.stage_seconds = stage
            if on_frame is not None:
                on_frame(res)
    except KeyboardInterrupt as exc:
        observed.close()
        res.interrupted = True
        _finish(res, recorder, times, rows, heads, found, smooth, source, tracker, stage, start, rig, live)
        exc.capture = res
        raise
    except BaseException:
        observed.close()
        if recorder is not None:
            recorder.abandon()  # the partial files keep every frame so far
        raise
    observed.close()
    _finish(res, recorder, times, rows, heads, found, smooth, source, tracker, stage, start, rig, live)
    return res


def _observe(source, tracker, landmarker, stage):
    """(frame, observation or None) of every frame in order, one after the other: decode, the
    tracker's box, the landmarks (each stage's seconds added to ``stage``)."""
    clock = time.perf_counter
    frames = iter(source)
    while True:
        t0 = clock()
        try:
            frame = next(frames)
        except StopIteration:
            return
        t1 = clock()
        box = tracker.box(frame.image)
        t2 = clock()
        obs = landmarker.detect(frame.image, box)
        tracker.follow(None if obs is None else obs.points)
        t3 = clock()
        stage["decode"] += t1 - t0
        stage["detect"] += t2 - t1
        stage["landmarks"] += t3 - t2
        yield frame, obs


def _observe_parallel(source, tracker, landmarkers, stage):
    """:func:`_observe` with one landmarker per worker thread, for a file source (frames are
    there to be read ahead; a camera's are not): frame i's landmarks run while frame i+1's are
    found, so a take runs up to ``len(landmarkers)`` times faster on as many cores (MediaPipe
    runs one frame on one core and releases the GIL). Results come back in frame order. A
    frame's box is the tracker's as of the frames already finished (one or two frames older
    than in :func:`_observe`; the crop is 1.8 × the face, so a face moves far less than that
    between them). ``stage["landmarks"]`` adds each frame's own landmark time (the cost per
    frame; the wall time is the take's)."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor
    from queue import SimpleQueue

    clock = time.perf_counter
    idle: SimpleQueue = SimpleQueue()
    for lm in landmarkers:
        idle.put(lm)

    def detect(image, box):
        lm = idle.get()
        try:
            t = clock()
            obs = lm.detect(image, box)
            return obs, clock() - t
        finally:
            idle.put(lm)

    pool = ThreadPoolExecutor(len(landmarkers), thread_name_prefix="blendrig-landmarks")
    pending: deque = deque()
    frames = iter(source)
    more = True
    try:
        while True:
            while more and len(pending) < len(landmarkers):
                t0 = clock()
                try:
                    frame = next(frames)
                except StopIteration:
                    more = False
                    break
                t1 = clock()
                box = tracker.box(frame.image)
                t2 = clock()
                stage["decode"] += t1 - t0
                stage["detect"] += t2 - t1
                pending.append((frame, pool.submit(detect, frame.image, box)))
            if not pending:
                return
            frame, fut = pending.popleft()
            obs, seconds = fut.result()
            tracker.follow(None if obs is None else obs.points)
            stage["landmarks"] += seconds
            yield frame, obs
    finally:
        for _, fut in pending:
            fut.cancel()
        pool.shutdown(wait=True)


def _finish(res, recorder, times, rows, heads, found, smooth, source, tracker, stage, start, rig, live=None):
    clock = time.perf_counter
    T = len(times)
    res.times = np.asarray(times, np.float64)
    res.weights = np.asarray(rows, np.float64).reshape(T, rig.K)
    A = np.asarray(heads, np.float64).reshape(T, 3)
    res.found = np.asarray(found, bool)
    res.failed = int(getattr(source, "failed", 0))
    res.stopped = bool(getattr(source, "stopped", False))
    res.several = int(getattr(tracker, "several", 0))
    if live is not None and T:
        res.weights, A = live.finish(res.times, res.weights, A)
    t0 = clock()
    if smooth is not None and T > 1:
        from ..solve.filters import smooth_weights

        kw = {"times": res.times} if np.all(np.diff(res.times) > 0) else {}
        method = "kalman" if smooth == "kalman" else "rts"
        res.weights = smooth_weights(res.weights, method=method, limits=rig.limits, **kw)
        A = smooth_weights(A, method=method, **kw)
    stage["smooth"] += clock() - t0
    res.channels = {n: A[:, i] for i, n in enumerate(HEAD_ANGLES)}
    if recorder is not None:
        t0 = clock()
        res.outputs = recorder.finish(res.times, res.weights, res.channels)
        stage["write"] += clock() - t0
    res.stage_seconds = stage
    res.seconds = clock() - start
