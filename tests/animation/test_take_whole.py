"""One take, whole (issue 26, item 1): a take is its weight curves and its channels (head and eye
rotations, translations, a glb take's node channels), its rate and its units. simplify,
retarget, eval, convert and the take formats (npz, CSV, glb) carry every channel, or name in one
line what a format cannot hold; ``info TAKE`` describes it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig.animation import Animation
from blendrig.animation.keys import (
    ANGLE_TOLERANCE,
    channel_kind,
    channel_tolerances,
    simplify,
)
from blendrig.errors import BlendrigError

HEAD = ("HeadYaw", "HeadPitch", "HeadRoll")


def _planted(names, T=120, fps=30.0, seed=0, units="cm"):
    """Smooth curves and head/eye/translation channels with known shapes."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / fps
    W = np.stack([0.5 + 0.5 * np.sin(2 * np.pi * (0.3 + 0.2 * k) * t + rng.uniform(0, 6)) for k in range(len(names))], axis=1)
    ch = {"HeadYaw": 0.3 * np.sin(1.1 * t), "HeadPitch": 0.2 * np.cos(0.7 * t), "HeadRoll": 0.1 * np.sin(2.3 * t),
          "LeftEyeYaw": 0.4 * np.sin(3.0 * t), "HeadX": 1.5 * np.sin(0.5 * t), "HeadY": np.zeros(T),
          "HeadZ": 0.2 * t}
    return Animation(t, W, tuple(names), ch, units=units)


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


# --------------------------------------------------------------------------- the library
def test_simplified_channels_keep_their_own_tolerance():
    take = _planted(["a", "b", "c"])
    tol = channel_tolerances(take, position=0.01)
    assert tol["HeadYaw"] == ANGLE_TOLERANCE and tol["HeadX"] == 0.01
    assert channel_kind("HeadRoll") == "angle" and channel_kind("HeadZ") == "position"
    assert channel_kind("grp_transform.rotation.x") == "angle" and channel_kind("foo") == "other"
    for interp in ("cubicspline", "linear"):
        for shared in (False, True):
            res = simplify(take, 0.01, interpolation=interp, shared=shared, channel_tolerance=tol)
            a = res.animation
            assert set(a.channels) == set(take.channels) and a.units == "cm"
            back = a.sample_channels(take.times)
            for name, v in take.channels.items():
                err = np.abs(back[name] - v).max()
                assert err <= tol[name] * (1 + 1e-9), (name, err)
                assert res.channel_errors[name] == pytest.approx(err, abs=1e-12)
                assert len(res.channel_keys[name]) < take.T  # really simplified
            assert np.abs(a.sample(take.times) - take.weights).max() <= 0.01 + 1e-9
            # every channel's own keys are key times of the result
            for idx in res.channel_keys.values():
                assert np.isin(take.times[idx], a.times).all()
    # a tighter angle tolerance keeps more keys
    loose = simplify(take, 0.01, channel_tolerance={"HeadYaw": 0.01}).channel_keys["HeadYaw"]
    tight = simplify(take, 0.01, channel_tolerance={"HeadYaw": 0.0005}).channel_keys["HeadYaw"]
    assert len(tight) > len(loose)
    with pytest.raises(BlendrigError, match="not channels of the animation"):
        simplify(take, 0.01, channel_tolerance={"Nose": 0.1})
    with pytest.raises(BlendrigError, match=r"channel_tolerance\['HeadYaw'\] must be a positive number"):
        simplify(take, 0.01, channel_tolerance={"HeadYaw": -1})


