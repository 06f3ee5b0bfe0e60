"""Weight-curve CSVs: Live Link Face and plain, read, write, round trips, bad input, fuzz."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blendrig import load_weights, save_weights
from blendrig.animation import Animation
from blendrig.errors import BlendrigError, FormatError
from blendrig.io.csv import LIVELINK_CHANNELS, read_weights_csv, write_weights_csv
from blendrig.names import ARKIT_NAMES, LIVELINK_NAMES


@pytest.fixture(scope="module")
def take(livelink_csv) -> Animation:
    return read_weights_csv(livelink_csv)


def _write(tmp_path, text: str, name: str = "w.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------ Live Link

def test_livelink_take(take, livelink_csv):
    lines = livelink_csv.read_text().splitlines()
    assert take.T == len(lines) - 1 == 4030
    assert take.names == tuple(n[0].lower() + n[1:] for n in LIVELINK_NAMES)
    assert set(take.names) == set(ARKIT_NAMES)
    assert tuple(take.channels) == LIVELINK_CHANNELS
    # Timecodes 13:13:04:31.652 .. 13:15:18:54.561 at a 60 fps timecode.
    assert take.times[0] == 0.0
    assert take.duration == pytest.approx(134 + (54.561 - 31.652) / 60, abs=1e-9)
    assert take.fps == pytest.approx(29.98, abs=0.01)
    d = np.diff(take.times)
    assert np.all(d > 0)
    np.testing.assert_allclose(d[d < 0.05], 1 / 30, atol=3e-5)      # 30 Hz capture ...
    assert np.count_nonzero(d > 0.05) == 3                           # ... with three dropped frames
    np.testing.assert_allclose(d[d > 0.05], 2 / 30, atol=3e-5)
    # the second row, planted from the file
    row = lines[2].split(",")
    assert take.times[1] == pytest.approx((33.651 - 31.652) / 60)
    np.testing.assert_array_equal(take.weights[1], np.array(row[2:54], dtype=float))
    np.testing.assert_array_equal(take.channels["RightEyeRoll"][1], float(row[-1]))
    # values slightly above 1 are kept, not clipped
    assert 1.0 < take.weights.max() < 1.01
    assert take.interpolation == "linear"


def test_livelink_names_style(livelink_csv):
    a = read_weights_csv(livelink_csv, names_style="livelink")
    assert a.names == LIVELINK_NAMES
    s = read_weights_csv(livelink_csv, names_style="suffix")
    assert s.names[0] == "eyeBlink_L" and "jawLeft" in s.names
    with pytest.raises(BlendrigError, match="names_style must be"):
        read_weights_csv(livelink_csv, names_style="maya")


def test_load_weights_dispatch(livelink_csv, take):
    a = load_weights(livelink_csv)
    np.testing.assert_array_equal(a.weights, take.weights)


def test_timecode_rate_override_and_midnight(tmp_path):
    # A 30 fps timecode: frames 28, 29 then 00 after the rollover; it crosses midnight too.
    text = ("Timecode,BlendShapeCount,JawOpen\n"
            "23:59:59:28.000,1,0.1\n23:59:59:29.000,1,0.2\n00:00:00:00.000,1,0.3\n00:00:00:01.500,1,0.4\n")
    p = _write(tmp_path, text)
    a = read_weights_csv(p)
    np.testing.assert_allclose(a.times, [0, 1 / 30, 2 / 30, 3.5 / 30])
    assert a.names == ("jawOpen",)
    b = read_weights_csv(p, timecode_fps=60)
    np.testing.assert_allclose(b.times, [0, 1 / 60, 2 / 60 + 1 - 30 / 60, 1 - 30 / 60 + 3.5 / 60])
    with pytest.raises(BlendrigError, match="timecode_fps must be a positive"):
        read_weights_csv(p, timecode_fps=0)


# ------------------------------------------------------------------ round trips

def test_livelink_to_plain_round_trip(take, tmp_path):
    out = save_weights(take, tmp_path / "take.csv")
    back = read_weights_csv(out)
    np.testing.assert_array_equal(back.times, take.times)
    np.testing.assert_array_equal(back.weights, take.weights)
    assert back.names == take.names
    assert tuple(back.channels) == tuple(take.channels)
    for k in take.channels:
        np.testing.assert_array_equal(back.channels[k], take.channels[k])
    assert (tmp_path / "take.csv").read_text().splitlines()[0].startswith("time,eyeBlinkLeft,")


def test_livelink_style_round_trip(take, tmp_path):
    out = write_weights_csv(take, tmp_path / "ll.csv", style="livelink")
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["Timecode", "BlendShapeCount", "EyeBlinkLeft"]
    assert header[-9:] == list(LIVELINK_CHANNELS)
    assert out.read_text().splitlines()[1].startswith("00:00:00:00.000,61,")
    back = read_weights_csv(out)
    np.testing.assert_allclose(back.times, take.times, atol=1e-6)   # sub-frames kept to 1/1000 frame
    np.testing.assert_array_equal(back.weights, take.weights)
    assert back.names == take.names and tuple(back.channels) == LIVELINK_CHANNELS


def test_plain_round_trip_planted(tmp_path):
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.01, 0.1, size=40)) + 2.5
    w = rng.normal(size=(40, 3)) * 1e-7 + rng.uniform(size=(40, 3))
    a = Animation(t, w, ("jawOpen", "cheekRaiser_L", "x"), {"HeadYaw": rng.normal(size=40), "custom": np.arange(40.0)})
    p = write_weights_csv(a, tmp_path / "a.csv")
    b = read_weights_csv(p)
    np.testing.assert_array_equal(b.times, t)         # plain CSV keeps absolute times
    np.testing.assert_array_equal(b.weights, w)
    assert b.names == a.names and set(b.channels) == {"HeadYaw", "custom"}
    np.testing.assert_array_equal(b.channels["custom"], np.arange(40.0))
    # and through the Live Link shape: non-Live-Link channels keep their channel: marker
    q = write_weights_csv(a, tmp_path / "b.csv", style="livelink")
    c = read_weights_csv(q, names_style="livelink")
    assert c.names == ("JawOpen", "cheekRaiser_L", "x")   # non-ARKit names stay as they are
    assert set(c.channels) == {"HeadYaw", "custom"}
    np.testing.assert_allclose(c.times, t - t[0], atol=0.5 / 60_000 + 1e-12)   # half a 1/1000 frame at 60 fps


def test_plain_names_style(tmp_path):
    p = _write(tmp_path, "time,eyeBlink_L,browInnerUp_R,cheekRaiser_L,channel:HeadYaw\n0,0.1,0.2,0.3,0.4\n")
    assert read_weights_csv(p).names == ("eyeBlink_L", "browInnerUp_R", "cheekRaiser_L")
    a = read_weights_csv(p, names_style="arkit")
    assert a.names == ("eyeBlinkLeft", "browInnerUpRight", "cheekRaiser_L")
    assert a.channels["HeadYaw"][0] == 0.4
    with pytest.raises(FormatError, match="both become 'eyeBlinkLeft'"):
        read_weights_csv(_write(tmp_path, "time,eyeBlink_L,EyeBlinkLeft\n0,1,1\n", "d.csv"), names_style="arkit")


def test_single_key_and_no_weights(tmp_path):
    a = Animation([0.5], [[1.0]], ("jawOpen",))
    b = read_weights_csv(write_weights_csv(a, tmp_path / "one.csv"))
    assert b.T == 1 and b.weights[0, 0] == 1.0 and b.times[0] == 0.5


def test_write_is_atomic_and_validates(take, tmp_path):
    p = tmp_path / "keep.csv"
    p.write_text("old")
    bad = Animation([0.0], [[1.0]], ("a,b",))
    with pytest.raises(BlendrigError, match="cannot write the name 'a,b'"):
        write_weights_csv(bad, p)
    assert p.read_text() == "old"
    assert list(tmp_path.iterdir()) == [p]
    with pytest.raises(BlendrigError, match="style must be one of"):
        write_weights_csv(take, p, style="fbx")
    with pytest.raises(BlendrigError, match="must be a blendrig Animation"):
        write_weights_csv(np.zeros((3, 3)), p)
    with pytest.raises(BlendrigError, match="folder .* does not exist"):
        write_weights_csv(take, tmp_path / "nope" / "x.csv")
    clash = Animation([0.0], [[1.0, 2.0]], ("EyeBlinkLeft", "eyeBlinkLeft"))
    with pytest.raises(BlendrigError, match="both become 'EyeBlinkLeft'"):
        write_weights_csv(clash, p, style="livelink")
    assert p.read_text() == "old"


# ------------------------------------------------------------------ resampling the real take

@pytest.mark.parametrize("fps", [60.0, 24.0])
def test_resample_take(take, fps):
    r = take.resample(fps)
    assert r.T == int(np.floor(take.duration * fps + 1e-9)) + 1
    assert r.duration == pytest.approx((r.T - 1) / fps)
    assert take.duration - 1 / fps < r.duration <= take.duration
    np.testing.assert_allclose(np.diff(r.times), 1 / fps, atol=1e-9)
    assert r.names == take.names and set(r.channels) == set(take.channels)
    # At a resampled time that coincides with an original key the values are that key's.
    hits = [(j, i) for j, tj in enumerate(r.times) for i in [int(np.searchsorted(take.times, tj))]
            if i < take.T and abs(take.times[i] - tj) < 1e-12]
    assert hits and hits[0] == (0, 0)
    for j, i in hits:
        np.testing.assert_allclose(r.weights[j], take.weights[i], atol=1e-12)
    # Between keys: the linear blend of the two neighbours, computed by hand for one frame.
    j = r.T // 2
    i = int(np.searchsorted(take.times, r.times[j], side="right")) - 1
    u = (r.times[j] - take.times[i]) / (take.times[i + 1] - take.times[i])
    np.testing.assert_allclose(r.weights[j], (1 - u) * take.weights[i] + u * take.weights[i + 1], atol=1e-12)
    np.testing.assert_allclose(r.channels["LeftEyePitch"][j],
                               (1 - u) * take.channels["LeftEyePitch"][i] + u * take.channels["LeftEyePitch"][i + 1], atol=1e-12)


# ------------------------------------------------------------------ bad input

HEAD = "time,jawOpen,mouthClose\n"


@pytest.mark.parametrize("text, match", [
    ("", "the file is empty"),
    ("\n\n", "the file is empty"),
    (HEAD, "no data rows"),
    ("t,jawOpen\n0,1\n", "header must start with 'time'"),
    ("jawOpen,time\n0,1\n", "header must start with 'time'"),
    ("time\n0\n", "no weight columns"),
    ("time,jawOpen,jawOpen\n0,1,1\n", "line 1, column 3: duplicate column name 'jawOpen'"),
    ("time,jawOpen,\n0,1,1\n", "line 1, column 3: empty column name"),
    (HEAD + "0,1,0\n0.1,0.5\n", "line 3: 2 cells; the header has 3 columns"),
    (HEAD + "0,1,0\n0.1,0.5,0,7\n", "line 3: 4 cells"),
    (HEAD + "0,1,0\n0.1,abc,0\n", r"line 3, column 2 \(jawOpen\): 'abc' is not a number"),
    (HEAD + "0,1,0\n0.1,0.2,nan\n", r"line 3, column 3 \(mouthClose\): 'nan' is not finite"),
    (HEAD + "0,1,0\ninf,0.2,0\n", r"line 3, column 1 \(time\): 'inf' is not finite"),
    (HEAD + "0,1,0\n0.2,1,0\n0.1,1,0\n", "line 4: time goes backwards"),
    (HEAD + "0,1,0\n\n0.2,1,0\n", "line 3: empty line inside the data"),
    ("Timecode,BlendShapeCount,JawOpen\n", "no data rows"),
    ("Timecode,BlendShapeCount,JawOpen\n13:13:04,1,0.5\n", r"line 2, column 1 \(Timecode\): '13:13:04' is not a timecode"),
    ("Timecode,BlendShapeCount,JawOpen\n13:13:04:01.0,x,0.5\n", r"column 2 \(BlendShapeCount\): 'x' is not a number"),
    ("Timecode,BlendShapeCount,JawOpen\n13:13:04:01.0,1,0.5\n13:13:03:01.0,1,0.5\n", "line 3: Timecode goes backwards"),
    ("Timecode,BlendShapeCount,JawOpen\n13:13:74:01.0,1,0.5\n", "minutes or seconds >= 60"),
    ("Timecode,BlendShapeCount\n13:13:04:01.0,1\n", "no weight columns"),
])
def test_bad_csv(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(FormatError, match=match) as info:
        read_weights_csv(p)
    assert str(p) in str(info.value)


def test_bad_bytes_and_paths(tmp_path):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"time,a\n0,\xff\xfe\n")
    with pytest.raises(FormatError, match="not UTF-8"):
        read_weights_csv(p)
    with pytest.raises(FormatError, match="missing.csv: no such file"):
        read_weights_csv(tmp_path / "missing.csv")
    with pytest.raises(FormatError, match="is a folder, not a CSV file"):
        read_weights_csv(tmp_path)
    with pytest.raises(FormatError, match="frame 45 is not below the timecode rate 30"):
        read_weights_csv(_write(tmp_path, "Timecode,BlendShapeCount,JawOpen\n00:00:00:45.0,1,0\n"), timecode_fps=30)


def test_crlf_bom_and_trailing_blank_lines(tmp_path):
    p = tmp_path / "win.csv"
    p.write_bytes(b"\xef\xbb\xbftime,jawOpen\r\n0,0.25\r\n0.5,1.5\r\n\r\n")
    a = read_weights_csv(p)
    np.testing.assert_array_equal(a.weights[:, 0], [0.25, 1.5])
    np.testing.assert_array_equal(a.times, [0, 0.5])


# ------------------------------------------------------------------ fuzz

@pytest.fixture(scope="module")
def head_bytes(livelink_csv) -> bytes:
    return b"\n".join(livelink_csv.read_bytes().splitlines()[:50]) + b"\n"


_MUTATION = st.lists(
    st.tuples(st.sampled_from(["byte", "cell", "cut", "line"]), st.integers(0, 10**9),
              st.sampled_from([b"", b",", b"\n", b"nan", b"-1e999", b"x", b":", b"13:13:04:99.9", b"\xff", b"\x00", b"  ", b"1e5", b"Timecode"])),
    min_size=1, max_size=4,
)


def _mutate(data: bytes, mutations) -> bytes:
    buf = bytearray(data)
    for kind, pos, token in mutations:
        if not buf:
            break
        i = pos % len(buf)
        if kind == "byte":
            buf[i] = (buf[i] + 1 + pos % 254) % 256
        elif kind == "cut":
            del buf[i:]
        elif kind == "line":
            lines = bytes(buf).split(b"\n")
            k = pos % len(lines)
            lines.insert(k, lines[(k + 7) % len(lines)]) if pos % 2 else lines.pop(k)
            buf = bytearray(b"\n".join(lines))
        else:  # replace the cell around position i
            start = bytes(buf).rfind(b",", 0, i) + 1
            end = bytes(buf).find(b",", i)
            end = len(buf) if end < 0 else end
            buf[start:end] = token
    return bytes(buf)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations=_MUTATION)
def test_fuzz_livelink_reader(tmp_path, head_bytes, mutations):
    p = tmp_path / "fuzz.csv"
    p.write_bytes(_mutate(head_bytes, mutations))
    try:
        a = read_weights_csv(p)
    except BlendrigError:
        return
    assert a.T >= 1 and np.isfinite(a.weights).all() and np.all(np.diff(a.times) >= 0)
