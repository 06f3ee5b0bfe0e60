"""USD keeps the scene (issue 26, item 3): a glb/gltf written as USD holds every mesh (with and
without targets, normals, UVs), its materials as UsdPreviewSurface with their textures (beside the
file or inside the .usdz), the skeleton and the skin weights as UsdSkel, and the take as a
SkelAnimation (weights and head/eye joints). Reading it back gives the glb's rig; usd-core's own
UsdSkel queries (blend shapes, then skinning) pose every mesh where blendrig's glTF scene posing
puts it, at every frame. What USD cannot hold (facecap's KTX2 texture) is named in one line.

Planted truth: the synthetic avatar (skinned, textured, six meshes, eye-look shapes, a take of
its own, a Live Link take with head and eye motion; and a copy whose skeleton sits 6 mm off its
bind pose); real data: facecap.glb with its take."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from blendrig import Animation
from blendrig.io.gltf.read import read_animation, read_gltf
from blendrig.testing.avatar import AVATAR_MESHES, build_avatar
from blendrig.io.gltf.motion import posed_nodes, take_tracks
from blendrig.io.gltf.scene import load_scene, pose_scene

try:
    from pxr import Usd, UsdGeom, UsdShade, UsdSkel, Vt
    NO_PXR = None
except ImportError as exc:
    NO_PXR = exc


@pytest.fixture(autouse=True)
def usd_core(require):
    require(NO_PXR is None, f"the USD tests need usd-core, the [usd] extra ({NO_PXR})")


@pytest.fixture(scope="module")
def avatar(tmp_path_factory):
    return build_avatar(tmp_path_factory.mktemp("usdscene") / "avatar.glb", eye_look=23.0)


# --------------------------------------------------------------------------- usd-core's posing
def usd_pose(path, time) -> dict:
    """{mesh prim name: (V, 3) points} as usd-core's UsdSkel poses them at time code ``time``:
    each mesh's blend shapes (BlendShapeQuery) under the SkelAnimation's weights, then its
    skinning (SkinningQuery with the skeleton's skinning transforms)."""
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache.Populate(root, Usd.PrimDefaultPredicate)
    out = {}
    for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
        skq = cache.GetSkelQuery(binding.GetSkeleton())
        xf = skq.ComputeSkinningTransforms(time)
        animq = skq.GetAnimQuery()
        for sq in binding.GetSkinningTargets():
            prim = sq.GetPrim()
            pts = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get(time))
            if sq.HasBlendShapes() and animq:
                bsq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
                w = animq.ComputeBlendShapeWeights(time)
                mapper = sq.GetBlendShapeMapper()
                if mapper is not None and not mapper.IsNull():
                    w = mapper.Remap(w)
                sub, ind, subw = bsq.ComputeSubShapeWeights(w)
                bsq.ComputeDeformedPoints(sub, ind, subw, bsq.ComputeBlendShapePointIndices(),
                                          bsq.ComputeSubShapePointOffsets(), pts)
            assert sq.ComputeSkinnedPoints(xf, pts, time)
            out[prim.GetName()] = np.asarray(pts, dtype=np.float64)
    return out


def blendrig_pose(glb, names, weights, channels, i, bind=None) -> dict:
    """{mesh name: (V, 3)}: blendrig's posing of the glb scene at frame ``i`` of a take."""
    scene = load_scene(glb, images=False)
    tracks, _ = take_tracks(scene.doc, {k: np.asarray(v) for k, v in channels.items()}, bind, glb)
    nodes = posed_nodes(scene.doc, tracks, i) if tracks else None
    posed = pose_scene(scene, dict(zip(names, weights[i])), nodes)
    return {pr.name: pos for pr, (pos, _) in zip(scene.primitives, posed)}


def assert_poses_agree(glb, usd, names, weights, channels, times, tol=2e-5, moved_min=None):
    rate = Usd.Stage.Open(str(usd)).GetTimeCodesPerSecond()
    rest = None
    moved = 0.0
    for i, t in enumerate(times):
        U = usd_pose(usd, float(t) * rate)
        B = blendrig_pose(glb, names, weights, channels, i)
        assert sorted(U) == sorted(B), (sorted(U), sorted(B))
        for k in B:
            err = np.abs(U[k] - B[k]).max()
            assert err < tol, f"frame {i}, mesh {k}: USD puts it {err:.2e} from blendrig"
        rest = rest or B
        moved = max(moved, max(np.abs(B[k] - rest[k]).max() for k in B))
    if moved_min is not None:
        assert moved > moved_min  # the take moves something: the check is not vacuous


