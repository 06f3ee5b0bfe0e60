"""Live Link Face over UDP, out and in: the packet Epic's Live Link Face app sends to Unreal.

The packet (all multi-byte numbers big-endian except the version), as the app and the
``pylivelinkface`` package lay it out:

==========  =======================================================================
bytes       field
==========  =======================================================================
4           version, unsigned, little-endian (6)
37          device id: ``$`` and a 36-character UUID, UTF-8
4 + n       subject name: its length n (signed int) and n bytes of UTF-8
4, 4        frame number (int) and sub-frame (float) of the timecode
4, 4        frame rate numerator and denominator (ints)
1           the count of values that follow (61)
61 × 4      floats: the 52 ARKit blend shapes in Apple's order, then HeadYaw, HeadPitch,
            HeadRoll, LeftEyeYaw, LeftEyePitch, LeftEyeRoll, RightEyeYaw, RightEyePitch,
            RightEyeRoll (radians, Live Link's convention: :mod:`blendrig.animation.rotations`)
==========  =======================================================================

A packet shorter than its header says is *no face* in the app (it sends the header alone when
it loses the face): :func:`decode_packet` returns it with ``values`` None. Anything else that
does not fit (truncated, a name length past the end, a count other than 61, trailing bytes,
NaN or infinite values, text that is not UTF-8) raises :class:`ValueError`, which the receiver
counts and skips.
"""

from __future__ import annotations

import struct
import uuid as _uuid
from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ._udp import Output, Received, UdpListener, UdpSender

__all__ = ["DEFAULT_PORT", "VALUE_NAMES", "LiveLinkPacket", "encode_packet", "decode_packet",
           "LiveLinkSender", "LiveLinkReceiver", "values_of_frame"]

DEFAULT_PORT = 11111
VERSION = 6
COUNT = 61
_ID_BYTES = 37
_MAX_NAME = 1024


def _value_names() -> tuple[str, ...]:
    from ..animation.rotations import ROTATION_CHANNELS
    from ..names import ARKIT_NAMES

    return tuple(ARKIT_NAMES) + tuple(n for b in ("Head", "LeftEye", "RightEye") for n in ROTATION_CHANNELS[b])


#: The 61 values of a packet in order: ARKit names, then the nine angle channels.
VALUE_NAMES: tuple[str, ...] = _value_names()


@dataclass(frozen=True)
class LiveLinkPacket:
    """One decoded packet. ``values``: (61,) float32 in :data:`VALUE_NAMES` order, or None (the
    app's no-face packet)."""

    version: int
    device_id: str
    subject: str
    frame: int
    sub_frame: float
    fps: int
    denominator: int
    values: np.ndarray | None

    @property
    def time(self) -> float:
        """Seconds of the timecode (frame + sub-frame over the rate)."""
        rate = self.fps / max(self.denominator, 1)
        return (self.frame + self.sub_frame) / rate if rate > 0 else float("nan")


def new_device_id() -> str:
    return "$" + str(_uuid.uuid4()).upper()


def encode_packet(values, *, subject: str = "blendrig", device_id: str | None = None, frame: int = 0,
                  sub_frame: float = 0.0, fps: int = 30, denominator: int = 1, version: int = VERSION) -> bytes:
    """The packet of 61 values (:data:`VALUE_NAMES` order; written as float32)."""
    v = np.asarray(values, np.float64)
    if v.shape != (COUNT,):
        raise BlendrigError(f"values must have shape ({COUNT},) (52 blend shapes and 9 angles); got {v.shape}")
    if not np.isfinite(v).all():
        raise BlendrigError("values must be finite")
    dev = (device_id or new_device_id()).encode("utf-8")
    if len(dev) != _ID_BYTES:
        raise BlendrigError(f"device_id must be {_ID_BYTES} bytes of UTF-8 ('$' and a UUID); got {len(dev)}")
    name = str(subject).encode("utf-8")
    if len(name) > _MAX_NAME:
        raise BlendrigError(f"subject must be at most {_MAX_NAME} bytes; got {len(name)}")
    for label, x in (("frame", frame), ("fps", fps), ("denominator", denominator)):
        if not isinstance(x, (int, np.integer)) or not 0 <= int(x) < 2**31:
            raise BlendrigError(f"{label} must be an integer 0..2^31-1; got {x!r}")
    return (struct.pack("<I", int(version)) + dev + struct.pack(">i", len(name)) + name
            + struct.pack(">ifiiB", int(frame), float(sub_frame), int(fps), int(denominator), COUNT)
            + v.astype(">f4").tobytes())


