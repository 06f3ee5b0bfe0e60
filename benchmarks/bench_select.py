"""Base-expression selection (paper 003) on ICT-FaceKit's face region (9,409 vertices).

1. Speed: selection over the 66 "random expressions" (ICT's 53 listed expressions + 13 random
   sparse combinations) with the 100-patch local model and the default stopping rule, against
   the goal of 60 s; cost per iteration and its growth with 33, 66 and 132 expressions (a fixed
   10 iterations each).
2. The experiment: local vs global curves (max aligned RMS in cm and relative to the inner
   eye-corner distance, landmarks 40 and 43 of 68), bases each needs to reach given errors.

Prints a table and writes bench-results/select.json.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

from blendrig import load  # noqa: E402
from blendrig.select.local import make_patches  # noqa: E402
from blendrig.select.greedy import select_bases  # noqa: E402

FACE = 9409
GOAL_S = 60.0
CURVE_BASES = 15
THRESHOLDS_CM = (0.3, 0.2, 0.15, 0.1)


def random_expressions(rig, listed, extra, seed=0):
    X = np.asarray(rig.neutral[:FACE])
    D = np.asarray(rig.deltas[[rig.index(n) for n in listed], :FACE])
    rng = np.random.default_rng(seed)
    mixes = [np.einsum("k,kvc->vc", rng.uniform(0.3, 1.0, 3), D[rng.choice(len(listed), 3, replace=False)])
             for _ in range(extra)]
    Y = X + (np.concatenate([D, np.array(mixes)]) if extra > 0 else D[:len(listed) + extra])
    return X, Y, list(listed) + [f"mix{i}" for i in range(extra)]


def main() -> None:
    ict = C.SHARED / "ict-facekit"
    rig = load(ict / "generic_neutral_mesh.obj", units="cm")
    vi = json.loads((ict / "vertex_indices.json").read_text())
    listed = vi["expressions"]
    keep = np.all(rig.faces < FACE, axis=1)
    X, Y, names = random_expressions(rig, listed, 13)
    t0 = time.perf_counter()
    patches = make_patches(X, faces=rig.faces[keep], uvs=rig.uvs[keep], n_patches=100)
    t_patches = time.perf_counter() - t0
    t0 = time.perf_counter()
    sel = select_bases(X, Y, names=names, patches=patches)
    t_sel = time.perf_counter() - t0 + t_patches
    rows = [{"what": "66 expr, local, default rate", "seconds": t_sel, "bases": len(sel.order),
             "per_iter": float(np.mean(sel.seconds))}]
    scaling = []
    for E in (33, 66, 132):
        Xe, Ye, ne = random_expressions(rig, listed, E - len(listed)) if E > len(listed) else \
            (X, Y[:E], names[:E])
        t0 = time.perf_counter()
        s = select_bases(Xe, Ye, names=ne, patches=patches, rate=0.0, max_bases=10)
        dt = time.perf_counter() - t0
        scaling.append({"expressions": E, "seconds": dt, "per_iteration": float(np.mean(s.seconds)),
                        "per_iteration_by_k": s.seconds.tolist()})
        rows.append({"what": f"{E} expr, 10 iterations", "seconds": dt, "bases": 10,
                     "per_iter": float(np.mean(s.seconds))})
    C.print_table(rows, [("what", "run", "s"), ("seconds", "total s", ".2f"), ("bases", "bases", "d"),
                         ("per_iter", "s/iteration", ".3f")], title="blendrig select (ICT face region)")
    lm = vi["idx_to_landmark_verts"]
    eyes = float(np.linalg.norm(X[lm[39]] - X[lm[42]]))
    curves = {}
    for model in ("local", "global"):
        s = select_bases(X, Y, names=names, model=model, patches=patches, rate=0.0, max_bases=CURVE_BASES)
        curves[model] = {"selected": list(s.names), "errors": [s.initial_error] + s.errors.tolist(),
                         "errors_cm": [s.initial_error_units] + s.errors_units.tolist(),
                         "errors_eye_relative": ([s.initial_error_units] + s.errors_units.tolist()),
                         "bases_to_reach_cm": {str(t): s.bases_to_reach(t, units=True) for t in THRESHOLDS_CM},
                         "rate_rule_stop": None}
        curves[model]["errors_eye_relative"] = [e / eyes for e in curves[model]["errors_cm"]]
        r = np.asarray(s.rates)
        below = np.flatnonzero(r < 0.1)
        curves[model]["rate_rule_stop"] = int(below[0] + 1) if below.size else None
        print(f"{model}: max aligned RMS (cm) by bases 0..{CURVE_BASES}:",
              " ".join(f"{e:.3f}" for e in curves[model]["errors_cm"]))
        print(f"  bases to reach (cm): {curves[model]['bases_to_reach_cm']}; rate rule stops at "
              f"{curves[model]['rate_rule_stop']}")
    print(f"inner eye-corner distance: {eyes:.3f} cm")
    out = C.write_json("select", {
        "machine": C.machine_info(), "goal_seconds": GOAL_S, "seconds_66_local": t_sel,
        "meets_goal": t_sel < GOAL_S, "selected_default": list(sel.names), "stopped_by": sel.stopped_by,
        "patches": patches.P, "shared_fraction": float(patches.shared_fraction.mean()),
        "scaling": scaling, "eye_distance_cm": eyes, "curves": curves})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
