"""VMC over OSC: ours → python-osc's server and python-osc's client → ours, exact to float32;
Unity's left-handed axes checked on planted rotations; malformed packets counted and skipped;
an unreachable receiver never stalls the sender; loopback by default."""

from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np
import pytest

try:
    import pythonosc  # noqa: F401
except ImportError:  # under CI=true a missing extra fails (conftest's rule), locally it skips
    if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
        raise
    pytest.skip("python-osc (the [live] extra) is not installed", allow_module_level=True)

from pythonosc import dispatcher as osc_dispatcher  # noqa: E402
from pythonosc import osc_server, udp_client  # noqa: E402

from blendrig.capture.vmc import (BONES, ExpressionMap, VmcReceiver, VmcSender, angles_from_unity,  # noqa: E402
                                  unity_quaternions)
from blendrig.names import ARKIT_NAMES  # noqa: E402


class OscCollector:
    """python-osc's own UDP server on a free loopback port, keeping every message in order."""

    def __init__(self):
        self.messages = []
        d = osc_dispatcher.Dispatcher()
        d.set_default_handler(lambda address, *args: self.messages.append((address, args)))
        self.server = osc_server.ThreadingOSCUDPServer(("127.0.0.1", 0), d)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def wait_for(self, address, n=1, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if sum(a == address for a, _ in self.messages) >= n:
                return
            time.sleep(0.01)
        raise AssertionError(f"{address} x{n} never came; got {len(self.messages)} messages")

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def _unity_euler(x, y, z):
    """Unity's Quaternion.Euler(x, y, z) (radians here): z first, then x, then y, as
    (x, y, z, w) — written from Unity's documentation, independently of blendrig."""
    def mul(a, b):
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)

    qx = (np.sin(x / 2), 0.0, 0.0, np.cos(x / 2))
    qy = (0.0, np.sin(y / 2), 0.0, np.cos(y / 2))
    qz = (0.0, 0.0, np.sin(z / 2), np.cos(z / 2))
    q = np.array(mul(mul(qy, qx), qz))
    return q if q[3] >= 0 else -q


def _rotate(q, v):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).apply(v)


def test_unity_axes_on_planted_rotations():
    # yaw + turns the face to the subject's (the avatar's) right: +x in Unity
    q = unity_quaternions([0.4], [0.0], [0.0])[0]
    fwd = _rotate(q, [0, 0, 1])
    assert fwd[0] > 0.38 and abs(fwd[1]) < 1e-12
    # pitch + looks down: forward goes to -y
    q = unity_quaternions([0.0], [0.3], [0.0])[0]
    assert _rotate(q, [0, 0, 1])[1] < -0.29
    # roll + lowers the subject's left side: Unity's left is -x
    q = unity_quaternions([0.0], [0.0], [0.25])[0]
    assert _rotate(q, [-1, 0, 0])[1] < -0.24
    # and a mixed rotation is exactly Unity's Euler(pitch, yaw, roll)
    rng = np.random.default_rng(3)
    for yaw, pitch, roll in rng.uniform(-0.7, 0.7, (20, 3)):
        got = unity_quaternions([yaw], [pitch], [roll])[0]
        np.testing.assert_allclose(got, _unity_euler(pitch, yaw, roll), atol=1e-12)
        back = angles_from_unity(got[None])
        np.testing.assert_allclose([b[0] for b in back], [yaw, pitch, roll], atol=1e-12)


def test_ours_to_python_osc_exact_to_float32():
    names = ("jawOpen", "eyeBlinkLeft", "eyeBlink_R", "browInnerUp_L", "browInnerUp_R", "custom")
    col = OscCollector()
    try:
        s = VmcSender(names, port=col.port)
        w = np.array([0.123456789, 0.5, 0.25, 0.3, 0.5, 0.9])
        s.publish(0, 1.5, w, (0.1, -0.2, 0.3))
        col.wait_for("/VMC/Ext/Blend/Apply")
        s.close()
    finally:
        col.close()
    msgs = col.messages
    vals = {a[0]: a[1] for m, a in msgs if m == "/VMC/Ext/Blend/Val"}
    assert vals == {"jawOpen": np.float32(0.123456789), "eyeBlinkLeft": np.float32(0.5),
                    "eyeBlinkRight": np.float32(0.25), "browInnerUp": np.float32(0.4)}
    assert s.map.left_out == ("custom",)
    order = [m for m, _ in msgs]
    assert order[-1] == "/VMC/Ext/Blend/Apply"
    assert order.index("/VMC/Ext/Blend/Apply") > max(i for i, m in enumerate(order) if m == "/VMC/Ext/Blend/Val")
    bones = {a[0]: np.array(a[1:]) for m, a in msgs if m == "/VMC/Ext/Bone/Pos"}
    assert set(bones) == set(BONES)
    want = unity_quaternions([0.1], [-0.2], [0.3])[0].astype(np.float32)
    np.testing.assert_array_equal(bones["Head"][3:].astype(np.float32), want)
    assert [a for m, a in msgs if m == "/VMC/Ext/T"] == [(np.float32(1.5),)]


