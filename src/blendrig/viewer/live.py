"""A live capture stream played in the viewer (``blendrig view RIG --live URL``).

``blendrig capture --stream PORT`` publishes each recorded frame as a Server-Sent Event on
``http://127.0.0.1:PORT/stream`` (:mod:`blendrig.capture.stream`: a ``header`` event with the
target names, then ``{"frame", "time", "weights", "head", "face"}`` per frame, ``end`` at the
end of the take). The viewer's server subscribes (the page itself only ever talks to its own
server, so its content security policy stays ``'self'``), maps each frame's weights onto the
main rig by name (:func:`blendrig.map_to_rig`'s linear part, as compare rigs are mapped), and
sends it to every open page as ``{"type": "live", "n", "frame", "time", "weights" (K,), "head"
(yaw, pitch, roll or null), "face"}``; the page appends it to its timeline, whose play head
follows the newest frame, and turns each glb rig's head by the angles (:func:`.motion.live_head`). A stream that
is not there yet, or ends, is retried every second; its state reaches the pages as
``{"type": "live_status", "state": "waiting" | "playing" | "ended", "message"}``.

The server keeps what it relayed (:class:`LiveTake`: the frames received in the last
:data:`KEEP_S` seconds, at most :data:`KEEP_FLOATS` weights, the page's own bound), each frame
numbered ``n`` in the order received. A page that opens (or reloads, or reconnects) mid-take
asks for them (``live_backlog``) and its timeline starts with the whole take so far; a frame
relayed meanwhile is told apart by its ``n``.
"""

from __future__ import annotations

import asyncio
import json
import struct
import time
from collections import deque
from urllib.parse import urlsplit

import numpy as np

from ..errors import BlendrigError

__all__ = ["check_url", "relay", "LiveMap", "LiveTake", "MAX_LINE", "MAX_NAMES", "MAX_NAME",
           "MAX_EVENT_LINES", "MAX_EVENT", "KEEP_S", "KEEP_FLOATS", "BACKLOG_MESSAGE"]

#: Longest event line read from the stream (a frame of 2048 weights is ~50 kB of JSON).
MAX_LINE = 1 << 20
#: Most target names a stream's header may give (each at most MAX_NAME characters): the map
#: onto the rig is names × names (a 30,000-name header asked for 7 GB).
MAX_NAMES, MAX_NAME = 2048, 256
#: Most data lines and bytes one event may buffer before its blank line ends it.
MAX_EVENT_LINES, MAX_EVENT = 64, 4 << 20
#: Largest weight, head angle (radians) and time (s) a frame may carry: finite numbers beyond
#: them are a broken or hostile stream (1e308 overflows the mapped weights to infinity).
MAX_WEIGHT, MAX_ANGLE, MAX_TIME = 1e3, 100.0, 1e9
RETRY_S = 1.0
#: The server keeps the live frames it received in the last this many seconds (10 minutes:
#: 18,000 frames at 30 fps, 4 MB of weights for 57 targets) ...
KEEP_S = 600.0
#: ... and at most this many weights (frames × targets; 64 MB as float32): static/timeline.js
#: keeps as many (LIVE_FLOATS), so a backlog always fits the page's timeline.
KEEP_FLOATS = 16 << 20
#: First uint32 of the binary answer holding a live backlog (protocol.py has 1 and 2).
BACKLOG_MESSAGE = 3


