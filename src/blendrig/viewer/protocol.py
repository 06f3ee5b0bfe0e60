"""The page's WebSocket messages: each checked, then answered by the library.

One JSON object per message, ``{"type": ..., "seq": n, ...}``; every answer carries the same
``seq``. A message that does not check out gets ``{"type": "error", "seq": n, "message": ...}``
and the connection stays open: a page (or anyone on the machine) cannot crash the server.

=============  ======================================================  =========================
type           fields                                                  answer
=============  ======================================================  =========================
pin            weights (K,), vertex_ids (P,), l2_scale (> 0)           pinned: positions (P, 3)
               [prior "least" | "learned" (the --prior TAKE's Gaussian)]
drag           positions (P, 3)                                        weights: weights (K,)
release                                                                released: weights (K,)
heat           rig (compare index), weights (K,), frame (sequences)    binary: [1, seq, rig] u32
                                                                       then (V,) float32
frame          rig (a captured sequence), frame                        binary: [2, seq, rig] u32
                                                                       then (V, 3) float32
new_target     name, weights (K,)                                      rig_changed (to every page)
save                                                                   saved: path
live_backlog                                                           binary: [3, seq, 0, n0,
                                                                       T, K] u32, times (T,)
                                                                       float64, weights (T, K)
                                                                       float32 (.live.LiveTake)
ping                                                                   pong
=============  ======================================================  =========================

The server also sends, unasked (seq 0), ``rig_changed`` after another page added a target, and
with ``--live`` each relayed capture frame as ``live`` (n, frame, time, weights (K,), face) and
the stream's state as ``live_status`` (state, message): :mod:`.live`. ``live_backlog`` gives a
page that opens mid-take the frames relayed so far (frames n0 .. n0 + T − 1).

Direct manipulation is :class:`blendrig.solve.Manipulator` (least surprise, the rig's slider
limits), or on a rig with in-betweens or combination shapes the nonlinear fit through them
(:class:`.pins.NonlinearPins`), or on a rig with drivers the fit with the driven sliders
following their drivers (:class:`.pins.DrivenPins`): ``pin`` starts a drag from the page's
current weights with the pins where the face has them, ``drag`` moves them, ``release``
commits.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from ..errors import BlendrigError
from .pins import DrivenPins, NonlinearPins
from .session import Session

__all__ = ["Client", "handle", "MAX_PINS", "MAX_COORD", "L2_SCALE_RANGE", "HEAT_MESSAGE", "FRAME_MESSAGE"]

#: Pins of one drag at most (each adds 3 rows to the solve; far more than a hand places).
MAX_PINS = 64
#: The largest pin coordinate a page may send (rig units; a face is well under 10^3 of any unit).
MAX_COORD = 1e6
#: The page's "least surprise" control multiplies the rig's default l2 by this much at most.
L2_SCALE_RANGE = (1e-4, 1e4)
#: First uint32 of a binary answer holding a heat map, a captured frame.
HEAT_MESSAGE, FRAME_MESSAGE = 1, 2
#: The pin message's regularizer: least change, or the prior learned from ``--prior TAKE``.
PRIOR_MODES = ("least", "learned")
TYPES = ("pin", "drag", "release", "heat", "frame", "new_target", "save", "live_backlog", "ping")


class Client:
    """One open page: its drag in progress (a :class:`Manipulator` and its pins)."""

    def __init__(self, session: Session):
        self.session = session
        self.manipulator = None
        self._built_for = None  # (rig version, l2) the manipulator was built for

    def _manipulator(self, l2_scale: float, learned: bool = False):
        from ..solve.manipulate import Manipulator, default_l2

        s = self.session
        rig = s.main.rig
        key = (s.version, l2_scale, learned)
        if self.manipulator is None or self._built_for != key:
            l2 = l2_scale * default_l2(s.linear_rig())
            prior = getattr(s, "prior", None) if learned else None
            if learned and prior is None:
                raise BlendrigError("prior 'learned' needs a take: start the viewer with --prior TAKE")
            if prior is not None and (rig.drivers or rig.inbetweens or rig.combinations):
                raise BlendrigError("the learned prior drags linear rigs only (this one has drivers, "
                                    "in-betweens or combination shapes): use prior 'least'")
            # drivers: the driven sliders follow inside the solve; in-betweens and
            # combinations: the nonlinear fit through them (.pins)
            if rig.drivers:
                self.manipulator = DrivenPins(rig, l2=l2)
            elif rig.inbetweens or rig.combinations or rig.correctives or rig.skin is not None:
                self.manipulator = NonlinearPins(rig, l2=l2)  # a hybrid rig: through the skin too
            else:
                self.manipulator = Manipulator(rig, l2=l2, prior=prior)
            self._built_for = key
        return self.manipulator


def _seq(msg: dict) -> int:
    seq = msg.get("seq", 0)
    if type(seq) is not int or not 0 <= seq < 2 ** 32:
        raise BlendrigError(f"seq must be an integer 0..2**32-1; got {seq!r}")
    return seq


def _positions(values, P: int) -> np.ndarray:
    if not isinstance(values, list) or len(values) != P or not all(
            isinstance(p, list) and len(p) == 3 and all(type(c) in (int, float) for c in p) for p in values):
        raise BlendrigError(f"positions must be {P} points [x, y, z] (one per pin)")
    # on the Python numbers: 10**400 fits no float64, 1e308 overflows the solve (-Infinity)
    if not all(-MAX_COORD <= c <= MAX_COORD for p in values for c in p):
        raise BlendrigError(f"positions must be finite numbers in [-{MAX_COORD:g}, {MAX_COORD:g}]")
    a = np.asarray(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise BlendrigError("positions must be finite numbers")
    return a


def _vertex_ids(values, V: int) -> np.ndarray:
    if not isinstance(values, list) or not 1 <= len(values) <= MAX_PINS:
        raise BlendrigError(f"vertex_ids must be a list of 1 to {MAX_PINS} vertex indices")
    if not all(type(v) is int and 0 <= v < V for v in values):
        raise BlendrigError(f"vertex_ids must be vertex indices 0..{V - 1}")
    if len(set(values)) != len(values):
        raise BlendrigError("vertex_ids must not repeat a vertex")
    return np.asarray(values, dtype=np.int64)


def handle(client: Client, msg) -> list:
    """The answers (dicts to send as JSON, bytes to send as binary) to one parsed message.

    Raises
    ------
    BlendrigError
        The message does not check out (the server answers it with an error message).
    """
    if not isinstance(msg, dict):
        raise BlendrigError(f"a message must be a JSON object; got {type(msg).__name__}")
    kind = msg.get("type")
    if kind not in TYPES:
        raise BlendrigError(f"type must be one of {', '.join(TYPES)}; got {kind!r}")
    seq = _seq(msg)
    s = client.session
    if kind == "ping":
        return [{"type": "pong", "seq": seq, "version": s.version}]
    if kind == "pin":
        scale = msg.get("l2_scale", 1.0)
        lo, hi = L2_SCALE_RANGE
        if type(scale) not in (int, float) or not lo <= scale <= hi or not math.isfinite(scale):
            raise BlendrigError(f"l2_scale must be a number in [{lo:g}, {hi:g}]; got {scale!r}")
        mode = msg.get("prior", "least")
        if mode not in PRIOR_MODES:
            raise BlendrigError(f"prior must be one of {', '.join(PRIOR_MODES)}; got {mode!r:.40}")
        w = s.weights(msg.get("weights"))
        ids = _vertex_ids(msg.get("vertex_ids"), s.main.rig.V)
        m = client._manipulator(float(scale), mode == "learned")
        m.set_weights(w)
        m.pin(ids)
        return [{"type": "pinned", "seq": seq, "positions": m.current_positions().tolist(),
                 "weights": m.weights_.tolist()}]
    if kind in ("drag", "release"):
        m = client.manipulator
        if m is None or client._built_for[0] != s.version or len(m.vertex_ids_) == 0:
            raise BlendrigError(f"{kind} before pin: send a pin message to start a drag")
        if kind == "release":
            w = m.commit()
            return [{"type": "released", "seq": seq, "weights": w.tolist()}]
        w = m.drag(_positions(msg.get("positions"), len(m.vertex_ids_)))
        return [{"type": "weights", "seq": seq, "weights": w.tolist(), "converged": m.converged_,
                 "pin_error": m.pin_error().tolist()}]
    if kind == "heat":
        index = msg.get("rig")
        err = s.heat(index, msg.get("weights"), msg.get("frame"))
        return [struct.pack("<3I", HEAT_MESSAGE, seq, index) + err.astype("<f4").tobytes()]
    if kind == "frame":
        index = msg.get("rig")
        pos = s.frame(index, msg.get("frame"))
        return [struct.pack("<3I", FRAME_MESSAGE, seq, index) + pos.astype("<f4").tobytes()]
    if kind == "live_backlog":
        if s.take is None:
            raise BlendrigError("this session follows no live stream (give --live URL)")
        return [s.take.message(seq, s.main.rig.K)]
    if kind == "new_target":
        name = s.add_target(msg.get("name"), msg.get("weights"))
        return [{"type": "rig_changed", "seq": seq, "name": name, "version": s.version, "broadcast": True}]
    # save
    path = s.save()
    return [{"type": "saved", "seq": seq, "path": str(path)}]
