"""`blendrig view --live URL`: the server follows a live capture stream (blendrig.capture.stream,
planted here) and relays each frame, mapped onto the rig by name, to every open page; bad
events are said and skipped, the end of the take is said; a bad address is refused."""

from __future__ import annotations

import asyncio
import struct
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
    # the head angles go with the frame when there are three finite ones; else the head stays
    assert m.frame({"frame": 3, "time": 0.1, "weights": [1.0, 0.5], "head": [0.1, -0.2, 0]})["head"] == [0.1, -0.2, 0.0]
    for bad in ([], [0.1, 0.2], [0.1, float("nan"), 0], "0.1,0.2,0", [True, 0, 0]):
        assert m.frame({"frame": 3, "time": 0.1, "weights": [1.0, 0.5], "head": bad})["head"] is None
    # counted on both sides: ARKit's browInnerUp drives both halves of a split rig's
    split = make_rig(K=3).replace(names=("browInnerUp_L", "browInnerUp_R", "jawOpen"))
    m = LiveMap(["browInnerUp", "nothing"], split)
    assert (m.matched, m.driven) == (1, 2)


def _backlog(data: bytes):
    """A live_backlog answer: (header [3, seq, 0, n0, T, K], times (T,), weights (T, K))."""
    head = struct.unpack("<6I", data[:24])
    T, K = head[4], head[5]
    times = np.frombuffer(data, "<f8", T, 24)
    return head, times, np.frombuffer(data, "<f4", T * K, 24 + 8 * T).reshape(T, K)


def test_a_page_that_opens_mid_take_gets_the_take_so_far(make_rig, aiohttp_module):
    """Frames relayed before a page opened come to it as the backlog (mapped by name, numbered
    from 0); a frame after it comes live with the next number."""
    import aiohttp
    from blendrig.capture.stream import LiveStream

    rig = make_rig(nx=4, ny=3, K=3, seed=1).replace(names=("jawOpen", "eyeBlink_L", "mouthSmile_L"))
    W = np.random.default_rng(2).uniform(0, 1, (5, 2))

    async def late_page(url, stream):
        async with aiohttp.ClientSession() as s:
            async with s.ws_connect(url + "ws") as ws:
                t0, seq = time.monotonic(), 0
                while not stream.subscribers and time.monotonic() - t0 < 20:
                    await asyncio.sleep(0.05)
                for i, w in enumerate(W):  # no page has its timeline yet: all kept by the server
                    stream.publish(i, i / 30, w.tolist())
                while time.monotonic() - t0 < 20:
                    seq += 1
                    await ws.send_json({"type": "live_backlog", "seq": seq})
                    while True:
                        msg = await ws.receive(timeout=10)
                        if msg.type == aiohttp.WSMsgType.BINARY:
                            break
                    if _backlog(msg.data)[0][4] == len(W):
                        break
                    await asyncio.sleep(0.05)
                stream.publish(5, 5 / 30, [0.25, 0.75])
                while True:
                    after = await ws.receive_json(timeout=10)
                    if after["type"] == "live":
                        return msg.data, seq, after

    with LiveStream(["eyeBlinkLeft", "jawOpen"], port=0) as stream:
        with serve_in_thread(Session(rig, live=stream.url)) as srv:
            data, seq, after = _run(late_page(srv.url, stream))
    (kind, got_seq, _, first, T, K), times, weights = _backlog(data)
    assert (kind, got_seq, first, T, K) == (3, seq, 0, 5, 3)
    np.testing.assert_allclose(times, np.arange(5) / 30)
    np.testing.assert_allclose(weights, np.column_stack([W[:, 1], W[:, 0], np.zeros(5)]), atol=1e-7)
    assert after["n"] == 5 and after["weights"] == [0.75, 0.25, 0.0]


def test_live_take_is_bounded_and_padded():
    """The take keeps the frames of the last keep_s seconds and at most keep_floats weights;
    frames from before a target was added read 0 on it; an empty take says where it starts."""
    from blendrig.viewer.live import LiveTake

    now = [0.0]
    take = LiveTake(keep_s=10.0, keep_floats=8, clock=lambda: now[0])
    assert _backlog(take.message(1, 2))[0] == (3, 1, 0, 0, 0, 2)
    for i in range(4):
        now[0] = 4.0 * i
        msg = take.add({"type": "live", "time": i / 30, "weights": [i, 2 * i]})
        assert msg["n"] == i
    # 12 s: the frame of 0 s is older than 10 s; 3 frames of 2 weights are within 8 floats
    first, times, W = take.backlog(3)  # a target added since: its column reads 0
    assert first == 1 and len(take) == 3
    np.testing.assert_allclose(W, [[1, 2, 0], [2, 4, 0], [3, 6, 0]])
    take.add({"type": "live", "time": 0.2, "weights": [7, 8, 9]})  # 3 more floats: 9 > 8
    first, times, W = take.backlog(3)
    assert first == 2 and take.floats == 7
    np.testing.assert_allclose(times, [2 / 30, 3 / 30, 0.2])
    # the head angles of each frame kept follow the weights (NaN: a frame without them)
    take.add({"type": "live", "time": 0.3, "weights": [1, 1, 1], "head": [0.5, -0.25, 0.125]})
    data = take.message(4, 3)
    (_, _, _, first, T, K), _, W = _backlog(data)
    heads = np.frombuffer(data, "<f4", 3 * T, 24 + 8 * T + 4 * T * K).reshape(T, 3)
    assert len(data) == 24 + 8 * T + 4 * T * K + 12 * T and np.isnan(heads[:-1]).all()
    np.testing.assert_array_equal(heads[-1], [0.5, -0.25, 0.125])
    now[0] = 100.0
    assert take.backlog(3)[1].size == 0 and _backlog(take.message(2, 3))[0][3] == 6
    for bad in ({"keep_s": 0}, {"keep_floats": 1.5}):
        with pytest.raises(BlendrigError, match="must be"):
            LiveTake(**bad)


def test_backlog_needs_a_live_session(make_rig):
    from blendrig.viewer.protocol import Client, handle

    with pytest.raises(BlendrigError, match="follows no live stream"):
        handle(Client(Session(make_rig())), {"type": "live_backlog", "seq": 1})


def test_keep_alive_is_no_event(make_rig):
    """The stream's ": keep-alive" comment (sent when the capture pauses for a second) and its
    blank line make no event: no "bad event" said to the pages, the next frame relayed."""
    import json

    from blendrig.viewer.live import _follow

    rig = make_rig(K=2)

    class Resp:
        def __init__(self, lines):
            self.lines = lines

        @property
        def content(self):
            async def gen():
                for line in self.lines:
                    yield line.encode()
            return gen()

    frame = json.dumps({"frame": 0, "time": 0.0, "weights": [0.5, 0.25]})
    lines = ["event: header\n", 'data: {"names": ["t0", "t1"]}\n', "\n", ": keep-alive\n", "\n",
             ": keep-alive\n", "\n", f"data: {frame}\n", "\n", "event: end\n", "data: {}\n", "\n"]
    got = []

    async def send(msg):
        got.append(msg)

    _run(_follow(Resp(lines), "http://127.0.0.1:9/stream", lambda: rig, send))
    assert [m["type"] for m in got] == ["live_status", "live"], got
    assert got[1]["weights"] == [0.5, 0.25]
