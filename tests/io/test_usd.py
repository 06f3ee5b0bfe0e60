"""USD (UsdSkel blend shapes): rig and animation round trips through .usda/.usdc/.usdz, usd-core's
own blend-shape evaluator against blendrig.evaluate, sparse offsets, units and up axis, stages
from other tools (quads, transforms, skinned meshes, parts lacking a shape), usd-core's
validators on written stages, and the ICT rig with the Live Link take (real data)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from blendrig import Animation, Rig
from blendrig.errors import BlendrigError, MissingDependencyError
from blendrig.evaluate import evaluate
from blendrig.rig import Combination, Inbetween, Part

from blendrig.io.usd import check_usd, read_usd, read_usd_animation, write_usd, write_usd_animation

try:
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
    NO_PXR = None
except ImportError as exc:  # the autouse fixture below skips (fails under CI=true)
    NO_PXR = exc


@pytest.fixture(autouse=True)
def usd_core(require):
    """usd-core, through conftest's require(): a skip locally, a failure under CI=true."""
    require(NO_PXR is None, f"the USD tests need usd-core, the [usd] extra: pip install -e '.[usd]' ({NO_PXR})")






# --------------------------------------------------------------------------- planted rigs
def grid(nx, ny, offset=0.0, seed=0):
    from blendrig.geometry import triangulate

    X, Y = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(-1, 1, ny))
    pts = np.stack([X.ravel() + offset, Y.ravel(), 0.1 * np.cos(2 * X.ravel())], axis=1)
    quads = [(j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i)
             for j in range(ny - 1) for i in range(nx - 1)]
    faces, poly = triangulate(quads)
    return pts, faces, poly


def planted(units="cm") -> Rig:
    """Two parts, quads, uvs, in-betweens, a product and a min combination, limits, a mute, a
    mask, default weights, drivers-free metadata and flags; one target moves a few points."""
    n1, f1, p1 = grid(7, 6)
    n2, f2, p2 = grid(4, 3, offset=3.0)
    neutral = np.concatenate([n1, n2])
    faces = np.concatenate([f1, f2 + len(n1)])
    V, M = len(neutral), len(faces)
    rng = np.random.default_rng(4)
    deltas = rng.normal(scale=0.1, size=(4, V, 3))
    deltas[2, 5:] = 0.0  # sparse: five points move
    deltas[3, len(n1):] = 0.0  # "blink" does not move the second part
    uv = neutral[faces][..., :2] * 0.2 + 0.5
    return Rig(
        neutral, deltas, ("jawOpen", "smile_L", "smile_R", "blink"), faces, uvs=uv,
        parts=(Part("head", 0, len(n1), 0, len(f1)), Part("eyes", len(n1), V, len(f1), M)),
        limits=[[0, 1], [-1, 1], [0, 1], [0, 2]], muted=[False, False, False, True],
        masks=(None, np.clip(neutral[:, 0] + 0.5, 0.1, 1.0), None, None),
        inbetweens=(Inbetween("jawOpen", 0.5, rng.normal(size=(V, 3)) * 0.05),
                    Inbetween("jawOpen", 0.25, rng.normal(size=(V, 3)) * 0.05),
                    Inbetween("smile_L", -0.4, rng.normal(size=(V, 3)) * 0.05)),
        combinations=(Combination(("jawOpen", "smile_L"), rng.normal(size=(V, 3)) * 0.02),
                      Combination(("smile_L", "smile_R", "jawOpen"), rng.normal(size=(V, 3)) * 0.02, "min")),
        default_weights=[0.2, 0, 0.1, 0], units=units,
        polygon_ids=np.concatenate([p1, p2 + p1.max() + 1]),
        metadata={"source": "planted"}, flags={"smile_L": ("augmented",)},
    )


