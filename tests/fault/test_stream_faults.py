"""The capture's live stream against hostile clients (issue 27): a DNS-rebinding page (a foreign
``Host``) gets 421 and no frame; 200 half-open sockets hold neither the server's threads nor its
door (a real subscriber still gets in once they time out). Only loopback servers the test starts."""

from __future__ import annotations

import http.client
import socket
import threading
import time

import pytest

from blendrig.capture.stream import LiveStream


def _get(port: int, path: str, host: str | None, timeout: float = 5.0) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    conn.putrequest("GET", path, skip_host=True)
    if host is not None:
        conn.putheader("Host", host)
    conn.endheaders()
    resp = conn.getresponse()
    body = resp.read() if resp.status != 200 or path == "/" else resp.fp.readline()
    conn.close()
    return resp.status, body


FOREIGN = ["evil.example:{port}", "evil.example", "127.0.0.1.evil.example:{port}", "localhost:{other}",
           "127.0.0.1:{other}", "[::1]:{other}", "", "127.0.0.1:{port}:1", "10.0.0.1:{port}", "127.1:{port}"]


@pytest.mark.parametrize("host", FOREIGN + [None])
@pytest.mark.parametrize("path", ["/", "/stream"])
def test_a_foreign_host_header_is_refused(host, path, tally):
    with LiveStream(["jawOpen"]) as stream:
        h = None if host is None else host.format(port=stream.port, other=stream.port + 1)
        status, body = _get(stream.port, path, h)
        tally("stream foreign Host", "cases")
        assert status == 421, (h, status, body)
        assert b"jawOpen" not in body
        tally("stream foreign Host", "refused")


@pytest.mark.parametrize("host", ["127.0.0.1:{port}", "localhost:{port}", "LOCALHOST:{port}"])
def test_its_own_names_are_served(host):
    with LiveStream(["jawOpen"]) as stream:
        status, body = _get(stream.port, "/", host.format(port=stream.port))
    assert status == 200 and b"jawOpen" in body


def test_allow_hosts_adds_a_name():
    with LiveStream(["a"], allow_hosts=["studio.lan"]) as stream:
        assert _get(stream.port, "/", f"studio.lan:{stream.port}")[0] == 200
        assert _get(stream.port, "/", f"other.lan:{stream.port}")[0] == 421


def test_200_half_open_sockets_hold_no_threads_and_time_out(tally):
    with LiveStream(["a"], max_connections=8, timeout=1.0) as stream:
        before = threading.active_count()
        socks = []
        try:
            for _ in range(200):  # connected, never a request
                s = socket.create_connection(("127.0.0.1", stream.port), timeout=5)
                socks.append(s)
            time.sleep(0.3)
            tally("stream flood", "cases", 200)
            assert stream.connections <= 8
            assert threading.active_count() - before <= 8 + 1
            # the ones over the limit were closed by the server: a read sees the end at once
            closed = 0
            for s in socks[8:]:
                s.settimeout(2)
                try:
                    closed += s.recv(1) == b""
                except (ConnectionResetError, TimeoutError):
                    closed += 1
            assert closed == 192
            tally("stream flood", "refused", closed)
            # the half-open ones within the limit time out; then a subscriber is served again
            end = time.monotonic() + 5
            while stream.connections and time.monotonic() < end:
                time.sleep(0.05)
            assert stream.connections == 0
            status, body = _get(stream.port, "/stream", f"127.0.0.1:{stream.port}")
            assert status == 200 and body.startswith(b"event: header")
        finally:
            for s in socks:
                s.close()


def test_a_half_sent_request_times_out():
    with LiveStream(["a"], timeout=0.5) as stream:
        s = socket.create_connection(("127.0.0.1", stream.port), timeout=5)
        s.sendall(b"GET /stream HTTP/1.1\r\nHost: 127.0.0.1")  # never ends its headers
        t0 = time.monotonic()
        s.settimeout(5)
        assert s.recv(100) == b""  # closed by the server, not held
        assert time.monotonic() - t0 < 4
        s.close()


def test_bad_parameters_are_named():
    from blendrig.errors import BlendrigError

    for kw, match in (({"max_connections": 0}, "max_connections"), ({"timeout": -1}, "timeout"),
                      ({"host": 5}, "host")):
        with pytest.raises(BlendrigError, match=match):
            LiveStream(["a"], **kw)


@pytest.mark.parametrize("header,ok", [("127.0.0.1:8765", True), ("localhost:8765", True), ("LocalHost.:8765", True),
                                       ("[::1]:8765", False), ("127.0.0.1", False), ("127.0.0.1:08765", True),
                                       ("127.0.0.1:87650", False), ("127.0.0.1:+8765", False), ("127.0.0.1:", False),
                                       ("::1", False), ("[::1", False), ("[::1]x:8765", False), (None, False),
                                       ("a" * 400, False), ("evil.example:8765", False), ("127.0.0.1 :8765", False)])
def test_host_headers_are_parsed_strictly(header, ok):
    from blendrig._hosts import allowed_names, host_allowed

    assert host_allowed(header, allowed_names("127.0.0.1"), 8765) is ok


def test_ipv6_loopback_names():
    from blendrig._hosts import allowed_names, host_allowed

    names = allowed_names("::1")
    assert host_allowed("[::1]:9", names, 9) and host_allowed("localhost:9", names, 9)
    assert not host_allowed("[::2]:9", names, 9) and not host_allowed("127.0.0.1:9", names, 9)
    assert host_allowed("studio.lan:9", allowed_names("0.0.0.0", ["Studio.LAN"]), 9)
