"""The browser viewer in headless Chromium (issue 15): slider change to rendered frame, pin-drag
round trip, page load to first frame — measured in the page with ``performance.now()``.

Goals: a slider change drawn in under 16 ms on the sample rig and on a 946-target synthetic rig
(the Gollum size of paper 001); a pin-drag round trip (page -> server solve -> page) under 10 ms
on loopback; page load to first frame under 1 s on the sample rig.

Baselines in the same run: the viewer's page as of commit BASELINE (the CPU pose and a whole
frame per change; its static files taken from git and served by today's server), measured
back to back with today's page on the same rig; for the slider also a whole-frame redraw with
nothing changed (what the renderer costs without the slider's work); for the drag,
``Manipulator.drag`` called directly in Python (the solve without the socket and the page).
"load" is the median of five first loads, each in a browser context of its own (an empty HTTP
cache); "slider" is one target (the one that moves a vertex most); "all targets" moves every target
(at most 60, spread over the rig) to 0.30 and 0.36 and back to 0, timing each change (median,
90th percentile), each paired with the same change drawn as a whole frame right after it
("whole frame", "/whole": the median ratio; interleaved, so a drifting load weighs on both). The time is from the slider's input event to the frame drawn, waited for
with a one-pixel gl.readPixels (it returns once the GPU process has drawn every command sent).
The browser is Debian's Chromium (``executable_path``); without a GPU it draws with SwiftShader,
in software, so the frame times here are the CPU's, not a graphics card's.

With ``--drivers`` (no browser): a drag's solve on a rig with a driver (a linear term and a
product, on the sample rig and the 946-target rig), by ``blendrig.viewer.pins.DrivenPins``
(the driven slider follows its driver inside the solve) against ``Manipulator`` on the same rig
(the driven slider solved as a free one, what the viewer did before), for 1 and 8 pins; the
first update in this process and the median of the rest.

With ``--outsider`` (no browser): what a user of ``blendrig view`` on ICT-FaceKit (the shared
data; the sample rig without it) waits for, old way and new way back to back: a glb export of
a pose (the whole rig written again, against the rig's kept glb edited: viewer/export.py) and
the first drag of a session in a fresh process (the box-QP kernel loaded on that drag, against
loaded by ``warm_solver`` while the rig loads).

With ``--facecap``: also the shared data's facecap.glb on today's page, its head alone and with
the file's other meshes (eyes, teeth: drawn still), back to back: what drawing them costs.

With ``--motion`` (no browser): what a session with a take's head and eye motion computes before
the page opens (``blendrig.viewer.motion.scene_motion``: a matrix per moving mesh and frame, the
node tree walked once for all frames) against the way ``blendrig render`` poses one frame
(posed_nodes, world_matrices and pose_scene of every primitive, per frame), on facecap with its
own take (335 frames) and with the Live Link take (4,030 frames): the first call in a fresh
process and the median of the rest.

    .venv/bin/python benchmarks/bench_viewer.py [--quick] [--drivers] [--outsider] [--facecap] [--motion]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import SHARED, machine_info, print_table, write_json

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
SLIDER_GOAL_MS, DRAG_GOAL_MS, LOAD_GOAL_MS = 16.0, 10.0, 1000.0
VIEWPORT = {"width": 1280, "height": 800}
#: The viewer before this benchmark's partial redraws, streamed load and morph-target path.
BASELINE = "137fc3d"
STATIC = Path(__file__).resolve().parents[1] / "src" / "blendrig" / "viewer" / "static"
READY = ("() => window.blendrig && (blendrig.state.readyMs > 0 || "
         "(blendrig.state.loadMs > 0 && blendrig.state.posable === undefined))")


# Target j to 0.30, 0.36 and back to 0, each change timed as the page draws it and, right after,
# the same change again (from the value before) drawn as a whole frame (partialRedraw off: what
# the page did before): [[as drawn, whole frame], ...]. Interleaved, so that the machine's load
# drifting during a run weighs on both alike. (The baseline's page has no partial redraw: its
# pairs are two whole frames.)
PAIRED = """(j) => {
  const B = blendrig, st = B.stage, out = [];
  let prev = 0;
  for (const v of [0.30, 0.36, 0]) {
    st.partialRedraw = true;
    const a = B.timeSlider(j, v);
    st.partialRedraw = false;
    B.timeSlider(j, prev);
    const b = B.timeSlider(j, v);
    st.partialRedraw = true;
    out.push([a, b]);
    prev = v;
  }
  return out;
}"""


def baseline_static(tmp: Path) -> Path | None:
    """The page's files at BASELINE with the unbundled three.js it loaded, or None without git,
    that commit or tools/viewer's node_modules."""
    root = STATIC.parents[3]
    try:
        names = subprocess.run(["git", "-C", str(root), "ls-tree", "-r", "--name-only", BASELINE,
                                "src/blendrig/viewer/static"], capture_output=True, text=True, check=True).stdout.split()
        out = tmp / "static"
        for name in names:
            dest = out / Path(name).relative_to("src/blendrig/viewer/static")
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(subprocess.run(["git", "-C", str(root), "show", f"{BASELINE}:{name}"],
                                            capture_output=True, check=True).stdout)
    except (OSError, subprocess.CalledProcessError):
        return None
    # the three.js files that page imports (it predates the bundle): the unbundled build from
    # tools/viewer's node_modules, OrbitControls pointed at it as the build step did then
    three = root / "tools" / "viewer" / "node_modules" / "three"
    if not (three / "build" / "three.module.js").is_file():
        return None
    (out / "vendor").mkdir(parents=True, exist_ok=True)
    for name in ("three.module.js", "three.core.js"):
        shutil.copyfile(three / "build" / name, out / "vendor" / name)
    controls = (three / "examples" / "jsm" / "controls" / "OrbitControls.js").read_text(encoding="utf-8")
    (out / "vendor" / "OrbitControls.js").write_text(
        re.sub(r"""from\s+['"]three['"]""", "from './three.module.js'", controls), encoding="utf-8")
    return out


