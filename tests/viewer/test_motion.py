"""A take's node motion in the viewer (blendrig.viewer.motion): facecap's own take turns its head
and eyes, a Live Link capture's eye angles turn the eyes it binds; each moving mesh gets one
matrix per frame, checked against the whole-scene posing that ``blendrig render`` uses
(posed_nodes, world matrices, pose_scene: another path through the node tree); what the page
cannot move as one piece (a head skinned to two joints) is said, not drawn wrong."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import blendrig
from blendrig.animation.rotations import rotation_matrices
from blendrig.io.gltf.motion import file_tracks, posed_nodes, take_tracks
from blendrig.io.gltf.scene import pose_scene
from blendrig.viewer import Session
from blendrig.viewer.motion import scene_motion
from blendrig.viewer.props import own_meshes, read_scene, scene_props, scene_scale


def _quiet(fn, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # facecap's KTX2 texture
        return fn(*a, **k)


@pytest.fixture(scope="module")
def facecap(facecap_glb):
    rig = _quiet(blendrig.load, facecap_glb)
    take = _quiet(blendrig.io.load_weights, facecap_glb)
    return rig, facecap_glb, blendrig.map_to_rig(take, rig)


def _moved(m, p):
    return p @ m[:3, :3].T + m[:3, 3]


def _check_against_scene(path, rig, props, motion, channels, frames):
    """Each object's matrix at each frame moves its rest vertices onto the scene posed by the
    take's nodes (pose_scene of posed_nodes), in the rig's units."""
    scene = read_scene(path)
    tracks, _ = take_tracks(scene.doc, channels)
    f, diag = scene_scale(rig), float(np.linalg.norm(np.ptp(rig.neutral, axis=0)))
    own = own_meshes(scene, rig)
    zero = {n: 0.0 for pr in scene.primitives if pr.mesh in own for n in pr.target_names}
    for t in frames:
        posed = pose_scene(scene, zero, posed_nodes(scene.doc, tracks, t))
        head = next(p for pr, (p, _) in zip(scene.primitives, posed) if pr.mesh in own)
        for k, obj in enumerate(motion.objects):
            m = motion.matrices[t, k]
            if obj["kind"] == "rig":
                np.testing.assert_allclose(_moved(m, rig.neutral), head * f, atol=1e-5 * diag)
            else:
                src = props.sources[obj["index"]]
                np.testing.assert_allclose(_moved(m, props.positions[obj["index"]]), posed[src][0] * f,
                                           atol=1e-5 * diag)
        moving = {o["name"] if o["kind"] == "prop" else "rig" for o in motion.objects}
        for j, (name, src) in enumerate(zip(props.names, props.sources)):
            if name not in moving:  # what does not move stays where the page draws it at rest
                np.testing.assert_allclose(props.positions[j], posed[src][0] * f, atol=1e-5 * diag)


def _angle(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_facecap_take_moves_head_eyes_and_teeth_as_the_scene_poses_them(facecap):
    rig, path, curves = facecap
    props = _quiet(scene_props, path, rig)
    motion, notes = scene_motion(path, rig, props, curves.channels)
    assert not notes
    assert motion.objects == [{"kind": "rig"}, {"kind": "prop", "index": 0, "name": "eyeLeft"},
                              {"kind": "prop", "index": 1, "name": "eyeRight"}, {"kind": "prop", "index": 2, "name": "teeth"}]
    T = len(curves.times)
    assert motion.matrices.shape == (T, 4, 4, 4)
    _check_against_scene(path, rig, props, motion, curves.channels, [0, 120, 200, T - 1])
    # the head turns by degrees over the take, the eyes turn against it, the teeth go with it
    head = motion.matrices[:, 0]
    assert max(_angle(R[:3, :3]) for R in head) > 5
    eye = np.einsum("tji,tjk->tik", head[:, :3, :3], motion.matrices[:, 1, :3, :3])  # eye in head
    assert max(_angle(R) for R in eye) > 3
    np.testing.assert_allclose(motion.matrices[:, 3], head, atol=1e-6)
    # the bytes the page gets: per frame, per object, 16 float32 column by column
    data = np.frombuffer(motion.data(), "<f4").reshape(T, 4, 4, 4)
    np.testing.assert_allclose(data.transpose(0, 1, 3, 2), motion.matrices, atol=1e-6)


def test_the_files_own_channels_give_its_keys(facecap):
    """posed_nodes of a take's node channels puts each node at the value the file stores for
    that key (read here straight from the accessor)."""
    from blendrig.io.gltf.container import read_accessor, read_container

    rig, path, curves = facecap
    doc, buffers = read_container(path)
    tracks, missing = file_tracks(doc, curves.channels)
    assert not missing and sorted(tracks) == [5, 7, 10]
    for anim in doc["animations"]:
        for ch in anim["channels"]:
            node, what = ch["target"].get("node"), ch["target"]["path"]
            if what == "weights":
                continue
            keys = read_accessor(doc, buffers, anim["samplers"][ch["sampler"]]["output"])
            for t in (0, 77, len(keys) - 1):
                got = np.array(posed_nodes(doc, tracks, t)[node][what])
                want = keys[t] / (np.linalg.norm(keys[t]) if what == "rotation" else 1)
                np.testing.assert_allclose(got, want, atol=1e-6)


def test_live_link_eye_angles_turn_the_eyes_they_bind(facecap, livelink_csv):
    """alex_rom_3.csv moves the eyes (its head channels are all zero): each eye turns by the
    rotation of its side's angles, about its own node's origin; the head stays."""
    rig, path, _ = facecap
    curves = blendrig.map_to_rig(blendrig.io.load_weights(livelink_csv), rig)
    props = _quiet(scene_props, path, rig)
    motion, notes = scene_motion(path, rig, props, curves.channels)
    assert not notes
    assert [o.get("name") for o in motion.objects] == ["eyeLeft", "eyeRight"]  # the head stays
    ch = curves.channels
    side = {g: rotation_matrices(ch[f"{g}Yaw"], ch[f"{g}Pitch"], ch[f"{g}Roll"]) for g in ("LeftEye", "RightEye")}
    for k, obj in enumerate(motion.objects):
        # the subject's left eye lies at +x (facecap names its eyes from the viewer's side)
        x = props.positions[obj["index"]].mean(axis=0)[0] - rig.neutral.mean(axis=0)[0]
        want = side["LeftEye" if x > 0 else "RightEye"]
        np.testing.assert_allclose(motion.matrices[:, k, :3, :3], want, atol=1e-6)
    look = np.abs(ch["LeftEyeYaw"]).argmax()
    assert _angle(side["LeftEye"][look]) > 20  # the take looks well to the side
    _check_against_scene(path, rig, props, motion, curves.channels, [0, int(look)])


def test_what_cannot_move_as_one_piece_is_said(tmp_path):
    """The avatar's head is skinned to its neck and head joints: a head turn bends it, which the
    page cannot draw: it turns as one piece with its head joint and the note says so. Its eyes
    follow one joint each: an eye turn moves them, as the scene poses them."""
    from blendrig.testing.avatar import build_avatar

    path = build_avatar(tmp_path / "avatar.glb")
    rig = blendrig.load(path)
    props = scene_props(path, rig)
    T = 4
    motion, notes = scene_motion(path, rig, props, {"HeadYaw": np.linspace(0, 0.4, T)})
    assert len(notes) == 1 and "drawn turning as one piece: Head with joint Head" in notes[0]
    assert "does not bend skins" in notes[0]
    assert {o.get("name", o["kind"]) for o in motion.objects} == {"rig", "Teeth", "EyeLeft", "EyeRight", "Hair"}
    eyes = {"LeftEyeYaw": np.linspace(0, 0.3, T), "RightEyeYaw": np.linspace(0, 0.3, T),
            "LeftEyePitch": np.linspace(0, -0.2, T)}
    motion, notes = scene_motion(path, rig, props, eyes)
    assert not notes and [o["name"] for o in motion.objects] == ["EyeLeft", "EyeRight"]
    _check_against_scene(path, rig, props, motion, eyes, range(T))
    # a take's channels on nodes the file lacks (another character's take) are named
    motion, notes = scene_motion(path, rig, props, {"grp_eyeLeft.rotation.x": np.zeros(T), "grp_eyeLeft.rotation.w": np.ones(T)})
    assert motion is None and notes == [f"the motion of grp_eyeLeft is not shown: {path} has no such node (or it holds shear)"]
    # nothing to move: no motion, nothing said; a rig from another format has no nodes
    assert scene_motion(path, rig, props, {}) == (None, [])
    assert scene_motion(tmp_path / "x.npz", rig, None, eyes) == (None, [])
    with pytest.raises(blendrig.BlendrigError, match="one length"):
        scene_motion(path, rig, props, {"LeftEyeYaw": np.zeros(3), "RightEyeYaw": np.zeros(4)})
    for args, match in (((path, "rig", props, eyes), "rig must be a Rig; got str"),
                        ((3, rig, props, eyes), "path must be a file path"),
                        ((path, rig, props, [1, 2]), "channels must map channel names"),
                        ((path, rig, props, {"LeftEyeYaw": np.zeros((2, 2))}), r"channels\['LeftEyeYaw'\] must be a \(T,\) array")):
        with pytest.raises(blendrig.BlendrigError, match=match):
            scene_motion(*args)


def test_session_sends_the_motion_and_a_bad_bind_is_an_error(facecap, livelink_csv, tmp_path):
    rig, path, curves = facecap
    other = rig.replace(deltas=rig.deltas * 0.8)  # a second face of the same file, compared
    s = _quiet(Session, rig, "facecap", path=path, animation=curves,
               compare=[("other", other, path), ("no file", other)])
    d = s.describe()
    assert d["rigs"][0]["motion"] == s.main.motion.describe() and d["rigs"][0]["motion"]["frames"] == d["animation"]["frames"]
    assert len(s.motion_bytes(0)) == d["animation"]["frames"] * 4 * 16 * 4 and not s.errors
    # the compare rig from a file turns as its file's nodes do; one without a file stays
    np.testing.assert_allclose(s.compares[0].motion.matrices, s.main.motion.matrices)
    assert d["rigs"][2]["motion"] is None
    with pytest.raises(blendrig.BlendrigError, match=r"rig 2 \(no file\): the animation moves none of its nodes"):
        s.motion_bytes(2)
    # a binding the user gives that the file cannot follow stops the session; left out, it is said
    live = blendrig.map_to_rig(blendrig.io.load_weights(livelink_csv), rig)
    with pytest.raises(blendrig.BlendrigError, match="no node named 'nope'"):
        _quiet(Session, rig, "facecap", path=path, animation=live, bind={"LeftEye": "nope"})
    s = _quiet(Session, rig, "facecap", path=path, animation=live, bind={"LeftEye": None})
    assert [o["name"] for o in s.main.motion.objects] == ["eyeLeft"]
    assert s.errors == ["facecap: LeftEye motion not shown: left unbound by --bind"]
    # the binding is the main rig's file's: a compare rig's file without that node is said
    from blendrig.testing.avatar import build_avatar

    avatar = build_avatar(tmp_path / "avatar.glb")
    s = _quiet(Session, rig, "facecap", path=path, animation=live, bind={"LeftEye": "grp_eyeRight"},
               compare=[("avatar", blendrig.load(avatar), avatar)])
    assert [o["name"] for o in s.main.motion.objects] == ["eyeLeft", "eyeRight"]
    assert s.compares[0].motion is None
    assert s.errors == ["avatar: the take's head and eye motion is not shown: --bind LeftEye=grp_eyeRight: "
                        f"{avatar} has no node named 'grp_eyeRight'; nodes: " + ", ".join(
                            n.get("name") for n in read_scene(avatar).doc["nodes"])]
    # without a take that moves nodes there is nothing to fetch
    still = Session(rig.replace(), "facecap")
    with pytest.raises(blendrig.BlendrigError, match="moves none of its nodes"):
        still.motion_bytes(0)


def test_live_head_turns_about_the_head_nodes_origin(facecap, tmp_path):
    """A live stream's head angles: the page turns every mesh that follows facecap's head
    (grp_transform: the face, eyes and teeth) by R(angles) about the pivot live_head gives; for any
    angles that is the motion a recorded take with those angles gets from scene_motion."""
    from blendrig.testing.avatar import build_avatar
    from blendrig.io.gltf.nodes import world_matrices
    from blendrig.viewer.motion import live_head

    rig, path, _ = facecap
    props = _quiet(scene_props, path, rig)
    head, notes = live_head(path, rig, props)
    assert not notes and [o.get("name", "rig") for o in head["objects"]] == ["rig", "eyeLeft", "eyeRight", "teeth"]
    doc = read_scene(path).doc
    world, _ = world_matrices(doc["nodes"], doc)
    np.testing.assert_allclose(head["pivot"], world[10][:3, 3] * scene_scale(rig), atol=1e-9)  # grp_transform
    rng = np.random.default_rng(4)
    angles = rng.uniform(-0.6, 0.6, size=(6, 3))
    motion, _ = scene_motion(path, rig, props, {"HeadYaw": angles[:, 0], "HeadPitch": angles[:, 1], "HeadRoll": angles[:, 2]})
    o = np.array(head["pivot"])
    for t, R in enumerate(rotation_matrices(*angles.T)):
        for k in range(len(head["objects"])):
            np.testing.assert_allclose(motion.matrices[t, k, :3, :3], R, atol=1e-9)
            np.testing.assert_allclose(motion.matrices[t, k, :3, 3], o - R @ o, atol=1e-9 * np.ptp(rig.neutral))
    # the session hands it to the page per rig
    from blendrig.viewer import Session

    s = _quiet(Session, rig, "facecap", path=path, live="http://127.0.0.1:9/stream")
    assert s.describe()["rigs"][0]["live_head"] == head
    avatar = build_avatar(tmp_path / "avatar.glb")
    arig = blendrig.load(avatar)
    got, notes = live_head(avatar, arig, scene_props(avatar, arig))
    # the avatar's head, skinned to its neck and head joints, turns as one piece with its head
    # joint, and its teeth, eyes and hair with it, about the head joint
    assert [o.get("name", "rig") for o in got["objects"]] == ["rig", "Teeth", "EyeLeft", "EyeRight", "Hair"]
    np.testing.assert_allclose(got["pivot"], [0.0, 1.6, 0.0], atol=1e-9)
    assert len(notes) == 1 and "Head with joint Head" in notes[0]
    assert live_head(tmp_path / "x.npz", arig, None) == (None, [])


def test_a_take_baked_into_the_glb_plays_as_the_capture_did(facecap, livelink_csv, tmp_path):
    """The Live Link take baked into facecap (update_gltf, what `blendrig eval` writes: its head
    and eye angles as rotation channels of the nodes they bind to), read back as the glb's own
    node channels, moves the eyes as the CSV's angles moved them."""
    from blendrig import Animation
    from blendrig.io.gltf.edit import update_gltf

    rig, path, _ = facecap
    full = blendrig.io.load_weights(livelink_csv)
    part = slice(900, 1200)  # the take looks around here
    take = Animation(full.times[part] - full.times[part][0], full.weights[part], full.names,
                     {k: v[part] for k, v in full.channels.items()})
    baked = _quiet(update_gltf, path, tmp_path / "baked.glb", animation=blendrig.map_to_rig(take, rig).animation())
    props = _quiet(scene_props, path, rig)
    want, _ = scene_motion(path, rig, props, blendrig.map_to_rig(take, rig).channels)
    brig = _quiet(blendrig.load, baked)
    back = blendrig.map_to_rig(_quiet(blendrig.io.load_weights, baked), brig)
    assert any(k.endswith(".rotation.w") for k in back.channels) and "LeftEyeYaw" not in back.channels
    got, notes = scene_motion(baked, brig, _quiet(scene_props, baked, brig), back.channels)
    assert not notes and got.objects == want.objects and max(_angle(R[:3, :3]) for R in want.matrices[:, 0]) > 10
    np.testing.assert_allclose(got.matrices, want.matrices, atol=1e-6)


