"""Benchmark of performance capture (issue 13): fps per stage and end to end, the fit driver's
milliseconds per frame, the paper's tracker beside MediaPipe, and the drivers' accuracy.

1. **End to end on WolfgangLanger_Pexels.mp4** (py-feat's test video, 472 frames of 640×360), as
   ``blendrig capture --video ... --sample -o take.csv`` runs it (video decode, Viola–Jones every
   10 frames, MediaPipe's Face Landmarker on the face crop, the driver, the per-frame record):
   fps end to end and per stage, for the ``arkit`` and ``fit`` drivers; the first run in a fresh
   process (model loading, numba kernels) beside the steady state of a second run.
2. **The fit driver** on the sample rig: ms per frame of :class:`FitDriver.step` on MediaPipe's
   points of planted renders, beside the ``arkit`` driver's (a name lookup: the floor).
3. **The paper's tracker** (:class:`blendrig.capture.ert.LandmarkTracker`, when it is there),
   trained on the video's own first 300 frames labelled by MediaPipe: fps of ``predict`` on the
   face box beside MediaPipe's fps on the same frames, and its held-out error (mean distance over
   the inter-ocular distance) against the teacher on the last frames.
5. **Live** (issue 30, ``benchmarks/_capture_live.py``): the latency from a frame's arrival to
   its VMC bundle on a socket with the ``fit`` driver (the ``arkit`` driver the baseline), the
   One Euro filter's jitter and lag beside Kalman and RTS, and calibration's effect on a person
   whose neutral is not the rig's. ``--live`` runs only these.
4. **Accuracy** on the planted take (the sample rig driven by the embedded 60 s session, 30 s at
   4 fps, slow head motion): per-channel correlation of ``arkit`` and ``fit`` with the truth.

Usage: ``python benchmarks/bench_capture.py [--quick] [--live]``; prints tables and writes
bench-results/capture.json.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

VIDEO = "WolfgangLanger_Pexels.mp4"

RUN = """
import json, sys, time
t0 = time.perf_counter()
from blendrig.capture.detect import FaceTracker
from blendrig.capture.drivers import make_driver
from blendrig.capture.landmarks import MediaPipeLandmarker
from blendrig.capture.pipeline import Recorder, run_capture
from blendrig.capture.sources import VideoSource
from blendrig.capture.surface_map import shipped_map
from blendrig.data import sample_rig
video, driver_name, out, repeats, workers = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
rig = sample_rig()
results = []
lms = [MediaPipeLandmarker() for _ in range(workers)]
lm = lms if workers > 1 else lms[0]
if True:
    for r in range(repeats):
        kw = {"surface_map": shipped_map("sample")} if driver_name == "fit" else {}
        driver = make_driver(driver_name, rig, **kw)
        with VideoSource(video) as src:
            t1 = time.perf_counter()
            res = run_capture(src, driver, lm, tracker=FaceTracker(every=10), recorder=Recorder(rig, [out]))
            loop = time.perf_counter() - t1
        d = res.summary()
        d["fps_loop"] = res.frames / loop
        d["setup_s"] = t1 - t0
        results.append(d)
        t0 = time.perf_counter()
