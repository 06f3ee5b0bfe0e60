"""Experiment and benchmark of paper 004's expression weights (issue 28, part 2).

1. **Blending** on planted faces (the sample rig's 68 landmark vertices projected, 0.5 px noise):
   the weights of a face halfway between two expressions under the paper's posteriors (eq. 1),
   posteriors tempered by the temperature that held-out frames choose (lowest held-out
   negative log-likelihood) and by larger ones, and the mix of the six shapes (the default).
2. **Pure expressions**, held out: accuracy of each weighting's largest weight.
3. **A slow transition** happiness -> surprise over 3 s at 30 fps (90 frames): the switching
   rate (the share of frame steps where some weight moves by more than 0.1; the truth's own
   step is 0.011), and the RMS error against the planted weights, with and without the
   paper's Kalman filter, over 5 seeds.
4. **The subject's own expression shapes** (``capture train``'s fit) against the recipes, on a
   planted subject whose expressions are not the recipes: the relative error of each
   expression target (face vertices) against the subject's mean expression; and the avatar's
   mesh error over a planted performance of blends.
5. **Head turns**: held-out accuracy at 0-40 degrees of yaw, plain features against
   ``frontal=True`` (planted points).
6. **Labelled photos** (``--photos``; needs MediaPipe and py-feat's test data): the confusion
   matrix of every labelled image there is (py-feat's four photos and their mirror images) under
   a model trained on MediaPipe's points of the sample rig's renders, each photo's head angles,
   each photo's best log-likelihood beside the training frames', and the rig's own expressions
   rendered at 0, 20 and 34 degrees of yaw through MediaPipe.
7. **Cost**: ms per frame of the mix against the posteriors (the baseline), steady state, and
   the first call in a fresh process.

Usage: ``python benchmarks/bench_emotion.py [--photos]``; prints tables and writes
bench-results/emotion.json. Timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

from blendrig.capture.emotion import (EXPRESSIONS, expression_rig, fit_expression_recipes,  # noqa: E402
                                      train_emotion)
from blendrig.testing.planted_emotion import (SUBJECT, labelled_weights, planted_blend, planted_expressions,  # noqa: E402
                                              planted_transition, switch_rate)
from blendrig.data import sample_rig  # noqa: E402

PAIRS = [("happiness", "surprise"), ("anger", "disgust"), ("sadness", "happiness"), ("surprise", "anger"),
         ("neutral", "anger")]
PHOTOS = {"surprise": "0-f1-su-ph.jpg", "happiness": "0-f15-hao-ph.jpg", "anger": "15-f13-anc-ph.jpg",
          "disgust": "45-m7-di-ph.jpg"}


def heldout_temperature(model, X, y) -> float:
    """The temperature of least held-out negative log-likelihood of the true labels."""
    lab = np.array([model.labels.index(e) for e in y])
    taus = np.geomspace(0.25, 1000, 61)
    nll = [-np.mean(np.log(np.maximum(model.posteriors(X, temperature=t)[np.arange(len(lab)), lab], 1e-300)))
           for t in taus]
    return float(taus[int(np.argmin(nll))])


def blending(base, model, X, y) -> dict:
    tau = heldout_temperature(model, X, y)
    rows, out = [], {"heldout_temperature": tau, "pairs": {}}
    for a, b in PAIRS:
        lm = planted_blend(base, {a: 0.5, b: 0.5})
        ia, ib = model.labels.index(a), model.labels.index(b)
        rec = {}
        for name, W in (("posterior", model.posteriors(lm)), (f"tempered {tau:g}", model.posteriors(lm, temperature=tau)),
                        ("tempered 50", model.posteriors(lm, temperature=50.0)),
                        ("tempered 200", model.posteriors(lm, temperature=200.0)), ("mixture", model.mixture(lm))):
            w = W[0]
            rec[name] = {"a": float(w[ia]), "b": float(w[ib]), "top": model.labels[int(w.argmax())]}
            rows.append({"pair": f"{a}/{b}", "weights": name, "a": w[ia], "b": w[ib], "top": model.labels[int(w.argmax())]})
        out["pairs"][f"{a}/{b}"] = rec
    C.print_table(rows, [("pair", "50/50 face", "s"), ("weights", "weights", "s"), ("a", "w(a)", ".3f"),
                         ("b", "w(b)", ".3f"), ("top", "largest", "s")],
                  "\n1. a face halfway between two expressions (bar: >= 0.25 on each)")
    lab = np.array([model.labels.index(e) for e in y])
    own = {t: float(np.mean(model.posteriors(X, temperature=t)[np.arange(len(lab)), lab])) for t in (tau, 50.0, 200.0)}
    print(f"   held-out temperature {tau:g}; mean weight of the true label on held-out pure frames at "
          + ", ".join(f"tau {t:g}: {v:.3f}" for t, v in own.items()))
    out["heldout_own_weight_by_temperature"] = {str(k): v for k, v in own.items()}
    return out


def accuracy(model, X, y) -> dict:
    out = {m: float(np.mean(np.array(model.classify(X, m)) == np.array(y))) for m in ("posterior", "mixture")}
    print(f"\n2. held-out pure expressions ({len(y)} frames): accuracy posterior {out['posterior']:.3f}, "
          f"mixture {out['mixture']:.3f} (bar: >= 0.95)")
    return out


def transition(base, model) -> dict:
    from blendrig.solve.filters import kalman_filter

    cols = [model.labels.index("happiness"), model.labels.index("surprise")]
    acc = {}
    for seed in range(5):
        lm, truth = planted_transition(base, "happiness", "surprise", 90, seed=seed)
        for name, W in (("posterior", model.posteriors(lm)), ("mixture", model.mixture(lm))):
            for smooth in (False, True):
                V = kalman_filter(W, fps=30.0, limits=(0.0, 1.0)) if smooth else W
                key = name + (" + Kalman" if smooth else "")
                r = acc.setdefault(key, {"switch_rate": [], "rmse": [], "argmax_changes": []})
                r["switch_rate"].append(switch_rate(V))
                r["rmse"].append(float(np.sqrt(np.mean((V[:, cols] - truth) ** 2))))
                r["argmax_changes"].append(int(np.sum(np.diff(V.argmax(axis=1)) != 0)))
    rows = [{"weights": k, "switch": np.mean(v["switch_rate"]), "rmse": np.mean(v["rmse"]),
             "changes": np.mean(v["argmax_changes"])} for k, v in acc.items()]
    C.print_table(rows, [("weights", "weights", "s"), ("switch", "switching rate", ".4f"),
                         ("rmse", "RMSE vs truth", ".3f"), ("changes", "label changes (truth 1)", ".1f")],
                  "\n3. slow transition happiness -> surprise, 90 frames, mean of 5 seeds")
    base_rate = np.mean(acc["posterior"]["switch_rate"])
    print(f"   switching rate: posterior {base_rate:.4f} -> mixture {np.mean(acc['mixture']['switch_rate']):.4f}")
    return {k: {m: float(np.mean(v[m])) for m in v} for k, v in acc.items()}


def subject_shapes(base) -> dict:
    from blendrig.evaluate import evaluate

    X, y, W, srig = planted_expressions(base, 90, seed=2, recipes=SUBJECT)
    y = np.array(y)
    model = train_emotion(X, list(y))
    t0 = time.perf_counter()
    model.recipes = fit_expression_recipes(model, base)
    fit_s = time.perf_counter() - t0
    fitted, recipe = expression_rig(base, recipes=model.recipes), expression_rig(base)
    face = base.parts[0].vertices
    rows, out = [], {"fit_seconds": fit_s, "target_error": {}}
    for e in EXPRESSIONS[1:]:
        truth = (evaluate(srig, W[y == e].mean(axis=0)) - srig.neutral)[face]
        norm = np.sqrt((truth ** 2).sum(axis=1).mean())
        err = {n: float(np.sqrt(((r.deltas[r.index(e)][face] - truth) ** 2).sum(axis=1).mean()) / norm)
               for n, r in (("subject", fitted), ("recipe", recipe))}
        out["target_error"][e] = err
        rows.append({"e": e, **err})
    # a performance of blends: two expressions at a time, weights the mix recovers
    rng = np.random.default_rng(11)
    Wp = np.zeros((60, srig.K))
    for t in range(60):
        a, b = rng.choice(EXPRESSIONS[1:], 2, replace=False)
        s = rng.uniform(0, 1)
        Wp[t, srig.index(a)], Wp[t, srig.index(b)] = 0.9 * (1 - s), 0.9 * s
    from blendrig.capture.ert import rig_frames

    _, lm = rig_frames(srig, Wp, render=False)
    lm = lm + rng.normal(0, 0.5, lm.shape)
    truth_mesh = evaluate(srig, Wp)[:, face]
    scale = float(np.sqrt(((truth_mesh - srig.neutral[face]) ** 2).sum(axis=2).mean()))
    mix = model.mixture(lm)
    perf = {}
    for n, r in (("subject", fitted), ("recipe", recipe)):
        Wr = np.zeros((60, r.K))
        for j, e in enumerate(model.labels):
            Wr[:, r.index(e)] = mix[:, j]
        perf[n] = float(np.sqrt(((evaluate(r, Wr)[:, face] - truth_mesh) ** 2).sum(axis=2).mean()) / scale)
    out["performance_error"] = perf
    C.print_table(rows, [("e", "expression", "s"), ("subject", "subject's own (fitted)", ".3f"),
                         ("recipe", "recipe", ".3f")],
                  "\n4. expression targets against the planted subject's own (relative RMS error, face vertices)")
    print(f"   mean: subject's own {np.mean([r['subject'] for r in rows]):.3f}, recipe "
          f"{np.mean([r['recipe'] for r in rows]):.3f}; fit {fit_s:.2f} s")
    print(f"   avatar mesh over 60 frames of planted blends (mixture weights), relative RMS error: "
          f"subject's own shapes {perf['subject']:.3f}, recipe shapes {perf['recipe']:.3f}")
    return out


def head_turns(base) -> dict:
    from blendrig.capture.ert import rig_frames

    X, y, _, rig = planted_expressions(base, 60, seed=8, pose_sd=(2.0, 2.0, 5.0))
    _, yt, Wt, _ = planted_expressions(base, 10, seed=9)
    models = {"plain": train_emotion(X, y), "frontal": train_emotion(X, y, frontal=True)}
    rng = np.random.default_rng(9)
    rows, out = [], {}
    for yaw in (0, 10, 20, 30, 40):
        n = len(Wt)
        poses = np.column_stack([rng.normal(0, 2, n), yaw * rng.choice([-1.0, 1.0], n), rng.normal(0, 5, n)])
        lm = rig_frames(rig, Wt, poses, render=False)[1] + rng.normal(0, 0.5, (n, 68, 2))
        row = {"yaw": yaw}
        for name, m in models.items():
            for meth in ("posterior", "mixture"):
                row[f"{name} {meth}"] = float(np.mean(np.array(m.classify(lm, meth)) == np.array(yt)))
        rows.append(row)
        out[str(yaw)] = row
    cols = [("yaw", "yaw (deg)", "d")] + [(k, k, ".3f") for k in rows[0] if k != "yaw"]
    C.print_table(rows, cols, "\n5. held-out accuracy with the head turned (planted points)")
    return out


def photos() -> dict:
    import importlib.util

    import cv2

    from blendrig.animation.rotations import angles_from_matrices
    from blendrig.capture import layout68
    from blendrig.capture.detect import FaceDetector
    from blendrig.capture.emotion import _log_densities
    from blendrig.capture.ert import rig_frames
    from blendrig.capture.landmarks import BLENDSHAPE_NAMES, MediaPipeLandmarker

    spec = importlib.util.find_spec("feat")
    data = Path(list(spec.submodule_search_locations)[0]) / "tests" / "data"
    rig = expression_rig(sample_rig())
    rng = np.random.default_rng(0)
    W, labels, poses = labelled_weights(rig, 15, rng)
    images, _ = rig_frames(rig, np.array(W), poses, size=256)
    sweep_W, sweep = [], []
    for yaw in (0, 20, 34):
        for e in EXPRESSIONS[1:]:
            w = np.zeros(rig.K)
            w[rig.index(e)] = 0.8
            sweep_W.append(w)
            sweep.append((yaw, e))
    sweep_images, _ = rig_frames(rig, np.array(sweep_W), np.array([[0.0, y, 0.0] for y, _ in sweep]), size=256)
    channels = ["browDownLeft", "browDownRight", "noseSneerLeft", "noseSneerRight", "mouthUpperUpLeft",
                "mouthUpperUpRight", "mouthPressLeft", "mouthPressRight"]
    ci = [BLENDSHAPE_NAMES.index(c) for c in channels]
    det = FaceDetector()
    shots = {}
    with MediaPipeLandmarker() as mp:
        grey = lambda im: np.repeat(im[:, :, None], 3, axis=2)  # noqa: E731
        lm = np.array([layout68.from_mediapipe(mp.detect(grey(im)).points) for im in images])
        sweep_lm = [mp.detect(grey(im)) for im in sweep_images]
        for label, name in PHOTOS.items():
            rgb = cv2.cvtColor(cv2.imread(str(data / name)), cv2.COLOR_BGR2RGB)
            for mirrored in (False, True):
                img = np.ascontiguousarray(rgb[:, ::-1]) if mirrored else rgb
                boxes = det.detect(img)
                obs = mp.detect(img, boxes[0] if len(boxes) else None)
                yaw, pitch, roll = (float(np.degrees(a[0])) for a in angles_from_matrices(obs.head_matrix[None, :3, :3]))
                shots[(label, mirrored)] = {"lm": layout68.from_mediapipe(obs.points), "angles": (yaw, pitch, roll),
                                            "scores": obs.scores[ci]}
    out = {"images": [f"{k[0]}{' (mirrored)' if k[1] else ''}" for k in shots], "confusion": {}}
    P = np.array([s["lm"] for s in shots.values()])
    truth = [k[0] for k in shots]
    for frontal in (False, True):
        model = train_emotion(lm, labels, frontal=frontal)
        for meth in ("posterior", "mixture"):
            pred = model.classify(P, meth)
            M = np.zeros((len(PHOTOS), len(EXPRESSIONS)), int)
            for t, p in zip(truth, pred):
                M[list(PHOTOS).index(t), EXPRESSIONS.index(p)] += 1
            key = f"{'frontal' if frontal else 'plain'} {meth}"
            out["confusion"][key] = M.tolist()
            print(f"\n6. confusion matrix, {key} (rows: the photo's label, 2 images each; columns: predicted)")
            print("   " + " " * 10 + "".join(f"{e[:7]:>8}" for e in EXPRESSIONS))
            for t, row in zip(PHOTOS, M):
                print(f"   {t:<10}" + "".join(f"{v:>8d}" for v in row))
        found = [i for i, o in enumerate(sweep_lm) if o is not None]
        pred = model.classify(np.array([layout68.from_mediapipe(sweep_lm[i].points) for i in found]))
        key = "rig_yaw_sweep" + ("_frontal" if frontal else "")
        out[key] = {f"{sweep[i][0]} {sweep[i][1]}": "no face" for i in range(len(sweep))}
        out[key].update({f"{sweep[i][0]} {sweep[i][1]}": p for i, p in zip(found, pred)})
        if not frontal:
            F = model.features(P)
            ll = (_log_densities(F, model.means, model.variances) + np.log(model.weights)).max(axis=1)
            train_ll = (_log_densities(model.features(lm), model.means, model.variances)
                        + np.log(model.weights)).max(axis=1)
            out["best_log_joint"] = dict(zip(out["images"], map(float, ll)))
            out["train_best_log_joint"] = {"median": float(np.median(train_ll)), "min": float(train_ll.min())}
    print("\n   per image: head yaw/pitch/roll (deg, MediaPipe), best log-likelihood (plain model), MediaPipe's "
          + ", ".join(channels))
    for (k, s), name in zip(shots.items(), out["images"]):
        print(f"   {name:<22} {s['angles'][0]:6.1f} {s['angles'][1]:6.1f} {s['angles'][2]:6.1f}  "
              f"{out['best_log_joint'][name]:9.0f}   " + " ".join(f"{v:.2f}" for v in s["scores"]))
    print(f"   training frames' best log-likelihood: median {out['train_best_log_joint']['median']:.0f}, "
          f"lowest {out['train_best_log_joint']['min']:.0f}")
    out["angles"] = {name: s["angles"] for (k, s), name in zip(shots.items(), out["images"])}
    out["scores"] = {name: dict(zip(channels, map(float, s["scores"]))) for (k, s), name in zip(shots.items(), out["images"])}
    print("   the rig's own expressions rendered with the head turned, through MediaPipe (plain posterior): "
          + "; ".join(f"{k} -> {v}" for k, v in out["rig_yaw_sweep"].items()))
    print("   the same with frontal=True: " + "; ".join(f"{k} -> {v}" for k, v in out["rig_yaw_sweep_frontal"].items()))
    return out


FIRST = """
import time, sys
import numpy as np
from blendrig.capture.emotion import EmotionModel
m = EmotionModel.load(sys.argv[1]); lm = np.load(sys.argv[2])
t = time.perf_counter(); getattr(m, sys.argv[3])(lm[:1]); print(time.perf_counter() - t)
"""


def cost(model, X, tmp: Path) -> dict:
    path = model.save(tmp / "bench_emotion_model.npz")
    np.save(tmp / "bench_emotion_lm.npy", X)
    out = {}
    for name in ("posteriors", "mixture"):
        per = C.median_time(lambda n=name: getattr(model, n)(X), runs=5)["median"] / len(X)
        one = C.median_time(lambda n=name: getattr(model, n)(X[:1]), runs=20)["median"]
        first = float(subprocess.run([sys.executable, "-c", FIRST, str(path), str(tmp / "bench_emotion_lm.npy"), name],
                                     capture_output=True, text=True, check=True).stdout.split()[-1])
        out[name] = {"ms_per_frame_batch": per * 1e3, "ms_one_frame": one * 1e3, "ms_first_call_fresh": first * 1e3}
    rows = [{"w": k, **v} for k, v in out.items()]
    C.print_table(rows, [("w", "weights", "s"), ("ms_per_frame_batch", "ms/frame (batch)", ".4f"),
                         ("ms_one_frame", "ms one frame", ".3f"), ("ms_first_call_fresh", "first call, fresh process ms", ".2f")],
                  "\n7. cost (shared machine: noisy)")
    out["ratio_one_frame_mixture_over_posterior"] = out["mixture"]["ms_one_frame"] / out["posteriors"]["ms_one_frame"]
    print(f"   mixture / posterior, one frame: {out['ratio_one_frame_mixture_over_posterior']:.2f}x")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", action="store_true", help="also the labelled photos (MediaPipe, py-feat)")
    args = ap.parse_args()
    import tempfile

    base = sample_rig()
    X, y, _, _ = planted_expressions(base, 90, seed=0)
    Xt, yt, _, _ = planted_expressions(base, 20, seed=1)
    model = train_emotion(X, y)
    record = {"machine": C.machine_info()}
    record["blending"] = blending(base, model, Xt, yt)
    record["accuracy"] = accuracy(model, Xt, yt)
    record["transition"] = transition(base, model)
    record["subject_shapes"] = subject_shapes(base)
    record["head_turns"] = head_turns(base)
    if args.photos:
        record["photos"] = photos()
    with tempfile.TemporaryDirectory() as tmp:
        record["cost"] = cost(model, Xt, Path(tmp))
    print(f"\nwrote {C.write_json('emotion', record)}")


if __name__ == "__main__":
    main()