def assert_same_rig(back: Rig, rig: Rig, atol=1e-6):
    assert back.names == rig.names and back.parts == rig.parts and back.units == rig.units
    np.testing.assert_allclose(back.neutral, rig.neutral, rtol=1e-6, atol=atol)
    np.testing.assert_allclose(back.deltas, rig.deltas, rtol=1e-6, atol=atol)
    np.testing.assert_array_equal(back.faces, rig.faces)
    if rig.uvs is None:
        assert back.uvs is None
    else:
        np.testing.assert_allclose(back.uvs, rig.uvs, atol=1e-7)
    if rig.polygon_ids is None:
        assert back.polygon_ids is None
    else:
        np.testing.assert_array_equal(back.polygon_ids, rig.polygon_ids)
    for key in ("limits", "muted", "default_weights"):
        np.testing.assert_allclose(getattr(back, key), getattr(rig, key), err_msg=key)
    assert sorted((b.target, round(b.weight, 6)) for b in back.inbetweens) == \
        sorted((b.target, round(b.weight, 6)) for b in rig.inbetweens)
    mine = {(b.target, round(b.weight, 6)): b.delta for b in rig.inbetweens}
    for b in back.inbetweens:
        np.testing.assert_allclose(b.delta, mine[(b.target, round(b.weight, 6))], rtol=1e-6, atol=atol)
    assert [(c.members, c.method) for c in back.combinations] == [(c.members, c.method) for c in rig.combinations]
    for c, d in zip(back.combinations, rig.combinations):
        np.testing.assert_allclose(c.delta, d.delta, rtol=1e-6, atol=atol)
    for m, n in zip(back.masks, rig.masks):
        assert (m is None) == (n is None)
        if n is not None:
            np.testing.assert_allclose(m, n, atol=1e-7)
    assert dict(back.flags) == dict(rig.flags)
    assert {k: v for k, v in back.metadata.items()} == dict(rig.metadata)


def usd_frame(path, weights: dict[str, float]) -> np.ndarray:
    """usd-core's own evaluation (UsdSkel.BlendShapeQuery) of every Mesh of the stage, in order
    of the rig's parts, at channel weights ``weights`` (missing channels 0)."""
    stage = Usd.Stage.Open(str(path))
    out = []
    for prim in stage.GetPrimAtPath("/Rig").GetChildren():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        binding = UsdSkel.BindingAPI(prim)
        q = UsdSkel.BlendShapeQuery(binding)
        channels = binding.GetBlendShapesAttr().Get() or []
        w = Vt.FloatArray([weights.get(str(c), 0.0) for c in channels])
        sub, bsi, subi = q.ComputeSubShapeWeights(w)
        pts = Vt.Vec3fArray(prim.GetAttribute("points").Get())
        assert q.ComputeDeformedPoints(sub, bsi, subi, q.ComputeBlendShapePointIndices(),
                                       q.ComputeSubShapePointOffsets(), pts)
        out.append(np.asarray(pts, dtype=np.float64))
    return np.concatenate(out)


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usdz", ".usd"])
def test_rig_round_trip_keeps_everything(tmp_path, suffix):
    rig = planted()
    path = write_usd(rig, tmp_path / f"r{suffix}")
    assert_same_rig(read_usd(path), rig)
    assert check_usd(path) == []


def test_usd_core_evaluates_what_blendrig_evaluates(tmp_path):
    """In-betweens (two knots, one below 0), masks and combination channels as UsdSkel plays
    them: the combination channel carries the product / min of its members' weights."""
    rig = planted()
    path = write_usd(rig, tmp_path / "r.usdc")
    for w in ([0.1, 0.3, 0.9, 0.0], [0.5, -0.7, 0.2, 0.0], [0.8, 0.6, 0.4, 0.0], [1.0, -0.2, 0.0, 0.0]):
        channels = dict(zip(rig.names, w))
        channels["jawOpen*smile_L"] = w[0] * w[1]
        channels["smile_L*smile_R*jawOpen"] = min(w[0], w[1], w[2])
        np.testing.assert_allclose(usd_frame(path, channels), evaluate(rig, w), atol=2e-6)