# --------------------------------------------------------------------------- the scene
def test_convert_keeps_every_mesh_material_texture_and_skin(avatar, tmp_path, cli):
    out = tmp_path / "avatar.usda"
    code, stdout, err = cli("convert", avatar, out, "--json")
    assert code == 0, err
    assert "not written" not in err  # everything of the avatar has a place in USD
    stage = Usd.Stage.Open(str(out))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/Rig/FrontCamera"))
    assert cam and abs(cam.GetCamera().GetFieldOfView(cam.GetCamera().FOVVertical) - np.degrees(0.5)) < 1e-3
    meshes = {p.GetName(): p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)}
    assert sorted(meshes) == sorted(AVATAR_MESHES)
    scene = load_scene(avatar, images=False)
    by_name = {pr.name: pr for pr in scene.primitives}
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Rig/Skel"))
    joints = [str(j).rsplit("/", 1)[-1] for j in skel.GetJointsAttr().Get()]
    for name, prim in meshes.items():
        pr = by_name[name]
        m = UsdGeom.Mesh(prim)
        assert len(m.GetPointsAttr().Get()) == pr.positions.shape[0]
        assert m.GetNormalsAttr().HasAuthoredValue()  # authored normals
        assert UsdGeom.PrimvarsAPI(prim).GetPrimvar("st").HasValue()
        # its material: a UsdPreviewSurface
        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        assert mat and mat.GetPrim().GetName() == scene.materials[pr.material].name
        # skin weights: the glb's joints and weights, by joint name
        b = UsdSkel.BindingAPI(prim)
        ji = np.asarray(b.GetJointIndicesPrimvar().Get())
        jw = np.asarray(b.GetJointWeightsPrimvar().Get())
        if pr.skin is not None:
            glb_joints = [scene.doc["nodes"][j]["name"] for j in scene.skins[pr.skin][0]]
            want = {(v, glb_joints[pr.joints[v, c]]): pr.joint_weights[v, c]
                    for v in range(len(pr.joints)) for c in range(4) if pr.joint_weights[v, c] > 0}
            got = {(v, joints[ji[4 * v + c]]): jw[4 * v + c]
                   for v in range(len(pr.joints)) for c in range(4) if jw[4 * v + c] > 0}
            assert want.keys() == got.keys()
            assert max(abs(want[k] - got[k]) for k in want) < 1e-6
        else:  # the hair: no skin in glTF, a child of the Head joint: bound rigidly to its node
            assert name == "Hair" and b.GetJointIndicesPrimvar().GetElementSize() == 1
    # textures beside the file, referenced by the materials
    tex = sorted(p.name for p in (tmp_path / "avatar_textures").iterdir())
    assert tex == ["iris.png", "skin.jpg"]
    files = {str(s.GetInput("file").Get().path) for s in (UsdShade.Shader(p) for p in stage.Traverse()
                                                              if p.IsA(UsdShade.Shader))
             if s.GetIdAttr().Get() == "UsdUVTexture"}
    assert files == {"./avatar_textures/iris.png", "./avatar_textures/skin.jpg"}
    import json
    js = json.loads(stdout.strip().splitlines()[-1])
    assert js["scene"]["skinned"] and len(js["scene"]["meshes"]) == 6 and js["scene"]["frames"] == 3


def test_reading_back_gives_the_glb_rig(avatar, tmp_path):
    from blendrig.io.usd import check_usd, read_usd, read_usd_animation
    from blendrig.io.usd.scene import write_usd_scene

    out = tmp_path / "a.usdc"
    write_usd_scene(avatar, out)
    assert check_usd(out) == []  # usd-core's validators find no error
    with pytest.warns(UserWarning, match="bind pose"):
        back = read_usd(out)
    rig = read_gltf(avatar)
    assert back.names == rig.names and back.units == rig.units == "m"
    assert [p.name for p in back.parts] == [p.name for p in rig.parts]
    np.testing.assert_allclose(back.neutral, rig.neutral, atol=1e-7)
    np.testing.assert_allclose(back.deltas, rig.deltas, atol=1e-7)
    np.testing.assert_array_equal(back.faces, rig.faces)
    np.testing.assert_allclose(back.uvs, rig.uvs, atol=1e-6)
    take, take_back = read_animation(avatar), read_usd_animation(out)
    assert take_back.names == take.names
    np.testing.assert_allclose(take_back.weights, take.weights, atol=1e-6)