def test_units_and_rate_travel_with_the_take(tmp_path):
    take = _planted(["a", "b"])
    assert take.fps == pytest.approx(30.0)
    assert take.resample(60.0).units == "cm" and take.select(["b"]).units == "cm"
    back = blendrig.load_weights(blendrig.save_weights(take, tmp_path / "t.npz"))
    assert back.units == "cm" and set(back.channels) == set(take.channels)
    np.testing.assert_array_equal(back.channels["HeadX"], take.channels["HeadX"])
    with pytest.warns(UserWarning, match=r"a CSV holds no units: the channels HeadX, HeadY, HeadZ are in cm"):
        blendrig.save_weights(take, tmp_path / "t.csv")
    csv = blendrig.load_weights(tmp_path / "t.csv")
    assert set(csv.channels) == set(take.channels) and csv.units is None
    with pytest.raises(BlendrigError, match="units must be one of"):
        Animation(take.times, take.weights, take.names, units="inch")


# --------------------------------------------------------------------------- the commands
@pytest.fixture
def files(tmp_path, make_rig):
    rig = make_rig(K=4, units="cm")
    take = _planted(rig.names)
    return {"dir": tmp_path, "rig": rig, "rig_path": blendrig.save(rig, tmp_path / "face.npz"),
            "take": take, "csv": blendrig.save_weights(take, tmp_path / "take.npz")}


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_simplify_writes_every_channel(cli, files, suffix):
    out = files["dir"] / f"keys{suffix}"
    code, stdout, err = cli("simplify", files["csv"], "--tolerance", "0.01", "-o", out, "--json",
                            "--angle-tolerance", "0.004", "--position-tolerance", "0.02")
    assert code == 0, err
    j = _last_json(stdout)
    back = blendrig.load_weights(out)
    take = files["take"]
    assert set(back.channels) == set(take.channels)
    for name, v in take.channels.items():
        tol = 0.004 if name in HEAD or name == "LeftEyeYaw" else 0.02
        assert j["channels"][name]["tolerance"] == tol
        assert np.abs(back.sample_channels(take.times)[name] - v).max() <= tol * (1 + 1e-6), name
    assert j["interpolation"] == "linear" if suffix == ".csv" else j["interpolation"] in ("linear", "cubicspline")
    assert j["bytes"] == out.stat().st_size and j["dense_bytes"] > 0
    if suffix == ".npz":
        assert back.units == "cm"


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".usdc"])
def test_simplify_writes_the_smallest_of_its_choices(cli, livelink_csv, tmp_path, suffix, require):
    """The default keys write no more bytes than any forced choice of keys and times (a real
    Live Link take, 300 frames: an .npz of spline keys at per-target times was 3 times the size of
    linear keys at shared times, and larger than the dense take)."""
    if suffix == ".usdc":
        try:
            import pxr  # noqa: F401
        except ImportError as exc:
            require(False, f"USD needs usd-core, the [usd] extra ({exc})")
    rows = livelink_csv.read_text().splitlines()
    take = tmp_path / "take.csv"
    take.write_text("\n".join([rows[0]] + rows[1500:1800]) + "\n")
    code, stdout, err = cli("simplify", take, "-o", tmp_path / f"auto{suffix}", "--json")
    assert code == 0, err
    auto = _last_json(stdout)["bytes"]
    sizes = {}
    for interp in (("linear",) if suffix != ".npz" else ("linear", "cubicspline")):
        for times in ("shared", "per-target"):
            out = tmp_path / f"{interp}-{times}{suffix}"
            code, stdout, err = cli("simplify", take, "-o", out, "--interpolation", interp, "--times", times, "--json")
            assert code == 0, err
            sizes[interp, times] = _last_json(stdout)["bytes"]
    assert auto == min(sizes.values()), (auto, sizes)
    assert auto < _last_json(stdout)["dense_bytes"]


def test_simplify_onto_a_rebuilt_glb_names_the_channels_it_drops(cli, files):
    out = files["dir"] / "keys.glb"
    code, _, err = cli("simplify", files["csv"], "--rig", files["rig_path"], "-o", out, "--json")
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if "channels not written" in ln]
    assert len(lines) == 1 and "HeadYaw" in lines[0] and "HeadX" in lines[0]


