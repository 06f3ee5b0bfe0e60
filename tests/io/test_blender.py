"""A real client (issue 11): Blender's glTF importer sees what `blendrig eval` wrote onto the
skinned, textured test avatar (every mesh, the shape keys, the weights animation, the eye and
head rotations, materials and textures, the armature), and what Blender exports loads back into
blendrig as the same rig and take.

Needs Debian's ``blender`` and ``python3-numpy`` (``make blender`` installs them; CI runs it
through ``make test``). Debian's Blender 3.4 importer still uses ``numpy.bool``, which numpy
1.24 removed: the script aliases it.
"""

from __future__ import annotations


import numpy as np
import pytest

import blendrig
from blendrig import Animation
from blendrig.testing.avatar import AVATAR_JOINTS, AVATAR_MESHES, AVATAR_TARGETS, build_avatar

pytestmark = pytest.mark.slow

SCRIPT = r'''
src, dst = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
out = {"fps": fps, "meshes": {}, "actions": {}, "materials": {}, "images": {}, "bones": []}
for o in bpy.data.objects:
    if o.type == "MESH":
        sk = o.data.shape_keys
        out["meshes"][o.data.name] = {"object": o.name, "vertices": len(o.data.vertices),
            "shape_keys": [k.name for k in sk.key_blocks] if sk else [],
            "materials": [m.name for m in o.data.materials if m],
            "armature": next((m.object.name for m in o.modifiers if m.type == "ARMATURE" and m.object), None)}
    if o.type == "ARMATURE":
        out["bones"] = [b.name for b in o.data.bones]
for a in bpy.data.actions:
    curves = {}
    for fc in a.fcurves:
        key = fc.data_path + ("[%d]" % fc.array_index if "rotation" in fc.data_path else "")
        curves[key] = [list(k.co) for k in fc.keyframe_points]
    out["actions"][a.name] = {"id_root": a.id_root, "curves": curves}
for m in bpy.data.materials:
    nodes = m.node_tree.nodes if m.node_tree else []
    out["materials"][m.name] = sorted(n.image.name for n in nodes if n.type == "TEX_IMAGE" and n.image)
for i in bpy.data.images:
    out["images"][i.name] = list(i.size)
print("BLENDRIG_REPORT " + json.dumps(out))
bpy.ops.export_scene.gltf(filepath=dst, export_format="GLB")
'''


@pytest.fixture(scope="module")
def through_blender(run_blender, tmp_path_factory):
    """(the edited glb, the take, Blender's report, Blender's export)."""
    tmp = tmp_path_factory.mktemp("blender")
    avatar = build_avatar(tmp / "avatar.glb")
    t = np.arange(25) / 12.0  # 2 s at 12 keys/s
    w = np.stack([0.5 + 0.5 * np.sin(2 * t), t / t[-1]], axis=1)
    take = Animation(t, w, ("jawOpen", "mouthSmile_L"), channels={"LeftEyeYaw": 0.4 * np.sin(t), "RightEyeYaw": 0.4 * np.sin(t)})
    from blendrig.io.gltf.edit import update_gltf

    edited = update_gltf(avatar, tmp / "edited.glb", animation=take)
    report, res = run_blender(SCRIPT, (edited, tmp / "exported.glb"), tmp, "BLENDRIG_REPORT")
    assert res.returncode == 0, res.stderr[-2000:]
    return edited, take, report, tmp / "exported.glb"


def test_blender_sees_every_mesh_material_texture_and_the_armature(through_blender):
    _, _, r, _ = through_blender
    assert set(r["meshes"]) == set(AVATAR_MESHES)
    assert r["meshes"]["Head"]["shape_keys"] == ["Basis", *AVATAR_TARGETS]
    assert r["meshes"]["Teeth"]["shape_keys"] == ["Basis", "jawOpen"]
    assert all(r["meshes"][m]["armature"] for m in ("Head", "Teeth", "EyeLeft", "EyeRight", "Body"))
    assert r["meshes"]["Hair"]["armature"] is None  # parented to the Head bone, not skinned
    assert r["bones"] == list(AVATAR_JOINTS)
    assert {m: r["meshes"][m]["materials"] for m in AVATAR_MESHES} == {
        "Head": ["Skin"], "Teeth": ["Teeth"], "EyeLeft": ["Eye"], "EyeRight": ["Eye"], "Body": ["Outfit"], "Hair": ["Hair"]}
    assert r["images"] == {"iris": [64, 64], "skin": [64, 64]}
    assert r["materials"]["Eye"] == ["iris"] and r["materials"]["Skin"] == ["skin"]


def test_blender_sees_the_weights_and_eye_animation(through_blender):
    _, take, r, _ = through_blender
    fps = r["fps"]
    head = next(a for a in r["actions"].values() if a["id_root"] == "KEY" and 'key_blocks["jawOpen"].value' in a["curves"]
                and 'key_blocks["eyeBlink_L"].value' in a["curves"])
    keys = np.array(head["curves"]['key_blocks["jawOpen"].value'])
    np.testing.assert_allclose(keys[:, 0] / fps, take.times, atol=1e-4)  # Blender frames at its fps
    np.testing.assert_allclose(keys[:, 1], take.weights[:, 0], atol=1e-5)
    teeth = [a for a in r["actions"].values() if a["id_root"] == "KEY" and list(a["curves"]) == ['key_blocks["jawOpen"].value']]
    assert teeth and np.allclose(np.array(teeth[0]["curves"]['key_blocks["jawOpen"].value'])[:, 1], take.weights[:, 0], atol=1e-5)
    arm = next(a for a in r["actions"].values() if a["id_root"] == "OBJECT" and any("LeftEye" in k for k in a["curves"]))
    # pose-bone quaternions (w, x, y, z): the eye turns about the bone's axis by the yaw
    w = np.array(arm["curves"]['pose.bones["LeftEye"].rotation_quaternion[0]'])[:, 1]
    np.testing.assert_allclose(2 * np.arccos(np.clip(w, -1, 1)), np.abs(0.4 * np.sin(take.times)), atol=1e-4)


def test_what_blender_exports_loads_back_as_the_same_rig_and_take(through_blender):
    from scipy.spatial import cKDTree

    edited, take, r, exported = through_blender
    ours, theirs = blendrig.load(edited), blendrig.load(exported)
    assert theirs.names == ours.names and theirs.units == "m"
    # Blender welds the seam copies of a vertex; every vertex it keeps is one of ours
    dist, idx = cKDTree(ours.neutral).query(theirs.neutral)
    assert dist.max() < 1e-6 and r["meshes"]["Head"]["vertices"] == theirs.V
    np.testing.assert_allclose(theirs.deltas, ours.deltas[:, idx], atol=1e-5)
    back = blendrig.load_weights(exported)  # re-keyed at Blender's frame rate
    np.testing.assert_allclose(back.select(["jawOpen"]).weights[:, 0],
                               take.select(["jawOpen"]).sample(back.times)[:, 0], atol=2e-3)
