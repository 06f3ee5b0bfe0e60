"""A real client poses the hybrid jaw (paper 001 §3.4): Blender imports the avatar with its jaw
bone and the driver `blendrig jaw` wrote, turns the bone by the driver mapping it imported
(the joint node's extras become the pose bone's custom property), sets the shape keys, and its
evaluated mesh (shape keys, then the armature: glTF's order) is blendrig.evaluate's.

Needs Debian's ``blender`` and ``python3-numpy`` (``make blender``); see test_blender.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig.testing.avatar import build_avatar
from blendrig.io.gltf.nodes import world_matrices

pytestmark = pytest.mark.slow

SCRIPT = r'''
from mathutils import Matrix, Vector
src, spec = sys.argv[sys.argv.index("--") + 1:]
spec = json.loads(open(spec).read())
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
# the file's own animations (Idle turns the spine, Talk keys the weights) must not pose it
for o in bpy.data.objects:
    o.animation_data_clear()
    if o.type == "MESH" and o.data.shape_keys:
        o.data.shape_keys.animation_data_clear()
for b in arm.pose.bones:
    b.matrix_basis = Matrix.Identity(4)
bpy.context.view_layer.update()
out = {"poses": []}
pb = arm.pose.bones[spec["bone"]]
d = pb["blendrig"]["driver"].to_dict()       # the joint node's extras, as Blender imported them
out["driver"] = d
for weights in spec["poses"]:
    for b in arm.pose.bones:
        b.matrix_basis = Matrix.Identity(4)
    bpy.context.view_layer.update()
    x = weights.get(d["target"], 0.0)
    k, g = list(d["knots"]), list(d["degrees"])
    i = max(0, min(len(k) - 2, sum(1 for kk in k if kk <= x) - 1))
    deg = g[i] + (g[i + 1] - g[i]) * (x - k[i]) / (k[i + 1] - k[i])
    ax = Matrix(spec["node_rotation"]) @ Vector(d["axis"])   # the node's frame -> glTF world
    axis = Vector((ax[0], -ax[2], ax[1]))                     # glTF y-up -> Blender z-up
    A = arm.matrix_world
    c = A @ pb.head
    turn = Matrix.Translation(c) @ Matrix.Rotation(numpy.radians(deg), 4, axis) @ Matrix.Translation(-c)
    pb.matrix = A.inverted() @ turn @ A @ pb.matrix
    for o in bpy.data.objects:
        if o.type == "MESH" and o.data.shape_keys:
            for kb in o.data.shape_keys.key_blocks[1:]:
                kb.value = weights.get(kb.name, 0.0)
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    meshes = {}
    for o in bpy.data.objects:
        if o.type == "MESH" and o.data.name in spec["meshes"]:
            ev = o.evaluated_get(dg)
            me = ev.to_mesh()
            meshes[o.data.name] = {"rest": [list(o.matrix_world @ v.co) for v in o.data.vertices],
                                   "posed": [list(ev.matrix_world @ v.co) for v in me.vertices]}
            ev.to_mesh_clear()
    out["poses"].append({"degrees": deg, "meshes": meshes})
print("BLENDRIG_POSE " + json.dumps(out))
'''

POSES = [{"jawOpen": 0.8, "mouthSmile_L": 0.5, "eyeBlink_R": 0.3}, {"jawOpen": 0.3}, {"jawOpen": 1.0, "mouthSmile_R": 1.0}]


@pytest.fixture(scope="module")
def posed_by_blender(run_blender, tmp_path_factory, cli_module):
    tmp = tmp_path_factory.mktemp("blender_jaw")
    src = build_avatar(tmp / "avatar.glb", jaw_bone=True)
    hybrid = tmp / "hybrid.glb"
    code, _, err = cli_module("jaw", src, "--bone", "Jaw", "--driver", "jawOpen", "--axis", "x",
                              "--curve", "0:0,0.5:8,1:22", "-o", hybrid)
    assert code == 0, err
    from blendrig.io.gltf.container import read_container

    doc, _ = read_container(hybrid)
    world, _ = world_matrices(doc["nodes"], doc)
    jaw = next(i for i, n in enumerate(doc["nodes"]) if n.get("name") == "Jaw")
    spec = {"bone": "Jaw", "poses": POSES, "meshes": ["Head", "Teeth"],
            "node_rotation": world[jaw][:3, :3].tolist()}
    (tmp / "spec.json").write_text(json.dumps(spec))
    report, _ = run_blender(SCRIPT, (hybrid, tmp / "spec.json"), tmp, "BLENDRIG_POSE")
    return hybrid, report


@pytest.fixture(scope="module")
def cli_module():
    from blendrig.cli import main

    def run(*argv):
        import contextlib
        import io

        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in argv])
        return code, out.getvalue(), err.getvalue()

    return run


def _gltf(points) -> np.ndarray:
    """Blender's z-up coordinates back to glTF's y-up ones."""
    p = np.asarray(points, np.float64)
    return np.column_stack([p[:, 0], p[:, 2], -p[:, 1]])


@pytest.mark.parametrize("mesh", ["Head", "Teeth"])
def test_blenders_pose_of_the_hybrid_jaw_is_evaluate(posed_by_blender, mesh):
    from scipy.spatial import cKDTree

    hybrid, report = posed_by_blender
    assert report["driver"] == {"target": "jawOpen", "axis": [1.0, 0.0, 0.0], "knots": [0.0, 0.5, 1.0],
                                "degrees": [0.0, 8.0, 22.0]}
    rig = blendrig.load(hybrid, mesh=mesh)
    assert rig.skin is not None and rig.skin.names == ("Jaw",)
    for pose, got in zip(POSES, report["poses"]):
        w = np.array([pose.get(n, 0.0) for n in rig.names])
        rest, posed = _gltf(got["meshes"][mesh]["rest"]), _gltf(got["meshes"][mesh]["posed"])
        # Blender welds the seam copies of a vertex; every vertex it keeps is one of ours
        dist, idx = cKDTree(rig.neutral).query(rest)
        assert dist.max() < 1e-6
        ours = blendrig.evaluate(rig, w)[idx]
        err = np.linalg.norm(posed - ours, axis=1).max()
        assert err < 1e-6, (pose, err)  # float32 in the file and in Blender
        # and the jaw did turn: without the skin the face is millimetres off
        plain = blendrig.evaluate(rig.replace(skin=None), w)[idx]
        assert np.linalg.norm(posed - plain, axis=1).max() > 2e-3