def test_python_osc_to_ours_exact_to_float32():
    r = VmcReceiver(port=0)
    try:
        c = udp_client.SimpleUDPClient("127.0.0.1", r.port)
        rng = np.random.default_rng(0)
        sent = []
        q = unity_quaternions([0.2], [0.1], [-0.05])[0]
        for i in range(5):
            v = rng.uniform(0, 1, 3)
            sent.append(v)
            for n, x in zip(("jawOpen", "mouthSmileLeft", "A"), v):
                c.send_message("/VMC/Ext/Blend/Val", [n, float(x)])
            c.send_message("/VMC/Ext/Bone/Pos", ["Head", 0.0, 0.0, 0.0, *map(float, q)])
            c.send_message("/VMC/Ext/Bone/Pos", ["Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0])
            c.send_message("/VMC/Ext/Blend/Apply", [])
        got = r.collect(5, timeout=5)
    finally:
        r.close()
    assert len(got) == 5
    for fr, v in zip(got, sent):
        assert [fr.values[n] for n in ("jawOpen", "mouthSmileLeft", "A")] == list(v.astype(np.float32))
        assert abs(fr.channels["HeadYaw"] - 0.2) < 1e-6 and abs(fr.channels["HeadRoll"] + 0.05) < 1e-6
    assert r.malformed == 0


def test_malformed_packets_are_counted_and_skipped():
    from pythonosc.osc_message_builder import OscMessageBuilder

    def msg(address, *args):
        b = OscMessageBuilder(address=address)
        for a in args:
            b.add_arg(a)
        return b.build().dgram

    good = msg("/VMC/Ext/Blend/Val", "jawOpen", 0.5)
    bad = [
        good[:-3],                                              # truncated
        b"\x00\x01garbage",                                     # not OSC at all
        msg("/VMC/Ext/Blend/Val", 3, 0.5),                      # the name is not a string
        msg("/VMC/Ext/Blend/Val", "jawOpen", "half"),           # the value is not a number
        msg("/VMC/Ext/Blend/Val", "jawOpen", float("nan")),     # NaN
        msg("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.0),             # too few arguments
        msg("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # a quaternion of no length
        b"/VMC/Ext/Blend/Val\x00\x00,sb\x00jawOpen\x00\x7f\xff\xff\xffabcd",  # a blob of a huge size
    ]
    r = VmcReceiver(port=0)
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for d in bad:
            s.sendto(d, ("127.0.0.1", r.port))
        s.sendto(good, ("127.0.0.1", r.port))
        s.sendto(msg("/VMC/Ext/Blend/Apply"), ("127.0.0.1", r.port))
        s.close()
        frames = r.collect(1, timeout=5)
    finally:
        r.close()
    assert r.malformed == len(bad)
    assert len(frames) == 1 and frames[0].values == {"jawOpen": 0.5}


def test_unreachable_receiver_never_stalls_or_raises():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there now: the kernel answers "port unreachable"
    s = VmcSender(ARKIT_NAMES, port=port)
    assert s._udp._sock.gettimeout() == 0.0  # non-blocking: a send never waits
    w = np.full(len(ARKIT_NAMES), 0.5)
    for i in range(50):
        s.publish(i, i / 30, w, (0.0, 0.0, 0.0))
    c = s.counts()
    s.close()
    assert c["frames"] == 50 and c["sent"] + c["errors"] + c["dropped"] == 50


def test_loopback_by_default_and_another_address_warns_once():
    lines = []
    s = VmcSender(("jawOpen",), port=39539, warn=lines.append)
    assert s.address == "127.0.0.1:39539" and lines == []
    s.close()
    s = VmcSender(("jawOpen",), host="192.0.2.1", port=39539, warn=lines.append)  # TEST-NET-1
    s.publish(0, 0.0, [0.5])
    s.publish(1, 0.1, [0.5])
    s.close()
    assert len(lines) == 1 and "192.0.2.1" in lines[0]
    r = VmcReceiver(port=0)
    assert r.host == "127.0.0.1"
    r.close()


def test_vrm_preset_names():
    names = ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft", "mouthSmileRight", "browDownLeft")
    w = np.array([0.7, 1.0, 0.2, 0.4, 0.6, 0.3])
    m = ExpressionMap(names, "vrm")
    got = dict(zip(m.out_names, m.values(w)))
    assert got == pytest.approx({"aa": 0.7, "blinkLeft": 1.0, "blinkRight": 0.2, "happy": 0.5, "angry": 0.3})
    m0 = ExpressionMap(names, "vrm0")
    assert dict(zip(m0.out_names, m0.values(w))) == pytest.approx(
        {"A": 0.7, "Blink_L": 1.0, "Blink_R": 0.2, "Joy": 0.5, "Angry": 0.3})
    with pytest.raises(ValueError, match="names must be one of"):
        ExpressionMap(names, "vrm2")
