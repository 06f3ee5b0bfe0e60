"""Benchmark of the headless renderer: milliseconds per 512² frame, as ``blendrig render`` draws it.

Files: (a) the embedded sample rig (an .npz: one untextured mesh, drawn by ``render_image``);
(b) an avatar-sized glb built by :func:`blendrig.testing.avatar.build_avatar` (``detail=6``,
62 extra targets: 6 meshes, 67 morph targets, about 27,000 vertices and 51,000 triangles, two
embedded textures, a skeleton), drawn whole by the scene renderer (morph targets, skinning,
textures, alpha test).

For each: the steady-state time of one frame (pose + rasterize + shade at 512², 2x supersampled
as the CLI does; the median of several calls in this process) and the first call in a fresh
process (import, file read, numba kernels loaded from their cache or compiled). The baseline on
the avatar is what ``blendrig render avatar.glb`` drew before issue 11 (only the rig's morph
meshes, untextured: ``evaluate`` + ``render_image``); the ratio says what drawing the whole
character costs over that.

Usage: ``python benchmarks/bench_render.py [--quick]`` (``make bench`` runs it); prints a table
and writes bench-results/render.json.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

SIZE = 512

FIRST_SAMPLE = """
import time; t0 = time.perf_counter()
import blendrig
from blendrig.data import sample_path
from blendrig.evaluate import evaluate
from blendrig.render import Camera, render_image
with sample_path("rig") as p:
    rig = blendrig.load(p)
f = evaluate(rig, rig.default_weights[None])[0]
render_image(f, rig.faces, camera=Camera.fit(f, "front"), size=(512, 512))
print(time.perf_counter() - t0)
"""

FIRST_AVATAR = """
import sys, time; t0 = time.perf_counter()
from blendrig.io.gltf.scene import load_scene
from blendrig.render.scene import render_scene
render_scene(load_scene(sys.argv[1]), size=(512, 512))
print(time.perf_counter() - t0)
"""


def _fresh(code: str, *args) -> float:
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args(argv)
    runs = 3 if args.quick else 7

    import blendrig
    from blendrig.data import sample_path
    from blendrig.evaluate import evaluate, expand_weights, expanded_names
    from blendrig.testing.avatar import build_avatar
    from blendrig.io.gltf.scene import load_scene, pose_scene
    from blendrig.render import Camera, render_image
    from blendrig.render.scene import assemble, render_assembled, scene_focus

    rows = []
    with sample_path("rig") as p:
        rig = blendrig.load(p)
    w = np.clip(np.random.default_rng(0).normal(0.3, 0.2, rig.K), 0, 1)

    def sample_frame():
        f = evaluate(rig, w[None])[0]
        return render_image(f, rig.faces, camera=Camera.fit(f, "front"), size=(SIZE, SIZE))

    t = C.median_time(sample_frame, runs=runs)
    rows.append({"file": f"sample rig ({rig.V} v, {rig.M} tri, {rig.K} targets)", "path": "render_image",
                 "ms": 1e3 * t["median"], "first_s": _fresh(FIRST_SAMPLE), "ratio": None})

    with tempfile.TemporaryDirectory() as tmp:
        path = build_avatar(Path(tmp) / "avatar.glb", detail=6, extra_targets=62)
        scene = load_scene(path)
        arig = blendrig.load(path)
        names = expanded_names(arig)
        aw = np.clip(np.random.default_rng(1).normal(0.3, 0.2, arig.K), 0, 1)
        weights = dict(zip(names, expand_weights(arig, aw[None])[0]))
        V = sum(len(pr.positions) for pr in scene.primitives)
        M = sum(len(pr.faces) for pr in scene.primitives)
        first = assemble(scene, pose_scene(scene, weights))
        cam = Camera.fit(scene_focus([first]), "front", margin=0.12)
        parts = {}

        def avatar_frame():
            t0 = time.perf_counter()
            a = assemble(scene, pose_scene(scene, weights))
            t1 = time.perf_counter()
            img = render_assembled(a, cam, size=(SIZE, SIZE))
            parts.setdefault("pose", []).append(t1 - t0)
            parts.setdefault("raster", []).append(time.perf_counter() - t1)
            return img

        def old_frame():
            f = evaluate(arig, aw[None])[0]
            return render_image(f, arig.faces, camera=Camera.fit(f, "front"), size=(SIZE, SIZE))

        ours = C.median_time(avatar_frame, runs=runs)
        base = C.median_time(old_frame, runs=runs)
        first_s = _fresh(FIRST_AVATAR, path)
    label = f"avatar glb ({len(scene.primitives)} meshes, {V} v, {M} tri, {arig.K} targets, 2 textures, skinned)"
    rows.append({"file": label, "path": "before issue 11: rig meshes only (render_image)", "ms": 1e3 * base["median"],
                 "first_s": None, "ratio": None})
    rows.append({"file": label, "path": "whole scene (render_scene)", "ms": 1e3 * ours["median"], "first_s": first_s,
                 "ratio": ours["median"] / base["median"],
                 "pose_ms": 1e3 * float(np.median(parts["pose"])), "raster_ms": 1e3 * float(np.median(parts["raster"]))})
    C.print_table(rows, [("file", "file", "s"), ("path", "renderer", "s"), ("ms", f"ms / {SIZE}² frame", ".1f"),
                         ("first_s", "first call, fresh process (s)", ".2f"), ("ratio", "vs before", ".2f")],
                  title=f"render: one {SIZE}x{SIZE} frame (2x supersampled)")
    print(f"whole-scene frame: {rows[-1]['pose_ms']:.1f} ms morph targets + skinning + assembly, "
          f"{rows[-1]['raster_ms']:.1f} ms rasterize + shade + downsample")
    C.write_json("render", {"machine": C.machine_info(), "size": SIZE, "runs": runs, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