class LiveTake:
    """The live frames relayed so far (bounded), for pages that open mid-take.

    Parameters
    ----------
    keep_s : float
        Frames received longer ago than this are dropped (by ``clock``, seconds).
    keep_floats : int
        At most this many weights (frames × targets) are kept; the oldest go first.
    clock : callable
        The time of arrival (time.monotonic; a test gives its own).
    """

    def __init__(self, keep_s: float = KEEP_S, keep_floats: int = KEEP_FLOATS, clock=time.monotonic):
        if not (isinstance(keep_s, (int, float)) and keep_s > 0):
            raise BlendrigError(f"keep_s must be a number of seconds > 0; got {keep_s!r}")
        if not (isinstance(keep_floats, int) and keep_floats > 0):
            raise BlendrigError(f"keep_floats must be an integer > 0; got {keep_floats!r}")
        self.keep_s, self.keep_floats, self.clock = float(keep_s), keep_floats, clock
        self.frames: deque = deque()  # (n, arrival, time, weights (K,) float32)
        self.next_n = 0  # the number of the next frame
        self.floats = 0

    def __len__(self) -> int:
        return len(self.frames)

    def add(self, msg: dict) -> dict:
        """Keep a ``live`` message (:meth:`LiveMap.frame`); it gets its number ``n``. Returns it."""
        msg["n"] = self.next_n
        self.next_n += 1
        w = np.asarray(msg["weights"], np.float32)
        head = msg.get("head")
        head = np.asarray(head, np.float32) if head is not None else np.full(3, np.nan, np.float32)
        self.frames.append((msg["n"], self.clock(), float(msg["time"]), w, head))
        self.floats += w.size
        self._trim()
        return msg

    def _trim(self) -> None:
        old = self.clock() - self.keep_s
        while self.frames and (self.frames[0][1] < old or self.floats > self.keep_floats):
            self.floats -= self.frames.popleft()[3].size

    def backlog(self, K: int, heads: bool = False):
        """(n of the first frame kept, times (T,) float64, weights (T, K) float32): frames kept
        before a target was added read 0 on it; with ``heads``, also the head angles (T, 3)
        float32 (yaw, pitch, roll; NaN where a frame had none)."""
        self._trim()
        T = len(self.frames)
        W = np.zeros((T, K), np.float32)
        for i, (_, _, _, w, _) in enumerate(self.frames):
            m = min(w.size, K)
            W[i, :m] = w[:m]
        times = np.fromiter((f[2] for f in self.frames), np.float64, T)
        first = self.frames[0][0] if T else self.next_n
        if heads:
            H = np.array([f[4] for f in self.frames], np.float32).reshape(T, 3)
            return first, times, W, H
        return first, times, W

    def message(self, seq: int, K: int) -> bytes:
        """The backlog as the page's binary answer: uint32 [3, seq, 0, first n, T, K], then
        times (T,) float64, weights (T, K) float32 and head angles (T, 3) float32
        (little-endian)."""
        first, times, W, H = self.backlog(K, heads=True)
        return (struct.pack("<6I", BACKLOG_MESSAGE, seq, 0, first, len(times), K)
                + times.astype("<f8").tobytes() + W.astype("<f4").tobytes() + H.astype("<f4").tobytes())


def check_url(url) -> str:
    """``url`` checked as an ``http://HOST:PORT/...`` stream address."""
    if not isinstance(url, str) or len(url) > 2000:
        raise BlendrigError(f"--live must be an http:// address; got {url!r}")
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "http" or not parts.hostname or port is None:
        raise BlendrigError(f"--live must be an address like http://127.0.0.1:PORT/stream "
                            f"(blendrig capture --stream PORT); got {url!r}")
    return url


class LiveMap:
    """A stream's weights (its header's ``names``) as the main rig's slider weights:
    ``bias + w @ matrix``."""

    def __init__(self, names, rig):
        from ..animation import Animation, map_to_rig

        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise BlendrigError("the live stream's header must name its targets (names: a list of strings)")
        if len(names) > MAX_NAMES or not all(0 < len(n) <= MAX_NAME for n in names):
            raise BlendrigError(f"the live stream's header must name 1 to {MAX_NAMES:,} targets of 1 to "
                                f"{MAX_NAME} characters; got {len(names):,} names")
        if len(set(names)) != len(names):
            raise BlendrigError("the live stream's header names a target twice")
        n = len(names)
        poses = np.vstack([np.zeros(n), np.eye(n)])
        curves = map_to_rig(Animation(np.arange(n + 1, dtype=float), poses, tuple(names)), rig)
        self.names = names
        self.matrix = curves.weights[1:] - curves.weights[0]
        self.bias = curves.weights[0].copy()
        # the stream's targets that drive a slider, and the sliders driven (ARKit's browInnerUp
        # drives both of ICT's browInnerUp_L and _R)
        self.matched = int(np.count_nonzero(np.abs(self.matrix).sum(axis=1)))
        self.driven = int(np.count_nonzero(np.abs(self.matrix).sum(axis=0)))

    def frame(self, event: dict) -> dict:
        """One stream event as the pages' ``live`` message (a BlendrigError if it does not
        check out)."""
        if not isinstance(event, dict):
            raise BlendrigError("a live frame must be a JSON object")
        w = event.get("weights")
        # ranges on the Python numbers first (10**400 fits no float), then finiteness
        if not isinstance(w, list) or len(w) != len(self.names) or not all(
                type(v) in (int, float) and -MAX_WEIGHT <= v <= MAX_WEIGHT for v in w):
            raise BlendrigError(f"a live frame's weights must be {len(self.names)} finite numbers in "
                                f"[-{MAX_WEIGHT:g}, {MAX_WEIGHT:g}]")
        t, i = event.get("time", 0.0), event.get("frame", 0)
        if type(t) not in (int, float) or not -MAX_TIME <= t <= MAX_TIME or type(i) is not int \
                or not 0 <= i < 2 ** 53:
            raise BlendrigError("a live frame needs a finite number time and an integer frame >= 0")
        head = event.get("head")
        ok = isinstance(head, list) and len(head) == 3 and all(
            type(v) in (int, float) and -MAX_ANGLE <= v <= MAX_ANGLE for v in head)
        return {"type": "live", "seq": 0, "frame": i, "time": float(t),
                "weights": (self.bias + np.asarray(w, float) @ self.matrix).tolist(),
                "head": [float(v) for v in head] if ok else None,  # yaw, pitch, roll (radians)
                "face": bool(event.get("face", 1))}


