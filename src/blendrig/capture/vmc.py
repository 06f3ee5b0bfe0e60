"""The VMC protocol (OSC over UDP, the VTuber apps' wire: VSeeFace, VMagicMirror, Warudo, XR
Animator), out and in. All OSC encoding and decoding is python-osc's (the ``[live]`` extra).

Per frame :class:`VmcSender` sends one OSC bundle (split in several when it grows past
:data:`MAX_BUNDLE` bytes; the Apply always last) holding

* ``/VMC/Ext/Blend/Val (s name, f value)`` for every expression, then ``/VMC/Ext/Blend/Apply``;
* ``/VMC/Ext/Bone/Pos (s bone, f px, py, pz, qx, qy, qz, qw)`` for ``Head``, ``LeftEye`` and
  ``RightEye`` (position 0: receivers keep their own bone offsets);
* ``/VMC/Ext/T (f seconds)`` (the frame's time) and ``/VMC/Ext/OK (i 1)`` (a face is tracked; 0
  when the frame has none).

**Axes.** VMC speaks Unity's left-handed frame: x to the avatar's right, y up, z forward (out of
the face). blendrig's face frame is right-handed with x toward the subject's *left*
(:mod:`blendrig.animation.rotations`), so a rotation ``R`` of ours is ``S R S`` in Unity with
``S = diag(−1, 1, 1)``, and the quaternion ``(x, y, z, w)`` becomes ``(x, −y, −z, w)``. Live
Link's (yaw, pitch, roll) then are exactly Unity's Euler angles (y, x, z) in radians, composed as
Unity composes them (z, then x, then y): a positive yaw turns the face to the avatar's right.

**Names** (``names=``): ``"arkit"`` (camelCase, the default), ``"livelink"`` (PascalCase), the
rig's own (``"rig"``), or VRM presets: ``"vrm"`` (1.0: ``aa``, ``blinkLeft``, ``happy`` …) and
``"vrm0"`` (0.x: ``A``, ``Blink_L``, ``Joy`` …), each preset's value taken from the ARKit curves
by the small table :data:`VRM_FROM_ARKIT` (a mean of the channels listed).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..errors import BlendrigError, MissingDependencyError
from ._udp import Output, Received, UdpListener, UdpSender

__all__ = ["DEFAULT_PORT", "NAME_STYLES", "VRM_FROM_ARKIT", "VRM0_NAMES", "BONES", "ExpressionMap",
           "unity_quaternions", "angles_from_unity", "eye_angles_from_weights", "VmcSender",
           "VmcReceiver", "decode_vmc"]

DEFAULT_PORT = 39539
NAME_STYLES = ("arkit", "livelink", "rig", "vrm", "vrm0")
BONES = ("Head", "LeftEye", "RightEye")
MAX_BUNDLE = 4096  # bytes: Unity OSC receivers read 8 KB datagrams; stay well under
#: at most this many expression names in one frame of an incoming stream (a bounded frame)
MAX_NAMES = 1024

#: VRM 1.0 preset -> the ARKit channels whose mean gives its value. Blink is sent as blinkLeft
#: and blinkRight only (a receiver adds presets: blink beside them would close the eyes twice);
#: relaxed has no ARKit reading and is not sent. Left/right are the subject's own.
VRM_FROM_ARKIT: dict[str, tuple[str, ...]] = {
    "aa": ("jawOpen",),
    "ih": ("mouthStretchLeft", "mouthStretchRight"),
    "ou": ("mouthPucker",),
    "ee": ("mouthUpperUpLeft", "mouthUpperUpRight"),
    "oh": ("mouthFunnel",),
    "blinkLeft": ("eyeBlinkLeft",),
    "blinkRight": ("eyeBlinkRight",),
    "lookUp": ("eyeLookUpLeft", "eyeLookUpRight"),
    "lookDown": ("eyeLookDownLeft", "eyeLookDownRight"),
    "lookLeft": ("eyeLookOutLeft", "eyeLookInRight"),
    "lookRight": ("eyeLookInLeft", "eyeLookOutRight"),
    "happy": ("mouthSmileLeft", "mouthSmileRight"),
    "angry": ("browDownLeft", "browDownRight"),
    "sad": ("mouthFrownLeft", "mouthFrownRight"),
    "surprised": ("eyeWideLeft", "eyeWideRight", "browOuterUpLeft", "browOuterUpRight"),
}
#: VRM 0.x's preset names for the VRM 1.0 ones (0.x has no "surprised").
VRM0_NAMES: dict[str, str] = {
    "aa": "A", "ih": "I", "ou": "U", "ee": "E", "oh": "O", "blinkLeft": "Blink_L",
    "blinkRight": "Blink_R", "lookUp": "LookUp", "lookDown": "LookDown", "lookLeft": "LookLeft",
    "lookRight": "LookRight", "happy": "Joy", "angry": "Angry", "sad": "Sorrow",
}

# rotations.py's docstring: the eye angles Live Link Face records beside its look weights
_EYE_YAW = {"LeftEye": -0.61, "RightEye": 0.60}
_EYE_PITCH = -0.56


def _osc():
    try:
        from pythonosc import osc_bundle_builder, osc_message_builder, osc_packet
    except ImportError:
        raise MissingDependencyError("python-osc", "live") from None
    return osc_message_builder, osc_bundle_builder, osc_packet


class ExpressionMap:
    """How a take's curves (``names``, K) become the expressions sent under a name style:
    ``values = clip(w @ matrix)`` gives ``out_names`` (C). ``left_out``: the take's curves no
    expression uses (to name in one line)."""

    def __init__(self, names, style: str = "arkit"):
        from ..names import ARKIT_NAMES, convert_name, map_names

        if style not in NAME_STYLES:
            raise BlendrigError(f"names must be one of {', '.join(NAME_STYLES)}; got {style!r}")
        names = tuple(str(n) for n in names)
        if not names:
            raise BlendrigError("names: give the take's curve names (at least one)")
        self.style = style
        K = len(names)
        if style == "rig":
            self.out_names, self.matrix, self.clip = names, np.eye(K), False
            self.left_out = ()
            return
        M = map_names(ARKIT_NAMES, names).matrix()  # (K, 52): the curves feeding each ARKit channel
        M = M / np.maximum(M.sum(axis=0, keepdims=True), 1)  # halves: their mean
        have = M.any(axis=0)
        if style in ("arkit", "livelink"):
            cols = np.flatnonzero(have)
            self.out_names = tuple(ARKIT_NAMES[j] if style == "arkit" else convert_name(ARKIT_NAMES[j], "livelink")
                                   for j in cols)
            self.matrix, self.clip = M[:, cols], False
        else:
            index = {n: j for j, n in enumerate(ARKIT_NAMES)}
            outs, cols = [], []
            for preset, chans in VRM_FROM_ARKIT.items():
                if style == "vrm0" and preset not in VRM0_NAMES:
                    continue
                js = [index[c] for c in chans if have[index[c]]]
                if not js:
                    continue
                outs.append(preset if style == "vrm" else VRM0_NAMES[preset])
                cols.append(M[:, js].sum(axis=1) / len(js))
            self.out_names = tuple(outs)
            self.matrix = np.stack(cols, axis=1) if cols else np.zeros((K, 0))
            self.clip = True
        used = self.matrix.any(axis=1)
        self.left_out = tuple(n for n, u in zip(names, used) if not u)

    def values(self, w) -> np.ndarray:
        v = np.asarray(w, np.float64) @ self.matrix
        return np.clip(v, 0.0, 1.0) if self.clip else v


def _quat_of_angles(yaw, pitch, roll) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    from ..animation.rotations import rotation_matrices

    R = rotation_matrices(yaw, pitch, roll)
    return Rotation.from_matrix(R).as_quat()  # (T, 4) x, y, z, w in blendrig's face frame


def unity_quaternions(yaw, pitch, roll) -> np.ndarray:
    """Unity quaternions (T, 4) as ``(x, y, z, w)`` of Live Link angles (T,) each (radians):
    the same rotation seen in VMC's left-handed frame (see the module docstring)."""
    q = _quat_of_angles(yaw, pitch, roll)
    q = q * np.array([1.0, -1.0, -1.0, 1.0])
    return q * np.where(q[:, 3:] < 0, -1.0, 1.0)  # w >= 0: one of the two signs, always the same