def _serve(session, static: Path):
    """Serve ``session`` with the page's files from ``static``."""
    import blendrig.viewer.server as server

    old = server.STATIC
    server.STATIC = static  # make_app reads its asset table from here
    try:
        return server.serve_in_thread(session)
    finally:
        server.STATIC = old



def synthetic_946():
    """bench_evaluate's 946-target rig (10,000 vertices on a sphere) with the sphere's triangles."""
    from scipy.spatial import ConvexHull

    from bench_evaluate import synthetic_rig

    from blendrig import Rig

    rig = synthetic_rig()
    return Rig(rig.neutral, rig.deltas, rig.names, ConvexHull(rig.neutral).simplices.astype(np.int64))


def measure(browser, label, rig, static: Path, *, changes: int, drags: int, targets: int, path=None,
            loads: int = 5) -> dict:
    from blendrig.viewer import Session

    t0 = time.perf_counter()
    session = Session(rig, label, path=path).prepare()  # path: a glb's other meshes drawn too
    prep_s = time.perf_counter() - t0
    server = _serve(session, static)
    try:
        # a context of its own: an empty HTTP cache, so that a first load is a first load
        context = browser.new_context(viewport=VIEWPORT, bypass_csp=True)
        page = context.new_page()
        page.goto(server.url)
        page.wait_for_function(READY, timeout=120_000)
        page.wait_for_function("() => blendrig.connected()", timeout=60_000)
        firsts = [page.evaluate("blendrig.state.loadMs")]
        ready = page.evaluate("blendrig.state.readyMs || blendrig.state.loadMs")
        steps = page.evaluate("blendrig.state.loadSteps")
        buffer = page.evaluate("blendrig.bufferSize()")
        # more first loads, each in a context of its own (one load swings by 2x on a shared
        # machine): the figure is their median
        for _ in range(loads - 1):
            other = browser.new_context(viewport=VIEWPORT, bypass_csp=True)
            fresh = other.new_page()
            fresh.goto(server.url)
            fresh.wait_for_function(READY, timeout=120_000)
            firsts.append(fresh.evaluate("blendrig.state.loadMs"))
            other.close()
        first = float(np.median(firsts))
        page.reload()
        page.wait_for_function(READY, timeout=120_000)
        page.wait_for_function("() => blendrig.connected()", timeout=60_000)
        again = page.evaluate("blendrig.state.loadMs")
        k = int(np.argmax(np.abs(rig.deltas).reshape(rig.K, -1).max(axis=1)))
        values = np.linspace(0.05, 0.95, changes)
        page.evaluate(f"blendrig.timeSlider({k}, 0.5)")  # warm
        # each change timed, then its settle frame (a whole frame SETTLE_MS after the last
        # change) let through and waited for, so that it does not land in the next sample
        slider = [page.evaluate(f"(async () => {{ const t = blendrig.timeSlider({k}, {v}); await new Promise("
                                "(r) => setTimeout(r, 250)); blendrig.stage.finish(); return t; })()") for v in values]
        page.evaluate(f"blendrig.timeSlider({k}, 0)")
        every, whole = [], []
        for j in np.unique(np.linspace(0, rig.K - 1, min(targets, rig.K)).astype(int)):
            pairs = page.evaluate(PAIRED, int(j))
            every += [a for a, _ in pairs]
            whole += [b for _, b in pairs]
        pose = [page.evaluate(f"blendrig.timePose({k}, {v})") for v in values[::-1]]
        redraw = [page.evaluate("(() => { const t0 = performance.now(); blendrig.stage.render(); "
                                "blendrig.stage.finish(); return performance.now() - t0; })()")
                  for _ in range(changes)]
        v = int(np.argmax(np.linalg.norm(rig.deltas[k], axis=1)))
        trips = page.evaluate(f"blendrig.timeDrag({v}, {drags})")[2:]  # the first two warm up
        context.close()
    finally:
        server.close()
    return {"rig": label, "V": rig.V, "K": rig.K, "prepare_s": prep_s,
            "load_first_ms": first, "load_first_runs": firsts, "ready_ms": ready, "load_again_ms": again,
            "load_steps_ms": steps, "buffer_px": buffer, "pose_ms": float(np.median(pose)),
            "slider_ms": float(np.median(slider)), "slider_min_ms": float(np.min(slider)),
            "all_targets_ms": float(np.median(every)), "all_targets_p90_ms": float(np.percentile(every, 90)),
            "whole_frame_ms": float(np.median(whole)),
            "partial_vs_whole": float(np.median(np.array(every) / np.array(whole))),
            "redraw_ms": float(np.median(redraw)), "drag_trip_ms": float(np.median(trips)),
            "drag_trip_min_ms": float(np.min(trips)), "slider_runs": slider, "all_target_runs": every,
            "drag_runs": trips}


