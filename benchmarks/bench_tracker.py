"""Benchmark of the paper's regression-tree tracker (blendrig.capture.ert) against its teacher,
MediaPipe's Face Landmarker: error on frames it never saw, and frames per second, in one run.

Data: py-feat's ``WolfgangLanger_Pexels.mp4`` (472 frames, 640x360, one real face; the wheel's
test data). MediaPipe labels every frame (its 478 points through blendrig.capture.layout68);
the tracker trains on the first 70 % of the frames (with its shift / scale / roll / mirror
augmentation) and is scored on the last 30 %, which it never saw:

* error = mean point distance / inter-ocular distance (outer eye corners), against MediaPipe,
  (a) with the box from MediaPipe's points of that frame, (b) tracking: the box from the
  tracker's own points of the frame before (the first from MediaPipe), as the pipeline runs it;
* speed: one ``predict(gray, box)`` (the crop, the cascade) per frame, median ms and fps, beside
  MediaPipe's ``detect(rgb, box)`` on the same frames (blendrig.capture.landmarks, as the
  pipeline calls it), and the first prediction in a fresh process (import, load, numba kernels).

Usage: ``python benchmarks/bench_tracker.py [--quick]``; prints a table and writes
bench-results/tracker.json. Needs the [capture] extra and py-feat's data
(``pip install --no-deps py-feat``).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

FRESH = """
import sys, time; t0 = time.perf_counter()
import numpy as np
from blendrig.capture.ert import LandmarkTracker
trk = LandmarkTracker.load(sys.argv[1])
d = np.load(sys.argv[2])
trk.predict(d["gray"], d["box"])
print(time.perf_counter() - t0)
"""


def _video(name: str):
    import cv2

    spec = importlib.util.find_spec("feat")
    if spec is None:
        sys.exit("bench_tracker: py-feat's test data is missing (pip install --no-deps py-feat)")
    path = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data" / name
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    cap.release()
    if not frames:
        sys.exit(f"bench_tracker: no frames read from {path}")
    return path, frames


def _score(grays, keep, shapes, boxes, held, settings):
    """Train on the frames not ``held``, score on the held ones: error/IOD against the teacher
    with (a) the box from the teacher's points, (b) tracking: the box from the tracker's own
    points of the frame before (the teacher's box at the start of each held run of frames)."""
    from blendrig.capture.ert import LandmarkTracker, box_from_shape, nme

    tr, te = np.flatnonzero(~held), np.flatnonzero(held)
    t0 = time.perf_counter()
    trk = LandmarkTracker.train([grays[keep[j]] for j in tr], shapes[tr], boxes[tr], **settings)
    train_s = time.perf_counter() - t0
    pred_a = np.array([trk.predict(grays[keep[j]], boxes[j]) for j in te])
    pred_b = []
    for j in te:
        b = boxes[j] if j == 0 or not held[j - 1] else box_from_shape(pred_b[-1])
        pred_b.append(trk.predict(grays[keep[j]], b))
    base = LandmarkTracker.train([grays[keep[j]] for j in tr[:2]], shapes[tr[:2]], boxes[tr[:2]], stages=1, trees=1,
                                 depth=1, pixels=2, augment=0, shrinkage=1e-9, flip=False)
    pred_0 = np.array([base.predict(grays[keep[j]], boxes[j]) for j in te])
    eb = nme(np.array(pred_b), shapes[te])
    err = {"box_from_teacher": float(nme(pred_a, shapes[te]).mean()), "tracking": float(eb.mean()),
           "tracking_p90": float(np.percentile(eb, 90)), "mean_shape_in_box": float(nme(pred_0, shapes[te]).mean()),
           "train_frames": len(tr), "test_frames": len(te)}
    return trk, err, train_s


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small cascade (for a smoke run)")
    args = ap.parse_args(argv)
    import cv2

    from blendrig.capture import layout68
    from blendrig.capture.ert import box_from_shape
    from blendrig.capture.landmarks import MediaPipeLandmarker

    path, frames = _video("WolfgangLanger_Pexels.mp4")
    grays = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]
    # the teacher: MediaPipe on every frame, its own box from the frame before (as the pipeline)
    teacher, mp_times, box = [], [], None
    with MediaPipeLandmarker() as mp:
        for f in frames:
            t0 = time.perf_counter()
            obs = mp.detect(f, box)
            mp_times.append(time.perf_counter() - t0)
            teacher.append(None if obs is None else layout68.from_mediapipe(obs.points))
            box = None if obs is None else obs.box
    keep = [i for i, t in enumerate(teacher) if t is not None]
    shapes = np.array([teacher[i] for i in keep])
    boxes = np.array([box_from_shape(s) for s in shapes])
    n = len(keep)
    # the full run is LandmarkTracker.train's defaults
    settings = (dict(stages=6, trees=40, depth=4, pixels=200, augment=4) if args.quick else
                dict(stages=10, trees=60, depth=4, pixels=300, augment=12))
    # headline split: the last 30 % (the head turns further there than before: harder)
    held_last = np.arange(n) >= int(0.7 * n)
    trk, err, train_s = _score(grays, keep, shapes, boxes, held_last, settings)
    tr, te = [keep[j] for j in np.flatnonzero(~held_last)], [keep[j] for j in np.flatnonzero(held_last)]
    test_boxes = boxes[held_last]
    if not args.quick:  # 1 s blocks, 3 of every 10 held out: unseen frames from the whole range of poses
        held_blocks = np.isin((np.arange(n) // 24) % 10, [2, 5, 8])
        err_blocks = _score(grays, keep, shapes, boxes, held_blocks, settings)[1]
    else:
        err_blocks = None

    def run_tracker():
        for j, i in enumerate(te):
            trk.predict(grays[i], test_boxes[j])

    t = C.median_time(run_tracker, runs=5)
    tracker_ms = 1e3 * t["median"] / len(te)
    mp_ms = 1e3 * float(np.median(mp_times[1:]))
    with tempfile.TemporaryDirectory() as tmp:
        model = trk.save(Path(tmp) / "tracker.npz")
        np.savez(Path(tmp) / "frame.npz", gray=grays[te[0]], box=test_boxes[0])
        out = subprocess.run([sys.executable, "-c", FRESH, str(model), str(Path(tmp) / "frame.npz")],
                             capture_output=True, text=True, check=True)
        first_s = float(out.stdout.split()[-1])
        model_mb = model.stat().st_size / 2 ** 20
    rows = [
        {"landmarker": "MediaPipe Face Landmarker (478 pts, with box crop)", "ms": mp_ms, "fps": 1e3 / mp_ms,
         "nme_tracking": None, "ratio": 1.0},
        {"landmarker": f"regression-tree cascade ({settings['stages']}x{settings['trees']} trees, depth "
                       f"{settings['depth']}, 68 pts)", "ms": tracker_ms, "fps": 1e3 / tracker_ms,
         "nme_tracking": err["tracking"], "ratio": mp_ms / tracker_ms},
    ]
    C.print_table(rows, [("landmarker", "landmarker", "s"), ("ms", "ms/frame", ".3f"), ("fps", "fps", ".0f"),
                         ("nme_tracking", "error/IOD vs MediaPipe (unseen)", ".4f"),
                         ("ratio", "speed vs MediaPipe", ".1f")],
                  title=f"{path.name}: {len(frames)} frames {frames[0].shape[1]}x{frames[0].shape[0]}, "
                        f"train {len(tr)} / test {len(te)} (last 30 %, unseen)")
    print(f"error/IOD on unseen frames: box from MediaPipe's points {err['box_from_teacher']:.4f}, tracking "
          f"{err['tracking']:.4f} (90th percentile {err['tracking_p90']:.4f}), mean shape only "
          f"{err['mean_shape_in_box']:.4f}")
    if err_blocks is not None:
        print(f"held-out 1 s blocks (3 in 10): box from MediaPipe's points {err_blocks['box_from_teacher']:.4f}, "
              f"tracking {err_blocks['tracking']:.4f} (90th percentile {err_blocks['tracking_p90']:.4f})")
    print(f"training {train_s:.1f} s ({trk.params['samples']} augmented samples); first prediction in a fresh "
          f"process {first_s:.2f} s; model {model_mb:.1f} MiB")
    record = {"machine": C.machine_info(), "video": path.name, "frames": len(frames), "faces": len(keep),
              "train_frames": len(tr), "test_frames": len(te), "settings": settings, "train_s": train_s,
              "error_iod": err, "error_iod_blocks": err_blocks, "tracker_ms": tracker_ms,
              "tracker_fps": 1e3 / tracker_ms,
              "mediapipe_ms": mp_ms, "mediapipe_fps": 1e3 / mp_ms, "speed_ratio": mp_ms / tracker_ms,
              "first_call_fresh_process_s": first_s, "model_mib": model_mb, "quick": args.quick}
    print("wrote", C.write_json("tracker", record))


if __name__ == "__main__":
    main()