def test_usdskel_poses_the_glb_take_as_blendrig(avatar, tmp_path):
    from blendrig.io.usd.scene import write_usd_scene

    out = tmp_path / "a.usda"
    rep = write_usd_scene(avatar, out)
    assert rep.animated_joints == ["Spine"] and rep.frames == 3
    take = read_animation(avatar)
    assert_poses_agree(avatar, out, take.names, take.weights, take.channels, take.times, moved_min=0.005)


def test_eval_live_link_take_to_usd_turns_head_and_eyes(tmp_path, cli):
    """A Live Link take with head and eye rotations, through `eval -o take.usda`: the head and eye
    joints are animated, and UsdSkel poses every mesh as blendrig does."""
    from blendrig.io.csv import write_weights_csv

    glb = build_avatar(tmp_path / "plain.glb")  # no eye-look shapes: the eye joints turn the eyes
    T = 6
    s = np.linspace(0, 1, T)
    ch = {"HeadYaw": 0.3 * s, "HeadPitch": -0.2 * s, "HeadRoll": 0.1 * s,
          "LeftEyeYaw": 0.25 * s, "LeftEyePitch": 0.2 * s, "LeftEyeRoll": 0 * s,
          "RightEyeYaw": 0.25 * s, "RightEyePitch": 0.2 * s, "RightEyeRoll": 0 * s}
    take = Animation(np.arange(T) / 30, np.stack([0.8 * s, 0.5 * s], 1), ("jawOpen", "mouthSmile_L"), channels=ch)
    csv = write_weights_csv(take, tmp_path / "take.csv", style="livelink")
    out = tmp_path / "take.usda"
    code, _, err = cli("eval", glb, csv, "-o", out)
    assert code == 0, err
    stage = Usd.Stage.Open(str(out))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skel/Anim"))
    moved = sorted(str(j).rsplit("/", 1)[-1] for j in anim.GetJointsAttr().Get())
    assert moved == ["Head", "LeftEye", "RightEye"]
    rig = read_gltf(glb)
    W = np.zeros((T, rig.K))
    W[:, rig.names.index("jawOpen")], W[:, rig.names.index("mouthSmile_L")] = 0.8 * s, 0.5 * s
    from blendrig.io.usd import read_usd_animation

    times = read_usd_animation(out).times  # the CSV's timecodes
    assert len(times) == T
    assert_poses_agree(glb, out, rig.names, W, ch, times, moved_min=0.01)


def test_skeleton_off_its_bind_pose(tmp_path):
    """Skinned meshes whose skeleton rests 6 mm off the bind pose (an avatar's inverse bind
    matrices that do not match its joints): UsdSkel puts them where glTF's skinning does."""
    from blendrig.io.gltf.container import read_container, write_glb
    from blendrig.io.usd.scene import write_usd_scene

    src = build_avatar(tmp_path / "a.glb")
    doc, bufs = read_container(src)
    hips = next(n for n in doc["nodes"] if n.get("name") == "Hips")
    hips["translation"] = [hips["translation"][0] + 0.006, hips["translation"][1], hips["translation"][2]]
    off = tmp_path / "off.glb"
    write_glb(off, doc, bufs[0])
    out = tmp_path / "off.usdc"
    write_usd_scene(off, out)
    take = read_animation(off)
    U = usd_pose(out, 0.0)
    B = blendrig_pose(off, take.names, take.weights, take.channels, 0)
    scene = load_scene(off, images=False)
    for pr in scene.primitives:
        np.testing.assert_allclose(U[pr.name], B[pr.name], atol=2e-5)
        if pr.skin is not None:  # it does sit 6 mm off its points
            assert abs(np.abs(B[pr.name] - pr.positions).max() - 0.006) < 1e-4


