"""Solving through a hybrid rig's jaw (paper 001 §3.4): solve_weights on the facecap ARKit rig
(2,694 vertices, 52 targets) given a jaw joint that jawOpen turns 15° per unit weight, on frames
posed by a real Live Link take (planted truth: the take's weights).

Baselines, same frames: scipy.optimize.least_squares (trf, the slider box, finite-difference
Jacobian) on the same skinned residual, one frame at a time; and the plain blendshape solve that
ignores the skin (what a rig without the hybrid term gives). Reported: seconds per frame, the
worst weight error against the planted truth, the worst RMSE, and the ratio to least_squares.
The first call (a fresh process: imports, caches) is timed beside the steady state.

    .venv/bin/python benchmarks/bench_skinned.py [--frames 40] [--scipy-frames 4]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

from _common import SHARED, machine_info, median_time, print_table, write_json


def hybrid_facecap():
    import blendrig
    from blendrig.skinning import Joint, Skin

    face = blendrig.load(SHARED / "facecap" / "facecap_decoded_notex.glb")
    n = face.neutral
    s = np.clip((-0.45 - n[:, 1]) / 0.15, 0, 1) * np.clip((n[:, 2] + 0.1) / 0.3, 0, 1)
    jaw = Joint("Jaw", "jawOpen", (0.0, -0.15, -0.35), (1, 0, 0), (0, 1), (0, 15))
    return face, face.replace(skin=Skin((jaw,), s[:, None]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames of the take to solve")
    ap.add_argument("--scipy-frames", type=int, default=4, help="frames least_squares solves")
    args = ap.parse_args(argv)
    if not (SHARED / "facecap").exists():
        print(f"facecap not found under {SHARED}; skipping", file=sys.stderr)
        return 0
    from scipy.optimize import least_squares

    import blendrig
    from blendrig.names import map_names

    warnings.simplefilter("ignore")  # the rig's tongueOut moves nothing: the solvers say so
    face, rig = hybrid_facecap()
    take = blendrig.load_weights(SHARED / "livelinkface" / "alex_rom_3.csv")
    step = max(1, take.weights.shape[0] // args.frames)
    W = np.clip(map_names(take.names, face.names).apply(take.weights[::step][:args.frames]), 0, 1)
    frames = blendrig.evaluate(rig, W)
    moved = np.abs(face.deltas).max(axis=(1, 2)) > 0

    t0 = time.perf_counter()
    first = blendrig.solve_weights(rig, frames)
    first_s = time.perf_counter() - t0
    ours = median_time(lambda: blendrig.solve_weights(rig, frames), runs=3, warmup=0)
    res = blendrig.solve_weights(rig, frames)
    plain_t = median_time(lambda: blendrig.solve_weights(face, frames), runs=3)
    plain = blendrig.solve_weights(face, frames)

    lo, hi = rig.limits[:, 0], rig.limits[:, 1]
    ref, ls_times = [], []
    for f in frames[:args.scipy_frames]:
        t0 = time.perf_counter()
        x = least_squares(lambda w: (blendrig.evaluate(rig, w) - f).ravel(), np.full(rig.K, 0.1),
                          bounds=(lo, hi), method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12).x
        ls_times.append(time.perf_counter() - t0)
        ref.append(x)
    ref = np.array(ref)
    T = len(frames)
    err = lambda w, n=T: float(np.abs(w[:n][:, moved] - W[:n][:, moved]).max())  # noqa: E731
    rmse_ref = [float(np.sqrt(np.mean(np.sum((blendrig.evaluate(rig, x) - f) ** 2, axis=1))))
                for x, f in zip(ref, frames)]
    rows = [
        {"solver": "solve_weights (skinned GN)", "ms_per_frame": 1e3 * ours["median"] / T,
         "max_weight_error": err(res.weights), "max_rmse": float(res.rmse.max())},
        {"solver": "solve_weights, first call", "ms_per_frame": 1e3 * first_s / T,
         "max_weight_error": err(first.weights), "max_rmse": float(first.rmse.max())},
        {"solver": "scipy least_squares (trf)", "ms_per_frame": 1e3 * float(np.median(ls_times)),
         "max_weight_error": err(ref, len(ref)), "max_rmse": max(rmse_ref)},
        {"solver": "plain blendshape solve (no skin)", "ms_per_frame": 1e3 * plain_t["median"] / T,
         "max_weight_error": err(plain.weights), "max_rmse": float(plain.rmse.max())},
    ]
    ratio = float(np.median(ls_times)) / (ours["median"] / T)
    print_table(rows, [("solver", "solver", "s"), ("ms_per_frame", "ms / frame", ".2f"),
                       ("max_weight_error", "max |w - truth|", ".2e"), ("max_rmse", "max RMSE", ".2e")],
                title=f"hybrid facecap (V={rig.V}, K={rig.K}, {int((rig.skin.weights > 0).sum())} skinned vertices), "
                      f"{T} frames of a Live Link take")
    print(f"least_squares / ours per frame: {ratio:.1f}x (shared machine: timings are noisy)")
    path = write_json("skinned", {"rows": rows, "frames": T, "scipy_frames": len(ref),
                                  "ratio_least_squares": ratio, "machine": machine_info()})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
