"""Paper 004's method as written, one flag away (``blendrig capture --paper``, ``paper=True``).

Cho et al., "Expression Recognition Driven Virtual Human Animation": Viola–Jones face detection
(sec. 2.1), a regression-tree landmark tracker (sec. 2.2), a Gaussian mixture with diagonal
covariances trained by EM per user (sec. 2.3, eqs. 1-5), the posteriors as the weights of six
per-subject expression shapes (sec. 1, 3.1), and a Kalman filter (sec. 4). Stage by stage, what
the preset runs and how the default differs:

=============  ==============================  ==================================================
stage          ``--paper`` (the paper)          the default, and why
=============  ==============================  ==================================================
detection      Viola–Jones on every frame       every ``--detect-every`` (10) frames, the last
               (:class:`~.detect.FaceTracker`,  landmarks' box between: the detector is the
               ``every=1``)                     slowest stage and a tracked face moves little
landmarks      the regression-tree tracker      MediaPipe's Face Landmarker (478 points, their 68
               (:class:`~.ert.LandmarkTracker`  iBUG ones taken): it needs no per-user training
               from ``capture train-landmarks``) and holds on far harder faces
classifier     EM, diagonal covariances, no     the same EM with a variance floor of 1e-2 of the
               variance floor                   mean variance (:func:`~.emotion.train_emotion`):
               (``train_emotion(paper=True)``)  90 frames of one face leave coordinates that
                                                barely move, and without a floor those decide a
                                                new frame alone
weights        the posteriors Pr(i | x) (eq. 1)  the mix of the six shapes closest to the frame
                                                (:meth:`~.emotion.EmotionModel.mixture`): in 136
                                                dimensions the posteriors are 0 or 1, so the
                                                avatar switches between expressions; the mix
                                                blends them and follows their intensity
basis          the subject's own shapes         the same (``capture train`` fits them); a model
               (``model.recipes``)              without them uses :data:`~.emotion.RECIPES`
smoothing      causal Kalman filter, always     none unless ``--smooth``; then Kalman for a
                                                camera, the RTS smoother (no lag) for files
=============  ==============================  ==================================================

What the paper leaves open is filled in the same way both ways: EM starts from the labelled
frames (component i = expression i); the Kalman filter is :mod:`blendrig.solve.filters`'
constant-velocity model with its default noise (the paper names no model or noise); a frame
without a face holds the last pose, then eases to the neutral (``hold``, ``ease``).
"""

from __future__ import annotations

from ..errors import BlendrigError

__all__ = ["paper_capture", "PAPER_DETECT_EVERY", "PAPER_SMOOTH"]

#: Viola–Jones runs on every frame (sec. 2.2: "Face candidate area in an image will be detected by
#: a Viola-Jones face detector, and then a mean shape will be located at the area").
PAPER_DETECT_EVERY = 1
#: Sec. 4's Kalman filter: causal (the paper drives an avatar live).
PAPER_SMOOTH = "kalman"


def paper_capture(source, rig, model, landmarks, *, recorder=None, hold: float = 0.5, ease: float = 0.5,
                  max_frames: int | None = None, on_frame=None, detector=None):
    """Run a take with paper 004's method as written (see the module docstring).

    Parameters
    ----------
    source : Source
        Frames (:func:`blendrig.capture.sources.open_source`).
    rig : Rig
        The avatar; its six expression targets are built from the subject's shapes.
    model : EmotionModel
        The subject's mixture (``blendrig capture train --paper``).
    landmarks : LandmarkTracker or landmarker
        The paper's regression-tree tracker (``blendrig capture train-landmarks``), or an object
        with ``detect(image, box)`` that gives its points.
    recorder, hold, ease, max_frames, on_frame
        As :func:`blendrig.capture.pipeline.run_capture`.
    detector : FaceDetector, optional
        The Viola–Jones detector (default :class:`~blendrig.capture.detect.FaceDetector`).

    Returns
    -------
    CaptureResult
    """
    from .detect import FaceTracker
    from .drivers import EmotionDriver
    from .ert import LandmarkTracker
    from .pipeline import run_capture

    if isinstance(landmarks, LandmarkTracker):
        from .landmarks import TrackerLandmarker

        landmarks = TrackerLandmarker(landmarks)
    elif not callable(getattr(landmarks, "detect", None)):
        raise BlendrigError(f"landmarks must be the paper's LandmarkTracker (blendrig capture train-landmarks) "
                            f"or a landmarker with detect(image, box); got {type(landmarks).__name__}")
    driver = EmotionDriver(rig, model, paper=True)
    return run_capture(source, driver, landmarks, tracker=FaceTracker(detector, every=PAPER_DETECT_EVERY),
                       recorder=recorder, smooth=PAPER_SMOOTH, hold=hold, ease=ease, max_frames=max_frames,
                       on_frame=on_frame)
