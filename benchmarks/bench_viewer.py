"""The browser viewer in headless Chromium (issue 15): slider change to rendered frame, pin-drag
round trip, page load to first frame — measured in the page with ``performance.now()``.

Goals: a slider change drawn in under 16 ms on the sample rig and on a 946-target synthetic rig
(the Gollum size of paper 001); a pin-drag round trip (page -> server solve -> page) under 10 ms
on loopback; page load to first frame under 1 s on the sample rig.

Baselines in the same run: for the slider, the same page drawing the same meshes with the
weights left as they are (a redraw: what the renderer costs without the slider's work; "pose"
is the slider's own work, the CPU sum and the normals, without drawing); for the drag,
``Manipulator.drag`` called directly in Python (the solve without the socket and the page).
The browser is Debian's Chromium (``executable_path``); without a GPU it draws with SwiftShader,
in software, so the frame times here are the CPU's, not a graphics card's.

    .venv/bin/python benchmarks/bench_viewer.py [--quick]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time

import numpy as np

from _common import machine_info, print_table, write_json

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
SLIDER_GOAL_MS, DRAG_GOAL_MS, LOAD_GOAL_MS = 16.0, 10.0, 1000.0
VIEWPORT = {"width": 1280, "height": 800}


def synthetic_946():
    """bench_evaluate's 946-target rig (10,000 vertices on a sphere) with the sphere's triangles."""
    from scipy.spatial import ConvexHull

    from bench_evaluate import synthetic_rig

    from blendrig import Rig

    rig = synthetic_rig()
    return Rig(rig.neutral, rig.deltas, rig.names, ConvexHull(rig.neutral).simplices.astype(np.int64))


def measure(browser, label, rig, *, changes: int, drags: int) -> dict:
    from blendrig.solve.manipulate import Manipulator
    from blendrig.viewer import Session, serve_in_thread

    t0 = time.perf_counter()
    session = Session(rig, label).prepare()
    prep_s = time.perf_counter() - t0
    server = serve_in_thread(session)
    try:
        page = browser.new_page(viewport=VIEWPORT, bypass_csp=True)
        page.goto(server.url)
        page.wait_for_function("() => window.blendrig && window.blendrig.state.loadMs > 0", timeout=600_000)
        page.wait_for_function("() => blendrig.connected()", timeout=60_000)
        first = page.evaluate("blendrig.state.loadMs")
        steps = page.evaluate("blendrig.state.loadSteps")
        buffer = page.evaluate("blendrig.bufferSize()")
        page.reload()
        page.wait_for_function("() => window.blendrig && window.blendrig.state.loadMs > 0", timeout=600_000)
        page.wait_for_function("() => blendrig.connected()", timeout=60_000)
        again = page.evaluate("blendrig.state.loadMs")
        k = int(np.argmax(np.abs(rig.deltas).reshape(rig.K, -1).max(axis=1)))
        values = np.linspace(0.05, 0.95, changes)
        page.evaluate(f"blendrig.timeSlider({k}, 0.5)")  # warm
        slider = [page.evaluate(f"blendrig.timeSlider({k}, {v})") for v in values]
        pose = [page.evaluate(f"blendrig.timePose({k}, {v})") for v in values[::-1]]
        redraw = [page.evaluate("(() => { const t0 = performance.now(); blendrig.stage.render(); "
                                "blendrig.stage.finish(); return performance.now() - t0; })()")
                  for _ in range(changes)]
        v = int(np.argmax(np.linalg.norm(rig.deltas[k], axis=1)))
        trips = page.evaluate(f"blendrig.timeDrag({v}, {drags})")[2:]  # the first two warm up
        page.close()
    finally:
        server.close()
    # the solve alone, as the server runs it for one pin
    m = Manipulator(rig).pin([v])
    y = m.targets_.copy()
    step = (rig.neutral[:, 1].max() - rig.neutral[:, 1].min()) / 1000
    solve = []
    for i in range(1, drags + 1):
        t = time.perf_counter()
        m.drag(y - [0, i * step, 0])
        solve.append((time.perf_counter() - t) * 1e3)
    return {"rig": label, "V": rig.V, "K": rig.K, "prepare_s": prep_s,
            "load_first_ms": first, "load_again_ms": again,
            "load_steps_ms": steps, "buffer_px": buffer, "pose_ms": float(np.median(pose)),
            "slider_ms": float(np.median(slider)), "slider_min_ms": float(np.min(slider)),
            "redraw_ms": float(np.median(redraw)), "drag_trip_ms": float(np.median(trips)),
            "drag_trip_min_ms": float(np.min(trips)), "solve_ms": float(np.median(solve[2:])),
            "slider_runs": slider, "drag_runs": trips}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions; the sample rig only")
    args = ap.parse_args(argv)
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("playwright is not installed (the [view] extra); skipping", file=sys.stderr)
        return 0
    from blendrig.data import sample_rig
    from blendrig.viewer.server import vendor_missing

    if vendor_missing() or not shutil.os.path.exists(CHROMIUM):
        print("three.js (make viewer) or Chromium (apt-get install chromium) missing; skipping", file=sys.stderr)
        return 0
    rigs = [("sample", sample_rig())] + ([] if args.quick else [("synthetic-946", synthetic_946())])
    n = 5 if args.quick else 15
    rows = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--enable-unsafe-swiftshader"])
        renderer = None
        for label, rig in rigs:
            rows.append(measure(browser, label, rig, changes=n, drags=4 * n))
        page = browser.new_page()
        page.set_content("<canvas id=c></canvas>")
        renderer = page.evaluate("(() => { const gl = document.getElementById('c').getContext('webgl2'); "
                                 "const e = gl.getExtension('WEBGL_debug_renderer_info'); "
                                 "return e ? gl.getParameter(e.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER); })()")
        version = browser.version
        browser.close()
    for r in rows:
        r["slider_vs_goal"] = r["slider_ms"] / SLIDER_GOAL_MS
        r["slider_vs_redraw"] = r["slider_ms"] / r["redraw_ms"]
        r["drag_vs_goal"] = r["drag_trip_ms"] / DRAG_GOAL_MS
        r["drag_vs_solve"] = r["drag_trip_ms"] / r["solve_ms"]
        r["load_vs_goal"] = r["load_first_ms"] / LOAD_GOAL_MS
    print_table(rows, [("rig", "rig", "s"), ("V", "V", "d"), ("K", "K", "d"),
                       ("slider_ms", "slider ms", ".1f"), ("pose_ms", "pose ms", ".1f"),
                       ("redraw_ms", "redraw ms", ".1f"),
                       ("slider_vs_goal", "/16ms", ".2f"), ("drag_trip_ms", "drag trip ms", ".2f"),
                       ("solve_ms", "solve ms", ".3f"), ("drag_vs_goal", "/10ms", ".2f"),
                       ("load_first_ms", "load ms", ".0f"), ("load_again_ms", "reload ms", ".0f"),
                       ("load_vs_goal", "/1s", ".2f")],
                title=f"blendrig view in headless {version} ({renderer})")
    for r in rows:  # where the first load went: modules and renderer, data, meshes, first frame
        print(f"{r['rig']}: drawing buffer {r['buffer_px'][0]}x{r['buffer_px'][1]} px; first load (ms) "
              + ", ".join(f"{k} {v:.0f}" for k, v in r["load_steps_ms"].items()))
    path = write_json("viewer", {"machine": machine_info(), "browser": version, "renderer": renderer,
                                 "viewport": VIEWPORT, "rows": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
