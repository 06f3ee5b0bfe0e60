"""The capture's live stream (Server-Sent Events on loopback): what a subscriber receives, what a
slow or vanished one costs the capture, what it refuses, and the CLI's --stream on a real video."""

from __future__ import annotations

import http.client
import json
import subprocess
import threading
import time

import numpy as np
import pytest

from blendrig.capture.pipeline import HEAD_ANGLES, Recorder, run_capture
from blendrig.capture.sources import ArraySource
from blendrig.capture.stream import QUEUE_FRAMES, LiveStream
from blendrig.errors import BlendrigError

from blendrig.testing.planted_capture import StillTracker

from .test_pipeline import Driver, Seen, _frames
from .test_real_faces import data  # noqa: F401  (py-feat's videos, a fixture)


def _events(port: int, n: int, origin: str | None = None, timeout: float = 10.0):
    """Connect to /stream, return (headers, the first n events as (name, data)) ."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    conn.request("GET", "/stream", headers={"Origin": origin} if origin else {})
    resp = conn.getresponse()
    events, name, payload = [], "message", []
    while len(events) < n:
        line = resp.fp.readline().decode()
        if not line:
            break
        line = line.rstrip("\n")
        if line.startswith("event: "):
            name = line[7:]
        elif line.startswith("data: "):
            payload.append(line[6:])
        elif line == "" and payload:
            events.append((name, json.loads("\n".join(payload))))
            name, payload = "message", []
    conn.close()
    return dict(resp.getheaders()), events


def _wait_subscribers(stream, n, timeout=5.0):
    end = time.monotonic() + timeout
    while stream.subscribers < n:
        assert time.monotonic() < end, "the subscriber never connected"
        time.sleep(0.01)


def test_a_subscriber_gets_the_header_then_every_frame_then_the_end(make_rig):
    rig = make_rig(nx=4, ny=4, K=2, seed=0)
    with LiveStream(rig.names, HEAD_ANGLES) as stream:
        got = {}
        reader = threading.Thread(target=lambda: got.update(r=_events(stream.port, 12)))
        reader.start()
        _wait_subscribers(stream, 1)
        src = ArraySource(_frames(np.arange(0, 200, 20)), fps=10)
        rec = Recorder(rig, [], stream=stream)
        res = run_capture(src, Driver(rig), Seen(range(10)), tracker=StillTracker(), recorder=rec)
        stream.close()
        reader.join(10)
    headers, events = got["r"]
    assert headers["Content-Type"] == "text/event-stream"
    assert events[0] == ("header", {"names": list(rig.names), "channels": list(HEAD_ANGLES), "fps": None})
    frames = [d for name, d in events[1:] if name == "message"]
    assert [f["frame"] for f in frames] == list(range(10))
    np.testing.assert_allclose([f["weights"] for f in frames], res.weights)
    np.testing.assert_allclose([f["time"] for f in frames], res.times)
    assert all(f["face"] == 1 and len(f["head"]) == 3 for f in frames)
    assert events[-1][0] == "end"


def test_a_slow_subscriber_loses_the_oldest_frames_not_the_capture():
    with LiveStream(["a"]) as stream:
        q = stream._subscribe()  # a subscriber that never reads
        t0 = time.perf_counter()
        for i in range(QUEUE_FRAMES * 3):
            stream.publish(i, i / 30, [i])
        assert time.perf_counter() - t0 < 5  # never blocked on the full queue
        kept = [json.loads(q.get_nowait()[6:])["frame"] for _ in range(q.qsize())]
        assert kept == list(range(QUEUE_FRAMES * 2, QUEUE_FRAMES * 3))  # the newest


def test_a_closed_tab_is_dropped_and_the_stream_goes_on():
    with LiveStream(["a"]) as stream:
        conn = http.client.HTTPConnection("127.0.0.1", stream.port, timeout=5)
        conn.request("GET", "/stream")
        resp = conn.getresponse()
        resp.fp.readline()
        _wait_subscribers(stream, 1)
        resp.close()
        conn.close()
        end = time.monotonic() + 10
        while stream.subscribers and time.monotonic() < end:  # noticed at the next write
            stream.publish(0, 0.0, [0.0])
            time.sleep(0.05)
        assert stream.subscribers == 0
        got = {}
        reader = threading.Thread(target=lambda: got.update(r=_events(stream.port, 2)))
        reader.start()
        _wait_subscribers(stream, 1)
        stream.publish(7, 0.5, [0.25])
        reader.join(10)
        assert got["r"][1][1] == ("message", {"frame": 7, "time": 0.5, "weights": [0.25], "head": [], "face": 1})


def test_only_loopback_pages_may_read_it_and_only_two_paths_are_served():
    with LiveStream(["a"]) as stream:
        threading.Timer(0.5, stream.close).start()
        headers, _ = _events(stream.port, 1, origin="http://127.0.0.1:8765")
        assert headers.get("Access-Control-Allow-Origin") == "http://127.0.0.1:8765"
    with LiveStream(["a"]) as stream:
        threading.Timer(0.5, stream.close).start()
        headers, _ = _events(stream.port, 1, origin="https://example.org")
        assert "Access-Control-Allow-Origin" not in headers
        conn = http.client.HTTPConnection("127.0.0.1", stream.port, timeout=5)
        for path in ("/../etc/passwd", "/stream/x", "/index.html"):
            conn.request("GET", path)
            resp = conn.getresponse()
            resp.read()
            assert resp.status == 404
        conn.request("GET", "/")
        assert json.loads(conn.getresponse().read()) == {"names": ["a"], "channels": [], "fps": None}


def test_bad_ports_are_named():
    with pytest.raises(BlendrigError, match="port must be an integer"):
        LiveStream(["a"], port=70000)
    with LiveStream(["a"]) as taken:
        with pytest.raises(BlendrigError, match=f"cannot serve the live stream on 127.0.0.1:{taken.port}"):
            LiveStream(["a"], port=taken.port)


@pytest.mark.slow
def test_the_cli_streams_a_real_video_live(data, console_script, tmp_path):  # noqa: F811
    proc = subprocess.Popen(
        [str(console_script), "capture", "--video", str(data / "single_face.mp4"), "--sample",
         "--driver", "arkit", "--max-frames", "20", "--stream", "0", "-o", str(tmp_path / "w.csv")],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        line = proc.stderr.readline()
        assert line.startswith("streaming on http://127.0.0.1:"), line
        port = int(line.rsplit(":", 1)[1].split("/")[0])
        _, events = _events(port, 40, timeout=60)
    finally:
        proc.wait(60)
    assert proc.returncode == 0
    frames = [d for name, d in events if name == "message"]
    assert events[0][0] == "header" and events[-1][0] == "end"
    # the subscriber connected while the take ran: what it got is a tail of the recorded take
    import blendrig

    rec = blendrig.load_weights(tmp_path / "w.csv")
    assert 0 < len(frames) <= 20
    first = frames[0]["frame"]
    np.testing.assert_allclose([f["weights"] for f in frames], rec.weights[first:first + len(frames)], atol=1e-12)