def test_sparse_offsets_only_where_smaller(tmp_path):
    rig = planted()
    stage = Usd.Stage.Open(str(write_usd(rig, tmp_path / "auto.usda")))
    few = UsdSkel.BlendShape(stage.GetPrimAtPath("/Rig/head/smile_R"))
    np.testing.assert_array_equal(np.asarray(few.GetPointIndicesAttr().Get()), np.arange(5))
    assert not UsdSkel.BlendShape(stage.GetPrimAtPath("/Rig/head/jawOpen")).GetPointIndicesAttr().HasAuthoredValue()
    # a part a target does not move lists no shape for it; the reader fills zeros
    assert "blink" not in UsdSkel.BindingAPI(stage.GetPrimAtPath("/Rig/eyes")).GetBlendShapesAttr().Get()
    dense = write_usd(rig, tmp_path / "dense.usdc", sparse=False)
    sparse = write_usd(rig, tmp_path / "sparse.usdc", sparse=True)
    assert sparse.stat().st_size < dense.stat().st_size
    for p in (dense, sparse):
        assert_same_rig(read_usd(p), rig)
    with pytest.raises(BlendrigError, match="sparse must be 'auto', True or False; got 'yes'"):
        write_usd(rig, tmp_path / "x.usda", sparse="yes")


def test_units_up_axis_and_normals(tmp_path):
    rig = planted(units="mm")
    path = write_usd(rig, tmp_path / "z.usda", up_axis="Z", normals=True)
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 0.001
    pts = np.asarray(stage.GetPrimAtPath("/Rig/head").GetAttribute("points").Get())
    head = rig.neutral[:42]
    np.testing.assert_allclose(pts, np.stack([head[:, 0], -head[:, 2], head[:, 1]], 1), atol=1e-6)
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath("/Rig/head/jawOpen"))
    assert len(bs.GetNormalOffsetsAttr().Get()) == len(bs.GetOffsetsAttr().Get())
    assert len(stage.GetPrimAtPath("/Rig/head").GetAttribute("normals").Get()) == 42
    assert_same_rig(read_usd(path), rig)
    assert check_usd(path) == []
    unknown = write_usd(rig.replace(units=None), tmp_path / "u.usda")
    assert UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(unknown))) == 1.0
    assert read_usd(unknown).units is None
    with pytest.raises(BlendrigError, match="up_axis"):
        write_usd(rig, tmp_path / "x.usda", up_axis="X")


