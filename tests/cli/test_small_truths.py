"""The small truths of issue 26 (item 6): option values that start with "-" parse, every --up
draws the face upright, ``info one.obj`` is that one mesh, and capture's landmark map lives in
the user's cache keyed by the rig's content.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig.data import sample_rig
from blendrig.rig import Rig

# The model as exported with each up axis: the rotation taking an upright face (+y up, front +z)
# to it, written out here by hand (not taken from blendrig's table).
EXPORTED = {
    "+y": np.eye(3),
    "-y": np.diag([1.0, -1.0, -1.0]),                            # upside down (180° about x)
    "+z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),        # Blender: up +z, front -y
    "-z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),        # up -z, front +y
    "+x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),        # lying on its side: up +x
    "-x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),        # up -x
}


def _png(path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("L"), np.float64) / 255.0


@pytest.fixture(scope="module")
def face():
    rig = sample_rig()
    return Rig(rig.neutral, np.zeros((0, rig.V, 3)), (), rig.faces)


def test_exported_axes_are_what_their_names_say():
    for key, R in EXPORTED.items():
        axis = np.zeros(3)
        axis["xyz".index(key[1])] = 1.0 if key[0] == "+" else -1.0
        np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], axis)  # the face's up lands on the named axis


@pytest.mark.parametrize("up", sorted(EXPORTED))
def test_every_up_draws_the_face_upright(cli, face, up, tmp_path):
    ref_path = tmp_path / "upright.png"
    code, _, err = cli("render", blendrig.save(face, tmp_path / "upright.obj"), "--size", "96", "-o", ref_path)
    assert code == 0, err
    turned = Rig(face.neutral @ EXPORTED[up].T, face.deltas, (), face.faces)
    path = blendrig.save(turned, tmp_path / "turned.obj")
    # "--up -y" as two words: a value that starts with "-" parses
    code, stdout, err = cli("render", path, "--up", up, "--size", "96", "-o", tmp_path / "t.png", "--json")
    assert code == 0, err
    assert json.loads(stdout.splitlines()[-1])["up"] == up
    ref, img = _png(ref_path), _png(tmp_path / "t.png")
    assert np.abs(img - ref).mean() < 0.01, up
    # the comparison has the power to see a face upside down or on its side
    assert np.abs(img[::-1] - ref).mean() > 0.03
    assert np.abs(np.rot90(img) - ref).mean() > 0.03


def test_values_with_a_leading_dash_parse_as_values(cli, face, tmp_path):
    obj = blendrig.save(face, tmp_path / "f.obj")
    for argv in (["--up", "-y"], ["--up=-y"]):
        code, _, err = cli("render", obj, *argv, "--size", "32", "-o", tmp_path / "a.png")
        assert code == 0, (argv, err)
    # a real option after a value-taking option is still an option (and its error one line)
    code, _, err = cli("render", obj, "--up", "--json", "-o", tmp_path / "b.png")
    assert code == 2 and "argument --up" in err and len(err.strip().splitlines()) == 1


def test_info_one_obj_is_that_one_mesh(cli, face, make_rig, tmp_path):
    rig = make_rig(K=3)
    folder = blendrig.save(rig, tmp_path / "set")  # neutral.obj + one OBJ per target
    one = folder / "neutral.obj"
    code, stdout, err = cli("info", one, "--json")
    assert code == 0, err
    j = json.loads(stdout.splitlines()[-1])
    assert j["targets"] == [] and j["vertices"] == rig.V
    note = [ln for ln in err.splitlines() if "one mesh" in ln]
    assert len(note) == 1 and "3 more .obj" in note[0] and f"blendrig info {folder}/" in note[0]
    for argv in ([folder], [one, "--set"]):
        code, stdout, err = cli("info", *argv, "--json")
        assert code == 0, err
        assert sorted(json.loads(stdout.splitlines()[-1])["targets"]) == sorted(rig.names)
    lone = tmp_path / "lone"
    lone.mkdir()
    code, stdout, err = cli("info", blendrig.save(face, lone / "face.obj"), "--json")
    assert code == 0 and "one mesh" not in err, err  # nothing else in its folder: no note


def test_the_landmark_map_cache_is_keyed_by_the_rigs_content(tmp_path, monkeypatch, make_rig):
    from blendrig.capture.surface_map import cache_dir, content_key, map_cache_path

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "blendrig"
    rig = make_rig(K=2)
    path = map_cache_path(rig)
    assert path.parent == tmp_path / "xdg" / "blendrig" / "landmark-maps" and path.suffix == ".npz"
    # the same mesh read back from a float32 file keys the same; another shape or rig does not
    back = blendrig.load(blendrig.save(rig, tmp_path / "r.glb"))
    assert content_key(back) == content_key(rig)
    assert content_key(rig.replace(neutral=rig.neutral * 1.01)) != content_key(rig)
    assert content_key(make_rig(K=2, nx=7)) != content_key(rig)
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/dir")  # not absolute: the XDG rule's default
    assert cache_dir().name == "blendrig" and cache_dir().parent.name == ".cache"
