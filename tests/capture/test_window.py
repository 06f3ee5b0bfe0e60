"""The live preview window: what it shows (read back from Tk's own image), that closing it ends
the take with every frame kept, and what it says where no display exists. The window tests run
on a virtual display (Xvfb, installed by `make test`)."""

from __future__ import annotations

import importlib.util
import os
import select
import shutil
import subprocess
import time

import numpy as np
import pytest

from blendrig.capture.pipeline import Recorder, run_capture
from blendrig.capture.sources import ArraySource
from blendrig.capture.window import PreviewWindow, compose
from blendrig.errors import BlendrigError

from blendrig.testing.planted_capture import StillTracker

from .test_pipeline import Driver, Seen, _frames
from .test_real_faces import cli, data  # noqa: F401  (py-feat's videos, a fixture)


@pytest.fixture(scope="module")
def display(require):
    require(shutil.which("Xvfb") is not None, "Xvfb is not installed (`make test` installs xvfb with apt-get)")
    require(importlib.util.find_spec("tkinter") is not None, "this Python has no tkinter (Tk)")
    # Xvfb picks a free display itself and writes its number to the pipe once it listens: no
    # race with another test process (pytest -n 2) or another user's display
    r, w = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, pass_fds=(w,))
    os.close(w)
    got = b""
    end = time.monotonic() + 10
    while not got.endswith(b"\n") and time.monotonic() < end:
        ready, _, _ = select.select([r], [], [], 0.5)
        chunk = os.read(r, 16) if ready else b""
        if ready and not chunk:
            break
        got += chunk
    os.close(r)
    if not got.strip().isdigit():
        proc.kill()
        pytest.fail(f"Xvfb did not report a display within 10 s (got {got!r})")
    n = int(got)
    old = os.environ.get("DISPLAY")
    os.environ["DISPLAY"] = f":{n}"
    yield f":{n}"
    if old is None:
        os.environ.pop("DISPLAY", None)
    else:
        os.environ["DISPLAY"] = old
    proc.terminate()
    proc.wait(10)


def test_compose_scales_the_picture_and_draws_the_landmarks():
    img = np.zeros((60, 80, 3), np.uint8)
    img[:, 40:] = 200
    pose = np.full((30, 30, 3), 7, np.uint8)
    out = compose(img, np.array([[10.0, 20.0]]), pose)
    assert out.shape == (30, 40 + 30, 3)
    assert (out[:, 40:] == 7).all()  # the pose on the right
    assert (out[0, 25] == 200).all() and (out[0, 5] == 0).all()  # halved picture
    assert tuple(out[10, 5]) == (40, 230, 90)  # the landmark at (10, 20) -> (5, 10)


def test_no_display_is_one_clear_error(make_rig, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(BlendrigError, match=r"no display .*use --preview DIR"):
        PreviewWindow(make_rig(nx=4, ny=4, K=2, seed=0))


def test_the_window_shows_each_frame_and_closing_it_ends_the_take(display, make_rig, tmp_path):
    rig = make_rig(nx=4, ny=4, K=2, seed=0)
    src = ArraySource(_frames(np.arange(0, 200, 20)), fps=10)
    win = PreviewWindow(rig, size=48)

    class Closing:  # the user closes the window after the 6th frame
        def __init__(self):
            self.n = 0

        def show(self, *a):
            self.n += 1
            ok = win.show(*a)
            if self.n == 6:
                win._on_close()
            return ok and not win.closed

    with win:
        rec = Recorder(rig, [tmp_path / "w.csv"])
        res = run_capture(src, Driver(rig), Seen(range(10)), tracker=StillTracker(), recorder=rec, window=Closing())
        # what Tk shows is the composed picture of the last frame shown
        photo = win._label.image
        assert (photo.width(), photo.height()) == (48 + 48, 48)
        assert tuple(photo.get(3, 3)) == (100, 100, 100)  # frame 5's grey picture
        assert tuple(photo.get(72, 1)) != (100, 100, 100)  # the rendered pose beside it
    assert res.closed and res.frames == 6 and win.shown == 6
    import blendrig

    assert blendrig.load_weights(tmp_path / "w.csv").T == 6  # every frame so far written


@pytest.mark.slow
def test_the_cli_window_on_a_real_video(display, data, tmp_path):  # noqa: F811
    code, res, err = cli("capture", "--video", data / "single_face.mp4", "--sample", "--max-frames", "12",
                         "--window", "-o", tmp_path / "w.csv", "--json")
    assert code == 0, err
    assert res["frames"] == 12 and res["faces_found"] == 12 and not res["window_closed"]


def test_the_cli_says_when_there_is_no_display(data, tmp_path, monkeypatch):  # noqa: F811
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, res, err = cli("capture", "--video", data / "single_face.mp4", "--sample", "--window",
                         "-o", tmp_path / "w.csv")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "use --preview DIR" in err
    assert not (tmp_path / "w.csv").exists()
