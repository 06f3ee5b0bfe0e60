"""A live capture stream played in the viewer (``blendrig view RIG --live URL``).

``blendrig capture --stream PORT`` publishes each recorded frame as a Server-Sent Event on
``http://127.0.0.1:PORT/stream`` (:mod:`blendrig.capture.stream`: a ``header`` event with the
target names, then ``{"frame", "time", "weights", "head", "face"}`` per frame, ``end`` at the
end of the take). The viewer's server subscribes (the page itself only ever talks to its own
server, so its content security policy stays ``'self'``), maps each frame's weights onto the
main rig by name (:func:`blendrig.map_to_rig`'s linear part, as compare rigs are mapped), and
sends it to every open page as ``{"type": "live", "frame", "time", "weights" (K,), "face"}``;
the page appends it to its timeline, whose play head follows the newest frame. A stream that
is not there yet, or ends, is retried every second; its state reaches the pages as
``{"type": "live_status", "state": "waiting" | "playing" | "ended", "message"}``.
"""

from __future__ import annotations

import asyncio
import json
import math
from urllib.parse import urlsplit

import numpy as np

from ..errors import BlendrigError

__all__ = ["check_url", "relay", "LiveMap", "MAX_LINE"]

#: Longest event line read from the stream (a frame of 2048 weights is ~50 kB of JSON).
MAX_LINE = 1 << 20
RETRY_S = 1.0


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
        n = len(names)
        poses = np.vstack([np.zeros(n), np.eye(n)])
        curves = map_to_rig(Animation(np.arange(n + 1, dtype=float), poses, tuple(names)), rig)
        self.names = names
        self.matrix = curves.weights[1:] - curves.weights[0]
        self.bias = curves.weights[0].copy()
        self.matched = int(np.count_nonzero(np.abs(self.matrix).sum(axis=0)))

    def frame(self, event: dict) -> dict:
        """One stream event as the pages' ``live`` message (a BlendrigError if it does not
        check out)."""
        if not isinstance(event, dict):
            raise BlendrigError("a live frame must be a JSON object")
        w = event.get("weights")
        if not isinstance(w, list) or len(w) != len(self.names) or not all(
                type(v) in (int, float) and math.isfinite(v) for v in w):
            raise BlendrigError(f"a live frame's weights must be {len(self.names)} finite numbers")
        t, i = event.get("time", 0.0), event.get("frame", 0)
        if type(t) not in (int, float) or not math.isfinite(t) or type(i) is not int:
            raise BlendrigError("a live frame needs a number time and an integer frame")
        return {"type": "live", "seq": 0, "frame": i, "time": float(t),
                "weights": (self.bias + np.asarray(w, float) @ self.matrix).tolist(),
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
    mapper, event, data = None, "message", []
    async for raw in resp.content:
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
            continue
        # a blank line ends an event
        kind, text, event, data = event, "\n".join(data), "message", []
        if kind == "end":
            return
        try:
            body = json.loads(text)
            if kind == "header":
                mapper = LiveMap(body.get("names") if isinstance(body, dict) else None, rig_of())
                await send({"type": "live_status", "seq": 0, "state": "playing",
                            "message": f"live: {url} ({mapper.matched} of {len(mapper.names)} targets matched)"})
            elif mapper is not None:
                if mapper.matrix.shape[1] != rig_of().K:  # a target was added in the page
                    mapper = LiveMap(mapper.names, rig_of())
                await send(mapper.frame(body))
        except (ValueError, BlendrigError) as exc:  # one bad event: said, the stream goes on
            await send({"type": "live_status", "seq": 0, "state": "playing",
                        "message": f"live stream {url}: a bad event skipped: {exc}"})
