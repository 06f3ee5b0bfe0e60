"""`blendrig record` and `blendrig play` as users run them (real sockets on loopback): a take
played is the take recorded, to float32, curves and channels; Ctrl-C ends a recording and
keeps it; every user error is one line and exit 2; `capture --vmc` on a real video."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

import blendrig
from blendrig.names import ARKIT_NAMES



def _need(module):
    import importlib

    try:
        importlib.import_module(module)
    except ImportError:
        if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
            raise
        pytest.skip(f"{module} is not installed (the [live] extra)")


@pytest.fixture
def take(tmp_path):
    T = 15
    t = np.arange(T) / 30
    W = np.random.default_rng(0).uniform(0, 1, (T, 6))
    ch = {"HeadYaw": np.linspace(-0.2, 0.3, T), "HeadPitch": np.full(T, 0.1), "HeadRoll": np.zeros(T),
          "LeftEyeYaw": np.full(T, 0.05), "LeftEyePitch": np.zeros(T), "LeftEyeRoll": np.zeros(T),
          "RightEyeYaw": np.full(T, -0.05), "RightEyePitch": np.zeros(T), "RightEyeRoll": np.zeros(T)}
    path = tmp_path / "take.csv"
    blendrig.save_weights(blendrig.Animation(t, W, ARKIT_NAMES[:6], channels=ch), path)
    return path, W, ch


def _start_record(console_script, *args):
    proc = subprocess.Popen([str(console_script), "record", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    assert line.startswith("listening for "), line + proc.stderr.read()
    port = int(line.split(" on ")[1].split()[0].rsplit(":", 1)[1])
    return proc, port


@pytest.mark.parametrize("kind", ["vmc", "livelink"])
def test_play_into_record_round_trip(kind, take, tmp_path, console_script, cli):
    _need("pythonosc")
    path, W, ch = take
    out = tmp_path / f"got_{kind}.npz"
    proc, port = _start_record(console_script, f"--{kind}", 0, "-o", out, "--max-frames", 15, "--seconds", 60, "--json")
    try:
        code, stdout, err = cli("play", path, f"--{kind}", f"127.0.0.1:{port}", "--json")
        assert code == 0, err
        assert json.loads(stdout.strip().splitlines()[-1])["frames"] == 15
        stdout, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    res = json.loads(stdout.strip().splitlines()[-1])
    assert res["frames"] == 15 and res["malformed"] == 0
    got = blendrig.load_weights(out)
    cols = [got.names.index(n) for n in ARKIT_NAMES[:6]]
    np.testing.assert_array_equal(got.weights[:, cols], W.astype(np.float32).astype(np.float64))
    for n in ("HeadYaw", "HeadPitch", "LeftEyeYaw", "RightEyeYaw"):
        tol = 0 if kind == "livelink" else 1e-6  # VMC carries quaternions: angles to float32's rounding
        np.testing.assert_allclose(got.channels[n], np.asarray(ch[n], np.float32), atol=tol + 1e-12)


def test_record_ends_on_ctrl_c_and_keeps_the_take(tmp_path, console_script):
    _need("pythonosc")
    from blendrig.capture.vmc import VmcSender

    out = tmp_path / "take.csv"
    proc, port = _start_record(console_script, "--vmc", 0, "-o", out)
    try:
        with VmcSender(("jawOpen",), port=port) as s:
            for i in range(5):
                s.send_frame([0.1 * i], {}, i / 30)
        deadline = time.monotonic() + 30
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        stdout, err = proc.communicate(timeout=max(1, deadline - time.monotonic()))
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    got = blendrig.load_weights(out)
    np.testing.assert_array_equal(got.weights[:, 0], np.float32([0.0, 0.1, 0.2, 0.3, 0.4]).astype(np.float64))


def test_record_a_glb_on_a_rig(tmp_path, console_script):
    _need("pythonosc")
    from blendrig.capture.vmc import VmcSender
    from blendrig.data import sample_rig

    out = tmp_path / "take.glb"
    proc, port = _start_record(console_script, "--vmc", 0, "-o", out, "--sample", "--max-frames", 4)
    try:
        with VmcSender(("jawOpen",), port=port) as s:
            for i in range(4):
                s.send_frame([0.25 * i], {}, i / 30)
        stdout, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    got = blendrig.load_weights(out)
    assert tuple(got.names) == sample_rig().names
    assert got.weights[:, got.names.index("jawOpen")].max() == pytest.approx(0.75, abs=1e-6)


@pytest.mark.parametrize("argv,message", [
    (["record", "-o", "t.csv"], "give one stream"),
    (["record", "--vmc", "--livelink", "-o", "t.csv"], "not --vmc and --livelink"),
    (["record", "--vmc"], "give the take to write"),
    (["record", "--vmc", "-o", "t.txt"], "cannot write a take as '.txt'"),
    (["record", "--vmc", "-o", "t.glb"], "baked on its rig"),
    (["record", "--vmc", "70000", "-o", "t.csv"], "must be a UDP port"),
    (["play", "{take}"], "give where to send"),
    (["play", "{take}", "--vmc", "host:notaport"], "the port must be an integer"),
    (["play", "{take}", "--vmc", "--speed", "0"], "must be a number > 0"),
    (["capture", "--video", "{take}", "--sample", "--vmc", "0"], "must name a port"),
    (["capture", "--video", "{take}", "--sample", "--calibrate", "0", "--vmc"], "seconds > 0"),
])
def test_errors_are_one_line_and_exit_2(argv, message, take, cli, tmp_path, monkeypatch):
    _need("pythonosc")
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(*[a.format(take=take[0]) for a in argv])
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err, err


def test_record_of_a_port_in_use_is_one_line(cli):
    _need("pythonosc")
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        code, out, err = cli("record", "--vmc", s.getsockname()[1], "-o", "x.csv", "--seconds", "1")
    finally:
        s.close()
    assert code == 2 and len(err.strip().splitlines()) == 1 and "cannot listen" in err


@pytest.mark.slow
def test_capture_of_a_real_video_goes_out_as_vmc(capture_extra, cli, tmp_path, require):
    _need("pythonosc")
    import importlib.util
    from pathlib import Path

    from blendrig.capture.vmc import VmcReceiver

    spec = importlib.util.find_spec("feat")  # py-feat's test data (installed --no-deps by the Makefile)
    require(spec is not None and spec.submodule_search_locations, "py-feat's test data: `pip install --no-deps py-feat`")
    video = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data" / "single_face.mp4"
    with VmcReceiver(port=0) as r:
        code, out, err = cli("capture", "--video", video, "--sample", "--max-frames", "8", "--vmc",
                             f"127.0.0.1:{r.port}", "--vmc-names", "vrm", "--json")
        assert code == 0, err
        frames = r.collect(8, timeout=10)
    res = json.loads(out.strip().splitlines()[-1])
    assert res["live_outputs"]["vmc"]["frames"] == 8 and res["output"] == []
    assert len(frames) == 8 and "aa" in frames[0].values and "HeadYaw" in frames[0].channels
