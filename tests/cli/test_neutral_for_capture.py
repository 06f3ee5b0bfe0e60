"""``--neutral`` on the capture-side commands: an OBJ folder whose file names do not say which
mesh is the neutral loads as `personalize --neutral` loaded it, so the calibration that
`personalize --person` stored is the one `capture --rig FOLDER --neutral NAME --person` finds."""

from __future__ import annotations

import numpy as np

import blendrig
from blendrig.capture.calibrate import calibration_path, stored_calibration
from blendrig.cli import build_parser
from blendrig.cli import capture as capture_cli


def _plain_folder(rig, tmp_path):
    folder = blendrig.save(rig, tmp_path / "scan")
    (folder / "neutral.obj").rename(folder / "base.obj")
    (folder / "blendrig.json").unlink()  # nothing says which mesh is the neutral
    return folder


def _capture_args(*argv):
    return build_parser("capture").parse_args(["capture", *map(str, argv)])


def test_personalize_and_capture_key_one_calibration(cli, tmp_path, make_rig, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    rng = np.random.default_rng(3)
    tpl = make_rig(nx=10, ny=8, K=4, seed=0)
    folder = _plain_folder(tpl, tmp_path)
    W = rng.random((300, tpl.K)) ** 2
    F = tpl.neutral + 0.01 + np.einsum("tk,kvc->tvc", W, tpl.deltas * 1.1)
    F += rng.normal(scale=1e-3, size=F.shape)
    np.savez(tmp_path / "cap.npz", frames=F.astype(np.float32), weights=W, names=np.array(tpl.names))
    code, _, err = cli("personalize", "--template", folder, "--neutral", "base.obj", "--capture",
                       tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--person", "ana", "-q")
    assert code == 0, err
    video = tmp_path / "take.mp4"
    video.write_bytes(b"")  # only parsed here
    rig, rig_file = capture_cli._rig(_capture_args("--rig", folder, "--neutral", "base.obj",
                                                   "--video", video, "--person", "ana"))
    assert rig_file == folder and rig.V == tpl.V
    stored = stored_calibration(rig, "ana")
    assert stored is not None and stored.origin == "personalization"
    assert calibration_path(rig, "ana").is_file()
    # the folder alone does not load: the advice names the option capture now has
    code, _, err = cli("capture", "--rig", folder, "--video", video, "-o", tmp_path / "w.csv")
    assert code == 2 and "--neutral" in err and len(err.strip().splitlines()) == 1, err


def test_neutral_goes_with_rig(cli, tmp_path):
    video = tmp_path / "take.mp4"
    video.write_bytes(b"")
    code, _, err = cli("capture", "--sample", "--neutral", "base.obj", "--video", video, "-o", tmp_path / "w.csv")
    assert code == 2 and "--neutral names the neutral mesh of the --rig" in err, err
    code, _, err = cli("capture", "map", "--sample", "--neutral", "base.obj", "-o", tmp_path / "m.npz")
    assert code == 2 and "--neutral names the neutral mesh of the --rig" in err, err
    code, _, err = cli("record", "--livelink", "0", "--neutral", "base.obj", "-o", tmp_path / "w.csv")
    assert code == 2 and "--neutral names the neutral mesh of the --rig" in err, err
    for command in (("capture",), ("capture", "map"), ("capture", "train"), ("record",)):
        code, out, _ = cli(*command, "--help")
        assert code == 0 and "--neutral" in out, command