def solve_ms(rig, drags: int) -> float:
    """The drag's solve alone, as the server runs it for one pin (median ms)."""
    from blendrig.solve.manipulate import Manipulator

    k = int(np.argmax(np.abs(rig.deltas).reshape(rig.K, -1).max(axis=1)))
    v = int(np.argmax(np.linalg.norm(rig.deltas[k], axis=1)))
    m = Manipulator(rig).pin([v])
    y = m.targets_.copy()
    step = (rig.neutral[:, 1].max() - rig.neutral[:, 1].min()) / 1000
    solve = []
    for i in range(1, drags + 1):
        t = time.perf_counter()
        m.drag(y - [0, i * step, 0])
        solve.append((time.perf_counter() - t) * 1e3)
    return float(np.median(solve[2:]))


def driven_solves(rigs, drags: int) -> list[dict]:
    """Per-update ms of a drag on each rig with a driver added: DrivenPins against Manipulator."""
    from blendrig.solve.manipulate import Manipulator, default_l2
    from blendrig.viewer.pins import DrivenPins

    rows = []
    for label, rig in rigs:
        n = rig.names
        rig = rig.with_driver(n[5], {"linear": [[n[0], 0.3]], "pairs": [[n[1], n[2], 0.5]]})
        l2 = default_l2(rig)
        k = int(np.argmax(np.abs(rig.deltas).reshape(rig.K, -1).max(axis=1)))
        order = np.argsort(-np.linalg.norm(rig.deltas[k], axis=1))
        step = (rig.neutral[:, 1].max() - rig.neutral[:, 1].min()) / 1000
        for pins in (1, 8):
            ids = [int(v) for v in order[: 40 * pins : 40]]
            row = {"rig": label, "K": rig.K, "pins": pins}
            for key, cls in (("manipulator", Manipulator), ("driven", DrivenPins)):
                m = cls(rig, l2=l2)
                m.set_weights(np.zeros(rig.K))
                m.pin(ids)
                y, ms = m.targets_.copy(), []
                for i in range(1, drags + 1):
                    t = time.perf_counter()
                    m.drag(y - [0, i * step, 0])
                    ms.append((time.perf_counter() - t) * 1e3)
                row[f"{key}_first_ms"], row[f"{key}_ms"] = ms[0], float(np.median(ms[1:]))
            row["driven_vs_manipulator"] = row["driven_ms"] / row["manipulator_ms"]
            rows.append(row)
    return rows


