"""Dragging with a learned prior (issue 31 part 6; paper 001 §5.5, §7.9; ATJ12, LCXS09).

The real Live Link take (alex_rom_3.csv, 4,030 frames) mapped by name onto ICT's face region
(9,409 vertices, its targets): the first 70% of the frames train the priors, the last 30% are
held out. For every 10th held-out frame, 1, 2 or 3 vertices (ICT landmarks: chin, left mouth
corner, right brow) are dragged from the neutral pose to their positions in that frame, and the
frame's weights are recovered by direct manipulation: least change (the baseline, the default
l2), the Gaussian prior of the training frames' weights (``WeightPrior.from_weights``) and the
PCA model's MAP (``WeightPrior.from_pca``, 10 components), all with the same l2 and the sliders'
limits. Reported: the RMS weight error over the K targets, mean over held-out frames, and the
ratio to least change; beside them the error of the training mean alone (no pins at all).

    .venv/bin/python benchmarks/bench_drag_prior.py

Writes bench-results/drag_prior.json.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import SHARED, machine_info, print_table, write_json  # noqa: E402

import blendrig  # noqa: E402
from blendrig.experiments.ict import face_region  # noqa: E402
from blendrig.solve import Manipulator, WeightPrior  # noqa: E402

LIVELINK = SHARED / "livelinkface" / "alex_rom_3.csv"
# 68-point landmark numbers: chin, left mouth corner, right brow
LANDMARKS = (8, 48, 24)
PCA_COMPONENTS = 10


def main() -> None:
    ict = SHARED / "ict-facekit"
    rig = face_region(blendrig.load(ict / "generic_neutral_mesh.obj", units="cm"))
    marks = json.loads((ict / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    pins = [int(marks[i]) for i in LANDMARKS]
    take = blendrig.map_to_rig(blendrig.load_weights(LIVELINK), rig)
    W = np.clip(np.asarray(take.weights, dtype=np.float64), 0, 1)
    T = len(W)
    cut = int(0.7 * T)
    train, test = W[:cut], W[cut::10]
    t0 = time.perf_counter()
    priors = {"least change": None, "learned Gaussian": WeightPrior.from_weights(train, rig.names),
              f"PCA MAP ({PCA_COMPONENTS})": WeightPrior.from_pca(rig, train, PCA_COMPONENTS)}
    seconds_learn = time.perf_counter() - t0
    frames = blendrig.evaluate(rig, test)
    # the reference without pins: the training frames' mean weights for every held-out frame
    mean_only = float(np.mean(np.sqrt(np.mean((train.mean(axis=0) - test) ** 2, axis=1))))
    rows = []
    for n in (1, 2, 3):
        ids = pins[:n]
        row = {"pins": n}
        for label, prior in priors.items():
            m = Manipulator(rig, prior=prior)
            m.pin(ids)
            err = []
            for w, f in zip(test, frames):
                m.set_weights(np.zeros(rig.K))
                got = m.drag(f[ids])
                err.append(np.sqrt(np.mean((got - w) ** 2)))
            row[label] = float(np.mean(err))
        base = row["least change"]
        for label in list(priors)[1:]:
            row[f"{label} ratio"] = row[label] / base
        rows.append(row)
    cols = [("pins", "pins", "d")] + [(k, k, ".4f") for k in priors] + \
           [(f"{k} ratio", f"{k} / least", ".3f") for k in list(priors)[1:]]
    print(f"{len(test)} held-out frames (every 10th of the last {T - cut}); trained on {cut}; "
          f"K={rig.K}; priors learned in {seconds_learn:.2f} s; the take's mean alone (no pins): "
          f"{mean_only:.4f}")
    print_table(rows, cols, title="RMS weight error (mean over held-out frames)")
    path = write_json("drag_prior", {"rows": rows, "mean_only": mean_only, "train_frames": cut, "test_frames": len(test),
                                     "pins": pins, "targets": rig.K, "machine": machine_info()})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