# --------------------------------------------------------------------------- other tools' stages
def foreign_stage(path, *, mpu=0.0254, up="Z", skinned=False):
    """A stage as a DCC writes it: one quad mesh under a translated Xform, faceVarying indexed
    st, one sparse shape with an in-between, a second mesh without shapes of that channel."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    root = UsdSkel.Root.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())
    xf = UsdGeom.Xform.Define(stage, "/Char/Geo")
    xf.AddTranslateOp().Set(Gf.Vec3d(10, 0, 0))
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.CreateJointsAttr(["Head", "Head/Jaw"])
    skel.CreateBindTransformsAttr([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1, 0))])
    skel.CreateRestTransformsAttr([Gf.Matrix4d(1), Gf.Matrix4d(1)])
    for name, n in (("face", 0), ("teeth", 1)):
        m = UsdGeom.Mesh.Define(stage, f"/Char/Geo/{name}")
        m.CreatePointsAttr([(0 + n, 0, 0), (1 + n, 0, 0), (1 + n, 1, 0), (0 + n, 1, 0), (0.5 + n, 2, 0)])
        m.CreateFaceVertexCountsAttr([4, 3])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 3, 2, 4])
        st = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        st.Set([(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 2)])
        st.SetIndices(Vt.IntArray([0, 1, 2, 3, 3, 2, 4]))
        b = UsdSkel.BindingAPI.Apply(m.GetPrim())
        b.CreateSkeletonRel().SetTargets([skel.GetPath()])
        if skinned:
            b.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray([0, 0, 0, 0, 1]))
            b.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray([1.0] * 5))
        shapes = ["Smile"] if name == "teeth" else ["Smile", "JawOpen"]
        for s in shapes:
            bs = UsdSkel.BlendShape.Define(stage, f"/Char/Geo/{name}/{s}")
            bs.CreateOffsetsAttr([(0, 0, 1), (0, 0, 2)])
            bs.CreatePointIndicesAttr([1, 4])
            if s == "JawOpen":
                ib = bs.CreateInbetween("half")
                ib.SetWeight(0.5)
                ib.SetOffsets(Vt.Vec3fArray([(0, 0, 0.2), (0, 0, 0.4)]))
        b.CreateBlendShapesAttr(shapes)
        b.CreateBlendShapeTargetsRel().SetTargets([f"/Char/Geo/{name}/{s}" for s in shapes])
    anim = UsdSkel.Animation.Define(stage, "/Char/Skel/Anim")
    anim.CreateBlendShapesAttr(["JawOpen", "Smile"])
    for tc, w in ((0, [0, 0]), (12, [1, 0.5]), (24, [0.5, 1])):
        anim.CreateBlendShapeWeightsAttr().Set(Vt.FloatArray(w), tc)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    stage.SetTimeCodesPerSecond(24)
    stage.GetRootLayer().Save()
    return path


def test_foreign_stage_units_up_axis_transforms_quads(tmp_path):
    rig = read_usd(foreign_stage(tmp_path / "char.usda"))
    assert rig.names == ("Smile", "JawOpen") and [p.name for p in rig.parts] == ["face", "teeth"]
    assert rig.units == "m" and rig.V == 10 and rig.M == 6  # inches to metres; a quad fan-split
    np.testing.assert_array_equal(rig.polygon_ids, [0, 0, 1, 2, 2, 3])
    # Z up -> Y up: (x, y, z) -> (x, z, -y); the Xform's translation applied; inches -> m
    np.testing.assert_allclose(rig.neutral[2], np.array([11.0, 0.0, -1.0]) * 0.0254)
    np.testing.assert_allclose(rig.deltas[0, 4], np.array([0, 2.0, 0]) * 0.0254)
    np.testing.assert_allclose(rig.deltas[1, 5:], 0.0)  # "teeth" has no JawOpen: zeros
    (ib,) = rig.inbetweens
    assert (ib.target, ib.weight) == ("JawOpen", 0.5)
    np.testing.assert_allclose(ib.delta[4], np.array([0, 0.4, 0]) * 0.0254)
    np.testing.assert_allclose(rig.uvs[1], [[0, 0], [1, 1], [0, 1]])
    anim = read_usd_animation(tmp_path / "char.usda")
    np.testing.assert_allclose(anim.times, [0, 0.5, 1.0])
    np.testing.assert_allclose(anim.weights, [[0, 0], [1, 0.5], [0.5, 1]])
    assert anim.names == ("JawOpen", "Smile")
    faces = read_usd(tmp_path / "char.usda", mesh="teeth")
    assert faces.V == 5 and faces.names == ("Smile",)


def test_parts_with_different_inbetweens_share_one_schedule(tmp_path):
    path = foreign_stage(tmp_path / "c.usda", mpu=0.01, up="Y")
    stage = Usd.Stage.Open(str(path))
    bs = UsdSkel.BlendShape.Define(stage, "/Char/Geo/teeth/JawOpen")
    bs.CreateOffsetsAttr([(0, 0, 1), (0, 0, 3)])
    bs.CreatePointIndicesAttr([0, 4])
    b = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Char/Geo/teeth"))
    b.GetBlendShapesAttr().Set(["Smile", "JawOpen"])
    b.GetBlendShapeTargetsRel().AddTarget("/Char/Geo/teeth/JawOpen")
    stage.GetRootLayer().Save()
    rig = read_usd(path)
    (ib,) = rig.inbetweens
    # teeth has no knot at 0.5: its delta there is the straight line to its full shape
    np.testing.assert_allclose(ib.delta[5 + 4], [0, 0, 1.5])
    np.testing.assert_allclose(ib.delta[4], [0, 0, 0.4])


def test_skinned_mesh_read_in_bind_pose_and_skeleton_kept(tmp_path):
    path = foreign_stage(tmp_path / "s.usda", mpu=0.01, up="Y", skinned=True)
    with pytest.warns(UserWarning, match="skinned to /Char/Skel: read in the bind pose"):
        rig = read_usd(path)
    # skinned: the mesh's own Xform (translate 10) is not applied, as UsdSkel does
    np.testing.assert_allclose(rig.neutral[2], [1, 1, 0])
    skel = rig.metadata["usd_skeleton"]
    assert skel["joints"] == ["Head", "Head/Jaw"] and skel["skinned_parts"] == ["face", "teeth"]
    out = write_usd(rig, tmp_path / "again.usda")
    again = Usd.Stage.Open(str(out))
    s = UsdSkel.Skeleton(again.GetPrimAtPath("/Rig/Skel"))
    assert list(s.GetJointsAttr().Get()) == ["Head", "Head/Jaw"]
    assert s.GetBindTransformsAttr().Get()[1].ExtractTranslation() == Gf.Vec3d(0, 1, 0)
    assert read_usd(out).metadata["usd_skeleton"]["joints"] == ["Head", "Head/Jaw"]


# --------------------------------------------------------------------------- animations
def test_animation_round_trip_rate_channels_and_derived(tmp_path):
    rig = planted()
    rng = np.random.default_rng(1)
    t = np.arange(12) / 30
    anim = Animation(t, rng.uniform(0, 1, (12, 3)), ("jawOpen", "smile_L", "blink"),
                     channels={"HeadYaw": np.linspace(-0.1, 0.1, 12)})
    path = write_usd(rig, tmp_path / "a.usda", animation=anim)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 30
    samples = UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skel/Anim")).GetBlendShapeWeightsAttr().GetTimeSamples()
    # the animation's own keys on whole frames, keys added between them for the product channel
    assert samples[0] == 0.0 and samples[-1] == pytest.approx(11.0) and len(samples) > 12
    assert {float(x) for x in np.arange(12)} <= {round(x, 9) for x in samples}
    back = read_usd_animation(path)
    assert back.names == rig.names  # combination channels are derived: left out
    live = anim.select(rig.names)
    want = Animation(live.times, live.weights * ~rig.muted, rig.names)
    tau = np.linspace(0, t[-1], 41)
    np.testing.assert_allclose(back.sample(tau), want.sample(tau), atol=1e-6)
    np.testing.assert_allclose(back.sample_channels(tau)["HeadYaw"], anim.sample_channels(tau)["HeadYaw"], atol=1e-7)
    # the product channel is keyed densely enough for a player's linear interpolation
    channels = UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skel/Anim"))
    w = np.array([np.asarray(channels.GetBlendShapeWeightsAttr().Get(x * 30)) for x in tau])
    np.testing.assert_allclose(w[:, 4], want.sample(tau)[:, 0] * want.sample(tau)[:, 1], atol=1e-3)


def test_animation_alone_step_fps_and_errors(tmp_path):
    anim = Animation([0, 0.04, 0.08, 0.2], [[0, 1], [0.5, 0.2], [1, 0], [0.3, 0.3]], ("a", "b"),
                     interpolation="step")
    path = write_usd_animation(anim, tmp_path / "take.usda")
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 25 and stage.GetDefaultPrim().GetPath() == "/Anim"
    back = read_usd_animation(path)
    assert back.interpolation == "step" and back.names == ("a", "b")
    np.testing.assert_allclose(back.times, anim.times, atol=1e-12)
    np.testing.assert_allclose(back.weights, anim.weights, atol=1e-7)
    np.testing.assert_allclose(read_usd_animation(path, fps=50).times, anim.times / 2, atol=1e-12)
    write_usd_animation(anim, tmp_path / "x.usda", fps=1000)
    assert Usd.Stage.Open(str(tmp_path / "x.usda")).GetTimeCodesPerSecond() == 1000
    with pytest.raises(BlendrigError, match="fps must be a finite number > 0; got -3"):
        write_usd_animation(anim, tmp_path / "y.usda", fps=-3)
    with pytest.raises(BlendrigError, match=r"strictly increasing; times\[1\]"):
        write_usd_animation(Animation([0, 0, 1], np.zeros((3, 1)), ("a",)), tmp_path / "y.usda")
    with pytest.raises(BlendrigError, match=r"animation names \['nope'\] are not targets"):
        write_usd(planted(), tmp_path / "y.usda", animation=Animation([0], [[1]], ("nope",)))
    with pytest.raises(BlendrigError, match=r"must end in \.usd, \.usda, \.usdc, \.usdz; got '\.fbx'"):
        write_usd(planted(), tmp_path / "y.fbx")
    assert not (tmp_path / "y.usda").exists()


def test_missing_usd_core_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pxr", None)
    with pytest.raises(MissingDependencyError, match=r"usd-core.*blendrig\[usd\]"):
        write_usd(planted(), tmp_path / "r.usda")


def test_checker_finds_errors(tmp_path):
    """check_usd is no empty pass: a skeleton binding on a mesh without SkelBindingAPI, and a
    stage without units or up axis, are errors."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    m = UsdGeom.Mesh.Define(stage, "/m")
    stage.SetDefaultPrim(m.GetPrim())
    m.GetPrim().CreateRelationship("skel:skeleton").SetTargets(["/s"])
    stage.GetRootLayer().Save()
    found = {e.split(":")[0] for e in check_usd(tmp_path / "bad.usda")}
    assert {"MissingSkelBindingAPI", "MissingMetersPerUnitMetadata", "MissingUpAxisMetadata"} <= found