def _head_joint_motion(path, channels, t):
    """The Head joint's world motion at frame t (from rest), as the whole-scene posing moves it."""
    from blendrig.io.gltf.nodes import world_matrices

    scene = read_scene(path)
    tracks, _ = take_tracks(scene.doc, channels)
    head = next(i for i, n in enumerate(scene.doc["nodes"]) if n.get("name") == "Head")
    rest = world_matrices(scene.doc["nodes"], scene.doc)[0][head]
    now = world_matrices(posed_nodes(scene.doc, tracks, t), scene.doc)[0][head]
    return now @ np.linalg.inv(rest)


def test_a_skinned_avatar_off_its_bind_pose_draws_every_mesh_and_plays_head_and_eyes(tmp_path, livelink_csv):
    """Issue 26: an avatar whose skinned meshes sit 6 mm off its skeleton's rest (its inverse bind
    matrices do not match the joints) lost its hair, body and outfit in the viewer. Every mesh is
    drawn, at the skin's bind pose, where the rig's own mesh is; a Live Link take's head and eye
    angles turn the head (with its head joint), the teeth and hair with it, and the eyes."""
    from blendrig.io.gltf.container import read_container, write_glb
    from blendrig.testing.avatar import build_avatar

    src = build_avatar(tmp_path / "a.glb")
    doc, bufs = read_container(src)
    hips = next(n for n in doc["nodes"] if n.get("name") == "Hips")
    hips["translation"] = [hips["translation"][0] + 0.006] + hips["translation"][1:]
    path = tmp_path / "off.glb"
    write_glb(path, doc, bufs[0])
    rig = blendrig.load(path)
    errors = []
    from blendrig.viewer.props import props_or_note

    props = props_or_note(path, rig, "off.glb", errors)
    assert props is not None and props.names == ["Teeth", "EyeLeft", "EyeRight", "Body", "Hair"]
    assert len(errors) == 1 and "Head 0.006 m away" in errors[0] and "bind pose" in errors[0]
    scene = read_scene(path)
    for name, pos, srci in zip(props.names, props.positions, props.sources):
        pr = scene.primitives[srci]
        if pr.skin is not None:  # skinned: at the bind pose, its own positions
            np.testing.assert_allclose(pos, pr.positions, atol=1e-6)
    hair = props.positions[props.names.index("Hair")]
    assert abs(hair[:, 1].max() - (1.68 + 0.09 * 1.06)) < 1e-4  # on the head, not 6 mm to the side
    assert abs(0.5 * (hair[:, 0].max() + hair[:, 0].min())) < 1e-4
    # a Live Link take of the head and eyes
    T = 5
    s = np.linspace(0, 1, T)
    ch = {"HeadYaw": 0.4 * s, "HeadPitch": 0.1 * s, "HeadRoll": 0 * s,
          "LeftEyeYaw": 0.2 * s, "LeftEyePitch": -0.1 * s, "RightEyeYaw": 0.2 * s, "RightEyePitch": -0.1 * s}
    motion, notes = scene_motion(path, rig, props, ch)
    assert motion is not None and any("Head with joint Head" in n for n in notes)
    names = [o.get("name", o["kind"]) for o in motion.objects]
    assert set(names) == {"rig", "Teeth", "EyeLeft", "EyeRight", "Hair"}  # the body stays
    for t in range(T):
        H = _head_joint_motion(path, ch, t)
        np.testing.assert_allclose(motion.matrices[t, names.index("rig")], H, atol=1e-9)
        np.testing.assert_allclose(motion.matrices[t, names.index("Hair")], H, atol=1e-9)
    # the eyes turn by the head and by their own angles: the gaze's turn against the head's
    from blendrig.animation.rotations import rotation_matrices

    E = motion.matrices[:, names.index("EyeLeft")]
    for t in range(T):
        rel = np.linalg.inv(_head_joint_motion(path, ch, t)[:3, :3]) @ E[t, :3, :3]
        want = rotation_matrices(ch["LeftEyeYaw"][t:t + 1], ch["LeftEyePitch"][t:t + 1], np.zeros(1))[0]
        np.testing.assert_allclose(rel, want, atol=1e-6)
    # the session sends every mesh and the motion to the page, and says both in its banner
    from blendrig import Animation

    take = Animation(np.arange(T) / 30, np.zeros((T, rig.K)), rig.names, channels=ch)
    sess = Session(rig, "off", path=path, animation=take)
    d = sess.describe()
    assert d["rigs"][0]["motion"]["frames"] == T and len(d["rigs"][0]["motion"]["objects"]) == 5
    assert [m["name"] for m in sess.main.props.describe()] == props.names
    assert len(sess.errors) == 2 and "bind pose" in sess.errors[0] and "as one piece" in sess.errors[1]


