"""`blendrig view --host 0.0.0.0` (issue 27): beyond loopback the Host check stays (the machine's
own names and addresses, plus --allow-host), every request and WebSocket needs the session's
token (in the printed address, then a cookie), and the warning names web pages as a risk.

The server listens on every address, so it runs in a private network namespace this test
creates (root: ``ip netns add``), holding only loopback and one planted address, 10.213.7.1;
the client runs there too. Nothing is reachable from outside it. Without root or ``ip`` the test
skips locally and fails under CI=true."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest

import blendrig

ADDRESS = "10.213.7.1"
RUN = """
import sys
from blendrig import cli
cli.COMMANDS["view"] = ("view", "view")
import blendrig.viewer.server as server
server.vendor_missing = lambda root=None: []
sys.exit(cli.main(sys.argv[1:]))
"""

# the client, run inside the namespace: each case is (name, method, path, headers, body);
# prints {name: [status, set-cookie]} (a WebSocket case: the handshake's status, then a ping's answer)
CLIENT = r"""
import base64, http.client, json, os, socket, sys
port, cases = int(sys.argv[1]), json.loads(sys.argv[2])
out = {}
for name, method, path, headers, body in cases:
    if method == "WS":
        s = socket.create_connection((sys.argv[3], port), timeout=10)
        key = base64.b64encode(os.urandom(16)).decode()
        head = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
        s.sendall((f"GET {path} HTTP/1.1\r\n{head}Upgrade: websocket\r\nConnection: Upgrade\r\n"
                   f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        resp = b""
        while b"\r\n\r\n" not in resp:
            chunk = s.recv(4096)
            if not chunk:
                break
            resp += chunk
        status = int(resp.split(b" ", 2)[1])
        answer = None
        if status == 101:
            msg = json.dumps({"type": "ping", "seq": 5}).encode()
            mask = os.urandom(4)
            s.sendall(bytes([0x81, 0x80 | len(msg)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(msg)))
            data = resp.split(b"\r\n\r\n", 1)[1]
            while len(data) < 2 or len(data) < 2 + (data[1] & 0x7F):
                data += s.recv(4096)
            answer = json.loads(data[2:2 + (data[1] & 0x7F)])["type"]
        s.close()
        out[name] = [status, answer]
        continue
    c = http.client.HTTPConnection(sys.argv[3], port, timeout=10)
    c.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
    for k, v in headers.items():
        c.putheader(k, v)
    data = body.encode() if body is not None else None
    if data is not None:
        c.putheader("Content-Length", str(len(data)))
    c.endheaders(data)
    r = c.getresponse()
    r.read()
    out[name] = [r.status, r.getheader("Set-Cookie")]
    c.close()
print(json.dumps(out))
"""


@pytest.fixture
def netns(require):
    """A private network namespace with loopback up and ADDRESS on it; deleted after."""
    require(os.geteuid() == 0 and shutil.which("ip") is not None,
            "the --host beyond loopback test makes a network namespace: it needs root and iproute2's ip")
    name = f"blendrig-view-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    require(made.returncode == 0, f"cannot create a network namespace: {made.stderr.strip()}")
    try:
        for cmd in (["ip", "link", "set", "lo", "up"], ["ip", "addr", "add", f"{ADDRESS}/32", "dev", "lo"]):
            subprocess.run(["ip", "netns", "exec", name, *cmd], check=True, capture_output=True)
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


@pytest.fixture
def rig_file(tmp_path, make_rig):
    return blendrig.save(make_rig(nx=5, ny=4, K=3, seed=1), tmp_path / "face.npz")


def _in_ns(ns, *argv, **kw):
    return ["ip", "netns", "exec", ns, *argv]


def test_beyond_loopback_needs_its_names_and_its_token(netns, rig_file, tally, require):
    import importlib.util

    require(importlib.util.find_spec("aiohttp") is not None, "blendrig view needs aiohttp (the [view] extra)")
    proc = subprocess.Popen(_in_ns(netns, sys.executable, "-c", RUN, "view", str(rig_file), "--host", "0.0.0.0",
                                   "--port", "0", "--no-open", "--allow-host", "studio.lan", "--json"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()
        assert line.startswith("serving on http://0.0.0.0:") and "?token=" in line, (line, proc.poll())
        url = line.split()[2]
        port = int(url.split(":")[2].split("/")[0])
        token = url.split("?token=")[1]
        assert len(token) >= 24
        here = f"{ADDRESS}:{port}"
        cookie = f"blendrig_token_{port}={token}"
        cases = [
            # name, method, path, headers, body
            ("no token", "GET", "/", {"Host": here}, None),
            ("no token api", "GET", "/api/session", {"Host": here}, None),
            ("wrong token", "GET", "/api/session?token=" + "x" * len(token), {"Host": here}, None),
            ("token", "GET", f"/api/session?token={token}", {"Host": here}, None),
            ("cookie", "GET", "/api/rig/0.bin", {"Host": here, "Cookie": cookie}, None),
            ("cookie of another viewer", "GET", "/api/session", {"Host": here, "Cookie": f"blendrig_token={token}"}, None),
            ("cookie of another value", "GET", "/api/session", {"Host": here, "Cookie": f"blendrig_token_{port}=abc"}, None),
            ("rebinding page with the token", "GET", f"/api/session?token={token}", {"Host": f"evil.example:{port}"}, None),
            ("rebinding page, cookie", "GET", "/api/session", {"Host": f"evil.example:{port}", "Cookie": cookie}, None),
            ("another port", "GET", f"/api/session?token={token}", {"Host": f"{ADDRESS}:{port + 1}"}, None),
            ("loopback name", "GET", f"/api/session?token={token}", {"Host": f"localhost:{port}"}, None),
            ("--allow-host", "GET", f"/api/session?token={token}", {"Host": f"studio.lan:{port}"}, None),
            ("not allowed", "GET", f"/api/session?token={token}", {"Host": f"other.lan:{port}"}, None),
            ("ws no token", "WS", "/ws", {"Host": here}, None),
            ("ws foreign host", "WS", f"/ws?token={token}", {"Host": f"evil.example:{port}"}, None),
            ("ws cookie", "WS", "/ws", {"Host": here, "Cookie": cookie, "Origin": f"http://{here}"}, None),
            ("export no token", "POST", "/api/export", {"Host": here, "Content-Type": "application/json"},
             '{"what": "rig", "format": "npz"}'),
            ("export foreign page", "POST", "/api/export", {"Host": here, "Cookie": cookie, "Origin": "http://evil.example",
                                                              "Content-Type": "application/json"}, '{"what": "rig", "format": "npz"}'),
            ("export text/plain", "POST", "/api/export", {"Host": here, "Cookie": cookie, "Content-Type": "text/plain"},
             '{"what": "rig", "format": "npz"}'),
            ("export", "POST", "/api/export", {"Host": here, "Cookie": cookie, "Origin": f"http://{here}",
                                               "Content-Type": "application/json"}, '{"what": "rig", "format": "npz"}'),
        ]
        res = subprocess.run(_in_ns(netns, sys.executable, "-c", CLIENT, str(port), json.dumps(cases), ADDRESS),
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        got = json.loads(res.stdout)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    want = {"no token": 403, "no token api": 403, "wrong token": 403, "token": 200, "cookie": 200,
            "cookie of another value": 403, "cookie of another viewer": 403, "rebinding page with the token": 421, "rebinding page, cookie": 421,
            "another port": 421, "loopback name": 200, "--allow-host": 200, "not allowed": 421,
            "ws no token": 403, "ws foreign host": 421, "ws cookie": 101, "export no token": 403,
            "export foreign page": 403, "export text/plain": 415, "export": 200}
    for name, status in want.items():
        tally("view beyond loopback", "cases")
        assert got[name][0] == status, (name, got[name], status)
        tally("view beyond loopback", "refused" if status >= 400 else "exit0")
    set_cookie = got["token"][1]
    assert f"blendrig_token_{port}={token}" in set_cookie and "HttpOnly" in set_cookie and "SameSite=Strict" in set_cookie
    assert got["ws cookie"][1] == "pong"
    assert proc.returncode == 0, err
    assert "warning: listening on 0.0.0.0" in err and "web page" in err
    assert "Traceback" not in err
    assert json.loads(out.strip().splitlines()[-1])["url"] == url


def test_allow_host_is_for_beyond_loopback(rig_file, cli_run, contract, monkeypatch):
    import blendrig.viewer.server as server
    from blendrig import cli

    monkeypatch.setitem(cli.COMMANDS, "view", ("view", "view"))
    monkeypatch.setattr(server, "vendor_missing", lambda root=None: [])
    code, out, err = cli_run("view", rig_file, "--allow-host", "studio.lan", "--no-open", "--port", "0")
    assert contract("view bad input", code, out, err) == 2 and "--allow-host is for --host beyond loopback" in err
    code, out, err = cli_run("view", rig_file, "--host", "0.0.0.0", "--allow-host", "bad host!", "--no-open",
                             "--port", "0")
    assert contract("view bad input", code, out, err) == 2 and "--allow-host must be a host name" in err