# --------------------------------------------------------------------------- dispatch and CLI
def test_load_save_dispatch(tmp_path):
    import blendrig

    rig = planted()
    blendrig.save(rig, tmp_path / "r.usdc", sparse=True)
    assert_same_rig(blendrig.load(tmp_path / "r.usdc"), rig)
    anim = Animation(np.arange(3) / 24, np.eye(3)[:, :2], ("jawOpen", "smile_L"))
    blendrig.save_weights(anim, tmp_path / "w.usda")
    np.testing.assert_allclose(blendrig.load_weights(tmp_path / "w.usda").weights, anim.weights, atol=1e-7)
    with pytest.raises(BlendrigError, match="unknown option.*'bogus'.*allowed: animation, sparse"):
        blendrig.save(rig, tmp_path / "r.usda", bogus=1)


def test_convert_npz_to_usd_and_back(tmp_path, cli):
    import blendrig

    rig = planted()
    blendrig.save(rig, tmp_path / "r.npz")
    code, out, err = cli("convert", tmp_path / "r.npz", tmp_path / "r.usdz")
    assert code == 0, err
    code, out, err = cli("convert", tmp_path / "r.usdz", tmp_path / "back.npz")
    assert code == 0, err
    assert_same_rig(blendrig.load(tmp_path / "back.npz"), rig)