def test_eyes_turned_once_in_the_page(tmp_path):
    """Eye meshes with eye-look shapes that turn them (23°): the page morphs the rig's meshes
    only, so where the eyes are other meshes of the file, their joints turn them (once) and the
    banner says so; the take's weights then leave them still."""
    from blendrig.testing.avatar import build_avatar

    path = build_avatar(tmp_path / "rpm.glb", eye_look=23.0)
    rig = blendrig.load(path)
    props = scene_props(path, rig)
    T = 3
    ch = {"LeftEyeYaw": np.linspace(0, 0.3, T), "RightEyeYaw": np.linspace(0, 0.3, T)}
    motion, notes = scene_motion(path, rig, props, ch)
    assert notes == ["the eyes turn by their joints here: the page draws EyeLeft, EyeRight without their "
                     "eye-look shapes"]
    assert [o["name"] for o in motion.objects] == ["EyeLeft", "EyeRight"]
    R = motion.matrices[-1, 0, :3, :3]
    assert abs(np.degrees(np.arccos((np.trace(R) - 1) / 2)) - np.degrees(0.3)) < 1e-6  # once
    # told the shapes turn them: the joints stay
    motion, notes = scene_motion(path, rig, props, ch, {"eyes": "shapes"})
    assert motion is None and notes == [
        "LeftEye, RightEye motion not shown: the eye-look shapes already turn the eye meshes EyeLeft, EyeRight "
        "(up to 23° at full weight): the eyes turn by the shapes, their eye nodes are not turned as well "
        "(--bind eyes=joints turns the joints instead)"]