def decode_packet(data: bytes) -> LiveLinkPacket:
    """The packet of ``data`` (see the module docstring); :class:`ValueError` when malformed."""
    data = bytes(data)
    head = 4 + _ID_BYTES + 4
    if len(data) < head:
        raise ValueError(f"truncated: {len(data)} bytes, the header alone is {head}")
    version = struct.unpack_from("<I", data, 0)[0]
    try:
        dev = data[4:4 + _ID_BYTES].decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("the device id is not UTF-8") from None
    n = struct.unpack_from(">i", data, 4 + _ID_BYTES)[0]
    if not 0 <= n <= _MAX_NAME or head + n > len(data):
        raise ValueError(f"a subject name of {n} bytes in a packet of {len(data)}")
    try:
        subject = data[head:head + n].decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("the subject name is not UTF-8") from None
    at = head + n
    if len(data) == at:  # the header alone: the app lost the face
        return LiveLinkPacket(version, dev, subject, 0, 0.0, 0, 1, None)
    if len(data) < at + 17:
        raise ValueError(f"truncated timecode: {len(data) - at} bytes after the name, 17 needed")
    frame, sub, fps, den, count = struct.unpack_from(">ifiiB", data, at)
    if count != COUNT:
        raise ValueError(f"{count} values announced; a Live Link Face packet has {COUNT}")
    body = data[at + 17:]
    if len(body) != 4 * COUNT:
        raise ValueError(f"{len(body)} bytes of values; {COUNT} floats are {4 * COUNT}")
    values = np.frombuffer(body, ">f4").astype(np.float32)
    if not np.isfinite(values).all() or not np.isfinite(sub):
        raise ValueError("values that are not finite numbers")
    return LiveLinkPacket(version, dev, subject, frame, float(sub), fps, den, values)


def values_of_frame(expressions, names, w, channels: dict) -> np.ndarray:
    """The 61 packet values of one frame: ``expressions`` (an
    :class:`~blendrig.capture.vmc.ExpressionMap` of ``names`` in the "arkit" style) maps the
    weights ``w`` onto the 52 blend shapes (those the take lacks are 0); the angles from
    ``channels`` (the eyes from the look weights when the frame has no eye channels)."""
    from .vmc import eye_angles_from_weights

    out = np.zeros(COUNT)
    index = {n: i for i, n in enumerate(VALUE_NAMES)}
    for n, v in zip(expressions.out_names, expressions.values(w)):
        out[index[n]] = v
    ch = dict(channels)
    if not any(k.startswith(("LeftEye", "RightEye")) for k in ch):
        ch.update(eye_angles_from_weights(names, w))
    for i, n in enumerate(VALUE_NAMES[52:], start=52):
        x = float(ch.get(n, 0.0))
        out[i] = x if np.isfinite(x) else 0.0
    return out


class LiveLinkSender(Output):
    """Send a take's frames as Live Link Face packets to ``host:port`` (default
    127.0.0.1:11111, the app's port), never blocking. ``publish(index, time, weights, head,
    found)`` is the capture's per-frame call; a frame without a face sends the header alone, as
    the app does."""

    label = "Live Link"

    def __init__(self, names, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, subject: str = "blendrig",
                 fps: float = 30.0, device_id: str | None = None, warn=None):
        from .vmc import ExpressionMap

        self.names = tuple(names)
        self.map = ExpressionMap(self.names, "arkit")
        self.subject = str(subject)
        if not (np.isfinite(fps) and fps > 0):
            raise BlendrigError(f"fps must be > 0; got {fps!r}")
        self.fps = max(1, int(round(fps)))
        self.device_id = device_id or new_device_id()
        encode_packet(np.zeros(COUNT), subject=self.subject, device_id=self.device_id)  # checks both
        values_of_frame(self.map, self.names, np.zeros(len(self.names)), {})  # first-call costs now
        self._udp = UdpSender(host, port, what="Live Link", warn=warn)
        self.frames = 0
        self.last_sent_at: float | None = None

    def packet(self, weights, channels: dict | None = None, time: float = 0.0, found: bool = True) -> bytes:
        w = np.asarray(weights, np.float64).reshape(-1)
        if w.shape != (len(self.names),):
            raise BlendrigError(f"weights must have shape ({len(self.names)},) for the take's names; got {w.shape}")
        t = max(0.0, float(time)) * self.fps
        frame, sub = int(t), float(t - int(t))
        if not found:
            name = self.subject.encode("utf-8")
            return (struct.pack("<I", VERSION) + self.device_id.encode("utf-8") + struct.pack(">i", len(name)) + name)
        return encode_packet(values_of_frame(self.map, self.names, w, channels or {}), subject=self.subject,
                             device_id=self.device_id, frame=frame, sub_frame=sub, fps=self.fps)

    def send_frame(self, weights, channels: dict | None = None, time: float = 0.0, found: bool = True) -> None:
        import time as _time

        self._udp.send(self.packet(weights, channels, time, found))
        self.last_sent_at = _time.perf_counter()
        self.frames += 1


def _decode(data: bytes, arrival: float) -> list[Received]:
    p = decode_packet(data)
    if p.values is None:
        return []  # no face in this frame: nothing to record
    v = p.values.astype(np.float64)
    values = dict(zip(VALUE_NAMES[:52], v[:52]))
    channels = dict(zip(VALUE_NAMES[52:], v[52:]))
    return [Received(arrival, values, channels, p.time)]


class LiveLinkReceiver(UdpListener):
    """Listen for Live Link Face packets on ``host:port`` (default 127.0.0.1:11111; ``port=0``
    any free port): one frame per packet with a face (the 52 ARKit values and the nine angle
    channels); malformed packets counted (``malformed``) and skipped; a bounded queue."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", *, max_frames: int = 20_000, warn=None):
        super().__init__(_decode, port, host, what="Live Link", max_frames=max_frames, warn=warn)