# --------------------------------------------------------------------------- real data
@pytest.mark.slow
def test_ict_rig_and_live_link_take_round_trip(ict_rig, livelink_csv, tmp_path):
    from blendrig.animation.mapping import map_to_rig
    from blendrig.io.csv import read_weights_csv

    take = read_weights_csv(livelink_csv)
    curves = map_to_rig(take, ict_rig)
    anim = Animation(curves.times, curves.weights, curves.names)
    path = write_usd(ict_rig, tmp_path / "ict.usdc", animation=anim)
    assert check_usd(path) == []
    back = read_usd(path)
    assert_same_rig(back, ict_rig, atol=2e-6)  # float32 points of a head in cm
    baked = read_usd_animation(path)
    assert baked.T == take.T and baked.names == ict_rig.names
    np.testing.assert_allclose(baked.times, take.times, atol=1e-9)
    np.testing.assert_allclose(baked.weights, curves.weights, atol=1e-7)
    # the CSV's own curves, through the ICT names: eyeBlinkLeft drives eyeBlink_L
    np.testing.assert_allclose(baked.weights[:, ict_rig.index("eyeBlink_L")],
                               take.weights[:, take.names.index("eyeBlinkLeft")], atol=1e-7)
    frame = 1234
    w = dict(zip(baked.names, baked.weights[frame]))
    np.testing.assert_allclose(usd_frame(path, w), evaluate(ict_rig, curves.weights[frame]), atol=5e-5)
    dense = write_usd(ict_rig, tmp_path / "dense.usdc", sparse=False)
    assert path.stat().st_size < dense.stat().st_size
    # the take alone, with its head and eye rotations
    alone = read_usd_animation(write_usd_animation(take, tmp_path / "take.usdc"))
    np.testing.assert_allclose(alone.weights, take.weights, atol=1e-7)
    np.testing.assert_allclose(alone.channels["HeadYaw"], take.channels["HeadYaw"], atol=1e-7)


