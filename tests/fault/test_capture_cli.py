"""`blendrig capture` with bad input: one line on stderr, exit 2, nothing recorded so far lost.

No camera (the message lists what was tried), an unreadable or empty video, a model file for
another landmark layout, a rig with no targets the driver can drive, a landmark map of another
mesh, missing or contradictory options. What needs the [capture] extra asks for it through
``require`` (fails under CI when missing).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import blendrig


@pytest.fixture
def inputs(tmp_path, make_rig):
    from PIL import Image

    rig = make_rig(nx=5, ny=4, K=3, seed=2, units="cm")
    (tmp_path / "imgs").mkdir()
    Image.fromarray(np.full((64, 64, 3), 128, np.uint8)).save(tmp_path / "imgs" / "a.png")
    (tmp_path / "garbage.mp4").write_bytes(b"\x00\x01not a video at all" * 50)
    (tmp_path / "empty.mp4").write_bytes(b"")
    np.savez(tmp_path / "model5.npz", kind=np.array("emotion_model"), layout=np.array("dlib5"),
             labels=np.array(["neutral", "happiness"]), weights=np.ones(2) / 2, means=np.zeros((2, 10)),
             variances=np.ones((2, 10)), reference=np.zeros((5, 2)))
    return {"d": tmp_path, "rig": blendrig.save(rig, tmp_path / "face.npz"), "imgs": tmp_path / "imgs",
            "garbage": tmp_path / "garbage.mp4", "empty": tmp_path / "empty.mp4",
            "model": tmp_path / "model5.npz"}


CASES = [
    # (argv, what the one line must say)
    (["capture", "--camera", "7", "--sample", "-o", "{d}/w.csv"], r"no camera could be opened: tried camera 7 via"),
    (["capture", "--video", "{garbage}", "--sample", "-o", "{d}/w.csv"], r"garbage\.mp4: cannot be opened as a video"),
    (["capture", "--video", "{empty}", "--sample", "-o", "{d}/w.csv"], r"empty\.mp4: cannot be opened as a video"),
    (["capture", "--images", "{imgs}", "--rig", "{rig}", "--driver", "arkit", "-o", "{d}/w.csv"],
     r"found none of MediaPipe's 52 ARKit names among the rig's 3 targets"),
    (["capture", "--images", "{imgs}", "--sample", "--driver", "emotion", "--model", "{model}", "-o", "{d}/w.csv"],
     r"model5\.npz"),
    (["capture", "--images", "{imgs}", "--rig", "{rig}", "--driver", "fit", "--map",
      "{d}/map.npz", "-o", "{d}/w.csv"], r"belongs to another mesh"),
    (["capture", "--images", "{imgs}", "--sample", "-o", "{d}/w.png"], r"cannot write a capture as '\.png'"),
]

PLAIN = [
    (["capture", "--sample", "-o", "{d}/w.csv"], r"give a source: --camera N, --video FILE or --images DIR"),
    (["capture", "--images", "{imgs}", "-o", "{d}/w.csv"], r"give the rig: --rig RIG \(or --sample"),
    (["capture", "--images", "{imgs}", "--sample"], r"give at least one output"),
    (["capture", "--images", "{imgs}", "--sample", "--rig", "{rig}", "-o", "{d}/w.csv"], r"--rig RIG or --sample, not both"),
    (["capture", "--images", "{imgs}", "--sample", "--driver", "emotion", "-o", "{d}/w.csv"], r"needs --model MODEL\.npz"),
    (["capture", "--images", "{imgs}", "--sample", "-o", "{d}/w.csv", "-o", "{d}/w.csv"], r"is the same path as --output .*give each output its own path"),
    (["capture", "--images", "{imgs}", "--sample", "-o", "{d}/w.csv", "--detect-every", "0"], r"--detect-every: must be an integer >= 1"),
    (["capture", "--camera", "-1", "--sample", "-o", "{d}/w.csv"], r"must be a camera number >= 0"),
    (["capture", "--images", "{d}/missing", "--sample", "-o", "{d}/w.csv"], r"missing"),
    (["capture", "map"], r"give the rig: blendrig capture map RIG"),
    (["capture", "--images", "{imgs}", "--sample", "-o", "{d}/w.csv", "--stream", "70000"],
     r"--stream: must be 0\.\.65535"),
    (["capture", "map", "--sample"], r"--sample has no file to store the map beside; give -o MAP\.npz"),
    (["capture", "train", "--images", "{imgs}", "-o", "{d}/m.npz"], r"needs --labels CSV"),
]


def _argv(argv, paths):
    return [a.format(**paths) for a in argv]


@pytest.mark.parametrize("argv,match", PLAIN)
def test_bad_options_are_one_line(argv, match, inputs, cli_run, contract):
    code, out, err = cli_run(*_argv(argv, inputs))
    assert contract("capture options", code, out, err) == 2
    assert re.search(match, err), err
    assert not list(inputs["d"].glob("w.*")) and not list(inputs["d"].glob("*.partial.csv"))


@pytest.mark.parametrize("argv,match", CASES)
def test_bad_input_is_one_line(argv, match, inputs, cli_run, contract, capture_extra):
    if "--map" in argv:
        from blendrig.capture.surface_map import shipped_map

        shipped_map("sample").save(inputs["d"] / "map.npz")
    code, out, err = cli_run(*_argv(argv, inputs))
    assert contract("capture bad input", code, out, err) == 2
    assert re.search(match, err), err
    assert not list(inputs["d"].glob("w.*"))
