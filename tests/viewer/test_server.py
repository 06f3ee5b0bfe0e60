"""The viewer's server over real sockets (no browser): only its own assets, the Host and Origin
checks, size limits, bad messages answered, a closed socket or a busy port handled."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

import blendrig
from blendrig.viewer import Session
from blendrig.viewer.server import MAX_MESSAGE, serve_in_thread


@pytest.fixture
def server(make_rig, aiohttp_module):
    srv = serve_in_thread(Session(make_rig(nx=6, ny=5, K=4, seed=2, units="cm")))
    yield srv
    srv.close()


def _run(coro):
    # a thread of its own: a Playwright page elsewhere in the session may hold this thread's loop
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result()


async def _get(url, **headers):
    import aiohttp

    async with aiohttp.ClientSession() as s:
        async with s.get(url, headers=headers) as r:
            return r.status, await r.read(), r.headers


def test_serves_only_its_own_assets(server):
    base = server.url
    status, body, headers = _run(_get(base + "static/app.js"))
    assert status == 200 and b"blendrig" in body and "default-src 'self'" in headers["Content-Security-Policy"]
    for path in ("static/../session.py", "static/%2e%2e/server.py", "static/vendor/../../session.py",
                 "static//etc/passwd", "etc/passwd", "static/session.py"):
        assert _run(_get(base + path))[0] == 404, path
    status, body, _ = _run(_get(base + "api/session"))
    desc = json.loads(body)
    assert status == 200 and desc["rigs"][0]["names"] == ["t0", "t1", "t2", "t3"]
    status, body, _ = _run(_get(base + "api/rig/0.bin"))
    assert status == 200 and len(body) > 4 * 30 * 3 * 5
    assert _run(_get(base + "api/rig/1.bin"))[0] == 404
    assert _run(_get(base + "api/animation.bin"))[0] == 400  # no --animation: said, not crashed


def test_host_header_must_name_this_server(server):
    port = server.url.rsplit(":", 1)[1].strip("/")
    assert _run(_get(server.url + "api/session", Host=f"evil.example:{port}"))[0] == 421
    assert _run(_get(server.url + "api/session", Host=f"localhost:{port}"))[0] == 200


async def _socket_session(url, steps, origin=None):
    import aiohttp

    out = []
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url + "ws", origin=origin, max_msg_size=0) as ws:
            for step in steps:
                if isinstance(step, bytes):
                    await ws.send_bytes(step)
                else:
                    await ws.send_str(step)
                msg = await ws.receive(timeout=20)
                out.append(msg.data if msg.type == aiohttp.WSMsgType.TEXT else (msg.type, ws.close_code))
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
    return out


def test_bad_messages_get_errors_and_the_socket_stays(server):
    steps = ["{not json", '{"type": "ping", "seq": NaN}', json.dumps([1]), b"\x00\x01",
             json.dumps({"type": "drag", "seq": 3, "positions": [[0, 0, 0]]}),
             json.dumps({"type": "pin", "seq": 4, "weights": [0] * 4, "vertex_ids": [2]}),
             json.dumps({"type": "ping", "seq": 5})]
    answers = [json.loads(a) for a in _run(_socket_session(server.url, steps))]
    assert [a["type"] for a in answers] == ["error"] * 5 + ["pinned", "pong"]
    assert "not a JSON message" in answers[0]["message"] and "NaN" in answers[1]["message"]
    assert "binary" in answers[3]["message"] and answers[4]["seq"] == 3
    # the library's refusal as it is (a BlendrigError is a ValueError: not called bad JSON)
    assert answers[4]["message"].startswith("drag before pin")


def test_huge_message_closes_that_socket_only(server):
    import aiohttp

    huge = json.dumps({"type": "ping", "pad": "x" * (MAX_MESSAGE + 10)})
    [(kind, code)] = _run(_socket_session(server.url, [huge]))
    assert kind in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING) and code == 1009
    assert json.loads(_run(_socket_session(server.url, ['{"type": "ping", "seq": 1}']))[0])["type"] == "pong"


def test_socket_from_another_site_is_refused(server):
    import aiohttp

    with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
        _run(_socket_session(server.url, ["{}"], origin="http://evil.example"))
    assert exc.value.status == 403


def test_closed_socket_mid_drag(server):
    import aiohttp

    async def drop():
        async with aiohttp.ClientSession() as s:
            ws = await s.ws_connect(server.url + "ws")
            await ws.send_str(json.dumps({"type": "pin", "seq": 1, "weights": [0] * 4, "vertex_ids": [1, 2]}))
            await ws.receive(timeout=20)
            await ws.send_str(json.dumps({"type": "drag", "seq": 2, "positions": [[0, 0, 1], [0, 0, 0]]}))
            await ws.close()  # the tab closes before the answer arrives

    _run(drop())
    assert json.loads(_run(_socket_session(server.url, ['{"type": "ping", "seq": 7}']))[0])["seq"] == 7


def test_export_over_http(server, tmp_path):
    import aiohttp

    async def post(body):
        async with aiohttp.ClientSession() as s:
            async with s.post(server.url + "api/export", data=body, headers={"Content-Type": "application/json"}) as r:
                return r.status, await r.read(), r.headers

    status, data, headers = _run(post(json.dumps({"what": "pose", "format": "csv", "frames": [[0.5, 0, 0, 1]]})))
    assert status == 200 and 'filename="pose.csv"' in headers["Content-Disposition"]
    (tmp_path / "pose.csv").write_bytes(data)
    np.testing.assert_allclose(blendrig.load_weights(tmp_path / "pose.csv").weights, [[0.5, 0, 0, 1]])
    status, data, _ = _run(post(json.dumps({"what": "pose", "format": "csv", "frames": [[0.5, 0]]})))
    assert status == 400 and "frames[0] must be a list of 4 numbers; got 2" in json.loads(data)["error"]
    assert _run(post("[" * 100_000))[0] == 400
    assert _run(post("x" * (33 << 20)))[0] == 413


def test_port_in_use_is_one_clear_error(server, make_rig):
    port = int(server.url.rsplit(":", 1)[1].strip("/"))
    with pytest.raises(blendrig.BlendrigError, match=rf"port {port} on 127\.0\.0\.1 is in use .*--port 0 for a free one"):
        serve_in_thread(Session(make_rig()), port=port)


def test_three_is_revalidated_not_refetched(server, require):
    """three.js is cacheable with a check (ETag + no-cache: a reload uses V8's code cache);
    the page's own files and the rig's data are never stored."""
    from blendrig.viewer.server import vendor_missing

    require(not vendor_missing(), "three.js is not installed (`make viewer`)")
    status, body, headers = _run(_get(server.url + "static/vendor/three.bundle.js"))
    assert status == 200 and len(body) > 1000 and headers["Cache-Control"] == "no-cache"
    tag = headers["ETag"]
    status, body, again = _run(_get(server.url + "static/vendor/three.bundle.js", **{"If-None-Match": tag}))
    assert status == 304 and body == b"" and again["ETag"] == tag
    assert _run(_get(server.url + "static/vendor/three.bundle.js", **{"If-None-Match": '"other"'}))[0] == 200
    for path in ("static/app.js", "api/rig/0.bin"):
        assert _run(_get(server.url + path))[2]["Cache-Control"] == "no-store", path


def test_without_a_port_the_next_free_one(make_rig, aiohttp_module):
    """`blendrig view` without --port takes 8765 or the next free port (a capture streaming on
    8765, as README's recipe has it, or a second viewer, does not stop it); all taken is one
    clear error."""
    import socket

    from blendrig.viewer.server import PortInUse, start_first_free

    with socket.socket() as busy, socket.socket() as free:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        free.bind(("127.0.0.1", 0))
        taken, spare = busy.getsockname()[1], free.getsockname()[1]
        free.close()  # a port that was free a moment ago

        async def go(ports):
            server = await start_first_free(Session(make_rig()), "127.0.0.1", ports)
            await server.stop()
            return server.port

        assert _run(go([taken, spare])) == spare
        with pytest.raises(PortInUse, match=rf"ports {taken}-{taken} on 127\.0\.0\.1 are all in use; give --port 0"):
            _run(go([taken]))


def test_without_three_the_page_says_how_to_install_it(server, monkeypatch):
    """No three.js beside the viewer: the index is the report shell's page, 503, naming what is
    missing and the command that installs it."""
    import blendrig.viewer.server as srv_module

    monkeypatch.setattr(srv_module, "vendor_missing", lambda root=None: ["three.bundle.js"])
    status, body, headers = _run(_get(server.url))
    text = body.decode("utf-8")
    assert status == 503 and headers["Content-Type"].startswith("text/html")
    assert text.startswith("<!doctype html>") and "<title>blendrig view</title>" in text
    assert "three.bundle.js missing" in text and "make viewer" in text