def angles_from_unity(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Live Link (yaw, pitch, roll) (T,) each of Unity quaternions (T, 4) ``(x, y, z, w)``: the
    inverse of :func:`unity_quaternions`. A quaternion that is not finite or has no length
    raises."""
    from scipy.spatial.transform import Rotation

    from ..animation.rotations import angles_from_matrices

    q = np.asarray(q, np.float64).reshape(-1, 4)
    n = np.linalg.norm(q, axis=1)
    if not (np.isfinite(q).all() and (n > 1e-6).all()):
        raise BlendrigError("quaternions must be finite and of non-zero length")
    ours = q * np.array([1.0, -1.0, -1.0, 1.0])
    return angles_from_matrices(Rotation.from_quat(ours / n[:, None]).as_matrix())


@functools.lru_cache(maxsize=16)
def _canonical(names: tuple) -> tuple:
    from ..names import canonical

    return tuple(canonical(n) for n in names)


def eye_angles_from_weights(names, w) -> dict[str, float]:
    """Live Link eye angles of the ARKit look weights of one frame (``names`` (K,), ``w`` (K,)),
    by the coefficients read off a real Live Link Face take (:mod:`blendrig.animation.rotations`):
    ``LeftEyeYaw = −0.61 (out − in)``, ``RightEyeYaw = +0.60 (out − in)``, ``pitch = −0.56 (up −
    down)``. Channels whose weights the take lacks count 0."""
    v = {}
    for c, x in zip(_canonical(tuple(names)), np.asarray(w, np.float64)):
        if c is not None:
            v[c] = float(x)
    out = {}
    for eye, side in (("LeftEye", "Left"), ("RightEye", "Right")):
        out[f"{eye}Yaw"] = _EYE_YAW[eye] * (v.get(f"eyeLookOut{side}", 0.0) - v.get(f"eyeLookIn{side}", 0.0))
        out[f"{eye}Pitch"] = _EYE_PITCH * (v.get(f"eyeLookUp{side}", 0.0) - v.get(f"eyeLookDown{side}", 0.0))
        out[f"{eye}Roll"] = 0.0
    return out


class VmcSender(Output):
    """Send a take's frames as VMC (see the module docstring) to ``host:port`` (default
    127.0.0.1:39539), never blocking (:class:`~blendrig.capture._udp.UdpSender`).

    Parameters
    ----------
    names : the take's curve names (K,)
    host, port : where to (another host than loopback warns once through ``warn``)
    style : one of :data:`NAME_STYLES`
    eyes_from_weights : bool
        Without eye channels in a frame, turn the eyes by its look weights
        (:func:`eye_angles_from_weights`); else they look ahead.

    ``publish(index, time, weights, head, found)`` is the capture's per-frame call (``head``:
    HeadYaw, HeadPitch, HeadRoll); :meth:`send_frame` takes any channels.
    """

    label = "VMC"

    def __init__(self, names, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, style: str = "arkit",
                 eyes_from_weights: bool = True, warn=None):
        self._mb, self._bb, _ = _osc()
        self.names = tuple(names)
        self.map = ExpressionMap(self.names, style)
        self.eyes_from_weights = bool(eyes_from_weights)
        self.messages(np.zeros(len(self.names)), {})  # imports and first-call costs now, not on frame 1
        self._udp = UdpSender(host, port, what="VMC", warn=warn)
        self.frames = 0
        #: perf_counter seconds of the last frame's last datagram handed to the socket
        self.last_sent_at: float | None = None

    def _msg(self, address: str, args) -> bytes:
        m = self._mb.OscMessageBuilder(address=address)
        for a in args:
            if isinstance(a, str):
                m.add_arg(a, "s")
            elif isinstance(a, (int, np.integer)) and not isinstance(a, bool):
                m.add_arg(int(a), "i")
            else:
                m.add_arg(float(a), "f")
        return m.build()

    def messages(self, weights, channels: dict, time: float | None = None, found: bool = True) -> list:
        """The frame's OSC messages in order (python-osc ``OscMessage`` objects)."""
        from ..animation.rotations import ROTATION_CHANNELS

        w = np.asarray(weights, np.float64).reshape(-1)
        if w.shape != (len(self.names),):
            raise BlendrigError(f"weights must have shape ({len(self.names)},) for the take's names; got {w.shape}")
        vals = self.map.values(w)
        msgs = []
        if time is not None:
            msgs.append(self._msg("/VMC/Ext/T", [float(time)]))
        msgs.append(self._msg("/VMC/Ext/OK", [1 if found else 0]))
        ch = dict(channels)
        if self.eyes_from_weights and not any(n in ch for n in ROTATION_CHANNELS["LeftEye"] + ROTATION_CHANNELS["RightEye"]):
            ch.update(eye_angles_from_weights(self.names, w))
        angles = np.array([[float(ch.get(n, 0.0)) for n in ROTATION_CHANNELS[b]] for b in BONES])
        if not np.isfinite(angles).all():
            angles = np.where(np.isfinite(angles), angles, 0.0)
        q = unity_quaternions(angles[:, 0], angles[:, 1], angles[:, 2])
        for b, qb in zip(BONES, q):
            msgs.append(self._msg("/VMC/Ext/Bone/Pos", [b, 0.0, 0.0, 0.0, *map(float, qb)]))
        for n, v in zip(self.map.out_names, vals):
            msgs.append(self._msg("/VMC/Ext/Blend/Val", [n, float(v) if math.isfinite(v) else 0.0]))
        msgs.append(self._msg("/VMC/Ext/Blend/Apply", []))
        return msgs

    def datagrams(self, weights, channels: dict, time: float | None = None, found: bool = True) -> list[bytes]:
        """The frame as OSC bundles of at most :data:`MAX_BUNDLE` bytes (the Apply in the last)."""
        out, bundle, size = [], None, 0
        for m in self.messages(weights, channels, time, found):
            if bundle is not None and size + 4 + m.size > MAX_BUNDLE:
                out.append(bundle.build().dgram)
                bundle = None
            if bundle is None:
                bundle, size = self._bb.OscBundleBuilder(self._bb.IMMEDIATELY), 16
            bundle.add_content(m)
            size += 4 + m.size
        out.append(bundle.build().dgram)
        return out

    def send_frame(self, weights, channels: dict | None = None, time: float | None = None,
                   found: bool = True) -> None:
        import time as _time

        for d in self.datagrams(weights, channels or {}, time, found):
            self._udp.send(d)
        self.last_sent_at = _time.perf_counter()
        self.frames += 1


