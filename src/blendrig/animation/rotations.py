"""Head and eye motion channels as rotations: Live Link Face's convention, read from a real take.

An :class:`~blendrig.animation.Animation` carries head and eye motion beside the weights, in
``channels``: Live Link Face's ``HeadYaw``, ``HeadPitch``, ``HeadRoll``, ``LeftEyeYaw`` ...
``RightEyeRoll`` (radians), and the head translation ``HeadX``, ``HeadY``, ``HeadZ`` (rig units)
that ``blendrig solve --rigid`` adds. This module turns them into rotation matrices in the face's
frame: x toward the subject's left, y up, z out of the face (blendrig's and glTF's model axes).

The convention, checked on the take ``../shared/data/livelinkface/alex_rom_3.csv`` (4,030
frames; its head channels are all zero, its eye channels move):

* units are radians: LeftEyeYaw spans −0.61 .. 0.55 and a full ``eyeLookOutLeft`` goes with
  0.61 of it (35°, the range of a human gaze; a normalized ±1 would mean 60–180°);
* ``LeftEyeYaw = −0.61 (eyeLookOutLeft − eyeLookInLeft)`` (correlation −0.999) and
  ``RightEyeYaw = +0.60 (eyeLookOutRight − eyeLookInRight)`` (+0.999): a positive yaw turns
  the gaze toward the subject's **right**, a rotation about −y;
* ``LeftEyePitch = −0.56 (eyeLookUpLeft − eyeLookDownLeft)`` (−0.996), the right eye alike: a
  positive pitch looks **down**, a rotation about +x;
* roll cannot be seen in the weights; both observed axes are those of Unreal's rotator applied to
  ARKit's face frame (Live Link Face is Epic's app), whose roll turns the subject's left side
  down: a rotation about −z.

So ``R = R_y(−yaw) · R_x(pitch) · R_z(−roll)`` (yaw, then pitch, then roll about the turned
axes), with ``R_a(θ)`` the right-handed rotation by θ about axis a.

**The one convention.** Every head and eye angle blendrig reads or writes under these channel
names is in this, Live Link Face's, convention ("livelink"): the Live Link CSVs, ``solve
--rigid``'s HeadYaw/HeadPitch/HeadRoll, ``capture``'s head pose, and what ``eval`` turns into
node rotations (the head node of a glb turns by exactly ``R``). Seen from the model's axes it is
mirrored in yaw and roll: a positive yaw turns the face to the subject's right (−y), a positive
roll lowers the subject's left side (−z), a positive pitch looks down (+x). The plain
right-handed convention ("right-handed": ``R = R_y(yaw) · R_x(pitch) · R_z(roll)``, positive
angles counter-clockwise about +y, +x, +z, as a DCC tool with y up reports them) differs by the
sign of yaw and roll. Nothing converts between the two silently: :func:`convert_angles` (or a
``retarget --map`` row such as ``HeadYaw,HeadYaw,-1``) does it when asked.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ..errors import BlendrigError

__all__ = ["ROTATION_CHANNELS", "TRANSLATION_CHANNELS", "GROUPS", "rotation_matrices",
           "angles_from_matrices", "motion_groups", "group_of", "CONVENTIONS", "convert_angles",
           "convert_channels"]

#: The angle conventions :func:`convert_angles` knows: Live Link Face's (blendrig's channels) and
#: the plain right-handed one; the signs that take "livelink" (yaw, pitch, roll) to each.
CONVENTIONS: dict[str, tuple[float, float, float]] = {
    "livelink": (1.0, 1.0, 1.0),
    "right-handed": (-1.0, 1.0, -1.0),
}

#: The channels of each moving part, (yaw, pitch, roll) in radians.
ROTATION_CHANNELS: dict[str, tuple[str, str, str]] = {
    "Head": ("HeadYaw", "HeadPitch", "HeadRoll"),
    "LeftEye": ("LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll"),
    "RightEye": ("RightEyeYaw", "RightEyePitch", "RightEyeRoll"),
}
#: The head translation (rig units) that a solve with ``--rigid`` writes.
TRANSLATION_CHANNELS = ("HeadX", "HeadY", "HeadZ")
GROUPS = tuple(ROTATION_CHANNELS)


def group_of(name: str) -> str | None:
    """The moving part a channel or group name belongs to ("LeftEyeYaw" -> "LeftEye"), or None."""
    if name in ROTATION_CHANNELS:
        return name
    for g, chans in ROTATION_CHANNELS.items():
        if name in chans or (g == "Head" and name in TRANSLATION_CHANNELS):
            return g
    return None


def _axis(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def rotation_matrices(yaw, pitch, roll) -> np.ndarray:
    """Rotations (T, 3, 3) in the face frame of Live Link angles (T,) each, radians.

    ``R = R_y(−yaw) · R_x(pitch) · R_z(−roll)`` (see the module docstring for how the signs were
    read from a real take).
    """
    arrays = [np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (yaw, pitch, roll)]
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1 or arrays[0].ndim != 1:
        raise BlendrigError(f"yaw, pitch and roll must be (T,) arrays of one length; got shapes {[a.shape for a in arrays]}")
    if not all(np.isfinite(a).all() for a in arrays):
        raise BlendrigError("yaw, pitch and roll must be finite (radians)")
    y, p, r = arrays
    return _axis(1, -y) @ _axis(0, p) @ _axis(2, -r)


def angles_from_matrices(R) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Live Link (yaw, pitch, roll) radians (T,) each of rotations (T, 3, 3): the inverse of
    :func:`rotation_matrices` (pitch within ±90°). NaN rotations give NaN angles."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    out = np.full((R.shape[0], 3), np.nan)
    ok = np.isfinite(R).all(axis=(1, 2))
    if ok.any():
        out[ok] = Rotation.from_matrix(R[ok]).as_euler("YXZ") * [-1.0, 1.0, -1.0]
    return out[:, 0], out[:, 1], out[:, 2]


def convert_angles(yaw, pitch, roll, source: str, target: str):
    """(yaw, pitch, roll) arrays in convention ``target`` of angles in convention ``source``
    (:data:`CONVENTIONS`: "livelink" or "right-handed"); the rotation they mean is the same.

    >>> convert_angles(0.1, 0.2, 0.3, "livelink", "right-handed")   # doctest: +SKIP
    (array([-0.1]), array([0.2]), array([-0.3]))
    """
    for name, v in (("source", source), ("target", target)):
        if v not in CONVENTIONS:
            raise BlendrigError(f"{name} must be one of {', '.join(map(repr, CONVENTIONS))}; got {v!r}")
    arrays = [np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (yaw, pitch, roll)]
    if len({a.shape for a in arrays}) != 1:
        raise BlendrigError(f"yaw, pitch and roll must have one shape; got {[a.shape for a in arrays]}")
    a, b = CONVENTIONS[source], CONVENTIONS[target]
    return tuple(v * (sa * sb) for v, sa, sb in zip(arrays, a, b))


def convert_channels(channels: Mapping[str, np.ndarray], source: str, target: str) -> dict[str, np.ndarray]:
    """A take's channels with every head and eye angle converted (:func:`convert_angles`); the
    other channels (translations, node channels) unchanged."""
    for name, v in (("source", source), ("target", target)):
        if v not in CONVENTIONS:
            raise BlendrigError(f"{name} must be one of {', '.join(map(repr, CONVENTIONS))}; got {v!r}")
    a, b = CONVENTIONS[source], CONVENTIONS[target]
    out = {k: np.asarray(v, np.float64) for k, v in channels.items()}
    for names in ROTATION_CHANNELS.values():
        for n, sa, sb in zip(names, a, b):
            if n in out:
                out[n] = out[n] * (sa * sb)
    return out


def motion_groups(channels: Mapping[str, np.ndarray]) -> dict[str, dict]:
    """The moving parts that ``channels`` animate: ``{group: {"rotation": (T,3,3), "translation":
    (T,3) or None, "channels": names used}}``. A part with some of its three angles gets 0 for the
    others; NaN in a channel (a frame whose pose is unknown) is interpolated between its finite
    neighbours (held at the ends), and a channel that is all NaN is left out.
    """
    out: dict[str, dict] = {}
    for g, names in ROTATION_CHANNELS.items():
        trans = TRANSLATION_CHANNELS if g == "Head" else ()
        present = [n for n in names + trans if n in channels and np.isfinite(np.asarray(channels[n], float)).any()]
        if not present:
            continue
        T = len(np.asarray(channels[present[0]]))
        col = {n: _fill(np.asarray(channels[n], np.float64)) if n in present else np.zeros(T) for n in names + trans}
        R = rotation_matrices(*(col[n] for n in names))
        t = np.stack([col[n] for n in trans], axis=1) if any(n in present for n in trans) else None
        out[g] = {"rotation": R, "translation": t, "channels": tuple(present)}
    return out


def _fill(v: np.ndarray) -> np.ndarray:
    ok = np.isfinite(v)
    if ok.all():
        return v
    idx = np.arange(v.size)
    return np.interp(idx, idx[ok], v[ok]) if ok.any() else np.zeros_like(v)