def test_usdz_packs_the_textures(avatar, tmp_path, cli):
    out = tmp_path / "a.usdz"
    code, _, err = cli("convert", avatar, out)
    assert code == 0, err
    names = zipfile.ZipFile(out).namelist()
    assert names[0].endswith(".usdc") and {"textures/iris.png", "textures/skin.jpg"} <= set(names)
    assert not (tmp_path / "a_textures").exists()  # nothing beside a package
    assert len(usd_pose(out, 0.0)) == 6


def test_facecap_every_mesh_and_ktx2_named(facecap_glb, tmp_path, cli):
    """Real data: facecap.glb (4 meshes, a KTX2 texture, its take): every mesh is written, the
    KTX2 image is named in one line, the rig reads back, UsdSkel poses the take as blendrig."""
    from blendrig.io.usd import read_usd

    out = tmp_path / "fc.usdc"
    code, _, err = cli("convert", facecap_glb, out)
    assert code == 0, err
    lines = [line for line in err.splitlines() if "not written" in line]
    assert len(lines) == 1 and "KTX2" in lines[0]
    stage = Usd.Stage.Open(str(out))
    assert sorted(p.GetName() for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)) == ["eyeLeft", "eyeRight", "head", "teeth"]
    back, rig = read_usd(out), read_gltf(facecap_glb)
    assert back.names == rig.names
    np.testing.assert_allclose(back.neutral, rig.neutral, atol=1e-6)
    np.testing.assert_allclose(back.deltas, rig.deltas, atol=1e-6)
    take = read_animation(facecap_glb)
    pick = [0, 40, 120, take.T - 1]
    sub = Animation(take.times[pick], take.weights[pick], take.names,
                    channels={k: np.asarray(v)[pick] for k, v in take.channels.items()})
    assert_poses_agree(facecap_glb, out, sub.names, sub.weights, sub.channels, sub.times, tol=1e-5)


def test_eval_writes_usd_for_a_rig_without_a_scene(tmp_path, cli):
    from blendrig.io import save
    from blendrig.io.csv import write_weights_csv
    from blendrig.io.usd import read_usd_animation

    glb = build_avatar(tmp_path / "a.glb")
    rig = read_gltf(glb)
    save(rig, tmp_path / "face.npz")
    T = 4
    take = Animation(np.arange(T) / 30, np.linspace(0, 1, T)[:, None], ("jawOpen",),
                     channels={"HeadYaw": np.linspace(0, 0.2, T)})
    csv = write_weights_csv(take, tmp_path / "t.csv")
    code, _, err = cli("eval", tmp_path / "face.npz", csv, "-o", tmp_path / "t.usda")
    assert code == 0, err
    assert "HeadYaw" in err  # the channel is kept, and said how
    back = read_usd_animation(tmp_path / "t.usda")
    np.testing.assert_allclose(back.weights[:, back.names.index("jawOpen")], np.linspace(0, 1, T), atol=1e-6)
    np.testing.assert_allclose(back.channels["HeadYaw"], np.linspace(0, 0.2, T), atol=1e-6)


def _meshes(path) -> list:
    stage = Usd.Stage.Open(str(path))
    return sorted(p.GetName() for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))


def test_simplify_retarget_and_capture_write_the_scene(avatar, tmp_path, cli):
    """USD wherever glb: simplify --rig, retarget --to and capture's recorder write the rig
    file's whole scene with the take."""
    from blendrig.capture.pipeline import Recorder
    from blendrig.io.csv import write_weights_csv
    from blendrig.io.usd import read_usd_animation

    T = 40
    s = np.sin(np.linspace(0, 3, T)) ** 2
    take = Animation(np.arange(T) / 30, np.stack([s, 0.5 * s], 1), ("jawOpen", "mouthSmile_L"))
    csv = write_weights_csv(take, tmp_path / "t.csv")
    code, _, err = cli("simplify", csv, "--rig", avatar, "-o", tmp_path / "s.usda", "--interpolation", "linear")
    assert code == 0, err
    assert _meshes(tmp_path / "s.usda") == sorted(AVATAR_MESHES)
    back = read_usd_animation(tmp_path / "s.usda")
    got = np.interp(take.times, back.times, back.weights[:, back.names.index("jawOpen")])
    assert np.abs(got - s).max() < 0.02
    code, _, err = cli("retarget", csv, "--to", avatar, "-o", tmp_path / "r.usdc")
    assert code == 0, err
    assert _meshes(tmp_path / "r.usdc") == sorted(AVATAR_MESHES)
    rig = read_gltf(avatar)
    rec = Recorder(rig, [tmp_path / "c.usda"], rig_file=avatar)
    W = np.zeros((3, rig.K))
    W[:, 0] = [0, 0.5, 1]
    rec.finish(np.arange(3) / 30, W, {"HeadYaw": np.array([0, 0.1, 0.2])})
    stage = Usd.Stage.Open(str(tmp_path / "c.usda"))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skel/Anim"))
    assert [str(j).rsplit("/", 1)[-1] for j in anim.GetJointsAttr().Get()] == ["Head"]
    assert _meshes(tmp_path / "c.usda") == sorted(AVATAR_MESHES)