async def relay(url: str, rig_of, send) -> None:
    """Follow the stream at ``url`` until cancelled: each frame mapped onto ``rig_of()`` (the
    main rig now) and handed to ``await send(message)``; reconnects every RETRY_S."""
    import aiohttp

    timeout = aiohttp.ClientTimeout(total=None, sock_connect=5, sock_read=None)
    said = None
    while True:
        try:
            async with aiohttp.ClientSession(timeout=timeout, read_bufsize=MAX_LINE) as http:
                async with http.get(url, headers={"Accept": "text/event-stream"}) as resp:
                    if resp.status != 200:
                        raise BlendrigError(f"{url} answered HTTP {resp.status}")
                    await _follow(resp, url, rig_of, send)
                    said = "ended"
                    await send({"type": "live_status", "seq": 0, "state": "ended", "message": f"{url}: the take ended"})
        except asyncio.CancelledError:
            raise
        except (aiohttp.ClientError, OSError, BlendrigError, ValueError, asyncio.TimeoutError) as exc:
            text = str(exc) or type(exc).__name__
            if said != text:  # said once, not every retry
                said = text
                await send({"type": "live_status", "seq": 0, "state": "waiting",
                            "message": f"live stream {url}: {text}; trying again"})
        await asyncio.sleep(RETRY_S)


async def _follow(resp, url, rig_of, send) -> None:
    mapper, event, data, size = None, "message", [], 0
    async for raw in resp.content:
        if len(raw) > MAX_LINE:  # a hostile stream: its lines, its events and its names are bounded
            raise BlendrigError(f"a line of the stream is longer than {MAX_LINE:,} bytes")
        line = raw.decode("utf-8", "replace").rstrip("\r\n")
        if line.startswith(":"):
            continue  # a keep-alive comment
        if line:
            field, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            if field == "event":
                event = value
            elif field == "data":
                data.append(value)
                size += len(value)
                if len(data) > MAX_EVENT_LINES or size > MAX_EVENT:
                    raise BlendrigError(f"an event of the stream has more than {MAX_EVENT_LINES} data lines "
                                        f"or {MAX_EVENT:,} bytes")
            continue
        # a blank line ends an event; one without data is none (the SSE rule): the blank line
        # after the stream's ": keep-alive" comment, sent when the capture pauses for a second
        kind, lines, event, data, size = event, data, "message", [], 0
        if not lines:
            continue
        text = "\n".join(lines)
        if kind == "end":
            return
        try:
            body = json.loads(text)
            if kind == "header":
                mapper = LiveMap(body.get("names") if isinstance(body, dict) else None, rig_of())
                await send({"type": "live_status", "seq": 0, "state": "playing",
                            "message": f"live: {url} ({mapper.matched} of its {len(mapper.names)} targets "
                                       f"drive {mapper.driven} of {mapper.matrix.shape[1]} sliders)"})
            elif mapper is not None:
                if mapper.matrix.shape[1] != rig_of().K:  # a target was added in the page
                    mapper = LiveMap(mapper.names, rig_of())
                await send(mapper.frame(body))
        except (ValueError, BlendrigError) as exc:  # one bad event: said, the stream goes on
            await send({"type": "live_status", "seq": 0, "state": "playing",
                        "message": f"live stream {url}: a bad event skipped: {exc}"})
