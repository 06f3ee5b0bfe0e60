"""Live Link Face over UDP against an independent codec (pylivelinkface): ours decodes what it
sends and it decodes what we send, value for value to float32; a socket round trip; malformed
packets counted and skipped."""

from __future__ import annotations

import os
import socket
import struct
import time

import numpy as np
import pytest

try:
    import pylivelinkface as pll
except ImportError:  # under CI=true a missing extra fails (conftest's rule), locally it skips
    if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
        raise
    pytest.skip("pylivelinkface (the [dev] extra) is not installed", allow_module_level=True)

from blendrig.capture.livelink import (COUNT, VALUE_NAMES, LiveLinkReceiver, LiveLinkSender,  # noqa: E402
                                       decode_packet, encode_packet)
from blendrig.errors import BlendrigError  # noqa: E402
from blendrig.names import ARKIT_NAMES  # noqa: E402


def test_value_names_are_the_apps_order():
    assert [n.lower() for n in VALUE_NAMES] == [m.name.lower() for m in pll.FaceBlendShape]


def test_ours_decoded_by_pylivelinkface():
    v = np.random.default_rng(0).uniform(-1, 1, COUNT)
    data = encode_packet(v, subject="Alex", frame=1234, sub_frame=0.25, fps=60)
    ok, face = pll.PyLiveLinkFace.decode(data)
    assert ok and face.name == "Alex" and face.fps == 60 and face._frames == 1234
    assert face._sub_frame == np.float32(0.25)
    np.testing.assert_array_equal(np.asarray(face._blend_shapes, np.float32), v.astype(np.float32))


def test_pylivelinkface_decoded_by_ours():
    face = pll.PyLiveLinkFace(name="iPhone", fps=30)
    v = np.random.default_rng(1).uniform(0, 1, COUNT)
    for s, x in zip(pll.FaceBlendShape, v):
        face.set_blendshape(s, float(x), no_filter=True)
    p = decode_packet(face.encode())
    assert p.subject == "iPhone" and p.fps == 30 and p.device_id == face.uuid and p.version == 6
    np.testing.assert_array_equal(p.values, v.astype(np.float32))


def test_sender_to_receiver_on_a_socket():
    names = ARKIT_NAMES[:10] + ("browInnerUp_L", "browInnerUp_R")
    r = LiveLinkReceiver(port=0)
    try:
        s = LiveLinkSender(names, port=r.port, subject="take")
        rng = np.random.default_rng(2)
        W = rng.uniform(0, 1, (6, len(names)))
        for i, w in enumerate(W):
            s.publish(i, i / 30, w, (0.1 * i, -0.05, 0.02), found=i != 3)  # frame 3: no face
        got = r.collect(5, timeout=5)
        s.close()
    finally:
        r.close()
    assert len(got) == 5 and r.malformed == 0  # the no-face packet is no frame, not an error
    for fr, i in zip(got, (0, 1, 2, 4, 5)):
        for k, n in enumerate(names[:10]):
            assert fr.values[n] == np.float32(W[i, k])
        assert fr.values["browInnerUp"] == np.float32((W[i, 10] + W[i, 11]) / 2)
        assert fr.channels["HeadYaw"] == np.float32(0.1 * i)
        assert fr.time == pytest.approx(i / 30, abs=1e-6)


def _bad_packets():
    good = encode_packet(np.zeros(COUNT), subject="s")
    head = 4 + 37 + 4 + 1
    return good, [
        good[:20],                                                     # truncated in the header
        good[:head + 9],                                               # truncated in the timecode
        good[:-5],                                                     # truncated values
        good + b"\x00\x00\x00\x00",                                    # trailing bytes
        good[:41] + struct.pack(">i", 10**9) + good[45:],              # a huge name length
        good[:41] + struct.pack(">i", -4) + good[45:],                 # a negative one
        good[:head + 16] + bytes([200]) + good[head + 17:],            # a count of 200
        good[:-4] + struct.pack(">f", float("nan")),                   # NaN
        good[:4] + b"\xff" * 37 + good[41:],                           # a device id that is not UTF-8
    ]


def test_malformed_packets_raise_value_error():
    good, bad = _bad_packets()
    assert decode_packet(good).values is not None
    for i, d in enumerate(bad):
        with pytest.raises(ValueError):
            decode_packet(d)


def test_malformed_packets_are_counted_by_the_receiver():
    good, bad = _bad_packets()
    r = LiveLinkReceiver(port=0)
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for d in bad + [good]:
            s.sendto(d, ("127.0.0.1", r.port))
        s.close()
        frames = r.collect(1, timeout=5)
    finally:
        r.close()
    assert r.malformed == len(bad) and len(frames) == 1


def test_bad_values_to_encode_are_refused():
    with pytest.raises(ValueError, match=r"shape \(61,\)"):
        encode_packet(np.zeros(52))
    with pytest.raises(ValueError, match="finite"):
        encode_packet(np.full(COUNT, np.inf))


def test_collect_returns_what_came_within_the_timeout():
    r = LiveLinkReceiver(port=0)
    try:
        t0 = time.monotonic()
        assert r.collect(3, timeout=0.3) == []  # nothing sent: empty, after about the timeout
        assert 0.25 <= time.monotonic() - t0 < 3
        s = LiveLinkSender(ARKIT_NAMES[:4], port=r.port)
        s.publish(0, 0.0, np.full(4, 0.25))
        s.close()
        got = r.collect(3, timeout=2)  # fewer than asked: the one that came
        assert len(got) == 1 and got[0].values[ARKIT_NAMES[0]] == 0.25
        with pytest.raises(BlendrigError, match="n must be a whole number >= 1; got 0"):
            r.collect(0)
    finally:
        r.close()
