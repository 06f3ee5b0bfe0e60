"""The capture as one object: :class:`Capture` holds every stage of a take — source, face
tracker, landmarker, driver, calibration, filter and outputs (files, the live SSE stream, VMC,
Live Link Face) — and :meth:`Capture.run` runs it (:func:`blendrig.capture.pipeline.run_capture`).
``blendrig capture`` builds one from its options; a Python user builds it the same way::

    from blendrig.capture import Capture
    from blendrig.capture.sources import open_source
    from blendrig.data import sample_rig

    with open_source(video="take.mp4") as src:
        result = Capture(sample_rig(), src, driver="arkit", outputs=["take.csv"],
                         vmc="127.0.0.1:39539").run()

Per frame, after the driver: the calibration (:mod:`~blendrig.capture.calibrate`: a stored one,
or the one the first ``calibrate`` seconds give), then the live filter (One Euro,
:mod:`~blendrig.capture.oneeuro`, the default for a live source), then the network outputs
(VMC, Live Link: the frame goes out before anything is written), then the record. Kalman
and RTS (``filter="kalman"`` / ``"rts"``, for files) smooth the recorded take when it ends.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig

__all__ = ["Capture", "LiveStages", "FILTERS", "surface_map_for"]

FILTERS = ("auto", "oneeuro", "kalman", "rts", "none")
HEAD = ("HeadYaw", "HeadPitch", "HeadRoll")


def surface_map_for(rig: Rig, *, path=None, rig_file=None, note=None):
    """The landmark map of ``rig`` for the ``fit`` driver: the one at ``path``; else a shipped one
    that fits it; else the one in the cache (keyed by the rig's content; a map an older blendrig
    stored beside ``rig_file`` is still read, never written); else built now and kept in the
    cache. ``note(line)`` hears what was built or stored."""
    from .surface_map import SurfaceMap, build_surface_map, map_cache_path, map_path_beside, shipped_map

    say = note or (lambda line: None)
    if path is not None:
        m = SurfaceMap.load(path)
        m.check(rig)
        return m
    for name in ("sample", "canonical"):
        try:
            m = shipped_map(name)
        except Exception:  # noqa: BLE001 - a missing shipped map only means building one
            continue
        if m.matches(rig):
            return m
    cached = map_cache_path(rig)
    for known in [cached] + ([map_path_beside(rig_file)] if rig_file is not None else []):
        if known.is_file():
            try:
                m = SurfaceMap.load(known)
            except Exception:  # noqa: BLE001 - a damaged cache entry is rebuilt
                continue
            if m.matches(rig):
                return m
    say("note: the rig has no landmark map yet; building one (`blendrig capture map`)")
    m = build_surface_map(rig)
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        m.save(cached)
        say(f"note: stored the landmark map in {cached} (--map PATH uses another)")
    except Exception as exc:  # noqa: BLE001 - a read-only cache: use the map, say so
        say(f"note: could not store the landmark map in {cached.parent} ({exc})")
    return m


class LiveStages:
    """What runs on every frame between the driver and the record: calibration, the live
    filter, the senders (each with ``publish(index, t, w, head, found)``).

    ``calibrate``: seconds of neutral face at the start of the take to calibrate on (and
    ``extremes`` seconds after them); when they have passed the calibration is made, handed to
    ``on_calibrated`` (to store it) and applied to every frame after; at the end of the take to
    the frames it was made from too."""

    def __init__(self, rig: Rig, *, calibration=None, calibrate: float | None = None, extremes: float = 0.0,
                 filter=None, senders=(), person: str = "default", on_calibrated=None):
        self.rig = rig
        if calibration is not None:
            calibration.check(rig.names)
        if calibrate is not None and not (np.isfinite(calibrate) and calibrate > 0):
            raise BlendrigError(f"calibrate must be seconds > 0; got {calibrate!r}")
        self.calibration = calibration
        self.calibrate = calibrate
        self.extremes = float(extremes)
        self.filter = filter
        self.senders = list(senders)
        self.person = person
        self.on_calibrated = on_calibrated
        self._window: list = []  # (t, w, angles) of the calibration seconds
        self._t0 = None
        self.calibrated_at: int | None = None

    def step(self, index, t, w, angles, found):
        if self._t0 is None:
            self._t0 = t
        if self.calibrate is not None and self.calibrated_at is None:
            if t - self._t0 < self.calibrate + self.extremes:
                self._window.append((t, np.array(w, np.float64), np.array(angles, np.float64)))
            else:
                self._make_calibration()
                self.calibrated_at = len(self._window)
        if self.calibration is not None and (self.calibrate is None or self.calibrated_at is not None):
            w, _ = self.calibration.apply(w)
            angles = self.calibration.apply_angles(angles)
        if self.filter is not None:
            y = self.filter(np.concatenate([w, angles]), t)
            w, angles = np.clip(y[:len(w)], self.rig.limits[:, 0], self.rig.limits[:, 1]), y[len(w):]
        for s in self.senders:
            s.publish(index, t, w, angles, found)
        return w, angles

    def _make_calibration(self) -> None:
        from .calibrate import calibrate
        from .surface_map import content_key

        if not self._window:
            return
        t = np.array([x[0] for x in self._window])
        W = np.stack([x[1] for x in self._window])
        A = np.stack([x[2] for x in self._window])
        self.calibration = calibrate(W, names=self.rig.names, times=t, neutral=self.calibrate,
                                     extremes=self.extremes, limits=self.rig.limits,
                                     channels={n: A[:, i] for i, n in enumerate(HEAD)},
                                     person=self.person, rig_key=content_key(self.rig))
        if self.on_calibrated is not None:
            self.on_calibrated(self.calibration)

    def finish(self, times, W, A):
        if self.calibrate is not None and self.calibrated_at is None:
            self._make_calibration()  # the take ended inside its calibration seconds
            if self.calibration is not None:
                return self.calibration.apply(W)[0], self.calibration.apply_angles(A)
            return W, A
        if self.calibrate is not None and self.calibration is not None and self.calibrated_at:
            n = self.calibrated_at  # the calibration seconds themselves, now that it is known
            W, A = W.copy(), A.copy()
            W[:n] = self.calibration.apply(W[:n])[0]
            A[:n] = self.calibration.apply_angles(A[:n])
        return W, A


class Capture:
    """One take's whole pipeline (see the module docstring).

    Parameters
    ----------
    rig : Rig
    source : a :class:`~blendrig.capture.sources.Source` (open_source, ArraySource, ...)
    driver : "arkit", "fit", "emotion", or a driver object (``.rig``, ``.step``, ``.reset``)
    surface_map, camera, prior, model, l2, paper : the driver's options (``make_driver``)
    landmarker : object or list of them; default MediaPipe's (one per core on a file, at most 2)
    tracker : FaceTracker; default Viola–Jones every ``detect_every`` frames
    filter : "auto" (One Euro on a live source, none on a file), "oneeuro", "kalman" (causal,
        the take when it ends), "rts" (offline), "none"; ``one_euro``: its parameters
    calibration : a :class:`~blendrig.capture.calibrate.Calibration` to apply, "stored" (the one
        stored for the rig and ``person``, when there is one: made by an earlier ``calibrate``
        take or by ``blendrig personalize --person``), or None
    calibrate : seconds of neutral face to calibrate on at the start (``extremes``: seconds
        after them); the result is stored where :func:`~blendrig.capture.calibrate.calibration_path`
        says for ``person`` (``store_calibration=False``: not stored; ``calibration_file``:
        there instead)
    outputs : paths of the take (.csv, .npz, .glb, USD); ``livelink_csv``: a Live Link CSV
    rig_file : the rig's own glb/gltf (a glb output edits it)
    preview, preview_every : PNG frames
    stream, stream_host : the SSE stream's port (0: any) and address
    vmc : "[HOST:]PORT" (or a :class:`~blendrig.capture.vmc.VmcSender`); ``vmc_names`` its names
    livelink : "[HOST:]PORT" of Live Link Face packets (or a LiveLinkSender); ``subject``
    window : a PreviewWindow, or True for one
    hold, ease, max_frames : as :func:`~blendrig.capture.pipeline.run_capture`
    warn : callable for one-line warnings (default stderr)
    """

    def __init__(self, rig: Rig, source, *, driver="arkit", surface_map=None, camera=None, prior="scores",
                 model=None, l2=None, paper: bool = False, landmarker=None, tracker=None, detect_every: int = 10,
                 filter: str = "auto", one_euro: dict | None = None, calibration=None, calibrate: float | None = None,
                 extremes: float = 0.0, person: str = "default", store_calibration: bool = True,
                 calibration_file=None, outputs=(), livelink_csv=None, rig_file=None, preview=None,
                 preview_every: int = 1, stream: int | None = None, stream_host: str = "127.0.0.1",
                 vmc=None, vmc_names: str = "arkit", livelink=None, subject: str = "blendrig", window=None,
                 hold: float = 0.5, ease: float = 0.5, max_frames: int | None = None, warn=None):
        from ..validate import check_choice

        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        from .calibrate import Calibration
        from .vmc import NAME_STYLES

        check_choice(filter, "filter", FILTERS)
        check_choice(vmc_names, "vmc_names", NAME_STYLES)
        if not (calibration is None or calibration == "stored" or isinstance(calibration, Calibration)):
            raise BlendrigError(f"calibration must be a Calibration, 'stored' or None; got {type(calibration).__name__}")
        if calibrate is not None and not (isinstance(calibrate, (int, float)) and np.isfinite(calibrate) and calibrate > 0):
            raise BlendrigError(f"calibrate must be seconds > 0 (or None); got {calibrate!r}")
        if not (isinstance(extremes, (int, float)) and np.isfinite(extremes) and extremes >= 0):
            raise BlendrigError(f"extremes must be seconds >= 0; got {extremes!r}")
        if calibration is not None and calibrate is not None:
            raise BlendrigError("give calibration (one to apply) or calibrate (seconds to make one), not both")
        if source is None or not hasattr(source, "__iter__"):
            raise BlendrigError(f"source must be a Source (open_source, ArraySource ...); got {type(source).__name__}")
        self.rig, self.source = rig, source
        self.driver_spec = driver
        self.driver_options = {"surface_map": surface_map, "camera": camera, "prior": prior, "model": model,
                               "l2": l2, "paper": paper}
        self.landmarker, self.tracker, self.detect_every = landmarker, tracker, detect_every
        self.filter, self.one_euro = filter, dict(one_euro or {})
        self.calibration, self.calibrate, self.extremes = calibration, calibrate, extremes
        self.person, self.store_calibration, self.calibration_file = person, store_calibration, calibration_file
        self.outputs, self.livelink_csv, self.rig_file = list(outputs), livelink_csv, rig_file
        self.preview, self.preview_every = preview, preview_every
        self.stream, self.stream_host = stream, stream_host
        self.vmc, self.vmc_names, self.livelink, self.subject = vmc, vmc_names, livelink, subject
        self.window, self.hold, self.ease, self.max_frames = window, hold, ease, max_frames
        self.warn = warn
        #: set by :meth:`run`: the driver, the senders and the stream it built, the calibration
        #: it made and where it stored it, and the lines worth printing
        self.driver = None
        self.senders: list = []
        self.live_stream = None
        self.calibration_path = None
        self.notes: list[str] = []

    # -- the stages
    def smoothing(self) -> tuple[object | None, str | None]:
        """(the live filter or None, the end-of-take smoothing "kalman"/"rts" or None)."""
        f = self.filter
        if f == "auto":
            f = "oneeuro" if getattr(self.source, "live", False) else "none"
        if f == "oneeuro":
            from .oneeuro import OneEuroFilter

            return OneEuroFilter(fps=getattr(self.source, "fps", 30.0), **self.one_euro), None
        return None, (None if f == "none" else f)

    def build_driver(self):
        from .drivers import make_driver

        if not isinstance(self.driver_spec, str):
            return self.driver_spec
        kw = {k: v for k, v in self.driver_options.items() if v is not None}
        if self.driver_spec != "fit":
            kw.pop("surface_map", None)
            kw.pop("prior", None)
            kw.pop("camera", None)
        if self.driver_spec != "emotion":
            kw.pop("model", None)
            kw.pop("paper", None)
        return make_driver(self.driver_spec, self.rig, **kw)

    def build_senders(self, rig: Rig) -> list:
        from ._udp import parse_address

        fps = getattr(self.source, "fps", 30.0)
        out = []
        if self.vmc is not None:
            from .vmc import DEFAULT_PORT, VmcSender

            if hasattr(self.vmc, "publish"):
                out.append(self.vmc)
            else:
                host, port = parse_address(self.vmc, DEFAULT_PORT)
                out.append(VmcSender(rig.names, host=host, port=port, style=self.vmc_names, warn=self.warn))
        if self.livelink is not None:
            from .livelink import DEFAULT_PORT as LL_PORT
            from .livelink import LiveLinkSender

            if hasattr(self.livelink, "publish"):
                out.append(self.livelink)
            else:
                host, port = parse_address(self.livelink, LL_PORT)
                out.append(LiveLinkSender(rig.names, host=host, port=port, subject=self.subject, fps=fps,
                                          warn=self.warn))
        for s in out:
            left = getattr(getattr(s, "map", None), "left_out", ())
            if left:
                self.notes.append(f"{getattr(s, 'label', type(s).__name__)} sends no {', '.join(left[:4])}"
                                  f"{' ...' if len(left) > 4 else ''}: outside its names ({len(left)} curve(s))")
        return out

    def _store(self, cal) -> None:
        from .calibrate import calibration_path

        if self.calibration_file is not None:
            self.calibration_path = cal.save(self.calibration_file)
        elif self.store_calibration:
            p = calibration_path(self.driver.rig, self.person)
            p.parent.mkdir(parents=True, exist_ok=True)
            self.calibration_path = cal.save(p)

    def run(self, on_frame=None, on_ready=None):
        """Run the take; returns its :class:`~blendrig.capture.pipeline.CaptureResult` (with
        ``.live`` counts of each sender and ``.calibration``). ``on_ready(capture)`` is called
        once the outputs are open, before the first frame (to print their addresses)."""
        from .detect import FaceTracker
        from .pipeline import Recorder, run_capture

        self.driver = driver = self.build_driver()
        rig = driver.rig
        live_filter, smooth = self.smoothing()
        landmarker = self.landmarker
        own_landmarkers = landmarker is None
        if own_landmarkers:
            from ..threads import cores
            from .landmarks import MediaPipeLandmarker

            n = 1 if getattr(self.source, "live", False) else min(2, cores())
            landmarker = [MediaPipeLandmarker() for _ in range(n)]
        senders, stream, window, live, recorder = [], None, self.window, None, None
        try:
            senders = self.senders = self.build_senders(rig)
            if self.calibration == "stored":
                from .calibrate import calibration_path, stored_calibration

                try:
                    cal = stored_calibration(rig, self.person)
                except BlendrigError as exc:  # another driver's curves on this mesh, or a damaged file
                    cal = None
                    self.notes.append(f"the calibration stored for {self.person} was not applied: {exc}")
                self.calibration = cal
                if cal is not None:
                    how = ("from the personalization (the template's weights of the personalized neutral)"
                           if cal.origin == "personalization" else f"from a take ({cal.neutral_frames} neutral frames)")
                    self.notes.append(f"applied {self.person}'s calibration {how}, stored in "
                                      f"{calibration_path(rig, self.person)}")
                elif self.person != "default" and not calibration_path(rig, self.person).is_file():
                    self.notes.append(f"no calibration stored for {self.person} on this rig, none applied "
                                      f"(`blendrig personalize --person {self.person}` or `capture --calibrate "
                                      f"SECONDS` makes one)")
            if self.stream is not None:
                from .pipeline import HEAD_ANGLES
                from .stream import LiveStream

                stream = self.live_stream = LiveStream(rig.names, HEAD_ANGLES, port=self.stream,
                                                       host=self.stream_host, fps=getattr(self.source, "fps", None))
            if hasattr(driver, "warm_up"):  # compile now, before the first frame is due
                driver.warm_up()
            if on_ready is not None:
                on_ready(self)
            if window is True:
                from .window import PreviewWindow

                window = PreviewWindow(rig, every=self.preview_every)
            recorder = None
            if self.outputs or self.livelink_csv or self.preview:
                recorder = Recorder(rig, self.outputs, livelink=self.livelink_csv, preview=self.preview,
                                    preview_every=self.preview_every,
                                    rig_file=self.rig_file if rig is self.rig else None, stream=stream)
            elif stream is not None:
                senders = senders + [stream]
            live = LiveStages(rig, calibration=self.calibration, calibrate=self.calibrate, extremes=self.extremes,
                              filter=live_filter, senders=senders, person=self.person, on_calibrated=self._store)
            res = run_capture(self.source, driver, landmarker,
                              tracker=self.tracker or FaceTracker(every=self.detect_every), recorder=recorder,
                              smooth=smooth, hold=self.hold, ease=self.ease, max_frames=self.max_frames,
                              on_frame=on_frame, window=window, live=live)
        except KeyboardInterrupt as exc:
            res = getattr(exc, "capture", None)
            if res is not None and live is not None:
                self._annotate(res, live, recorder, live_filter, smooth)
            raise
        finally:
            for s in self.senders:
                if s is not self.vmc and s is not self.livelink:
                    s.close()
            if stream is not None:
                stream.close()
            if window is not None and window is not self.window:
                window.close()
            if own_landmarkers:
                for lm in landmarker:
                    lm.close()
        self._annotate(res, live, recorder, live_filter, smooth)
        return res

    def _annotate(self, res, live, recorder, live_filter, smooth) -> None:
        res.live = {type(s).__name__.replace("Sender", "").lower(): s.counts() for s in self.senders if hasattr(s, "counts")}
        res.calibration = live.calibration
        res.filter = "oneeuro" if live_filter is not None else smooth
        if recorder is not None:
            self.notes.extend(recorder.notes)
