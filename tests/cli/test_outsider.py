"""What an outsider pass found (issue 26): an avatar and a take the other tests do not use (the
synthetic avatar with two extra targets and no eye-look shapes, frames 1500-1799 of the real Live
Link take) through eval into USD, then `info` and `convert` of that USD file.

- `info take.usdc` said "weights anim none" of a USD scene that holds a 300-frame take;
- `convert take.usdc rig.npz` wrote the face rig and said nothing of the scene's other meshes,
  materials, textures, skin weights and take it left out."""

from __future__ import annotations

import json

import numpy as np
import pytest

from blendrig.testing.avatar import build_avatar


@pytest.fixture
def usd_take(tmp_path, cli, livelink_csv, require):
    try:
        import pxr  # noqa: F401
    except ImportError as exc:
        require(False, f"these need usd-core, the [usd] extra ({exc})")
    avatar = build_avatar(tmp_path / "other.glb", extra_targets=2)
    rows = livelink_csv.read_text().splitlines()
    take = tmp_path / "take.csv"
    take.write_text("\n".join([rows[0]] + rows[1500:1800]) + "\n")
    code, _, err = cli("eval", avatar, take, "-o", tmp_path / "take.usdc")
    assert code == 0, err
    return tmp_path / "take.usdc", take


def test_info_of_a_usd_scene_describes_its_take(usd_take, cli):
    usd, csv = usd_take
    code, out, err = cli("info", usd, "--json")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["animation"]["frames"] == 300 and res["animation"]["curves"] >= 5
    names = {c["name"] for c in res["take"]["channels"]}
    assert {"HeadYaw", "LeftEyePitch", "RightEyeYaw"} <= names
    import blendrig

    src = blendrig.load_weights(csv)
    pitch = next(c for c in res["take"]["channels"] if c["name"] == "LeftEyePitch")
    assert pitch["min"] == pytest.approx(float(np.min(src.channels["LeftEyePitch"])), abs=1e-6)


def test_convert_of_a_usd_scene_to_a_rig_names_what_it_leaves(usd_take, cli, tmp_path):
    usd, _ = usd_take
    code, _, err = cli("convert", usd, tmp_path / "rig.npz")
    assert code == 0, err
    line = [ln for ln in err.splitlines() if "not written from take.usdc" in ln]
    assert len(line) == 1, err
    for words in ("mesh(es) outside the rig", "material(s)", "texture(s)", "skin weights", "a take of 300 frames"):
        assert words in line[0], (words, line[0])
    # and the take it names is there to be had, as the line says
    code, _, err = cli("convert", usd, tmp_path / "take.csv")
    assert code == 0, err
    import blendrig

    assert blendrig.load_weights(tmp_path / "take.csv").T == 300