def test_eyes_as_rig_parts_turn_by_their_shapes_in_the_page(tmp_path):
    """Ready Player Me's layout (the eye meshes carry the face's targets: the rig's parts): the
    page morphs them, so their eye-look shapes turn them and the eye joints stay; a head turn
    moves the head and both eyes as one (the rig) with the head joint."""
    from blendrig.testing.avatar import build_avatar

    path = build_avatar(tmp_path / "rpm.glb", eye_look=23.0, shared_eye_targets=True)
    rig = blendrig.load(path)
    assert [p.name for p in rig.parts] == ["Head", "EyeLeft", "EyeRight"]
    props = scene_props(path, rig)
    T = 3
    ch = {"LeftEyeYaw": np.linspace(0, 0.3, T), "RightEyeYaw": np.linspace(0, 0.3, T),
          "HeadYaw": np.linspace(0, 0.2, T)}
    motion, notes = scene_motion(path, rig, props, ch)
    assert any(n.startswith("LeftEye, RightEye motion not shown: the eye-look shapes already turn") for n in notes)
    names = [o.get("name", o["kind"]) for o in motion.objects]
    assert names == ["rig", "Teeth", "Hair"]
    R = motion.matrices[-1, 0, :3, :3]
    assert abs(np.degrees(np.arccos((np.trace(R) - 1) / 2)) - np.degrees(0.2)) < 1e-6  # the head's turn