def test_retarget_passes_the_channels_through_or_through_the_map(cli, files):
    d = files["dir"]
    code, stdout, err = cli("retarget", files["csv"], "--to", files["rig_path"], "-o", d / "r.npz", "--json")
    assert code == 0, err
    back = blendrig.load_weights(d / "r.npz")
    take = files["take"]
    assert set(back.channels) == set(take.channels) and back.units == "cm"
    for name, v in take.channels.items():
        np.testing.assert_array_equal(back.channels[name], v)
    (d / "map.csv").write_text("source,target,scale\n" + "".join(f"{n},{n},1\n" for n in files["rig"].names)
                               + "HeadYaw,HeadYaw,-1\nHeadX,HeadSide,2\n")
    code, stdout, err = cli("retarget", files["csv"], "--to", files["rig_path"], "--map", d / "map.csv",
                            "-o", d / "m.csv", "--json")
    assert code == 0, err
    j = _last_json(stdout)
    assert j["mapped_channels"] == ["HeadX", "HeadYaw"]
    back = blendrig.load_weights(d / "m.csv")
    np.testing.assert_allclose(back.channels["HeadYaw"], -take.channels["HeadYaw"])
    np.testing.assert_allclose(back.channels["HeadSide"], 2 * take.channels["HeadX"])
    assert "HeadX" not in back.channels
    np.testing.assert_allclose(back.channels["HeadPitch"], take.channels["HeadPitch"])


def test_eval_to_frames_names_the_channels_it_cannot_apply(cli, files):
    out = files["dir"] / "frames.npz"
    code, _, err = cli("eval", files["rig_path"], files["csv"], "-o", out)
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if "not applied" in ln]
    assert len(lines) == 1 and "Head" in lines[0] and "LeftEye" in lines[0]


def test_convert_of_a_take_keeps_every_channel(cli, files):
    d = files["dir"]
    code, stdout, err = cli("convert", files["csv"], d / "t.csv", "--names", "livelink", "--json")
    assert code == 0, err
    back = blendrig.load_weights(d / "t.csv", names_style="livelink")
    assert set(back.channels) == set(files["take"].channels)
    code, _, err = cli("convert", d / "t.csv", d / "t.npz", "--from-units", "cm", "--units", "mm", "--json")
    assert code == 0, err
    mm = blendrig.load_weights(d / "t.npz")
    assert mm.units == "mm"
    np.testing.assert_allclose(mm.channels["HeadX"], 10 * files["take"].channels["HeadX"])
    np.testing.assert_allclose(mm.channels["HeadYaw"], files["take"].channels["HeadYaw"])  # an angle


def test_info_describes_a_take(cli, files):
    code, stdout, err = cli("info", files["csv"], "--rig", files["rig_path"], "--json")
    assert code == 0, err
    j = _last_json(stdout)
    take = files["take"]
    assert j["frames"] == take.T and j["fps"] == pytest.approx(30.0) and j["duration"] == pytest.approx(take.duration)
    assert j["units"] == "cm" and [c["name"] for c in j["curves"]] == list(take.names)
    ch = {c["name"]: c for c in j["channels"]}
    assert set(ch) == set(take.channels)
    assert ch["HeadYaw"]["units"] == "rad" and ch["HeadX"]["units"] == "cm"
    assert ch["HeadYaw"]["min"] == pytest.approx(take.channels["HeadYaw"].min())
    assert ch["HeadZ"]["max"] == pytest.approx(take.channels["HeadZ"].max())
    assert j["match"]["unmatched_curves"] == [] and len(j["match"]["matched"]) == take.K
    code, table, err = cli("info", files["csv"])
    assert code == 0, err
    assert "channels      7" in table and "HeadYaw" in table and " rad" in table


