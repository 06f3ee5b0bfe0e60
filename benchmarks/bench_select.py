"""Base-expression selection (paper 003) on ICT-FaceKit's face region (9,409 vertices).

1. Speed: selection over the 66 "random expressions" (ICT's 53 listed expressions + 13 random
   sparse combinations) with the 100-patch local model and the default stopping rule, against
   the goal of 60 s; cost per iteration and its growth with 33, 66 and 132 expressions (a fixed
   10 iterations each).
2. The experiment: local vs global curves (max aligned RMS in cm and relative to the inner
   eye-corner distance, landmarks 40 and 43 of 68), bases each needs to reach given errors.
3. Paper 003's headline on the data at hand (``--headline`` runs only this): on ICT's 66
   random expressions (shared data) and on the 57 ICT expressions embedded in the package, how
   many bases the local and the global model need to reach 1%, 0.5% and 0.3% of the face size
   (max aligned RMS over the unselected), where the paper's stop (change rate < 0.1 and error
   <= 0.5% of the face size) falls, and how many bring the worst single vertex under 0.66 cm
   (the top of the paper's Fig. 4 heat scale: 0.5 model units with 3 cm between the inner eye
   corners); the alignment bar (every scan turned by up to ±3° and shifted by up to 1% of the
   face size: the error after 6 bases against the unmoved scans, aligned as selection does and
   not aligned at all, the baseline of before); with ``--patch-pose`` the paper's per-patch
   pose in the loop against the default on the 57 embedded expressions (slow: ~15 minutes on
   a loaded 2-core machine): time, each loop's own error curve, and its bases' error as a rig.

Prints tables and writes bench-results/select.json (select_headline.json with --headline,
select_patch_pose.json with --patch-pose alone).

    .venv/bin/python benchmarks/bench_select.py --headline
    .venv/bin/python benchmarks/bench_select.py --patch-pose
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
from blendrig.select.levels import LEVELS, bases_table, format_bases_table  # noqa: E402
from blendrig.experiments.synthetic import moved_scans  # noqa: E402
from blendrig.select.align import face_size  # noqa: E402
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


PEAK_CM = 0.66       # paper 003 Fig. 4: red = 0.5 units = 0.66 cm (3 cm between the eye corners)
HEADLINE_BASES = 20


moved = moved_scans  # ±3°, 1 % of the face size (the check)


def headline_sets():
    """(label, X, Y, names, patches, units) for each data set at hand."""
    from blendrig.data import sample_rig
    from blendrig.experiments.ict import face_region

    sets = []
    ict = C.SHARED / "ict-facekit"
    if (ict / "generic_neutral_mesh.obj").exists():
        rig = load(ict / "generic_neutral_mesh.obj", units="cm")
        listed = json.loads((ict / "vertex_indices.json").read_text())["expressions"]
        keep = np.all(rig.faces < FACE, axis=1)
        X, Y, names = random_expressions(rig, listed, 13)
        sets.append(("ICT 66 (53 + 13 mixes)", X, Y, names,
                     make_patches(X, faces=rig.faces[keep], uvs=rig.uvs[keep], n_patches=100)))
    else:
        print(f"(no {ict}: the 66-expression ICT set is left out)")
    emb = face_region(sample_rig())
    sets.append(("ICT 57 (embedded)", np.asarray(emb.neutral), np.asarray(emb.shapes), list(emb.names),
                 make_patches(np.asarray(emb.neutral), faces=emb.faces, uvs=emb.uvs, n_patches=100)))
    return sets


def patch_pose_comparison(bases: int = 6) -> dict:
    """§6.1's per-patch pose inside the loop (pose="patch") against the default (pose="face") on
    the 57 embedded ICT expressions: time, the error each loop sees (its own fit), and the error
    of the bases it picked used as a blendshape rig (weights only: the fit without poses)."""
    from blendrig.data import sample_rig
    from blendrig.experiments.ict import face_region
    from blendrig.select.greedy import reconstruction_errors
    from blendrig.select.local import LocalModel

    rig = face_region(sample_rig())
    X, Y = np.asarray(rig.neutral), np.asarray(rig.shapes)
    patches = make_patches(X, faces=rig.faces, uvs=rig.uvs, n_patches=100)
    out = {}
    for pose in ("face", "patch"):
        t0 = time.perf_counter()
        s = select_bases(X, Y, names=rig.names, patches=patches, rate=0.0, max_bases=bases, pose=pose)
        dt = time.perf_counter() - t0
        as_rig = []
        for k in range(1, bases + 1):
            free = np.setdiff1d(np.arange(len(Y)), s.order[:k])
            d, rms, _, _ = reconstruction_errors(LocalModel(X, s.aligned[s.order[:k]], patches),
                                                 s.aligned[free], rigid=False)
            as_rig.append((float(d.max()), float(rms.max())))
        out[pose] = {"seconds": dt, "selected": list(s.names), "own_disparity": s.errors.tolist(),
                     "own_rms_cm": s.errors_units.tolist(), "rig_disparity": [a for a, _ in as_rig],
                     "rig_rms_cm": [b for _, b in as_rig]}
    f, p = out["face"], out["patch"]
    print(f"\nper-patch pose in the loop (ICT 57 embedded, {bases} bases): face {f['seconds']:.1f} s, "
          f"patch {p['seconds']:.1f} s ({p['seconds'] / f['seconds']:.0f}x)")
    for pose in ("face", "patch"):
        r = out[pose]
        print(f"  {pose:5} picks {', '.join(r['selected'])}")
        print(f"        max aligned RMS (cm), its own fit: {' '.join(f'{e:.3f}' for e in r['own_rms_cm'])}")
        print(f"        the same bases as a rig:          {' '.join(f'{e:.3f}' for e in r['rig_rms_cm'])}")
    print(f"  after {bases}: the patch loop's bases rebuild {p['rig_rms_cm'][-1] / f['rig_rms_cm'][-1]:.2f}x "
          f"the default's error as a rig (disparity {p['rig_disparity'][-1] / f['rig_disparity'][-1]:.2f}x); "
          f"its own curve reads {p['own_rms_cm'][-1] / p['rig_rms_cm'][-1]:.2f}x of that")
    return out


def headline(patch_pose: bool = False) -> dict:
    out = {}
    for label, X, Y, names, patches in headline_sets():
        size = face_size(X)
        runs, secs = [], {}
        for model, pose in [("local", "face"), ("global", "face")]:
            t0 = time.perf_counter()
            runs.append(select_bases(X, Y, names=names, model=model, pose=pose, patches=patches,
                                     rate=0.0, max_bases=HEADLINE_BASES))
            secs[f"{model}/{pose}"] = time.perf_counter() - t0
        rows = bases_table(runs)
        for r, s in zip(rows, runs):
            peak = np.concatenate([[s.initial_error_peak], s.errors_peak])
            r["peak_0.66cm"] = int(np.flatnonzero(peak <= PEAK_CM)[0]) if np.any(peak <= PEAK_CM) else None
            r["selected"] = list(s.names)
            r["seconds"] = secs[f"{s.model}/{r['pose']}"]
        print(f"\n{label}: face size {size:.2f} cm (0.5% = {0.005 * size * 10:.2f} mm); bases to reach "
              f"the max aligned RMS error (neutral not counted), the paper's stop, and the worst "
              f"vertex <= {PEAK_CM} cm")
        print(format_bases_table(rows, extra=[("peak_0.66cm", f"worst vertex <= {PEAK_CM} cm")]))
        for r in rows:
            print(f"  {r['model']}/{r['pose']}: {r['seconds']:.1f} s for {len(r['selected'])} bases; first 10: "
                  f"{', '.join(r['selected'][:10])}")
        loc, glo = rows[0], rows[1]
        for lv in LEVELS:
            a, b = loc["levels"][lv], glo["levels"][lv]
            if a and b:
                print(f"  at {100 * lv:.1f}%: local needs {a}, global {b} (ratio {a / b:.2f})")
        # the alignment bar: scans moved by ±3°, 1%; error after 6 bases against the unmoved
        Ym = moved(X, Y)
        bar = {}
        for model in ("local", "global"):
            ref = select_bases(X, Y, names=names, model=model, patches=patches, rate=0.0, max_bases=6)
            mov = select_bases(X, Ym, names=names, model=model, patches=patches, rate=0.0, max_bases=6)
            raw = select_bases(X, Ym, names=names, model=model, patches=patches, rate=0.0, max_bases=6,
                               rigid="none")
            bar[model] = {"aligned": float(ref.errors_units[5]), "moved": float(mov.errors_units[5]),
                          "moved_unaligned": float(raw.errors_units[5]),
                          "ratio": float(mov.errors_units[5] / ref.errors_units[5]),
                          "ratio_unaligned": float(raw.errors_units[5] / ref.errors_units[5]),
                          "ratio_disparity": float(mov.errors[5] / ref.errors[5]),
                          "ratio_disparity_unaligned": float(raw.errors[5] / ref.errors[5])}
            print(f"  moved ±3°/1%, {model}: error after 6 bases {bar[model]['ratio']:.3f}x the unmoved "
                  f"(disparity {bar[model]['ratio_disparity']:.3f}x); without alignment "
                  f"{bar[model]['ratio_unaligned']:.3f}x ({bar[model]['ratio_disparity_unaligned']:.3f}x)")
        out[label] = {"face_size_cm": size, "rows": rows, "alignment_bar": bar}
    if patch_pose:
        out["patch_pose"] = patch_pose_comparison()
    return out


def main() -> None:
    argv = sys.argv[1:]
    if "--headline" in argv:
        res = headline(patch_pose="--patch-pose" in argv)
        print(f"wrote {C.write_json('select_headline', {'machine': C.machine_info(), 'sets': res})}")
        return
    if "--patch-pose" in argv:  # the comparison alone
        res = patch_pose_comparison()
        print(f"wrote {C.write_json('select_patch_pose', {'machine': C.machine_info(), 'comparison': res})}")
        return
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