def _number(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{what}: a number expected, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{what}: not a finite number ({v})")
    return v


class _VmcState:
    """The frame being assembled from incoming messages (values and bones until an Apply)."""

    def __init__(self):
        self.values: dict = {}
        self.channels: dict = {}
        self.time = None


def decode_vmc(state: _VmcState, data: bytes, arrival: float) -> list[Received]:
    """Feed one datagram into ``state``; the frames an Apply completed. Malformed data raises
    :class:`ValueError` (an OSC parse error, wrong argument types or counts, NaN, too many names);
    the messages of a bundle before a malformed one are kept."""
    from ..animation.rotations import ROTATION_CHANNELS

    _, _, packet = _osc()
    if len(data) % 4:  # every OSC packet is a whole number of 4-byte words (a cut one is not)
        raise ValueError(f"not an OSC packet: {len(data)} bytes is not a multiple of 4")
    try:
        msgs = [tm.message for tm in packet.OscPacket(bytes(data)).messages]
    except Exception as exc:  # noqa: BLE001 - python-osc raises several kinds on bad bytes
        raise ValueError(f"not an OSC packet ({type(exc).__name__}: {exc})") from None
    done = []
    for m in msgs:
        a = m.address
        p = list(m.params)
        if a == "/VMC/Ext/Blend/Val":
            if len(p) != 2 or not isinstance(p[0], str):
                raise ValueError(f"{a}: expected (s name, f value); got {len(p)} argument(s)")
            if p[0] not in state.values and len(state.values) >= MAX_NAMES:
                raise ValueError(f"{a}: more than {MAX_NAMES} expression names in one frame")
            state.values[p[0]] = _number(p[1], f"{a} {p[0]}")
        elif a == "/VMC/Ext/Bone/Pos":
            if len(p) != 8 or not isinstance(p[0], str):
                raise ValueError(f"{a}: expected (s bone, 7 floats); got {len(p)} argument(s)")
            if p[0] not in BONES:
                continue  # a body bone: not a face channel
            q = [_number(x, f"{a} {p[0]}") for x in p[4:8]]
            if math.sqrt(sum(x * x for x in q)) < 1e-6:
                raise ValueError(f"{a} {p[0]}: a quaternion of no length")
            yaw, pitch, roll = angles_from_unity(np.array([q]))
            for n, v in zip(ROTATION_CHANNELS[p[0]], (yaw[0], pitch[0], roll[0])):
                state.channels[n] = float(v)
        elif a == "/VMC/Ext/T":
            if len(p) >= 1:
                state.time = _number(p[0], a)
        elif a == "/VMC/Ext/Blend/Apply":
            done.append(Received(arrival, dict(state.values), dict(state.channels), state.time))
            state.values = {}  # values not sent again hold (take_from_frames), channels too
            state.channels = {}
    return done


class VmcReceiver(UdpListener):
    """Listen for a VMC stream on ``host:port`` (default 127.0.0.1:39539; ``port=0`` any free
    port): each ``/VMC/Ext/Blend/Apply`` closes a frame of the Blend/Val values and the Head and
    eye bones since the last (their rotations back in Live Link's angles). Malformed packets are
    counted (``malformed``) and skipped; frames wait in a bounded queue (``poll()``)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", *, max_frames: int = 20_000, warn=None):
        _osc()
        angles_from_unity(np.array([[0.0, 0.0, 0.0, 1.0]]))  # imports now, not on the first frame
        state = _VmcState()
        super().__init__(lambda data, arrival: decode_vmc(state, data, arrival), port, host, what="VMC",
                         max_frames=max_frames, warn=warn)
