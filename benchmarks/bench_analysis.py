"""Issue 16 on real data: weights <-> PCA conversion, curve simplification of the Live Link take,
compression curves of the ICT and facecap rigs, and SPLOCS against PCA and ICA on the ICT face.

1. Conversion (paper 001 eq. 8) of 4,000 frames on the ICT face region (K = 57): the
   precomputed affine maps against the textbook formulas with the 3V-sized matrices.
2. Simplification of the real take (4,030 frames × 52 curves) at 0.01 weight: the optimal
   programme with splines and with lines against a greedy linear pass (the baseline the issue
   names), keys kept and the worst face error on the ICT face (cm); and at 0.5 % of the face's
   size. The first call in this process (numba's compile or cache load) beside the steady state.
3. Compression: size ratio against the worst vertex error for sparse, PCA and blocks, on the
   ICT rig (26,719 vertices) and on facecap's head.
4. SPLOCS with K = 50 on 1,000 frames of the ICT face (the take through the rig, every 4th
   frame), against PCA and ICA (scikit-learn): seconds, RMSE (cm), locality, and each
   component's best matching ICT target.

Run: .venv/bin/python benchmarks/bench_analysis.py [--quick]   (writes bench-results/analysis.json)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import blendrig  # noqa: E402
from blendrig import Animation  # noqa: E402

FACE = 9409
TAKE = C.SHARED / "livelinkface" / "alex_rom_3.csv"
FRACTIONS = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


def greedy_linear_keys(t, v, tol) -> int:
    """The baseline: from each key, extend the chord while every sample stays within tol."""
    keys, i, T = 1, 0, len(v)
    while i < T - 1:
        lo, hi, j = -np.inf, np.inf, i + 1
        while j < T:
            s = (v[j] - v[i]) / (t[j] - t[i])
            if not lo <= s <= hi:
                break
            lo = max(lo, (v[j] - tol - v[i]) / (t[j] - t[i]))
            hi = min(hi, (v[j] + tol - v[i]) / (t[j] - t[i]))
            j += 1
        i = j - 1
        keys += 1
    return keys


def conversion(face, rec):
    from blendrig.analysis.pca import WeightsPCA, rig_pca
    from blendrig.evaluate import linear_basis

    # the round trip is exact for independent targets: ICT's PupilDilate_L/R do not move the
    # face region (zero or ~0.01 cm deltas), so they are left out here
    still = [n for n, d in zip(face.names, face.deltas) if np.linalg.norm(d, axis=1).max() < 0.05]
    face = face.without_targets(still)
    W = np.random.default_rng(0).uniform(0, 1, (4000, face.K))
    t0 = time.perf_counter()
    conv = WeightsPCA(face)
    setup = time.perf_counter() - t0
    ours_c = C.median_time(lambda: conv.to_coefficients(W), runs=7)
    c = conv.to_coefficients(W)
    ours_w = C.median_time(lambda: conv.to_weights(c), runs=7)
    B = linear_basis(face)
    model = rig_pca(face)
    U, e0, f0 = model.U, model.mean.reshape(-1), face.neutral.reshape(-1)
    pinv = np.linalg.pinv(B)
    base_c = C.median_time(lambda: (W @ B.T + f0 - e0) @ U, runs=3)
    base_w = C.median_time(lambda: (c @ U.T + e0 - f0) @ pinv.T, runs=3)
    err = float(np.abs(conv.to_weights(c) - W).max())
    # the coefficients give the same faces: eq. 8 checked on 100 frames, in cm
    face_err = float(np.abs(model.reconstruct(c[:100]) - blendrig.evaluate(face, W[:100])).max())
    rec["conversion"] = {"frames": 4000, "K": face.K, "setup_s": setup, "to_coefficients_s": ours_c["median"],
                         "to_weights_s": ours_w["median"], "baseline_to_coefficients_s": base_c["median"],
                         "baseline_to_weights_s": base_w["median"], "round_trip_max_error": err, "face_max_error_cm": face_err,
                         "left_out": still,
                         "ratio_c": base_c["median"] / ours_c["median"], "ratio_w": base_w["median"] / ours_w["median"]}
    print(f"conversion 4000 frames: w->c {ours_c['median'] * 1e3:.2f} ms (textbook {base_c['median'] * 1e3:.1f} ms), "
          f"c->w {ours_w['median'] * 1e3:.2f} ms (textbook {base_w['median'] * 1e3:.1f} ms); round trip {err:.2e}, "
          f"faces {face_err:.2e} cm (K={face.K}: {', '.join(still)} left out)")


def simplification(face, rec):
    from blendrig.analysis.compress import face_size
    from blendrig.animation.keys import simplify

    raw = blendrig.load_weights(TAKE)
    anim = Animation(raw.times, raw.weights, raw.names)
    t, W = np.asarray(anim.times), np.asarray(anim.weights)
    t0 = time.perf_counter()
    first = simplify(anim, 0.01)
    t_first = time.perf_counter() - t0
    rows = []
    for label, kw in (("spline", {}), ("linear", {"interpolation": "linear"}), ("spline shared", {"shared": True})):
        tm = C.median_time(lambda: simplify(anim, 0.01, **kw), runs=3, warmup=0)
        r = simplify(anim, 0.01, **kw)
        rows.append({"method": label, "seconds": tm["median"], "keys": r.keys_after, "fraction": r.fraction,
                     "max_error": r.max_error})
    t0 = time.perf_counter()
    greedy = sum(greedy_linear_keys(t, W[:, k], 0.01) for k in range(W.shape[1]))
    rows.append({"method": "greedy linear (baseline)", "seconds": time.perf_counter() - t0, "keys": greedy,
                 "fraction": greedy / W.size, "max_error": None})
    curves = blendrig.map_to_rig(raw, face)
    on_rig = Animation(curves.times, curves.weights, face.names)
    moving = np.flatnonzero(np.abs(curves.weights).max(axis=0) > 0)
    on_rig = on_rig.select([face.names[i] for i in moving])
    r_w = simplify(on_rig, 0.01, rig=face)
    size = face_size(face)
    r_f = simplify(on_rig, None, rig=face, face_tolerance=0.005 * size)
    C.print_table(rows, [("method", "method", "s"), ("seconds", "s", ".3f"), ("keys", "keys", "d"),
                         ("fraction", "kept", ".2%"), ("max_error", "max err", ".4f")],
                  f"simplify {W.shape[0]} frames x {W.shape[1]} curves at 0.01 (first call {t_first:.2f} s)")
    print(f"on the ICT face ({on_rig.K} driven targets): at 0.01 weight {r_w.fraction:.2%} of keys, worst face "
          f"error {r_w.face_error:.4f} cm; at 0.5% of the face ({0.005 * size:.3f} cm) {r_f.fraction:.2%} of "
          f"keys, worst face error {r_f.face_error:.4f} cm, worst weight error {r_f.max_error:.4f}")
    rec["simplify"] = {"frames": W.shape[0], "curves": W.shape[1], "tolerance": 0.01, "first_call_s": t_first,
                       "first_fraction": first.fraction, "rows": rows,
                       "ict_weight_tol": {"fraction": r_w.fraction, "face_error_cm": r_w.face_error,
                                          "max_error": r_w.max_error, "curves": on_rig.K},
                       "ict_face_tol": {"face_tolerance_cm": 0.005 * size, "fraction": r_f.fraction,
                                        "face_error_cm": r_f.face_error, "max_weight_error": r_f.max_error}}


def compression(rigs, rec):
    from blendrig.analysis.compress import METHODS, compress, face_size

    out = {}
    for label, rig in rigs:
        size = face_size(rig)
        rows = []
        for m in METHODS:
            for f in FRACTIONS:
                t0 = time.perf_counter()
                c = compress(rig, m, f * size)
                rows.append({"rig": label, "method": m, "tol_fraction": f, "tolerance": f * size,
                             "max_error": c.max_error, "ratio": c.ratio, "seconds": time.perf_counter() - t0})
        C.print_table(rows, [("method", "method", "s"), ("tol_fraction", "tol/size", ".0e"),
                             ("max_error", f"worst ({rig.units})", ".4g"), ("ratio", "ratio", ".2f"),
                             ("seconds", "s", ".2f")], f"compression of {label} (V={rig.V}, K={rig.K}, size {size:.3g} {rig.units})")
        out[label] = rows
    rec["compression"] = out


def discovery(face, rec, K, T):
    from blendrig.discover import splocs
    from blendrig.discover.compare import best_matches, ica_basis, locality, pca_basis, reconstruction_rmse

    d = blendrig.map_to_rig(blendrig.load_weights(TAKE), face)
    W = d.weights[::4][:T]
    frames = blendrig.evaluate(face, W)
    t0 = time.perf_counter()
    res = splocs(frames, face.faces, K, rest=face.neutral)
    t_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    pca = pca_basis(frames, K, rest=None)
    t_p = time.perf_counter() - t0
    t0 = time.perf_counter()
    ica = ica_basis(frames, K)
    t_i = time.perf_counter() - t0
    radius = res.d_max
    rows = []
    for name, comp, rmse, sec in (("splocs", res.components, res.rmse, t_s),
                                  ("pca", pca.components, reconstruction_rmse(pca, frames), t_p),
                                  ("ica", ica.components, reconstruction_rmse(ica, frames), t_i)):
        loc = locality(comp, face.faces, face.neutral, radius)
        rows.append({"method": name, "seconds": sec, "rmse_cm": rmse, "locality_mean": float(loc.mean()),
                     "locality_min": float(loc.min())})
    matches = best_matches(res.components, face.deltas, face.names)
    C.print_table(rows, [("method", "method", "s"), ("seconds", "s", ".1f"), ("rmse_cm", "RMSE cm", ".4f"),
                         ("locality_mean", "locality", ".3f"), ("locality_min", "min", ".3f")],
                  f"discovery K={K} on {T} frames x {face.V} vertices (locality within {radius:.2f} cm)")
    sims = np.array([m["similarity"] for m in matches])
    print(f"best ICT target per SPLOCS component: median similarity {np.median(sims):.3f}, "
          f"{int((sims > 0.8).sum())} of {K} above 0.8; distinct targets {len({m['target'] for m in matches})}")
    for m in matches[:12]:
        print(f"  component {m['component']:2d} ~ {m['target']} ({m['similarity']:.3f})")
    rec["discovery"] = {"K": K, "frames": T, "vertices": face.V, "rows": rows, "matches": matches,
                        "radius_cm": radius, "energies": res.energies}


def main() -> None:
    quick = "--quick" in sys.argv
    rec = {"machine": C.machine_info()}
    ict = blendrig.load(C.SHARED / "ict-facekit" / "generic_neutral_mesh.obj", units="cm")
    from blendrig.experiments.ict import face_region

    face = face_region(ict)
    conversion(face, rec)
    simplification(face, rec)
    facecap = blendrig.load(C.SHARED / "facecap" / "facecap.glb")
    compression([("ICT", ict), ("facecap", facecap)], rec)
    discovery(face, rec, 10 if quick else 50, 200 if quick else 1000)
    print("wrote", C.write_json("analysis", rec))


if __name__ == "__main__":
    main()
