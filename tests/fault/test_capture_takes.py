"""A capture's take is never lost (issue 27): an earlier take's ``OUT.partial.csv`` (its only
copy after a kill) is never deleted — a new take refuses, naming it and how to recover it;
``--force`` moves it aside; ``capture --recover OUT`` writes the outputs from it. Ctrl-C during
``capture --video`` ends with 130 and the outputs written, also in a process started with SIGINT
ignored (a shell's background job). An image over OpenCV's pixel limit is skipped and counted."""

from __future__ import annotations

import re
import signal
import struct
import subprocess
import sys
import time
import zlib

import numpy as np
import pytest

import blendrig
from blendrig.capture.pipeline import HEAD_ANGLES, Recorder

ENTRY = "import sys; from blendrig.cli import main; sys.exit(main())"


@pytest.fixture
def rig(make_rig):
    return make_rig(nx=5, ny=4, K=3, seed=2, units="cm")


def _plant_partial(rig, out, T=12, cut=False):
    """A killed take's partial file, written by the capture's own Recorder: (times, W, angles)."""
    rng = np.random.default_rng(3)
    times = np.arange(T) / 30.0
    W = rng.uniform(0, 1, (T, rig.K))
    A = rng.uniform(-0.3, 0.3, (T, 3))
    rec = Recorder(rig, [out])
    for i in range(T):
        rec.add(i, times[i], W[i], A[i], True)
    rec.abandon()  # as a kill leaves it: every frame on disk, no output
    part = out.with_name(out.name + ".partial.csv")
    if cut:
        with open(part, "a") as fh:
            fh.write("0.9,0.1,0.2")  # the row the kill cut short
    return times, W, A


def test_a_new_take_refuses_an_earlier_partial(rig, tmp_path, cli_run, contract):
    blendrig.save(rig, tmp_path / "face.npz")
    out = tmp_path / "take.csv"
    _plant_partial(rig, out)
    part = tmp_path / "take.csv.partial.csv"
    before = part.read_bytes()
    (tmp_path / "imgs").mkdir()
    code, o, err = cli_run("capture", "--images", tmp_path / "imgs", "--rig", tmp_path / "face.npz", "-o", out)
    assert contract("capture earlier partial", code, o, err, named=part) == 2
    assert re.search(r"take\.csv\.partial\.csv holds the frames of an earlier take .*blendrig capture "
                     r"--recover .*take\.csv.*--force to move it aside", err), err
    assert part.read_bytes() == before and not out.exists()


def test_force_moves_the_earlier_partial_aside(rig, tmp_path, cli_run, contract, capture_extra):
    from PIL import Image

    out = tmp_path / "take.csv"
    _plant_partial(rig, out)
    (tmp_path / "take.csv.partial.1.csv").write_text("an older one, kept too")
    before = (tmp_path / "take.csv.partial.csv").read_bytes()
    (tmp_path / "imgs").mkdir()
    for i in range(3):
        Image.fromarray(np.full((48, 48, 3), 100, np.uint8)).save(tmp_path / "imgs" / f"f{i}.png")
    code, o, err = cli_run("capture", "--images", tmp_path / "imgs", "--sample", "-o", out, "--force")
    assert contract("capture earlier partial", code, o, err) == 0
    assert (tmp_path / "take.csv.partial.2.csv").read_bytes() == before  # aside, not away
    assert (tmp_path / "take.csv.partial.1.csv").read_text() == "an older one, kept too"
    assert "moved the earlier take's take.csv.partial.csv aside to take.csv.partial.2.csv" in err
    assert len(blendrig.load_weights(out).times) == 3 and not (tmp_path / "take.csv.partial.csv").exists()


def test_a_livelink_partial_is_kept_too(rig, tmp_path, cli_run, contract):
    blendrig.save(rig, tmp_path / "face.npz")
    live = tmp_path / "live.csv"
    _plant_partial(rig, live)
    (tmp_path / "imgs").mkdir()
    code, o, err = cli_run("capture", "--images", tmp_path / "imgs", "--rig", tmp_path / "face.npz",
                           "-o", tmp_path / "w.csv", "--livelink", live)
    assert contract("capture earlier partial", code, o, err, named=live) == 2
    assert (tmp_path / "live.csv.partial.csv").is_file()


def test_the_library_recorder_never_replaces_a_partial(rig, tmp_path):
    out = tmp_path / "take.csv"
    _plant_partial(rig, out)
    before = (tmp_path / "take.csv.partial.csv").read_bytes()
    with pytest.raises(blendrig.BlendrigError, match=r"take\.csv\.partial\.csv holds an earlier take's frames"):
        Recorder(rig, [out])
    assert (tmp_path / "take.csv.partial.csv").read_bytes() == before


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
@pytest.mark.parametrize("cut", [False, True])
def test_recover_writes_the_take_from_its_partial(rig, tmp_path, cli_run, contract, suffix, cut):
    out = tmp_path / f"take{suffix}"
    times, W, A = _plant_partial(rig, out, cut=cut)
    code, o, err = cli_run("capture", "--recover", out, "--json")
    assert contract("capture --recover", code, o, err) == 0
    anim = blendrig.load_weights(out)
    assert anim.names == rig.names
    np.testing.assert_allclose(anim.times, times)
    np.testing.assert_allclose(anim.weights, W, atol=1e-6)
    for j, name in enumerate(HEAD_ANGLES):
        np.testing.assert_allclose(anim.channels[name], A[:, j], atol=1e-6)
    assert not (tmp_path / f"take{suffix}.partial.csv").exists()
    assert ("cut short" in err) == cut