def test_solve_writes_a_usd_stage_with_the_head_pose(tmp_path, cli):
    """`blendrig solve -o take.usda|usdc`: the rig and its SkelAnimation, read back by blendrig;
    the --rigid head pose travels as channels."""
    import blendrig
    from scipy.spatial.transform import Rotation

    pts, faces, _ = grid(8, 7)
    rng = np.random.default_rng(1)
    deltas = rng.normal(scale=0.05, size=(3, len(pts), 3))
    deltas[:, :24] = 0.0  # three rows of points no target moves: the rigid part the head pose is fit on
    rig = Rig(pts, deltas, ("jawOpen", "smile", "blink"), faces, units="cm")
    T = 10
    W = np.clip(0.5 + 0.4 * np.sin(np.arange(T)[:, None] * 0.5 + np.arange(3)), 0, 1)
    frames = evaluate(rig, W)
    yaw = np.linspace(0, 0.3, T)
    moved = np.einsum("tij,tvj->tvi", Rotation.from_euler("y", yaw[:, None]).as_matrix(), frames)
    blendrig.save(rig, tmp_path / "r.npz")
    np.savez(tmp_path / "still.npz", frames=frames, times=np.arange(T) / 30.0)
    np.savez(tmp_path / "moved.npz", frames=moved, times=np.arange(T) / 30.0)
    for name, seq, extra in (("still.usda", "still.npz", []), ("head.usdc", "moved.npz", ["--rigid"])):
        code, out, err = cli("solve", tmp_path / "r.npz", tmp_path / seq, "-o", tmp_path / name, *extra)
        assert code == 0, err
        assert "USD" in out
        back = read_usd_animation(tmp_path / name)
        idx = [back.names.index(n) for n in rig.names]
        np.testing.assert_allclose(back.weights[:, idx], W, atol=1e-4)
        np.testing.assert_allclose(back.times, np.arange(T) / 30.0, atol=1e-9)
        staged = read_usd(tmp_path / name)
        np.testing.assert_allclose(staged.deltas, rig.deltas, atol=1e-6)
        if extra:
            np.testing.assert_allclose(np.abs(back.channels["HeadYaw"]), yaw, atol=1e-4)