# --------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def short_take(livelink_csv, tmp_path_factory):
    """300 frames of the Live Link take with a planted head turn (its own head channels are 0)."""
    take = blendrig.load_weights(livelink_csv)
    n = 300
    ch = {k: np.asarray(v[:n]) for k, v in take.channels.items()}
    t = take.times[:n]
    ch.update(HeadYaw=0.3 * np.sin(t), HeadPitch=0.2 * np.cos(2 * t), HeadRoll=0.1 * np.sin(3 * t))
    out = tmp_path_factory.mktemp("take") / "take.csv"
    return blendrig.save_weights(Animation(t, take.weights[:n], take.names, ch), out)


@pytest.mark.slow
def test_simplified_glb_of_facecap_is_no_larger_and_keeps_the_head(cli, facecap_glb, short_take, tmp_path):
    d = tmp_path
    code, _, err = cli("eval", facecap_glb, short_take, "-o", d / "dense.glb")
    assert code == 0, err
    code, stdout, err = cli("simplify", short_take, "--rig", facecap_glb, "-o", d / "keys.glb", "--json")
    assert code == 0, err
    j = _last_json(stdout)
    assert j["bytes"] == (d / "keys.glb").stat().st_size
    assert j["dense_bytes"] == (d / "dense.glb").stat().st_size  # the dense take, written the same way
    assert j["bytes"] <= j["dense_bytes"], j
    assert j["bytes"] == min(c["bytes"] for c in j["candidates"]) and len(j["candidates"]) == 4
    assert {(c["interpolation"], c["shared"]) for c in j["candidates"]} == {
        (i, s) for i in ("cubicspline", "linear") for s in (False, True)}
    dense = blendrig.load_weights(d / "dense.glb")
    keys = blendrig.load_weights(d / "keys.glb")
    assert set(keys.channels) == set(dense.channels) and any(k.startswith("grp_transform.rotation") for k in keys.channels)
    # the head node's quaternion follows the dense one within the angle tolerance
    for k, v in dense.channels.items():
        assert np.abs(keys.sample_channels(dense.times)[k] - v).max() < 2 * ANGLE_TOLERANCE, k
    # simplifying the glb take again keeps its node channels (a take's own node channels)
    code, _, err = cli("simplify", d / "keys.glb", "--rig", facecap_glb, "-o", d / "again.glb")
    assert code == 0, err
    assert set(blendrig.load_weights(d / "again.glb").channels) == set(dense.channels)
    code, _, err = cli("convert", d / "keys.glb", d / "keys.csv")
    assert code == 0, err
    assert set(blendrig.load_weights(d / "keys.csv").channels) == set(dense.channels)


@pytest.mark.slow
def test_retarget_and_info_of_the_live_link_take(cli, facecap_glb, livelink_csv, tmp_path):
    code, stdout, err = cli("retarget", livelink_csv, "--to", facecap_glb, "-o", tmp_path / "r.csv", "--json")
    assert code == 0, err
    src = blendrig.load_weights(livelink_csv)
    back = blendrig.load_weights(tmp_path / "r.csv")
    assert len(src.channels) == 9 and set(back.channels) == set(src.channels)
    np.testing.assert_array_equal(back.channels["LeftEyeYaw"], src.channels["LeftEyeYaw"])
    code, stdout, err = cli("info", livelink_csv, "--rig", facecap_glb, "--json")
    assert code == 0, err
    j = _last_json(stdout)
    assert j["frames"] == 4030 and j["fps"] == pytest.approx(29.98, abs=0.01) and len(j["channels"]) == 9
    assert len(j["match"]["matched"]) == 52  # facecap spells them eyeBlink_L ...: matched by meaning


def test_render_of_a_mesh_rig_names_the_channels_it_cannot_show(cli, files):
    code, _, err = cli("render", files["rig_path"], "--weights", files["csv"], "--size", "32",
                       "-o", files["dir"] / "sheet.png")
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if "not shown" in ln]
    assert len(lines) == 1 and "HeadYaw" in lines[0]