FIRST_DRAG = """
import sys, time
from blendrig.data import sample_rig
from blendrig.solve.manipulate import Manipulator
if sys.argv[1] == "warm":
    from blendrig.viewer.session import warm_solver
    warm_solver().join()  # blendrig view: while the rig loads
m = Manipulator(sample_rig()).pin([100])
y = m.targets_.copy()
y[0, 1] -= 0.05
t = time.perf_counter()
m.drag(y)
print((time.perf_counter() - t) * 1e3)
"""


def outsider(repeats: int) -> list[dict]:
    """The waits of viewer/export.py and warm_solver, old and new in the same run (ms)."""
    import warnings

    import blendrig
    from blendrig.io import save
    from blendrig.viewer import Session

    ict = SHARED / "ict-facekit"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig, label = (blendrig.load(ict), "ICT-FaceKit") if ict.is_dir() else (blendrig.data.sample_rig(), "sample")
    w = np.zeros(rig.K)
    w[0] = 0.5
    rows = []
    session = Session(rig, label)
    tmp = tempfile.TemporaryDirectory(prefix="bench-viewer-")
    old, new = [], []
    for i in range(repeats):  # interleaved: a drifting load weighs on both
        pose = (w * (i + 1) / repeats).tolist()
        t = time.perf_counter()
        save(rig.replace(default_weights=pose), Path(tmp.name) / "pose.glb")  # what write() did
        old.append((time.perf_counter() - t) * 1e3)
        t = time.perf_counter()
        session.write("pose", "glb", [pose])  # the first also writes the kept glb
        new.append((time.perf_counter() - t) * 1e3)
    tmp.cleanup()
    rows.append({"what": f"pose glb export, {label} ({rig.V} vertices, {rig.K} targets)",
                 "old_first_ms": old[0], "old_ms": float(np.median(old[1:])),
                 "new_first_ms": new[0], "new_ms": float(np.median(new[1:]))})
    first = {}
    for mode in ("cold", "warm") * max(repeats // 2, 1):
        out = subprocess.run([sys.executable, "-c", FIRST_DRAG, mode], capture_output=True, text=True,
                             check=True, cwd=Path(__file__).parent)
        first.setdefault(mode, []).append(float(out.stdout.split()[-1]))
    rows.append({"what": "first drag of a session (sample rig, fresh process)",
                 "old_first_ms": first["cold"][0], "old_ms": float(np.median(first["cold"])),
                 "new_first_ms": first["warm"][0], "new_ms": float(np.median(first["warm"]))})
    for r in rows:
        r["new_vs_old"] = r["new_ms"] / r["old_ms"]
    return rows


FIRST_MOTION = """
import sys, time, warnings
warnings.simplefilter("ignore")
t = time.perf_counter()
import blendrig
from blendrig.viewer.motion import scene_motion
from blendrig.viewer.props import scene_props
rig = blendrig.load(sys.argv[1])
take = blendrig.map_to_rig(blendrig.io.load_weights(sys.argv[2]), rig)
props = scene_props(sys.argv[1], rig)
t = time.perf_counter()
scene_motion(sys.argv[1], rig, props, take.channels)
print((time.perf_counter() - t) * 1e3)
"""


def motion_rows(repeats: int) -> list[dict]:
    """scene_motion against per-frame scene posing (ms), facecap with its take and Live Link's."""
    import warnings

    import blendrig
    from blendrig.io.gltf.motion import posed_nodes, take_tracks
    from blendrig.io.gltf.scene import pose_scene
    from blendrig.viewer.motion import scene_motion
    from blendrig.viewer.props import read_scene, scene_props

    glb = SHARED / "facecap" / "facecap.glb"
    rows = []
    for label, take_path in (("facecap's own take", glb), ("Live Link alex_rom_3.csv", SHARED / "livelinkface" / "alex_rom_3.csv")):
        if not glb.is_file() or not take_path.is_file():
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rig = blendrig.load(glb)
            take = blendrig.map_to_rig(blendrig.io.load_weights(take_path), rig)
            props = scene_props(glb, rig)
        scene = read_scene(glb)
        T = len(take.times)
        new = []
        for _ in range(repeats):
            t = time.perf_counter()
            motion, _ = scene_motion(glb, rig, props, take.channels)
            new.append((time.perf_counter() - t) * 1e3)
        tracks, _ = take_tracks(scene.doc, take.channels)
        frames = np.linspace(0, T - 1, min(T, 60)).astype(int)  # per-frame posing: timed on 60 frames
        t = time.perf_counter()
        for f in frames:
            pose_scene(scene, None, posed_nodes(scene.doc, tracks, int(f)))
        old_ms = (time.perf_counter() - t) * 1e3 / len(frames) * T
        first = float(subprocess.run([sys.executable, "-c", FIRST_MOTION, str(glb), str(take_path)], capture_output=True,
                                     text=True, check=True).stdout.split()[-1])
        rows.append({"what": f"{label}: {T} frames, {len(motion.objects)} moving meshes", "frames": T,
                     "old_ms": old_ms, "new_ms": float(np.median(new)), "new_first_ms": first,
                     "bytes": len(motion.data())})
    for r in rows:
        r["new_vs_old"] = r["new_ms"] / r["old_ms"]
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions; the sample rig only")
    ap.add_argument("--drivers", action="store_true",
                    help="only the drag solves on rigs with a driver (no browser)")
    ap.add_argument("--facecap", action="store_true",
                    help="also facecap.glb (shared data) with and without its eyes and teeth, today's page")
    ap.add_argument("--outsider", action="store_true",
                    help="only the export and first-drag waits, old and new (no browser)")
    ap.add_argument("--motion", action="store_true",
                    help="only a take's head and eye motion as the session computes it (no browser)")
    args = ap.parse_args(argv)
    if args.motion:
        rows = motion_rows(3 if args.quick else 7)
        print_table(rows, [("what", "what", "s"), ("old_ms", "per-frame posing ms", ".0f"),
                           ("new_ms", "scene_motion ms", ".1f"), ("new_vs_old", "ratio", ".4f"),
                           ("new_first_ms", "first call ms", ".0f"), ("bytes", "bytes", "d")],
                    title="a take's node motion for the page: all frames at once against one frame at a time")
        print(f"wrote {write_json('viewer_motion', {'machine': machine_info(), 'rows': rows})}")
        return 0
    if args.outsider:
        rows = outsider(3 if args.quick else 5)
        print_table(rows, [("what", "what", "s"), ("old_ms", "old ms", ".0f"), ("new_ms", "new ms", ".1f"),
                           ("new_vs_old", "new/old", ".3f"), ("old_first_ms", "old first", ".0f"),
                           ("new_first_ms", "new first", ".0f")],
                    title="what a user of blendrig view waits for: old and new, back to back")
        print(f"wrote {write_json('viewer_outsider', {'machine': machine_info(), 'rows': rows})}")
        return 0
    if args.drivers:
        from blendrig.data import sample_rig

        rigs = [("sample", sample_rig())] + ([] if args.quick else [("synthetic-946", synthetic_946())])
        rows = driven_solves(rigs, 10 if args.quick else 40)
        print_table(rows, [("rig", "rig", "s"), ("K", "K", "d"), ("pins", "pins", "d"),
                           ("manipulator_ms", "Manipulator ms", ".2f"), ("driven_ms", "DrivenPins ms", ".2f"),
                           ("driven_vs_manipulator", "ratio", ".1f"), ("manipulator_first_ms", "first ms", ".0f"),
                           ("driven_first_ms", "first ms (driven)", ".0f")],
                    title="a drag's solve with a driver: driven sliders followed (DrivenPins) or free (Manipulator)")
        print(f"wrote {write_json('viewer_drivers', {'machine': machine_info(), 'rows': rows})}")
        return 0
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("playwright is not installed (the [view] extra); skipping", file=sys.stderr)
        return 0
    from blendrig import load as blendrig_load
    from blendrig.data import sample_rig
    from blendrig.viewer.server import vendor_missing

    if vendor_missing() or not shutil.os.path.exists(CHROMIUM):
        print("three.js (make viewer) or Chromium (apt-get install chromium) missing; skipping", file=sys.stderr)
        return 0
    rigs = [("sample", sample_rig())] + ([] if args.quick else [("synthetic-946", synthetic_946())])
    n = 5 if args.quick else 15
    rows = []
    tmp = tempfile.TemporaryDirectory(prefix="bench-viewer-")
    old = baseline_static(Path(tmp.name))
    if old is None:
        print(f"no git or no commit {BASELINE} here: today's page only", file=sys.stderr)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--enable-unsafe-swiftshader"])
        renderer = None
        for label, rig in rigs:
            solve = solve_ms(rig, 4 * n)
            for code, static in ((BASELINE, old), ("today", STATIC)):
                if static is None:
                    continue
                row = measure(browser, label, rig, static, changes=n, drags=4 * n, targets=20 if args.quick else 60)
                rows.append({**row, "code": code, "solve_ms": solve})
        facecap = SHARED / "facecap" / "facecap.glb"
        if args.facecap and facecap.is_file():
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # its KTX2 textures: not drawn by the viewer
                rig = blendrig_load(facecap)
            solve = solve_ms(rig, 4 * n)
            # the head alone (as before) and with the file's eyes and teeth, back to back
            for label, path in (("facecap head", None), ("facecap +eyes,teeth", facecap)):
                row = measure(browser, label, rig, STATIC, changes=n, drags=4 * n, targets=20, path=path)
                rows.append({**row, "code": "today", "solve_ms": solve})
        page = browser.new_page()
        page.set_content("<canvas id=c></canvas>")
        renderer = page.evaluate("(() => { const gl = document.getElementById('c').getContext('webgl2'); "
                                 "const e = gl.getExtension('WEBGL_debug_renderer_info'); "
                                 "return e ? gl.getParameter(e.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER); })()")
        version = browser.version
        browser.close()
    tmp.cleanup()
    for r in rows:
        r["slider_vs_goal"] = r["slider_ms"] / SLIDER_GOAL_MS
        r["slider_vs_redraw"] = r["slider_ms"] / r["redraw_ms"]
        r["drag_vs_goal"] = r["drag_trip_ms"] / DRAG_GOAL_MS
        r["drag_vs_solve"] = r["drag_trip_ms"] / r["solve_ms"]
        r["load_vs_goal"] = r["load_first_ms"] / LOAD_GOAL_MS
    for r in rows:
        base = next((b for b in rows if b["rig"] == r["rig"] and b["code"] == BASELINE), None)
        r["all_vs_baseline"] = r["all_targets_ms"] / base["all_targets_ms"] if base else float("nan")
    print_table(rows, [("rig", "rig", "s"), ("code", "code", "s"), ("V", "V", "d"), ("K", "K", "d"),
                       ("slider_ms", "slider ms", ".1f"), ("all_targets_ms", "all targets ms", ".1f"),
                       ("all_targets_p90_ms", "p90", ".1f"), ("whole_frame_ms", "whole frame ms", ".1f"),
                       ("partial_vs_whole", "/whole", ".2f"), ("all_vs_baseline", "/baseline", ".2f"),
                       ("pose_ms", "pose ms", ".1f"), ("redraw_ms", "redraw ms", ".1f"),
                       ("slider_vs_goal", "/16ms", ".2f"), ("drag_trip_ms", "drag trip ms", ".2f"),
                       ("solve_ms", "solve ms", ".3f"), ("drag_vs_goal", "/10ms", ".2f"),
                       ("load_first_ms", "load ms", ".0f"), ("ready_ms", "ready ms", ".0f"),
                       ("load_again_ms", "reload ms", ".0f"),
                       ("load_vs_goal", "/1s", ".2f")],
                title=f"blendrig view in headless {version} ({renderer})")
    for r in rows:  # where the first load went: modules and renderer, data, meshes, first frame
        print(f"{r['rig']} ({r['code']}): drawing buffer {r['buffer_px'][0]}x{r['buffer_px'][1]} px; first load (ms) "
              + ", ".join(f"{k} {v:.0f}" for k, v in r["load_steps_ms"].items()))
    path = write_json("viewer", {"machine": machine_info(), "browser": version, "renderer": renderer,
                                 "viewport": VIEWPORT, "rows": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
