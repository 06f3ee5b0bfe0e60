"""`blendrig view --live URL`: the server follows a live capture stream (blendrig.capture.stream,
planted here) and relays each frame, mapped onto the rig by name, to every open page; bad
events are said and skipped, the end of the take is said; a bad address is refused."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.viewer import Session
from blendrig.viewer.live import LiveMap, check_url
from blendrig.viewer.server import serve_in_thread


def _run(coro):
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:  # a loop of its own (a Playwright page may hold this one)
        return pool.submit(asyncio.run, coro).result()


async def _listen(url, stream, frames, until):
    """The messages a page's socket gets while ``frames`` (index, time, weights) are published
    once the stream has its subscriber, until ``until(messages)``."""
    import aiohttp

    got, sent = [], False
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url + "ws") as ws:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 20 and not until(got):
                if stream.subscribers and not sent:
                    for f in frames:
                        stream.publish(*f)
                    sent = True
                try:
                    got.append(await ws.receive_json(timeout=0.2))
                except asyncio.TimeoutError:
                    pass
    return got


def test_live_frames_reach_the_page_mapped_by_name(make_rig, aiohttp_module):
    from blendrig.capture.stream import LiveStream

    rig = make_rig(nx=4, ny=3, K=3, seed=1).replace(names=("jawOpen", "eyeBlink_L", "mouthSmile_L"))
    with LiveStream(["eyeBlinkLeft", "jawOpen", "other"], port=0) as stream:
        with serve_in_thread(Session(rig, live=stream.url)) as srv:
            frames = [(0, 0.0, [0.1, 0.5, 0.9]), (1, 1 / 30, [1.0]), (2, 2 / 30, [0.3, 0.2, 0.0])]
            got = _run(_listen(srv.url, stream, frames, lambda g: sum(m["type"] == "live" for m in g) >= 2))
            stream.close()
    live = [m for m in got if m["type"] == "live"]
    # ARKit's eyeBlinkLeft is the rig's eyeBlink_L; "other" drives nothing
    np.testing.assert_allclose(live[0]["weights"], [0.5, 0.1, 0.0])
    np.testing.assert_allclose(live[1]["weights"], [0.2, 0.3, 0.0])
    assert [m["frame"] for m in live] == [0, 2] and live[1]["time"] == pytest.approx(2 / 30)
    said = " ".join(m["message"] for m in got if m["type"] == "live_status")
    assert "a bad event skipped" in said and "3 finite numbers" in said  # frame 1: one weight


def test_a_missing_stream_is_waited_for(make_rig, aiohttp_module):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with serve_in_thread(Session(make_rig(), live=f"http://127.0.0.1:{port}/stream")) as srv:
        got = _run(_listen(srv.url, type("S", (), {"subscribers": 0})(), [],
                           lambda g: any(m["type"] == "live_status" for m in g)))
    [status] = [m for m in got if m["type"] == "live_status"][:1]
    assert status["state"] == "waiting" and "trying again" in status["message"]


@pytest.mark.parametrize("url", ["ftp://127.0.0.1:9/stream", "127.0.0.1:9000", "http://127.0.0.1/stream",
                                 "http://127.0.0.1:99999/stream", 9000, "http://" + "a" * 3000])
def test_bad_live_address_refused(make_rig, url):
    with pytest.raises(BlendrigError, match="--live must be"):
        Session(make_rig(), live=url)
    with pytest.raises(BlendrigError, match="--live must be"):
        check_url(url)


def test_live_map_needs_names(make_rig):
    with pytest.raises(BlendrigError, match="must name its targets"):
        LiveMap([], make_rig())
    m = LiveMap(["t1", "t0"], make_rig(K=3))
    with pytest.raises(BlendrigError, match="2 finite numbers"):
        m.frame({"frame": 0, "time": 0, "weights": [1.0, float("nan")]})
    with pytest.raises(BlendrigError, match="integer frame"):
        m.frame({"frame": "x", "time": 0, "weights": [1.0, 0.0]})
    assert m.frame({"frame": 3, "time": 0.1, "weights": [1.0, 0.5]})["weights"] == [0.5, 1.0, 0.0]
