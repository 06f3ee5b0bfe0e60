"""Naming conventions: ARKit, Live Link, _L/_R suffix, MediaPipe, and the mapping between them."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.names import (
    ARKIT_NAMES,
    LIVELINK_NAMES,
    MEDIAPIPE_NAMES,
    STYLES,
    canonical,
    convert_name,
    convert_names,
    map_names,
    split_half,
)


def _facecap_names(path) -> list[str]:
    data = path.read_bytes()
    n = struct.unpack("<I", data[12:16])[0]
    gltf = json.loads(data[20:20 + n])
    return next(m["extras"]["targetNames"] for m in gltf["meshes"] if m.get("extras", {}).get("targetNames"))


def _ict_listed(ict_dir) -> list[str]:
    return json.loads((ict_dir / "vertex_indices.json").read_text())["expressions"]


def _ict_files(ict_dir) -> list[str]:
    return sorted(p.stem for p in (ict_dir / "expressions").glob("*.obj"))


# ------------------------------------------------------------------ the name tables

def test_arkit_names_in_apples_order():
    assert len(ARKIT_NAMES) == 52 == len(set(ARKIT_NAMES))
    assert ARKIT_NAMES[:3] == ("eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft")
    # Apple: jawForward, jawLeft, jawRight, jawOpen, ... mouthPucker, mouthLeft, mouthRight
    assert ARKIT_NAMES[14:18] == ("jawForward", "jawLeft", "jawRight", "jawOpen")
    assert ARKIT_NAMES[21:23] == ("mouthLeft", "mouthRight")
    assert ARKIT_NAMES[41] == "browDownLeft" and ARKIT_NAMES[-1] == "tongueOut"


def test_livelink_names_are_the_csv_header(livelink_csv):
    header = livelink_csv.read_text().splitlines()[0].split(",")
    assert tuple(header[2:54]) == LIVELINK_NAMES
    # the two swapped pairs relative to Apple's order
    assert LIVELINK_NAMES.index("JawRight") < LIVELINK_NAMES.index("JawLeft")
    assert LIVELINK_NAMES.index("MouthRight") < LIVELINK_NAMES.index("MouthLeft")
    assert {canonical(n) for n in LIVELINK_NAMES} == set(ARKIT_NAMES)


def test_mediapipe_names():
    assert len(MEDIAPIPE_NAMES) == 52 and MEDIAPIPE_NAMES[0] == "_neutral"
    assert "tongueOut" not in MEDIAPIPE_NAMES
    assert set(MEDIAPIPE_NAMES[1:]) == set(ARKIT_NAMES) - {"tongueOut"}
    assert MEDIAPIPE_NAMES[1:4] == ("browDownLeft", "browDownRight", "browInnerUp")


# ------------------------------------------------------------------ canonical / convert

@pytest.mark.parametrize("name, expected", [
    ("eyeBlinkLeft", "eyeBlinkLeft"),
    ("EyeBlinkLeft", "eyeBlinkLeft"),
    ("eyeBlink_L", "eyeBlinkLeft"),
    ("EYE_BLINK_R", "eyeBlinkRight"),
    ("eyeblink.l", "eyeBlinkLeft"),
    ("mouthSmile_R", "mouthSmileRight"),
    ("JawLeft", "jawLeft"),         # a direction, not a side
    ("mouthRight", "mouthRight"),
    ("browInnerUp", "browInnerUp"),
    ("TongueOut", "tongueOut"),
    ("jaw_L", None),                # not an ARKit spelling of jawLeft
    ("browInnerUp_L", None),        # a half: see split_half
    ("cheekRaiser_L", None),
    ("PupilDilate_R", None),
    ("_neutral", None),
    ("", None),
])
def test_canonical(name, expected):
    assert canonical(name) == expected


def test_split_half():
    assert split_half("browInnerUp_L") == ("browInnerUp", "L")
    assert split_half("CheekPuffRight") == ("cheekPuff", "R")
    assert split_half("eyeBlink_L") is None
    assert split_half("jawOpen") is None


def test_convert_every_style_round_trips():
    for style in STYLES:
        spelled = convert_names(ARKIT_NAMES, style)
        assert len(set(spelled)) == 52
        assert tuple(canonical(n) for n in spelled) == ARKIT_NAMES
    assert convert_names(ARKIT_NAMES, "livelink")[0] == "EyeBlinkLeft"
    suffix = convert_names(ARKIT_NAMES, "suffix")
    assert suffix[0] == "eyeBlink_L" and "jawLeft" in suffix and "mouthRight" in suffix and "browInnerUp" in suffix
    assert convert_name("browInnerUp_R", "livelink") == "BrowInnerUpRight"
    assert convert_name("BrowInnerUpRight", "suffix") == "browInnerUp_R"
    assert convert_names(["cheekRaiser_L", "_neutral", "tongueOut"], "mediapipe") == ("cheekRaiser_L", "_neutral", "tongueOut")


def test_convert_facecap_names_to_livelink(facecap_decoded_glb):
    names = _facecap_names(facecap_decoded_glb)
    assert set(convert_names(names, "livelink")) == set(LIVELINK_NAMES)
    assert convert_names(convert_names(names, "arkit"), "suffix") == tuple(names)


def test_convert_errors():
    with pytest.raises(BlendrigError, match="style must be one of"):
        convert_names(["a"], "maya")
    with pytest.raises(BlendrigError, match="both become 'eyeBlinkLeft'"):
        convert_names(["eyeBlinkLeft", "EyeBlinkLeft"], "arkit")
    with pytest.raises(BlendrigError, match="not one str"):
        convert_names("eyeBlinkLeft", "arkit")
    with pytest.raises(BlendrigError, match=r"names\[1\] must be a str"):
        convert_names(["a", 3], "arkit")
    with pytest.raises(BlendrigError, match="name must be a str"):
        canonical(None)


# ------------------------------------------------------------------ map_names

def test_livelink_to_ict_listed(ict_dir):
    ict = _ict_listed(ict_dir)
    assert len(ict) == 53
    m = map_names(LIVELINK_NAMES, ict)
    assert m.unmatched_source == ("TongueOut",)   # ICT has no tongue target
    assert m.unmatched_target == ()
    assert len(m.pairs) == 53
    d = dict((t, s) for s, t in m.pairs)
    assert d["browInnerUp_L"] == d["browInnerUp_R"] == "BrowInnerUp"
    assert d["cheekPuff_L"] == d["cheekPuff_R"] == "CheekPuff"
    assert d["eyeBlink_L"] == "EyeBlinkLeft" and d["jawLeft"] == "JawLeft"
    report = m.report()
    assert "unmatched source: TongueOut" in report and "unmatched target: none" in report
    assert "BrowInnerUp feeds browInnerUp_L, browInnerUp_R" in report


def test_livelink_to_ict_files_and_back(ict_dir):
    files = _ict_files(ict_dir)
    assert len(files) == 57
    m = map_names(LIVELINK_NAMES, files)
    assert set(m.unmatched_target) == {"cheekRaiser_L", "cheekRaiser_R", "PupilDilate_L", "PupilDilate_R"}
    assert m.unmatched_source == ("TongueOut",)
    back = map_names(files, ARKIT_NAMES)
    assert set(back.unmatched_source) == {"cheekRaiser_L", "cheekRaiser_R", "PupilDilate_L", "PupilDilate_R"}
    assert back.unmatched_target == ("tongueOut",)
    assert "browInnerUp is the mean of browInnerUp_L, browInnerUp_R" in back.report()


def test_matrix_and_apply_planted(ict_dir):
    ict = _ict_listed(ict_dir)
    m = map_names(LIVELINK_NAMES, ict)
    rng = np.random.default_rng(0)
    w = rng.uniform(size=(5, 52))
    out = m.apply(w)
    assert out.shape == (5, 53)
    src = {n: i for i, n in enumerate(LIVELINK_NAMES)}
    for j, t in enumerate(ict):
        key = {"browInnerUp_L": "BrowInnerUp", "browInnerUp_R": "BrowInnerUp",
               "cheekPuff_L": "CheekPuff", "cheekPuff_R": "CheekPuff"}.get(t) or convert_name(t, "livelink")
        np.testing.assert_array_equal(out[:, j], w[:, src[key]])
    # the other way: halves averaged
    back = map_names(ict, ARKIT_NAMES)
    M = back.matrix()
    assert M.shape == (52, 53)
    x = rng.uniform(size=53)
    y = back.apply(x)
    i_brow = ARKIT_NAMES.index("browInnerUp")
    assert y[i_brow] == pytest.approx((x[ict.index("browInnerUp_L")] + x[ict.index("browInnerUp_R")]) / 2)
    assert y[ARKIT_NAMES.index("tongueOut")] == 0.0
    assert y[ARKIT_NAMES.index("eyeBlinkRight")] == x[ict.index("eyeBlink_R")]
    np.testing.assert_allclose(M.sum(axis=1), np.r_[np.ones(51), 0.0])   # tongueOut is last
    M[0, 0] = 99.0          # matrix() returns a copy
    assert back.matrix()[0, 0] != 99.0


def test_facecap_to_arkit_all_matched(facecap_decoded_glb):
    names = _facecap_names(facecap_decoded_glb)
    m = map_names(names, ARKIT_NAMES)
    assert len(m.pairs) == 52 and m.unmatched_source == () and m.unmatched_target == ()
    M = m.matrix()
    assert (M.sum(axis=0) == 1).all() and (M.sum(axis=1) == 1).all()   # a permutation
    assert ("browInnerUp", "browInnerUp") in m.pairs and ("eyeBlink_L", "eyeBlinkLeft") in m.pairs


def test_mediapipe_to_arkit():
    m = map_names(MEDIAPIPE_NAMES, ARKIT_NAMES)
    assert m.unmatched_source == ("_neutral",)
    assert m.unmatched_target == ("tongueOut",)
    assert len(m.pairs) == 51 and all(s == t for s, t in m.pairs)


def test_exact_match_wins_first():
    # "eyeBlinkLeft" exists in both: the exact pair wins over the look-alike "EyeBlinkLeft".
    m = map_names(["EyeBlinkLeft", "eyeBlinkLeft"], ["eyeBlinkLeft", "eyeBlink_L"])
    assert set(m.pairs) == {("eyeBlinkLeft", "eyeBlinkLeft"), ("EyeBlinkLeft", "eyeBlink_L")}
    # A whole channel present in the target is matched as a whole, halves stay unmatched.
    m = map_names(["browInnerUp"], ["browInnerUp", "browInnerUp_L", "browInnerUp_R"])
    assert m.pairs == (("browInnerUp", "browInnerUp"),)
    assert m.unmatched_target == ("browInnerUp_L", "browInnerUp_R")


def test_one_half_only():
    m = map_names(["browInnerUp"], ["browInnerUp_L", "jawOpen"])
    assert m.pairs == (("browInnerUp", "browInnerUp_L"),)
    np.testing.assert_array_equal(m.apply([0.7]), [0.7, 0.0])


def test_map_names_errors():
    with pytest.raises(BlendrigError, match="source has the name 'a' twice"):
        map_names(["a", "a"], ["a"])
    with pytest.raises(BlendrigError, match="target must be a sequence"):
        map_names(["a"], "a")
    m = map_names(["a", "b"], ["b"])
    with pytest.raises(BlendrigError, match=r"weights must have shape \(\?, 2\)"):
        m.apply(np.zeros((3, 5)))
    with pytest.raises(BlendrigError, match="NaN"):
        m.apply([np.nan, 0.0])
    assert m.unmatched_source == ("a",) and "unmatched source: a" in m.report()