def test_convert_renames_every_mesh_and_scales_units(avatar, tmp_path, cli):
    """--names renames the targets of the meshes outside the rig too (the teeth's jawOpen follows
    the rig's), and --units cm scales the whole scene (joints, meshes) with metersPerUnit 0.01."""
    code, _, err = cli("convert", avatar, tmp_path / "n.usda", "--names", "livelink")
    assert code == 0, err
    stage = Usd.Stage.Open(str(tmp_path / "n.usda"))
    teeth = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Rig/Teeth"))
    assert list(teeth.GetBlendShapesAttr().Get()) == ["JawOpen"]
    code, _, err = cli("convert", avatar, tmp_path / "cm.usdc", "--units", "cm")
    assert code == 0, err
    assert UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(tmp_path / "cm.usdc"))) == 0.01
    take = read_animation(avatar)
    rate = Usd.Stage.Open(str(tmp_path / "cm.usdc")).GetTimeCodesPerSecond()
    for i in range(take.T):
        U = usd_pose(tmp_path / "cm.usdc", float(take.times[i]) * rate)
        B = blendrig_pose(avatar, take.names, take.weights, take.channels, i)
        for k in B:
            assert np.abs(U[k] - 100 * B[k]).max() < 1e-3  # cm


@pytest.mark.parametrize("shared", [False, True])
def test_eyes_turn_once_in_usd(tmp_path, cli, shared):
    """An avatar whose eye-look shapes turn its eyes 23°: in USD (eval -o take.usda) its eyes turn
    by the shapes alone (the eye joints are not animated); with --bind eyes=joints the joints turn
    and the eye meshes hold no eye-look shapes. UsdSkel's posing is blendrig's either way."""
    from blendrig.io.csv import write_weights_csv
    from blendrig.io.gltf.motion import _rigid_turn

    glb = build_avatar(tmp_path / "rpm.glb", eye_look=23.0, shared_eye_targets=shared)
    T = 4
    yaw = np.radians(np.array([0, 8, 15, 20]))
    a = np.radians(23.0)
    ch = {"LeftEyeYaw": yaw, "RightEyeYaw": yaw, "LeftEyePitch": 0 * yaw, "RightEyePitch": 0 * yaw}
    take = Animation(np.arange(T) / 30, np.stack([yaw / a, yaw / a], 1), ("eyeLookInLeft", "eyeLookOutRight"),
                     channels=ch)
    csv = write_weights_csv(take, tmp_path / "take.csv", style="livelink")
    truth = np.degrees(yaw)
    for mode, joints in ((None, []), ("joints", ["LeftEye", "RightEye"])):
        out = tmp_path / f"{mode}.usda"
        code, _, err = cli("eval", glb, csv, "-o", out, *(["--bind", f"eyes={mode}"] if mode else []))
        assert code == 0, err
        stage = Usd.Stage.Open(str(out))
        anim = UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skel/Anim"))
        got = sorted(str(j).rsplit("/", 1)[-1] for j in (anim.GetJointsAttr().Get() or []))
        assert got == joints
        rate = stage.GetTimeCodesPerSecond()
        from blendrig.io.usd import read_usd_animation

        times = read_usd_animation(out).times
        rest = usd_pose(out, float(times[0]) * rate)
        for t in range(T):
            P = usd_pose(out, float(times[t]) * rate)
            turn = _rigid_turn(rest["EyeLeft"], P["EyeLeft"] - rest["EyeLeft"]) or 0.0
            assert abs(turn - truth[t]) < 2.0, (mode, t, turn, truth[t])


