"""`blendrig view` with bad input: a rig that does not load, a busy port, a bad port, an
animation for another rig, three.js not installed — one line on stderr, exit 2, before anything
is served; a viewer that runs prints its address, warns off loopback and stops on Ctrl-C; no
message a page (or anyone on the machine) sends makes the server fail otherwise than with an
error answer."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import urllib.request

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import blendrig
from blendrig import Animation

SUMMARY = "pose, pin, play and compare rigs in the browser (a local web server)"


@pytest.fixture(autouse=True)
def view_command(monkeypatch):
    """`view` in the command table (the lead registers it in blendrig/cli/__init__.py)."""
    from blendrig import cli

    monkeypatch.setitem(cli.COMMANDS, "view", ("view", SUMMARY))


@pytest.fixture
def inputs(tmp_path, make_rig):
    rig = make_rig(nx=6, ny=5, K=3, seed=2, units="cm")
    d = tmp_path
    (d / "corrupt.glb").write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 7)
    blendrig.save_weights(Animation(np.arange(3) / 30, np.zeros((3, 2)), ("nothing", "here")), d / "other.csv")
    blendrig.save_weights(Animation(np.arange(3) / 30, np.zeros((3, rig.K)), rig.names,
                                    channels={"LeftEyeYaw": np.full(3, 0.2)}), d / "eyes.csv")
    return {"d": d, "rig": blendrig.save(rig, d / "face.npz"), "glb": blendrig.save(rig, d / "face.glb")}


CASES = [
    (["{d}/corrupt.glb"], r"corrupt\.glb"),
    (["{rig}", "--animation", "{d}/other.csv"], r"other\.csv: .*match"),
    (["{rig}", "--port", "70000"], r"--port: must be 0\.\.65535"),
    (["{rig}", "--port", "http"], r"--port: must be an integer port"),
    (["{rig}", "--live", "ftp://127.0.0.1:9/stream"], r"--live must be an address like"),
    (["{d}/missing.glb"], r"missing\.glb"),
    (["{glb}", "--bind", "LeftEye=eye"], r"--bind needs --animation"),
    (["{glb}", "--animation", "{d}/eyes.csv", "--bind", "LeftEye"], r"--bind takes PART=NODE"),
    (["{glb}", "--animation", "{d}/eyes.csv", "--bind", "LeftEye=nope"], r"no node named 'nope'"),
    (["{glb}", "--animation", "{d}/eyes.csv", "--bind", "Nose=x"], r"'Nose' is no head or eye channel"),
    (["{rig}", "--animation", "{d}/eyes.csv", "--bind", "LeftEye=x"], r"RIG is not a glb/gltf"),
]


@pytest.mark.parametrize("argv,match", CASES, ids=[c[1][:30] for c in CASES])
def test_bad_input_is_one_line(argv, match, inputs, cli_run, contract, aiohttp_installed, monkeypatch):
    import re

    import blendrig.viewer.server as server

    monkeypatch.setattr(server, "vendor_missing", lambda root=None: [])  # three.js: its own case

    code, out, err = cli_run("view", *[a.format(**inputs) for a in argv], "--no-open")
    assert contract("view bad input", code, out, err) == 2
    assert re.search(match, err), err
    assert "serving on" not in out


@pytest.fixture
def aiohttp_installed(require):
    import importlib.util

    require(importlib.util.find_spec("aiohttp") is not None,
            "blendrig view needs aiohttp (the [view] extra: pip install -e '.[view]')")


def test_port_in_use(inputs, cli_run, contract, aiohttp_installed, monkeypatch):
    import blendrig.viewer.server as server

    monkeypatch.setattr(server, "vendor_missing", lambda root=None: [])
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, out, err = cli_run("view", inputs["rig"], "--port", port, "--no-open")
    assert contract("view bad input", code, out, err) == 2
    assert f"port {port} on 127.0.0.1 is in use" in err and "--port 0" in err


def test_three_js_missing_says_how(inputs, cli_run, contract, aiohttp_installed, monkeypatch):
    import blendrig.viewer.server as server

    monkeypatch.setattr(server, "vendor_missing", lambda root=None: ["vendor/three.bundle.js"])
    code, out, err = cli_run("view", inputs["rig"], "--no-open")
    assert contract("view bad input", code, out, err) == 2 and "make viewer" in err


RUN = """
import sys
from blendrig import cli
cli.COMMANDS["view"] = ("view", "view")
import blendrig.viewer.server as server
server.vendor_missing = lambda root=None: []
sys.exit(cli.main(sys.argv[1:]))
"""


def test_serves_on_another_loopback_address_and_stops_on_ctrl_c(inputs, aiohttp_installed):
    """A real run: the address on stdout at once, the page's data served, Ctrl-C ends it with
    status 0 and the JSON line. 127.0.0.2 is loopback (this machine only): no token, no warning
    (beyond loopback: tests/fault/test_view_network.py)."""
    proc = subprocess.Popen([sys.executable, "-c", RUN, "view", str(inputs["rig"]), "--port", "0", "--host",
                             "127.0.0.2", "--no-open", "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()
        assert line.startswith("serving on http://127.0.0.2:"), (line, proc.stderr.read() if proc.poll() else "")
        url = line.split()[2]
        with urllib.request.urlopen(url + "api/session", timeout=30) as r:
            assert json.loads(r.read())["rigs"][0]["names"] == ["t0", "t1", "t2"]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "warning" not in err and "token" not in url
    assert json.loads(out.strip().splitlines()[-1])["url"] == url


# --------------------------------------------------------------------------- messages
JSON = st.recursive(st.none() | st.booleans() | st.integers(-2**40, 2**40) | st.floats(allow_nan=False)
                    | st.text(max_size=8), lambda kids: st.lists(kids, max_size=6)
                    | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=20)
FIELDS = ("seq", "weights", "vertex_ids", "l2_scale", "positions", "rig", "name")


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_message_is_answered_or_refused(data, make_rig):
    from blendrig.viewer.protocol import TYPES, Client, handle
    from blendrig.viewer.session import Session

    client = Client(Session(make_rig(nx=4, ny=3, K=3)))
    for _ in range(data.draw(st.integers(1, 4))):
        msg = {"type": data.draw(st.sampled_from(TYPES + ("frob",)))}
        for key in data.draw(st.lists(st.sampled_from(FIELDS), max_size=5, unique=True)):
            good = {"weights": st.lists(st.floats(-2, 2), min_size=3, max_size=3),
                    "vertex_ids": st.lists(st.integers(-1, 12), min_size=1, max_size=3),
                    "positions": st.lists(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3), max_size=3)}
            msg[key] = data.draw(good[key] | JSON if key in good else JSON)
        try:
            answers = handle(client, msg)
        except blendrig.BlendrigError:
            continue
        assert all(isinstance(a, (dict, bytes)) for a in answers)
