"""The viewer's own endpoints against a hostile page or stream (issue 27), on loopback servers
the test starts: /api/export takes only the page's own JSON; no value a page sends can poison
the session (1e308, 10**400: refused at the protocol boundary with an error answer, and no
answer ever holds a non-finite number); a 5,000-digit rig index is a 404; malformed requests
print no traceback; a hostile --live stream is bounded (names, lines, buffered lines, values)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest

import blendrig
from blendrig.viewer import Session


@pytest.fixture
def aiohttp_installed(require):
    import importlib.util

    require(importlib.util.find_spec("aiohttp") is not None, "blendrig view needs aiohttp (the [view] extra)")


@pytest.fixture
def server(make_rig, aiohttp_installed, tmp_path):
    from blendrig.viewer.server import serve_in_thread

    rig = make_rig(nx=6, ny=5, K=4, seed=2, units="cm")
    srv = serve_in_thread(Session(rig, save_path=tmp_path / "saved.npz"))
    yield srv
    srv.close()


def _run(coro):
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result()


async def _request(method, url, data=None, **headers):
    import aiohttp

    async with aiohttp.ClientSession() as s:
        async with s.request(method, url, data=data, headers=headers) as r:
            return r.status, await r.read()


EXPORT = json.dumps({"what": "pose", "format": "csv", "frames": [[0.5, 0, 0, 1]]})


@pytest.mark.parametrize("headers,status", [
    ({"Content-Type": "text/plain"}, 415),  # what a foreign page can POST without asking
    ({"Content-Type": "application/x-www-form-urlencoded"}, 415),
    ({"Content-Type": "multipart/form-data; boundary=x"}, 415),
    ({}, 415),
    ({"Content-Type": "application/json", "Origin": "http://evil.example"}, 403),
    ({"Content-Type": "application/json", "Origin": "null"}, 403),
    ({"Content-Type": "application/json", "Origin": "http://127.0.0.1:1"}, 403),
])
def test_export_takes_only_the_pages_own_json(server, headers, status, tally):
    got, body = _run(_request("POST", server.url + "api/export", EXPORT, **headers))
    tally("view export", "cases")
    assert got == status, body
    tally("view export", "refused")


def test_export_from_the_page_and_a_large_body(server, tmp_path):
    port = server.url.rsplit(":", 1)[1].strip("/")
    got, body = _run(_request("POST", server.url + "api/export", EXPORT, **{
        "Content-Type": "application/json", "Origin": f"http://127.0.0.1:{port}"}))
    assert got == 200 and body.startswith(b"time,")
    # over PARSE_INLINE: parsed in a worker thread, the same file
    frames = np.round(np.random.default_rng(0).uniform(0, 1, (3000, 4)), 4).tolist()
    big = json.dumps({"what": "session", "format": "csv", "frames": frames, "fps": 30})
    from blendrig.viewer.server import PARSE_INLINE

    assert len(big) > PARSE_INLINE
    got, body = _run(_request("POST", server.url + "api/export", big, **{"Content-Type": "application/json"}))
    assert got == 200
    (tmp_path / "s.csv").write_bytes(body)
    np.testing.assert_allclose(blendrig.load_weights(tmp_path / "s.csv").weights, frames, atol=1e-6)


@pytest.mark.parametrize("path", ["api/rig/" + "9" * 5000 + ".bin", "api/rig/" + "1" * 5000 + "/props.bin",
                                  "api/rig/0/texture/" + "7" * 5000 + ".png", "api/rig/\u00b2.bin",
                                  "api/rig/\u0663.bin", "api/rig/0/props/texture/" + "1" * 5000 + ".png",
                                  "api/rig/" + "9" * 5000 + "/motion.bin"])
def test_a_huge_or_odd_index_is_a_404(server, path, tally):
    got, _ = _run(_request("GET", server.url + path))
    tally("view bad index", "cases")
    assert got in (400, 404), (path[:40], got)
    tally("view bad index", "refused")


async def _socket(url, messages):
    import aiohttp

    out = []
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url + "ws", max_msg_size=0) as ws:
            for m in messages:
                await ws.send_str(m)
                while True:
                    msg = await ws.receive(timeout=20)
                    if msg.type == aiohttp.WSMsgType.TEXT:
                        out.append(msg.data)
                        break
                    if msg.type == aiohttp.WSMsgType.BINARY:
                        out.append(msg.data)
                        break
                    raise AssertionError(msg)
    return out


BIG = "1" + "0" * 400  # 10**400: JSON allows it, no float64 holds it
POISON = [
    '{"type": "new_target", "seq": 1, "name": "boom", "weights": [1e308, 0, 0, 0]}',
    '{"type": "new_target", "seq": 2, "name": "boom2", "weights": [%s, 0, 0, 0]}' % BIG,
    '{"type": "new_target", "seq": 3, "name": "boom3", "weights": [-1e308, 1e308, 0, 0]}',
    '{"type": "pin", "seq": 4, "weights": [%s, 0, 0, 0], "vertex_ids": [3]}' % BIG,
    '{"type": "pin", "seq": 5, "weights": [0, 0, 0, 0], "vertex_ids": [3], "l2_scale": %s}' % BIG,
    '{"type": "heat", "seq": 6, "rig": 0, "weights": [1e308, 0, 0, 0]}',
    '{"type": "pin", "seq": 7, "weights": [0, 0, 0, 0], "vertex_ids": [3, 7]}',
    '{"type": "drag", "seq": 8, "positions": [[1e308, 0, 0], [0, 0, 0]]}',
    '{"type": "drag", "seq": 9, "positions": [[%s, 0, 0], [0, 0, 0]]}' % BIG,
    '{"type": "drag", "seq": 10, "positions": [[-1e308, -1e308, 1e308], [1e308, 1e308, 1e308]]}',
    '{"type": "frame", "seq": 11, "rig": 0, "frame": %s}' % BIG,
    '{"type": "heat", "seq": 12, "rig": %s, "weights": [0, 0, 0, 0]}' % BIG,
    '{"type": "ping", "seq": %s}' % BIG,
]


def test_no_value_poisons_the_session(server, tally):
    answers = _run(_socket(server.url, POISON + ['{"type": "release", "seq": 13}', '{"type": "save", "seq": 14}']))
    for msg, answer in zip(POISON, answers):
        assert isinstance(answer, str), msg
        assert "Infinity" not in answer and "NaN" not in answer, (msg[:60], answer)
        a = json.loads(answer)
        if '"seq": 7' in msg:  # the good pin the drags below need
            assert a["type"] == "pinned", a
            continue
        tally("view poison", "cases")
        assert a["type"] == "error" and "internal error" not in a["message"], (msg[:60], a)
        tally("view poison", "refused")
    assert json.loads(answers[-2])["type"] == "released"
    saved = json.loads(answers[-1])
    assert saved["type"] == "saved", saved  # the session still saves ...
    rig = blendrig.load(saved["path"])
    assert rig.K == 4 and np.isfinite(rig.deltas).all()
    got, body = _run(_request("POST", server.url + "api/export", EXPORT, **{"Content-Type": "application/json"}))
    assert got == 200  # ... and exports


def test_the_protocol_refuses_out_of_range_values_itself(make_rig):
    from blendrig.viewer.protocol import Client, handle

    client = Client(Session(make_rig(nx=4, ny=3, K=3)))
    for msg, match in (({"type": "new_target", "name": "x", "weights": [1e308, 0, 0]}, r"weights must be numbers in \[-1000, 1000\]"),
                       ({"type": "new_target", "name": "x", "weights": [10**400, 0, 0]}, r"weights must be numbers in"),
                       ({"type": "pin", "weights": [0, 0, 0], "vertex_ids": [1], "l2_scale": 10**400}, "l2_scale must be")):
        with pytest.raises(blendrig.BlendrigError, match=match):
            handle(client, msg)
    handle(client, {"type": "pin", "weights": [0, 0, 0], "vertex_ids": [1]})
    with pytest.raises(blendrig.BlendrigError, match=r"positions must be finite numbers in \[-1e\+06, 1e\+06\]"):
        handle(client, {"type": "drag", "positions": [[1e308, 0, 0]]})


RUN = """
import sys
from blendrig import cli
cli.COMMANDS["view"] = ("view", "view")
import blendrig.viewer.server as server
server.vendor_missing = lambda root=None: []
sys.exit(cli.main(sys.argv[1:]))
"""

MALFORMED = [
    b"\x00\x01\x02\x03garbage\r\n\r\n",
    b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: x\r\n\r\n",
    b"GET / HTTP/9.9\r\n\r\n",
    b"GET /" + b"a" * 70000 + b" HTTP/1.1\r\n\r\n",
    b"GET / HTTP/1.1\r\n" + b"X-Long: " + b"b" * 70000 + b"\r\n\r\n",
    b"POST /api/export HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n",
    b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5\r\nTransfer-Encoding: chunked\r\n\r\n",
    b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: !!\r\n"
    b"Sec-WebSocket-Version: 13\r\n\r\n",
    b"\xff" * 1000 + b"\r\n\r\n",
    b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\x00bad header\r\n\r\n",
]


def test_malformed_requests_print_no_traceback(tmp_path, make_rig, aiohttp_installed, tally):
    rig = blendrig.save(make_rig(nx=4, ny=3, K=2), tmp_path / "face.npz")
    proc = subprocess.Popen([sys.executable, "-c", RUN, "view", str(rig), "--port", "0", "--no-open"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()
        assert line.startswith("serving on http://127.0.0.1:"), line
        port = int(line.split()[2].rsplit(":", 1)[1].split("/")[0])
        for raw in MALFORMED:
            with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
                s.sendall(raw)
                s.settimeout(5)
                try:
                    s.recv(1000)
                except (TimeoutError, ConnectionResetError):
                    pass
            tally("view malformed request", "cases")
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:  # still serving
            s.sendall(f"GET /api/session HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n".encode())
            assert s.recv(100).startswith(b"HTTP/1.1 200")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0
    assert "Traceback" not in err and "Error handling request" not in err, err[-3000:]
    assert err.strip() == "", err[-3000:]
    tally("view malformed request", "refused", len(MALFORMED))


# --------------------------------------------------------------------------- a hostile --live
class _Content:
    def __init__(self, lines):
        self.lines = lines

    def __aiter__(self):
        async def gen():
            for ln in self.lines:
                yield ln
        return gen()


class _Resp:
    def __init__(self, lines):
        self.content = _Content(lines)


def _follow(lines, rig):
    from blendrig.viewer.live import _follow as follow

    sent = []

    async def send(msg):
        sent.append(msg)

    async def main():
        try:
            await follow(_Resp(lines), "http://127.0.0.1:9/stream", lambda: rig, send)
            return None
        except blendrig.BlendrigError as exc:
            return str(exc)

    return asyncio.run(main()), sent


def _header(names):
    return [b"event: header\n", b"data: " + json.dumps({"names": names}).encode() + b"\n", b"\n"]


def test_a_header_of_30000_names_is_refused(make_rig, tally):
    rig = make_rig(nx=4, ny=3, K=3)
    stop, sent = _follow(_header([f"n{i}" for i in range(30_000)]), rig)
    tally("view hostile live", "cases")
    assert stop is None and "a bad event skipped" in sent[-1]["message"] and "2,048 targets" in sent[-1]["message"]
    stop, sent = _follow(_header(["x" * 100_000]), rig)
    assert "1 to 256 characters" in sent[-1]["message"]
    tally("view hostile live", "refused")


def test_long_lines_and_endless_events_end_the_connection(make_rig, tally):
    from blendrig.viewer.live import MAX_EVENT_LINES, MAX_LINE

    rig = make_rig(nx=4, ny=3, K=3)
    stop, _ = _follow(_header(list(rig.names)) + [b"data: " + b"1" * (MAX_LINE + 10) + b"\n"], rig)
    tally("view hostile live", "cases")
    assert stop and "longer than" in stop
    stop, _ = _follow(_header(list(rig.names)) + [b"data: [1,\n"] * (MAX_EVENT_LINES + 5), rig)
    tally("view hostile live", "cases")
    assert stop and "more than 64 data lines" in stop
    tally("view hostile live", "refused", 2)


@pytest.mark.parametrize("frame", [
    {"frame": 0, "time": 0.0, "weights": [1e308, 0, 0]},
    {"frame": 0, "time": 0.0, "weights": [10**400, 0, 0]},
    {"frame": 0, "time": 1e308, "weights": [0, 0, 0]},
    {"frame": 10**400, "time": 0.0, "weights": [0, 0, 0]},
    {"frame": -1, "time": 0.0, "weights": [0, 0, 0]},
])
def test_out_of_range_live_values_are_skipped(make_rig, frame, tally):
    rig = make_rig(nx=4, ny=3, K=3)
    good = {"frame": 1, "time": 0.1, "weights": [0.5, 0, 0], "head": [1e308, 0, 0]}
    lines = _header(list(rig.names)) + [b"data: " + json.dumps(frame).encode() + b"\n", b"\n",
                                        b"data: " + json.dumps(good).encode() + b"\n", b"\n"]
    stop, sent = _follow(lines, rig)
    tally("view hostile live", "cases")
    assert stop is None
    assert "a bad event skipped" in sent[1]["message"], sent[1]
    live = sent[2]
    assert live["type"] == "live" and live["head"] is None  # a head of 1e308 is no head
    assert json.dumps(live, allow_nan=False)
    tally("view hostile live", "refused")