def test_what_usd_does_not_hold_is_named_in_one_line(tmp_path, cli):
    """Vertex colours, a second UV set and a WebP texture have no place here: one stderr line
    names each, with the mesh or material they belong to."""
    from blendrig.io.gltf.container import read_container, write_glb

    src = build_avatar(tmp_path / "a.glb")
    doc, bufs = read_container(src)
    body = next(m for m in doc["meshes"] if m["name"] == "Body")["primitives"][0]
    body["attributes"]["COLOR_0"] = body["attributes"]["NORMAL"]
    body["attributes"]["TEXCOORD_1"] = body["attributes"]["TEXCOORD_0"]
    doc["images"][1]["mimeType"] = "image/webp"  # the skin's texture
    path = tmp_path / "odd.glb"
    write_glb(path, doc, bufs[0])
    code, _, err = cli("convert", path, tmp_path / "odd.usdc")
    assert code == 0, err
    lines = [line for line in err.splitlines() if "not written" in line]
    assert len(lines) == 1
    for part in ("vertex colours (COLOR_0) of Body", "a second UV set (TEXCOORD_1) of Body",
                 "texture skin (a WebP image; its material keeps its colour)"):
        assert part in lines[0], lines[0]
    assert not (tmp_path / "odd_textures" / "skin.jpg").exists() and (tmp_path / "odd_textures" / "iris.png").exists()


def test_a_hybrid_jaw_turns_in_the_usd_take(tmp_path, cli):
    """A take on a hybrid glb (a Jaw joint turned by jawOpen, 25° per unit) to USD: the jaw's
    turn at each frame is baked into the SkelAnimation (USD has no drivers), and UsdSkel poses
    every mesh where blendrig's glTF posing with the driven jaw puts it; blendrig's own rig
    evaluation agrees on the face."""
    import blendrig
    from blendrig.io.csv import write_weights_csv
    from blendrig.io.gltf.jaw import set_joint_driver
    from blendrig.io.gltf.skin import joint_drivers, joint_rotations
    from blendrig.io.usd import read_usd_animation

    build_avatar(tmp_path / "jaw.glb", jaw_bone=True)
    glb = tmp_path / "hybrid.glb"
    set_joint_driver(tmp_path / "jaw.glb", glb, bone="Jaw", target="jawOpen", axis="x", degrees=25)
    T = 5
    s = np.linspace(0, 1, T)
    take = Animation(np.arange(T) / 30, np.stack([s, 0.4 * s], 1), ("jawOpen", "mouthSmile_L"))
    out = tmp_path / "take.usda"
    code, _, err = cli("eval", glb, write_weights_csv(take, tmp_path / "take.csv"), "-o", out)
    assert code == 0, err
    assert "the take turns Jaw by its driver, baked into the animation" in err, err
    stage = Usd.Stage.Open(str(out))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Rig/Skel/Anim"))
    assert [str(j).rsplit("/", 1)[-1] for j in anim.GetJointsAttr().Get()] == ["Jaw"]
    scene = load_scene(glb, images=False)
    rig = blendrig.load(glb)
    [(jaw, driver)] = joint_drivers(scene.doc["nodes"]).items()
    rate = stage.GetTimeCodesPerSecond()
    times = read_usd_animation(out).times
    moved = 0.0
    for i, t in enumerate(times):
        nodes = [dict(n) for n in scene.doc["nodes"]]
        nodes[jaw]["rotation"] = joint_rotations(scene.doc["nodes"][jaw], driver, [s[i]])[0].tolist()
        w = {"jawOpen": s[i], "mouthSmile_L": 0.4 * s[i]}
        want = {pr.name: p for pr, (p, _) in zip(scene.primitives, pose_scene(scene, w, nodes))}
        got = usd_pose(out, float(t) * rate)
        for name, p in want.items():
            assert np.abs(got[name] - p).max() < 2e-5, (i, name)
        face = blendrig.evaluate(rig, np.array([w.get(n, 0.0) for n in rig.names]))
        head = next(pr for pr in scene.primitives if pr.target_names and pr.skin is not None)
        moved = max(moved, np.abs(want[head.name] - head.positions).max())
        assert rig.V == len(head.positions) and np.abs(face - want[head.name]).max() < 2e-5
    assert moved > 1e-3  # the jaw did turn: the check is not vacuous
