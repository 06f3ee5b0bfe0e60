"""Calibration of a person on a rig: the first seconds of a take give each curve an offset and
a gain, applied to every later frame and take.

A driver reads a face through the rig: where the person's neutral is not the rig's (a mouth
that rests a little open, brows that sit high), a neutral face already gives weights, and a
person's widest smile may not reach 1. :func:`calibrate` takes

* the **neutral** seconds (the face at rest, looking at the camera): each curve's median there
  is its ``offset``, each head angle's median its rest pose;
* optionally the **extremes** seconds after them (each expression made as far as it goes):
  a curve that moved there (by more than ``min_range``) gets the ``gain`` that takes its 99th
  percentile to the top of its limits; the others (and every curve without extremes) keep
  gain 1. (Stretching each curve's remaining range back to the top by default was measured too:
  on the planted person of ``bench_capture --live`` it left a larger mean bias, 0.105 against
  0.093, so the gain is read only from extremes.)

and :meth:`Calibration.apply` maps ``w -> clip((w - offset) * gain, limits)`` and
``angle -> angle - rest``.

Stored where blendrig keeps per-rig state: ``$XDG_CACHE_HOME/blendrig/calibrations/<rig content
key>/<person>.json`` (:func:`calibration_path`; never beside the user's files unless a path is
given), where later takes of that rig and person find it (:func:`stored_calibration`).

**From a personalization** (:func:`calibration_from_personalization`): a personalized rig
(``blendrig personalize``, paper 000) knows the person's own neutral and the template it was
learned on. A driver that drives the *template* reads, on this person's neutral face, the
template's weights of that neutral, so those are the offsets, without a neutral take: ``offset
= solve_weights(template, person_neutral, bounds=True, rigid=True)`` (the rig's limits, head
motion taken off on its rigid vertices, as the capture drivers read a face), gain 1, no rest
pose (a mesh carries no head angle to read). ``blendrig personalize --person NAME`` stores it
under the template's content key, where ``blendrig capture --rig TEMPLATE --person NAME``
finds and applies it.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import BlendrigError

__all__ = ["Calibration", "calibrate", "calibration_from_personalization", "calibration_path",
           "stored_calibration", "FORMAT"]

FORMAT = "blendrig-calibration-1"
_GAIN = (0.5, 4.0)  # the gains an extremes reading may give (a channel barely moved: not past 4)


@dataclass(frozen=True, eq=False)
class Calibration:
    """Per-curve offset and gain (K,) for curves ``names``, and the head/eye angles' rest pose.

    Attributes
    ----------
    names : tuple of K str;  offset, gain : (K,);  limits : (K, 2)
    rest : {channel: radians}   the neutral head (and eye) angles, subtracted
    neutral_frames, extreme_frames : frames each reading used
    person : str;  rig_key : content key of the rig (None when not known)
    origin : "take" (read from a take's first seconds) or "personalization" (the template's
        weights of a personalized rig's neutral, :func:`calibration_from_personalization`)
    """

    names: tuple
    offset: np.ndarray
    gain: np.ndarray
    limits: np.ndarray
    rest: dict = field(default_factory=dict)
    neutral_frames: int = 0
    extreme_frames: int = 0
    person: str = "default"
    rig_key: str | None = None
    origin: str = "take"

    def __post_init__(self) -> None:
        K = len(self.names)
        for label, a, shape in (("offset", self.offset, (K,)), ("gain", self.gain, (K,)), ("limits", self.limits, (K, 2))):
            if np.shape(a) != shape or not np.isfinite(np.asarray(a, float)).all():
                raise BlendrigError(f"{label} must be finite with shape {shape} for {K} names; got {np.shape(a)}")

    @property
    def K(self) -> int:
        return len(self.names)

    def apply(self, weights, channels=None):
        """``weights`` (T, K) or (K,) calibrated (the same shape), and ``channels`` ({name:
        (T,) or float}) with the rest pose taken off (None when not given)."""
        W = np.asarray(weights, np.float64)
        if W.shape[-1:] != (self.K,) or W.ndim not in (1, 2):
            raise BlendrigError(f"weights must be (T, {self.K}) or ({self.K},) for the calibration's names; "
                                f"got shape {W.shape}")
        out = np.clip((W - self.offset) * self.gain, self.limits[:, 0], self.limits[:, 1])
        if channels is None:
            return out, None
        ch = {k: (np.asarray(v, np.float64) - self.rest[k] if k in self.rest else v) for k, v in channels.items()}
        return out, ch

    def apply_angles(self, angles, names=("HeadYaw", "HeadPitch", "HeadRoll")) -> np.ndarray:
        """(…, 3) head angles with the rest pose taken off."""
        return np.asarray(angles, np.float64) - np.array([self.rest.get(n, 0.0) for n in names])

    def summary(self) -> dict:
        big = np.argsort(-np.abs(self.offset))[:5]
        return {"person": self.person, "neutral_frames": self.neutral_frames, "extreme_frames": self.extreme_frames,
                "largest_offsets": {self.names[i]: float(self.offset[i]) for i in big if self.offset[i] != 0},
                "gain_min": float(self.gain.min()), "gain_max": float(self.gain.max()),
                "rest": dict(self.rest), "origin": self.origin}

    # -- files
    def to_json(self) -> dict:
        return {"format": FORMAT, "person": self.person, "rig_key": self.rig_key, "names": list(self.names),
                "offset": self.offset.tolist(), "gain": self.gain.tolist(), "limits": self.limits.tolist(),
                "rest": self.rest, "neutral_frames": self.neutral_frames, "extreme_frames": self.extreme_frames,
                "origin": self.origin}

    def save(self, path) -> Path:
        """Write the calibration as JSON, atomically."""
        from ..atomic import atomic_path

        p = Path(path)
        with atomic_path(p) as tmp:
            tmp.write_text(json.dumps(self.to_json(), indent=1), encoding="utf-8")
        return p

    @classmethod
    def load(cls, path) -> "Calibration":
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise BlendrigError(f"{p}: not a calibration file ({type(exc).__name__})") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise BlendrigError(f"{p}: not a calibration file (format {FORMAT!r} expected)")
        try:
            return cls(tuple(d["names"]), np.asarray(d["offset"], float), np.asarray(d["gain"], float),
                       np.asarray(d["limits"], float), {str(k): float(v) for k, v in d.get("rest", {}).items()},
                       int(d.get("neutral_frames", 0)), int(d.get("extreme_frames", 0)), str(d.get("person", "default")),
                       d.get("rig_key"), str(d.get("origin", "take")))
        except (KeyError, TypeError, ValueError) as exc:
            raise BlendrigError(f"{p}: a damaged calibration file ({exc})") from None

    def check(self, names) -> None:
        """Raise unless the calibration is for curves ``names``."""
        if tuple(names) != tuple(self.names):
            raise BlendrigError(f"the calibration is for {self.K} curves ({', '.join(self.names[:3])}...), not "
                                f"these {len(tuple(names))} ({', '.join(tuple(names)[:3])}...): calibrate on this rig")


def calibrate(weights, *, names, times=None, neutral: float | None = None, extremes: float = 0.0,
              fps: float = 30.0, limits=None, channels=None, min_range: float = 0.1,
              person: str = "default", rig_key: str | None = None) -> Calibration:
    """The calibration of a take's first seconds (see the module docstring).

    Parameters
    ----------
    weights : (T, K) the driver's curves;  names : K names
    times : (T,) seconds (else ``index / fps``)
    neutral : seconds of neutral face from the start (None: every frame given is neutral)
    extremes : seconds of extremes right after them (0: no gain reading)
    limits : (K, 2), default [0, 1]
    channels : {HeadYaw: (T,), ...} angles whose neutral median is the rest pose
    """
    W = np.asarray(weights, np.float64)
    names = tuple(names)
    if W.ndim != 2 or W.shape[1] != len(names) or W.shape[0] < 1:
        raise BlendrigError(f"weights must be (T, {len(names)}) with T >= 1 for the {len(names)} names; got {W.shape}")
    T, K = W.shape
    t = np.arange(T) / fps if times is None else np.asarray(times, np.float64)
    if t.shape != (T,):
        raise BlendrigError(f"times must have shape ({T},); got {t.shape}")
    if neutral is not None and not (np.isfinite(neutral) and neutral > 0):
        raise BlendrigError(f"neutral must be seconds > 0 (or None); got {neutral!r}")
    if not (np.isfinite(extremes) and extremes >= 0):
        raise BlendrigError(f"extremes must be seconds >= 0; got {extremes!r}")
    L = np.tile([0.0, 1.0], (K, 1)) if limits is None else np.asarray(limits, np.float64)
    if L.shape != (K, 2):
        raise BlendrigError(f"limits must have shape ({K}, 2); got {L.shape}")
    t0 = t[0]
    end_n = np.inf if neutral is None else t0 + neutral
    n_mask = t < end_n
    ok = np.isfinite(W).all(axis=1)
    if not (n_mask & ok).any():
        raise BlendrigError("no neutral frame to calibrate on (the take is shorter than its first frame?)")
    offset = np.median(W[n_mask & ok], axis=0)
    top = L[:, 1]
    offset = np.clip(offset, L[:, 0], top - 0.05 * (top - L[:, 0]))  # never the whole range
    gain = np.ones(K)
    e_mask = np.zeros(T, bool)
    if extremes > 0 and neutral is not None:
        e_mask = (t >= end_n) & (t < end_n + extremes) & ok
        if e_mask.any():
            peak = np.percentile(W[e_mask], 99, axis=0)
            moved = peak - offset > min_range
            gain = np.where(moved, np.clip(top / np.maximum(peak - offset, 1e-9), *_GAIN), gain)
    rest = {}
    for k, v in (channels or {}).items():
        v = np.asarray(v, np.float64)
        if v.shape == (T,) and np.isfinite(v[n_mask]).any():
            rest[str(k)] = float(np.nanmedian(v[n_mask]))
    return Calibration(names, offset, gain, L, rest, int((n_mask & ok).sum()), int(e_mask.sum()), str(person), rig_key)


def _person(person: str) -> str:
    if not isinstance(person, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", person) or person.startswith("."):
        raise BlendrigError(f"person must be 1-64 letters, digits, '_', '-' or '.' (a file name); got {person!r}")
    return person


def calibration_path(rig, person: str = "default") -> Path:
    """``$XDG_CACHE_HOME/blendrig/calibrations/<rig content key>/<person>.json``."""
    from .surface_map import cache_dir, content_key

    name = _person(person)
    return cache_dir() / "calibrations" / content_key(rig) / f"{name}.json"


def stored_calibration(rig, person: str = "default") -> Calibration | None:
    """The calibration stored for ``rig`` and ``person`` (None when there is none)."""
    p = calibration_path(rig, person)
    if not p.is_file():
        return None
    cal = Calibration.load(p)
    cal.check(rig.names)
    return cal


def calibration_from_personalization(template, personalized, *, person: str = "default", rigid=True,
                                     vertex_ids=None) -> Calibration:
    """The calibration of a person on ``template`` from their personalization (no take needed).

    ``personalized`` is what ``blendrig personalize`` learned for the person on ``template``:
    the personalized :class:`~blendrig.rig.Rig`, or the
    :class:`~blendrig.personalize.PersonalizationResult` /
    :class:`~blendrig.personalize.session.SessionResult` holding it (``.rig``). Its neutral is
    the person's face at rest; a driver of the template reads on it the template's weights of
    that face, so each curve's offset is ``solve_weights(template, neutral, bounds=True,
    rigid=rigid, vertex_ids=vertex_ids)`` (``rigid``: head motion taken off first, as
    :func:`~blendrig.solve.weights.solve_weights` does it; ``vertex_ids``: read only these
    vertices, e.g. a surface map's landmark vertices, as the ``fit`` driver sees a face), held
    below the top of each limit like :func:`calibrate`'s. Gains are 1 and there is no rest
    pose. What the template cannot express of the person's neutral (the shape of their face
    rather than an expression) reads as whatever weights come closest, as it does for a
    driver: that is what the offsets take off.

    Returns a :class:`Calibration` for the template's names, ``rig_key`` its content key and
    ``origin`` "personalization" (store it with ``cal.save(calibration_path(template, person))``).
    """
    from ..rig import Rig
    from ..solve.weights import solve_weights
    from .surface_map import content_key

    if not isinstance(template, Rig):
        raise BlendrigError(f"template must be a Rig; got {type(template).__name__}")
    rig = personalized if isinstance(personalized, Rig) else getattr(personalized, "rig", None)
    if not isinstance(rig, Rig):
        raise BlendrigError("personalized must be a personalized Rig or a personalization result (with .rig); "
                            f"got {type(personalized).__name__}")
    if rig.V != template.V or rig.M != template.M:
        raise BlendrigError(f"personalized must share the template's topology ({template.V} vertices, {template.M} "
                            f"triangles); got {rig.V} vertices, {rig.M} triangles")
    name = _person(person)
    neutral = np.asarray(rig.neutral, np.float64)
    if not np.isfinite(neutral).all():
        raise BlendrigError("personalized rig's neutral must be finite; it holds NaN or inf")
    w = np.asarray(solve_weights(template, neutral, bounds=True, rigid=rigid, vertex_ids=vertex_ids).weights,
                   np.float64)
    L = np.asarray(template.limits, np.float64)
    top = L[:, 1]
    offset = np.clip(np.nan_to_num(w), L[:, 0], top - 0.05 * (top - L[:, 0]))
    return Calibration(tuple(template.names), offset, np.ones(template.K), L.copy(), {}, 0, 0, name,
                       content_key(template), "personalization")