def test_recover_to_a_glb_keeps_the_partial_for_its_head_angles(rig, tmp_path, cli_run, contract):
    blendrig.save(rig, tmp_path / "face.npz")
    out = tmp_path / "take.glb"
    times, W, _ = _plant_partial(rig, out)
    code, o, err = cli_run("capture", "--recover", out, "--rig", tmp_path / "face.npz")
    assert contract("capture --recover", code, o, err) == 0
    np.testing.assert_allclose(blendrig.load_weights(out).weights, W, atol=1e-5)
    assert (tmp_path / "take.glb.partial.csv").is_file() and "HeadYaw" in err
    code, o, err = cli_run("capture", "--recover", out, "--rig", tmp_path / "face.npz", "-o", tmp_path / "take.csv")
    assert contract("capture --recover", code, o, err) == 0
    assert not (tmp_path / "take.glb.partial.csv").exists()
    np.testing.assert_allclose(blendrig.load_weights(tmp_path / "take.csv").weights, W, atol=1e-6)


RECOVER_BAD = [
    (["--recover", "{d}/none.csv"], r"none\.csv\.partial\.csv: no such file"),
    (["--recover", "{d}/junk.csv"], r"junk\.csv\.partial\.csv: not a capture's partial file"),
    (["--recover", "{d}/holes.csv"], r"holes\.csv\.partial\.csv: line 3 is not a recorded frame"),
    (["--recover", "{d}/empty.csv"], r"empty\.csv\.partial\.csv: holds no whole frame"),
    (["--recover", "{d}/take.glb"], r"take\.glb: a glb take is written on its rig: give --rig"),
    (["--recover", "{d}/take.png"], r"cannot write a capture as '\.png'"),
    (["--recover", "{d}/take.glb", "--images", "{d}"], r"--recover writes OUT from its partial file; give no --images"),
    (["--recover", "{d}/take.glb", "--sample"], r"its 3 targets are not the rig's"),
]


@pytest.mark.parametrize("argv,match", RECOVER_BAD, ids=[m for _, m in RECOVER_BAD])
def test_recover_bad_input_is_one_line(rig, tmp_path, argv, match, cli_run, contract):
    _plant_partial(rig, tmp_path / "take.glb")
    (tmp_path / "take.png.partial.csv").write_text("x")
    (tmp_path / "junk.csv.partial.csv").write_text("a,b\n1,2\n")
    header = "time," + ",".join(rig.names) + "," + ",".join(HEAD_ANGLES) + ",face\n"
    (tmp_path / "holes.csv.partial.csv").write_text(header + "0," * 7 + "1\n" + "oops\n" + "0.1," * 7 + "1\n")
    (tmp_path / "empty.csv.partial.csv").write_text(header + "0.1,0.2")
    code, o, err = cli_run("capture", *[a.format(d=tmp_path) for a in argv])
    assert contract("capture --recover bad input", code, o, err) == 2
    assert re.search(match, err), err
    assert (tmp_path / "take.glb.partial.csv").is_file()  # nothing recovered, nothing lost


def _huge_png() -> bytes:
    """A 74-byte PNG whose header claims 40,000 × 40,000 pixels (over OpenCV's limit)."""
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 40000, 40000, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 1000)) + chunk(b"IEND", b""))


def test_an_image_over_the_pixel_limit_is_skipped_and_counted(tmp_path, capture_extra, tally):
    from PIL import Image

    from blendrig.capture.sources import ImageFolderSource

    (tmp_path / "imgs").mkdir()
    for i in range(3):
        Image.fromarray(np.full((32, 32, 3), 60 * i, np.uint8)).save(tmp_path / "imgs" / f"f{i}.png")
    (tmp_path / "imgs" / "f1b.png").write_bytes(_huge_png())
    src = ImageFolderSource(tmp_path / "imgs")
    frames = list(src)
    tally("capture huge image", "cases")
    assert len(frames) == 3 and src.failed == 1
    tally("capture huge image", "refused")


def _video(path, frames=900, size=64):
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (size, size))
    rng = np.random.default_rng(0)
    for _ in range(frames):
        w.write(rng.integers(0, 255, (size, size, 3), np.uint8))
    w.release()


@pytest.mark.parametrize("ignored", [False, True], ids=["sigint", "sigint-in-a-background-job"])
def test_ctrl_c_during_capture_video_ends_with_130_and_the_outputs(tmp_path, capture_extra, ignored, tally):
    _video(tmp_path / "v.avi")
    out = tmp_path / "take.csv"
    part = tmp_path / "take.csv.partial.csv"
    pre = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignored else None
    proc = subprocess.Popen([sys.executable, "-c", ENTRY, "capture", "--video", str(tmp_path / "v.avi"),
                             "--sample", "-o", str(out), "--workers", "1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=pre)
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end and proc.poll() is None:
            if part.exists() and part.read_text().count("\n") > 5:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    tally("capture Ctrl-C", "cases")
    lines = [ln for ln in err.splitlines() if ln.startswith("blendrig")]
    assert proc.returncode == 130, err[-2000:]
    assert lines == ["blendrig capture: error: interrupted"], err[-2000:]
    anim = blendrig.load_weights(out)
    assert 5 <= len(anim.times) < 900  # what was recorded up to Ctrl-C, not the whole video
    assert not part.exists()
    tally("capture Ctrl-C", "exit130")
