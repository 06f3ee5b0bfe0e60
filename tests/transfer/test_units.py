"""Units through ``transfer`` (issue 26, item 4): a target scan in millimetres gives a rig in
millimetres, recorded, and a glb of it holds metres (the face reads back its true size); the
registration's scale is reported; a face under 1 cm or over 10 m across is warned about with the
flag that says its units."""

from __future__ import annotations

import json

import numpy as np
import pytest

from blendrig import Rig, load, save
from blendrig.io.face_size import face_across, face_size_warning
from blendrig.io.obj import write_obj
from blendrig.io.ply import write_ply
from blendrig.transfer.register import units_from_scale

from .test_topology import _corners, _grid

SIZE = 0.25  # metres: a face


def _source(tmp_path):
    pos, faces = _grid(15, size=SIZE)
    rise = np.zeros_like(pos)
    rise[:, 2] = 0.02 * np.exp(-((pos[:, 0] ** 2 + pos[:, 1] ** 2) / 0.002))
    rig = Rig(pos, rise[None], ("jawOpen",), faces, units="m")
    path = save(rig, tmp_path / "src.npz")
    return rig, path


def _run(cli, *argv):
    code, out, err = cli(*argv, "--json")
    assert code == 0, err
    return json.loads(out.strip().splitlines()[-1]), err


@pytest.mark.parametrize("scale, units", [(1000.0, "mm"), (100.0, "cm"), (1.0, "m"), (0.9, "m")])
def test_units_from_scale(scale, units):
    assert units_from_scale("m", scale) == units
    assert units_from_scale(None, 1000.0) is None  # unknown stays unknown
    assert units_from_scale("cm", 10.0) == "mm" and units_from_scale("mm", 0.1) == "cm"


def test_a_millimetre_scan_with_markers_reads_back_its_true_size(tmp_path, cli):
    _, path = _source(tmp_path)
    tpos, tfaces = _grid(9, size=SIZE)
    a = 0.4
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    scan = 1000.0 * tpos @ R.T + [10.0, 1600.0, 5.0]  # millimetres, turned and moved
    write_ply(tmp_path / "scan.ply", scan, tfaces)
    (tmp_path / "pairs.csv").write_text("source,target\n" + "".join(
        f"{s},{t}\n" for s, t in zip(_corners(15), _corners(9))))
    res, err = _run(cli, "transfer", "--source", path, "--target-neutral", tmp_path / "scan.ply",
                    "--markers", tmp_path / "pairs.csv", "-o", tmp_path / "new.glb")
    assert res["units"] == "mm" and res["units_from"] == "registration"
    assert abs(res["scale"] - 1000.0) < 1.0 and abs(res["registration"]["scale"] - 1000.0) < 1.0
    assert "x1000 the source" in err and "in mm" in err and "warning" not in err
    back = load(tmp_path / "new.glb")
    assert back.units == "mm"
    assert abs(face_across(back) - SIZE) < 0.01  # metres in the file, read back in mm: 0.25 m, not 250 m
    from blendrig.io.gltf.container import read_container

    doc, _ = read_container(tmp_path / "new.glb")
    hi, lo = np.array(doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["max"]), \
        np.array(doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["min"])
    assert (hi - lo).max() < 1.0  # the glb's own numbers are metres
    rise = back.deltas[0][:, :] @ R  # the rise, in the target's frame, in mm
    assert 15 < np.abs(rise).max() < 25  # 20 mm, as the source's 0.02 m


def test_same_topology_in_mm_and_a_forced_unit_warns(tmp_path, cli):
    src, path = _source(tmp_path)
    write_obj(tmp_path / "mm.obj", 1000.0 * src.neutral, src.faces)
    res, err = _run(cli, "transfer", "--source", path, "--target-neutral", tmp_path / "mm.obj",
                    "-o", tmp_path / "mm.npz")
    assert res["units"] == "mm" and res["units_from"] == "size" and abs(res["scale"] - 1000) < 1e-6
    assert load(tmp_path / "mm.npz").units == "mm"
    # told it is metres: a face 250 m across, warned with the flag that says otherwise
    res, err = _run(cli, "transfer", "--source", path, "--target-neutral", tmp_path / "mm.obj",
                    "-o", tmp_path / "m.glb", "--target-units", "m")
    assert res["units"] == "m" and res["units_from"] == "flag"
    lines = [line for line in err.splitlines() if "across" in line]
    assert len(lines) == 1 and "250 m across" in lines[0] and "--target-units" in lines[0]


def test_face_size_warning():
    pos, faces = _grid(3, size=SIZE)
    rig = Rig(pos, np.zeros((0, len(pos), 3)), (), faces, units="m")
    assert face_size_warning(rig, "f", "--x") is None
    assert "250 m across" in face_size_warning(rig.scaled(1000.0), "f", "--units")
    assert "2.5 mm across" in face_size_warning(rig.scaled(0.01), "f", "--units")
    assert face_size_warning(rig.scaled(1000.0).replace(units="mm"), "f", "--x") is None


def test_eval_and_convert_warn_of_a_face_out_of_size(tmp_path, cli):
    src, _ = _source(tmp_path)
    big = save(src.scaled(1000.0), tmp_path / "big.npz")  # millimetre numbers called metres
    (tmp_path / "t.csv").write_text("time,jawOpen\n0,0\n0.1,1\n")
    code, _, err = cli("eval", big, tmp_path / "t.csv", "-o", tmp_path / "o.npz")
    lines = [line for line in err.splitlines() if "across" in line]
    assert code == 0 and len(lines) == 1 and "250 m across (units m)" in lines[0] and "--from-units" in lines[0]
    code, _, err = cli("convert", big, tmp_path / "o.glb")
    assert code == 0 and "250 m across" in err and "--from-units" in err
    code, _, err = cli("convert", big, tmp_path / "ok.glb", "--from-units", "mm")
    assert code == 0 and "across" not in err
