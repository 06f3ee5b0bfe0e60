"""USD with bad input: a stage with no mesh, point indices out of range, a BlendShape bound to a
mesh of another size, an unknown time code rate, broken files and malformed blendrig customData
are one FormatError naming the file (API), and one line with exit 2 through ``blendrig convert``
(CLI); USD's own warnings never reach the terminal as extra lines."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from blendrig.errors import BlendrigError, FormatError
from blendrig.io.usd import read_usd, read_usd_animation, write_usd

try:
    from pxr import Usd, UsdGeom, UsdSkel, Vt
    NO_PXR = None
except ImportError as exc:
    NO_PXR = exc


@pytest.fixture(autouse=True)
def usd_core(require):
    require(NO_PXR is None, f"the USD fault tests need usd-core, the [usd] extra: pip install -e '.[usd]' ({NO_PXR})")




def good(d: Path, make_rig) -> Path:
    """A small rig written by blendrig, with an animation (the base every case edits)."""
    from blendrig import Animation

    rig = make_rig(nx=5, ny=4, K=2, seed=1, units="cm")
    rig = rig.replace(deltas=np.where(np.arange(rig.V)[None, :, None] < 4, rig.deltas, 0.0))  # sparse
    anim = Animation(np.arange(4) / 30, np.random.default_rng(0).uniform(0, 1, (4, 2)), rig.names)
    return write_usd(rig, d / "good.usda", animation=anim)


def edit(src: Path, dst: Path, change) -> Path:
    stage = Usd.Stage.Open(str(src))
    change(stage)
    stage.GetRootLayer().Export(str(dst))
    return dst


def _no_mesh(stage):
    stage.RemovePrim("/Rig/mesh")
    stage.GetPrimAtPath("/Rig").SetCustomData({})


def _out_of_range(stage):
    UsdSkel.BlendShape(stage.GetPrimAtPath("/Rig/mesh/t0")).GetPointIndicesAttr().Set(Vt.IntArray([0, 1, 2, 99]))


def _other_size(stage):
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath("/Rig/mesh/t1"))
    bs.GetPointIndicesAttr().Block()
    bs.GetOffsetsAttr().Set(Vt.Vec3fArray([(0, 0, 1)] * 12))


def _count_mismatch(stage):
    UsdSkel.BlendShape(stage.GetPrimAtPath("/Rig/mesh/t0")).GetPointIndicesAttr().Set(Vt.IntArray([0, 1]))


def _bad_rate(stage):
    stage.SetTimeCodesPerSecond(0)


def _inbetween_one(stage):
    ib = UsdSkel.BlendShape(stage.GetPrimAtPath("/Rig/mesh/t0")).CreateInbetween("ib0")
    ib.SetWeight(1.0)
    ib.SetOffsets(Vt.Vec3fArray([(0, 0, 1)] * 4))


def _targets_short(stage):
    UsdSkel.BindingAPI(stage.GetPrimAtPath("/Rig/mesh")).GetBlendShapeTargetsRel().SetTargets(["/Rig/mesh/t0"])


def _bad_json(stage):
    stage.GetPrimAtPath("/Rig").SetCustomData({"blendrig": {"json": "{not json"}})


def _newer(stage):
    stage.GetPrimAtPath("/Rig").SetCustomData({"blendrig": {"json": '{"format_version": 99}'}})


def _faces_range(stage):
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Rig/mesh")).GetFaceVertexIndicesAttr()
    idx = list(attr.Get())
    idx[5] = 500
    attr.Set(Vt.IntArray(idx))


def _weights_short(stage):
    UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skel/Anim")).GetBlendShapeWeightsAttr().Set(Vt.FloatArray([0.5]), 1.0)


RIG_CASES = [
    (_no_mesh, r"the stage has no Mesh prim"),
    (_out_of_range, r"BlendShape /Rig/mesh/t0 \('t0'\): point index 99 is out of range; mesh /Rig/mesh has 20 points"),
    (_other_size, r"has 12 offsets and no pointIndices, but it is bound to mesh /Rig/mesh of 20 points: a blend shape of a mesh of another size"),
    (_count_mismatch, r"has 2 pointIndices for 4 offsets"),
    (_inbetween_one, r"in-between inbetweens:ib0 has weight 1.0; it must be finite and neither 0 nor 1"),
    (_targets_short, r"skel:blendShapes lists 2 names, skel:blendShapeTargets 1 prims"),
    (_bad_json, r"customData blendrig.json is not JSON"),
    (_newer, r"format_version 99 is not one this blendrig reads"),
    (_faces_range, r"faceVertexIndices reach 500; the mesh has 20 points"),
]
ANIM_CASES = [
    (_bad_rate, r"timeCodesPerSecond is 0.0: an unknown time code rate"),
    (_weights_short, r"blendShapeWeights at time 1 has 1 values for 2 blendShapes"),
]


@pytest.mark.parametrize("change,match", RIG_CASES, ids=[c[0].__name__ for c in RIG_CASES])
def test_bad_rig_stage_is_a_format_error(change, match, tmp_path, make_rig):
    bad = edit(good(tmp_path, make_rig), tmp_path / "bad.usda", change)
    with pytest.raises(FormatError, match=match) as info:
        read_usd(bad)
    assert str(info.value).startswith(str(bad)) and "\n" not in str(info.value)


@pytest.mark.parametrize("change,match", ANIM_CASES, ids=[c[0].__name__ for c in ANIM_CASES])
def test_bad_animation_is_a_format_error(change, match, tmp_path, make_rig):
    bad = edit(good(tmp_path, make_rig), tmp_path / "bad.usda", change)
    with pytest.raises(FormatError, match=match):
        read_usd_animation(bad)
    if change is _bad_rate:  # the caller can say the rate
        assert read_usd_animation(bad, fps=30).times[1] == pytest.approx(1 / 30)


@pytest.mark.parametrize("content,match", [
    (b"garbage, not a layer", r"not a readable USD file: .*is not a valid usda layer"),
    (b"#usda 1.0\ndef Mesh \"m\" {\n point3f[] points = [(0,0,0), (1,]\n}\n", r"not a readable USD file: .*broken\.usda:3:34: parse error matching Sdf_TextFileFormatParser::TupleValueClose"),
    (b"PXR-USDC\x00\x01", r"not a readable USD file"),
    (b"", r"not a readable USD file"),
])
def test_broken_files(content, match, tmp_path):
    suffix = ".usdc" if content.startswith(b"PXR") else ".usda"
    p = tmp_path / f"broken{suffix}"
    p.write_bytes(content)
    with pytest.raises(FormatError, match=match) as info:
        read_usd(p)
    assert "\n" not in str(info.value) and "pxrInternal" not in str(info.value)


def test_truncated_usdc(tmp_path, make_rig):
    good_c = write_usd(make_rig(), tmp_path / "g.usdc")
    data = good_c.read_bytes()
    bad = tmp_path / "cut.usdc"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match=r"cut\.usdc: not a readable USD file"):
        read_usd(bad)


def test_usd_warnings_become_python_warnings(tmp_path, make_rig, capfd):
    """A reference to a missing file is USD's warning on descriptor 2: it becomes one Python
    warning naming the file, and nothing reaches the terminal by itself."""
    p = tmp_path / "ref.usda"
    p.write_text('#usda 1.0\ndef Mesh "m" (references = @missing.usda@) {\n'
                 '  point3f[] points = [(0,0,0), (1,0,0), (0,1,0)]\n  int[] faceVertexCounts = [3]\n'
                 '  int[] faceVertexIndices = [0, 1, 2]\n}\n')
    capfd.readouterr()
    with pytest.warns(UserWarning, match=r"ref\.usda: USD: .*Could not open asset @missing\.usda@"):
        rig = read_usd(p)
    assert rig.V == 3 and rig.K == 0
    assert capfd.readouterr().err == ""


# --------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize("change,match", RIG_CASES[:4], ids=[c[0].__name__ for c in RIG_CASES[:4]])
def test_convert_bad_stage_is_one_line(change, match, tmp_path, make_rig, cli_run, contract):
    bad = edit(good(tmp_path, make_rig), tmp_path / "bad.usda", change)
    code, out, err = cli_run("convert", bad, tmp_path / "out.npz")
    assert contract("usd bad input", code, out, err, named=bad) == 2
    assert re.search(match, err), err
    assert not (tmp_path / "out.npz").exists()


def test_convert_subprocess_keeps_usd_noise_off_stderr(tmp_path, console_script):
    """The real process: USD's C++ warning (a missing reference) and error (no mesh) give exactly
    one stderr line, exit 2."""
    p = tmp_path / "ref.usda"
    p.write_text('#usda 1.0\ndef Xform "x" (references = @missing.usda@) {\n}\n')
    res = subprocess.run([str(console_script), "convert", str(p), str(tmp_path / "o.npz")],
                         capture_output=True, text=True, timeout=120)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert "ref.usda: the stage has no Mesh prim" in lines[0]


def test_write_refuses_what_usd_cannot_hold(tmp_path, make_rig):
    from blendrig.rig import Part

    rig = make_rig()
    with pytest.raises(BlendrigError, match=r"rig.neutral\[0, 0\] is 1e\+39, beyond the largest float32"):
        write_usd(rig.replace(neutral=np.where(np.arange(rig.V)[:, None] == 0, 1e39, rig.neutral)), tmp_path / "a.usda")
    shared = rig.replace(parts=(Part("a", 0, 10, 0, 20), Part("b", 10, rig.V, 20, rig.M)))
    with pytest.raises(BlendrigError, match=r"part 'a' has faces on vertices of another part"):
        write_usd(shared, tmp_path / "b.usda")
    with pytest.raises(BlendrigError, match="rig must be a Rig; got str"):
        write_usd("face", tmp_path / "c.usda")
    assert not any(tmp_path.iterdir())