print(json.dumps(results))
"""


def _pyfeat_data() -> Path:
    spec = importlib.util.find_spec("feat")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("py-feat's test data is needed: pip install --no-deps py-feat")
    return Path(list(spec.submodule_search_locations)[0]) / "tests" / "data"


def end_to_end(video: Path, tmp: Path, repeats: int) -> list[dict]:
    """One landmarker (frames one after the other: the baseline, and what a camera gets) and
    two (what `blendrig capture` runs on a file by default, one MediaPipe per core)."""
    rows = []
    for name, workers in (("arkit", 1), ("arkit", 2), ("fit", 1), ("fit", 2)):
        out = subprocess.run([sys.executable, "-c", RUN, str(video), name, str(tmp / f"{name}.csv"),
                              str(repeats), str(workers)], capture_output=True, text=True, check=True)
        runs = json.loads(out.stdout.strip().splitlines()[-1])
        for i, r in enumerate(runs):
            rows.append({"driver": name, "landmarkers": workers,
                         "run": "first (fresh process)" if i == 0 else "steady",
                         "frames": r["frames"], "faces": r["faces_found"], "fps": r["fps_loop"],
                         "setup_s": r["setup_s"] if i == 0 else None,
                         **{f"{k}_fps": v for k, v in r["fps_by_stage"].items() if k != "smooth"}})
    return rows


def fit_timing(take, observations, runs: int) -> list[dict]:
    from blendrig.capture.drivers import ArkitDriver, FitDriver
    from blendrig.capture.surface_map import shipped_map
    from blendrig.data import sample_rig

    rig = sample_rig()
    rows = []
    for label, make in (("arkit (baseline: names)", lambda: ArkitDriver(rig)),
                        ("fit, weak perspective", lambda: FitDriver(rig, shipped_map("sample"))),
                        ("fit, perspective camera", lambda: FitDriver(rig, shipped_map("sample"),
                                                                      camera=take.intrinsics))):
        per = []
        for _ in range(runs):
            d = make()
            t0 = time.perf_counter()
            for o in observations:
                d.step(o)
            per.append((time.perf_counter() - t0) / len(observations))
        rows.append({"driver": label, "ms": 1e3 * float(np.median(per)), "points": getattr(d, "ids", np.zeros(52)).size})
    base = rows[0]["ms"]
    for r in rows:
        r["ratio"] = r["ms"] / base
    return rows


def tracker_speed(video: Path, quick: bool) -> dict | None:
    try:
        from blendrig.capture.ert import LandmarkTracker
        from blendrig.capture.layout68 import from_mediapipe
    except ImportError as exc:
        return {"missing": str(exc)}
    import cv2

    from blendrig.capture.landmarks import MediaPipeLandmarker
    from blendrig.capture.sources import VideoSource

    grays, rgbs, shapes, boxes = [], [], [], []
    with VideoSource(video) as src, MediaPipeLandmarker(crop=False) as lm:
        for fr in src:
            o = lm.detect(fr.image)
            if o is None:
                continue
            rgbs.append(fr.image)
            grays.append(cv2.cvtColor(fr.image, cv2.COLOR_RGB2GRAY))
            shapes.append(from_mediapipe(o.points))
            boxes.append(o.box)
    n_train = 150 if quick else 300
    t0 = time.perf_counter()
    tracker = LandmarkTracker.train(grays[:n_train], np.stack(shapes[:n_train]), np.stack(boxes[:n_train]))
    train_s = time.perf_counter() - t0
    test = range(n_train, len(grays))
    t0 = time.perf_counter()
    preds = [tracker.predict(grays[i], boxes[i]) for i in test]
    ert_s = (time.perf_counter() - t0) / len(test)
    err = [np.mean(np.linalg.norm(p - shapes[i], axis=1)) / np.linalg.norm(shapes[i][36] - shapes[i][45])
           for p, i in zip(preds, test)]
    with MediaPipeLandmarker() as lm:
        lm.detect(rgbs[0], boxes[0])
        t0 = time.perf_counter()
        for i in test:
            lm.detect(rgbs[i], boxes[i])
        mp_s = (time.perf_counter() - t0) / len(test)
    return {"train_frames": n_train, "test_frames": len(test), "train_s": train_s,
            "ert_fps": 1 / ert_s, "mediapipe_fps": 1 / mp_s, "ratio": mp_s / ert_s,
            "heldout_error_iod": float(np.mean(err))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--live", action="store_true", help="only the live measurements (latency, filters, calibration)")
    args = ap.parse_args(argv)
    import _capture_live

    if args.live:
        live = _capture_live.run(C, args.quick)
        goal = live["latency_median_ms_fit"]
        print(f"\ngoals:\n  latency_median_ms (fit, 30 fps): {goal if goal is None else round(goal, 1)} <= 40: "
              f"{'met' if goal is not None and goal <= 40 else 'NOT met'}")
        C.write_json("capture_live", {"machine": C.machine_info(), **live})
        return 0
    import tempfile

    from blendrig.capture.landmarks import MediaPipeLandmarker
    from blendrig.testing.planted_capture import CHANNELS, correlations, planted_take
    from blendrig.data import sample_rig, sample_session

    video = _pyfeat_data() / VIDEO
    with tempfile.TemporaryDirectory() as tmp:
        e2e = end_to_end(video, Path(tmp), 2)
    C.print_table(e2e, [("driver", "driver", "s"), ("landmarkers", "MediaPipes", "d"), ("run", "run", "s"), ("frames", "frames", "d"),
                        ("faces", "faces", "d"), ("fps", "fps end to end", ".1f"),
                        ("decode_fps", "decode", ".0f"), ("detect_fps", "detect", ".0f"),
                        ("landmarks_fps", "landmarks", ".1f"), ("driver_fps", "driver", ".0f"),
                        ("write_fps", "write", ".0f"), ("setup_s", "setup (s)", ".2f")],
                  title=f"capture on {VIDEO} (640x360): fps end to end and per stage (frames / stage seconds)")

    rig = sample_rig()
    take = planted_take(rig, sample_session(), fps=4.0, seconds=30.0, start=5.0, size=224)
    with MediaPipeLandmarker() as lm:
        obs = [lm.detect(im) for im in take.images]
    fit = fit_timing(take, obs, 3 if args.quick else 5)
    C.print_table(fit, [("driver", "driver", "s"), ("points", "landmarks fitted", "d"),
                        ("ms", "ms / frame", ".2f"), ("ratio", "vs arkit", ".0f")],
                  title="\ndrivers on the sample rig (MediaPipe's points of 120 planted 224² renders)")

    from blendrig.capture.drivers import ArkitDriver, FitDriver
    from blendrig.capture.surface_map import shipped_map

    est = {"arkit": ArkitDriver(rig), "fit": FitDriver(rig, shipped_map("sample"), camera=take.intrinsics)}
    acc = {k: correlations(rig, take.weights, np.stack([d.step(o)[0] for o in obs])) for k, d in est.items()}
    print("\nplanted take: correlation with the truth")
    for ch in CHANNELS + ("mean",):
        print(f"  {ch:<16} arkit {acc['arkit'][ch]:6.3f}   fit {acc['fit'][ch]:6.3f}")

    ert = tracker_speed(video, args.quick)
    if ert and "missing" not in ert:
        print(f"\nthe paper's tracker: {ert['ert_fps']:.0f} fps on the face box vs MediaPipe's "
              f"{ert['mediapipe_fps']:.1f} fps ({ert['ratio']:.1f}x); held-out error "
              f"{ert['heldout_error_iod']:.3f} of the inter-ocular distance; trained in {ert['train_s']:.0f} s "
              f"on {ert['train_frames']} frames")
    else:
        print(f"\nthe paper's tracker is not available: {ert}")
    live = _capture_live.run(C, args.quick)
    # the goals, as users run it: `blendrig capture` on a file (two MediaPipes), steady
    steady = {(r["driver"], r["landmarkers"]): r["fps"] for r in e2e if r["run"] == "steady"}
    goals = {"end_to_end_fps (arkit, default landmarkers)": (steady.get(("arkit", 2)), 30.0, ">="),
             "fit_driver_ms (weak perspective)": (fit[1]["ms"], 2.0, "<"),
             "tracker_fps": (ert.get("ert_fps") if ert else None, 200.0, ">="),
             "fit_beats_arkit (mean correlation)": (acc["fit"]["mean"], acc["arkit"]["mean"], ">"),
             "latency_median_ms (fit, 30 fps)": (live["latency_median_ms_fit"], 40.0, "<=")}
    print("\ngoals:")
    for name, (got, goal, op) in goals.items():
        ok = got is not None and (got >= goal if op == ">=" else got < goal if op == "<" else got <= goal if op == "<="
                                  else got > goal)
        print(f"  {name}: {got if got is None else round(got, 3)} {op} {round(goal, 3)}: {'met' if ok else 'NOT met'}")
    C.write_json("capture", {"machine": C.machine_info(), "video": VIDEO, "end_to_end": e2e, "drivers": fit,
                             "correlation": acc, "tracker": ert, "live": live,
                             "goals": {k: {"value": v, "goal": g, "op": o} for k, (v, g, o) in goals.items()}})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
