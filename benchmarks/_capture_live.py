"""The live measurements of bench_capture (issue 30): end-to-end latency from a frame's arrival
to its VMC packet on the socket, the One Euro filter's jitter and lag beside Kalman and RTS, and
calibration on a person whose neutral is not the rig's. Each as users call it: a
:class:`blendrig.capture.Capture` with the ``fit`` driver on planted renders."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np

LATENCY = """
import json, sys, time
import numpy as np
from blendrig.capture import Capture
from blendrig.capture.detect import FaceTracker
from blendrig.capture.landmarks import MediaPipeLandmarker
from blendrig.testing.planted_capture import planted_take
from blendrig.capture.sources import ArraySource
from blendrig.capture.surface_map import shipped_map
from blendrig.capture.vmc import VmcReceiver
from blendrig.data import sample_rig, sample_session

driver_name, distinct, seconds, fps, repeats = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
rig = sample_rig()
take = planted_take(rig, sample_session(), fps=fps, seconds=distinct / fps, start=5.0, size=224)
n = int(seconds * fps)
images = [take.images[i % distinct] for i in range(n)]


class Given:  # MediaPipe's observation of each frame found beforehand: the stages after it alone

    def __init__(self, lm, images):
        self.obs = {id(im): lm.detect(im) for im in images}

    def detect(self, image, box=None):
        return self.obs[id(image)]

runs = []
cached = driver_name.endswith("+given")
driver_name = driver_name.replace("+given", "")
with MediaPipeLandmarker() as mp:
    lm = Given(mp, images) if cached else mp
    for r in range(repeats):
        src = ArraySource(images, fps=fps, realtime=True)
        with VmcReceiver(port=0) as rx:
            kw = {"surface_map": shipped_map("sample")} if driver_name == "fit" else {}
            cap = Capture(rig, src, driver=driver_name, landmarker=lm, tracker=FaceTracker(every=10),
                          vmc=f"127.0.0.1:{rx.port}", **kw)
            res = cap.run()
            time.sleep(0.3)
            frames = rx.poll()
        lat = []
        for f in frames:  # the frame's own time (/VMC/Ext/T) names it; the receiver stamped its arrival
            i = int(round(f.time * fps))
            if i in src.arrivals:
                lat.append(1e3 * (f.arrival - src.arrivals[i]))
        lat = np.array(lat)
        runs.append({"driver": driver_name + (" (landmarks given)" if cached else ""), "run": "first (fresh process)" if r == 0 else "steady",
                     "frames": res.frames, "received": int(lat.size), "skipped_by_source": src.skipped,
                     "median_ms": float(np.median(lat)), "p90_ms": float(np.percentile(lat, 90)),
                     "max_ms": float(lat.max()), "filter": res.filter,
                     "driver_ms": 1e3 * res.stage_seconds["driver"] / max(res.frames, 1),
                     "landmarks_ms": 1e3 * res.stage_seconds["landmarks"] / max(res.frames, 1),
                     "before_driver_ms": 1e3 * sum(res.stage_seconds[k] for k in ("decode", "detect", "landmarks"))
                     / max(res.frames, 1)})
print(json.dumps(runs))
"""


def latency(seconds: float, fps: float = 30.0) -> list[dict]:
    """Frames of the planted take delivered in real time at ``fps`` (a camera: a frame not read
    when the next is due is dropped), each through detect, MediaPipe, the driver, One Euro and
    the VMC sender; a receiver thread on a real loopback socket time-stamps every bundle. The
    ``arkit`` driver (a name lookup) is the baseline; ``fit`` the measured claim; "fit
    (landmarks given)" the same with MediaPipe's observations found beforehand (what every
    stage but MediaPipe costs: our part of the latency)."""
    rows = []
    for name in ("arkit", "fit", "fit+given"):
        out = subprocess.run([sys.executable, "-c", LATENCY, name, "30", str(seconds), str(fps), "2"],
                             capture_output=True, text=True)
        if out.returncode != 0:
            raise SystemExit(f"latency run ({name}) failed:\n{out.stderr[-3000:]}")
        rows += json.loads(out.stdout.strip().splitlines()[-1])
    return rows


def _observe(images):
    from blendrig.capture.landmarks import MediaPipeLandmarker

    with MediaPipeLandmarker() as lm:
        return [lm.detect(im) for im in images]


def _fit(rig, take, obs):
    from blendrig.capture.drivers import FitDriver
    from blendrig.capture.surface_map import shipped_map

    d = FitDriver(rig, shipped_map("sample"), camera=take.intrinsics)
    W, last = [], np.zeros(rig.K)
    for o in obs:
        w = None if o is None else d.step(o)[0]
        last = last if w is None else np.asarray(w)
        W.append(last)
    return np.array(W)


def _crossing(x, level, after):
    idx = np.flatnonzero(x[after:] >= level)
    return after + int(idx[0]) if idx.size else None


def filters(fps: float = 30.0, noise: float = 5.0) -> dict:
    """A planted take of the sample rig at ``fps``, head still: 3 s of a still face, then the jaw
    opens fully in 3 frames and holds; every frame gets sensor-like pixel noise (Gaussian,
    ``noise`` grey levels) so the landmarks jitter as a camera's do. The fit driver's curves,
    then raw / One Euro (the live default) / Kalman (causal) / RTS (offline): jitter = std over
    the still seconds (jawOpen, and the mean over the rig's curves), lag = frames between the
    truth's and the curve's crossings of half its own step."""
    from blendrig import Animation
    from blendrig.capture.oneeuro import one_euro
    from blendrig.testing.planted_capture import planted_take
    from blendrig.data import sample_rig
    from blendrig.solve.filters import kalman_filter, rts_smoother

    rig = sample_rig()
    jaw = rig.names.index("jawOpen")
    still, hold = 3.0, 1.5
    t = np.array([0.0, still, still + 3 / fps, still + hold])
    W = np.zeros((4, rig.K))
    W[:, rig.names.index("mouthSmile_L") if "mouthSmile_L" in rig.names else 0] = 0.2
    W[2:, jaw] = 1.0
    take = planted_take(rig, Animation(t, W, rig.names), fps=fps, seconds=still + hold - 1e-6, size=224,
                        yaw=0.0, pitch=0.0)
    rng = np.random.default_rng(0)
    images = np.clip(take.images + rng.normal(0, noise, take.images.shape), 0, 255).astype(np.uint8)
    est = _fit(rig, take, _observe(images))
    n_still = int(still * fps)
    curves = {"raw": est,
              "one euro (live default)": one_euro(est, fps=fps),
              "kalman (causal)": kalman_filter(est, fps=fps, limits=rig.limits),
              "rts (offline)": rts_smoother(est, fps=fps, limits=rig.limits)}
    truth_cross = _crossing(take.weights[:, jaw], 0.5, n_still - 5)
    rows = []
    for name, C in curves.items():
        base = C[n_still - 30:n_still - 2, jaw].mean()
        top = C[n_still + 10:, jaw].mean()
        cross = _crossing(C[:, jaw], base + 0.5 * (top - base), n_still - 5)
        moving = np.abs(take.weights[:n_still] - take.weights[0]).max(axis=0) < 1e-9
        rows.append({"filter": name, "jitter_jaw": float(C[15:n_still - 2, jaw].std()),
                     "jitter_mean": float(C[15:n_still - 2][:, moving].std(axis=0).mean()),
                     "lag_frames": None if cross is None or truth_cross is None else cross - truth_cross,
                     "jaw_open_level": float(top)})
    raw = rows[0]
    for r in rows:
        r["jitter_ratio"] = r["jitter_mean"] / raw["jitter_mean"] if raw["jitter_mean"] > 0 else None
    return {"fps": fps, "noise_grey_levels": noise, "frames": int(len(est)), "rows": rows}


def calibration(fps: float = 10.0, seconds: float = 12.0, neutral: float = 2.0) -> dict:
    """A person whose neutral is not the rig's (the sample rig's neutral with 0.25 of jawOpen and
    0.3 of each smile baked in), rendered driving the sample session after ``neutral`` seconds of
    rest; the fit driver on the rig itself reads that rest as weights. Calibrated on the first
    ``neutral`` seconds (:func:`blendrig.capture.calibrate.calibrate`, as ``capture --calibrate``
    does): per-curve correlation with the truth and bias (mean of estimate − truth) on the frames
    after, before and after calibration; and after the calibration from the person's
    personalization instead (:func:`blendrig.capture.calibrate.calibration_from_personalization`
    of ``personalize_session`` on a planted session of the person: no neutral seconds)."""
    from blendrig import Animation
    from blendrig.capture.calibrate import calibrate, calibration_from_personalization
    from blendrig.testing.planted_capture import CHANNELS, planted_take
    from blendrig.data import sample_rig, sample_session
    from blendrig.names import map_names

    rig = sample_rig()
    shift = np.zeros_like(rig.neutral)
    for name, k in (("jawOpen", 0.25), ("mouthSmile_L", 0.3), ("mouthSmile_R", 0.3)):
        if name in rig.names:
            shift += k * rig.deltas[rig.names.index(name)]
    person = dataclasses.replace(rig, neutral=rig.neutral + shift)
    s = sample_session()
    keep = (s.times >= 5.0) & (s.times <= 5.0 + seconds)
    times = np.r_[0.0, neutral - 1e-3, neutral + s.times[keep] - 5.0]
    W = np.r_[np.zeros((2, s.K)), s.weights[keep]]
    anim = Animation(times, W, s.names)
    take = planted_take(person, anim, fps=fps, seconds=neutral + seconds - 1, size=224, yaw=6.0, pitch=3.0)
    est = _fit(rig, take, _observe(take.images))
    # the control: the same take on the rig's own neutral, not calibrated (the driver's own bias)
    ctrl_take = planted_take(rig, anim, fps=fps, seconds=neutral + seconds - 1, size=224, yaw=6.0, pitch=3.0)
    ctrl = _fit(rig, ctrl_take, _observe(ctrl_take.images))
    cal = calibrate(est, names=rig.names, times=take.times, neutral=neutral, limits=rig.limits)
    after = cal.apply(est)[0]
    # no neutral seconds needed: the calibration from the person's personalization (personalize
    # --person), learned from a planted session of 120 meshes (the person's expressions + noise)
    pers = calibration_from_personalization(rig, _personalized(rig, person))
    after_pers = pers.apply(est)[0]
    M = map_names(CHANNELS, rig.names).matrix()
    live = take.times >= neutral
    rows = []
    for j, ch in enumerate(CHANNELS):
        cols = np.flatnonzero(M[:, j])
        if not cols.size:
            continue
        tr = take.weights[live][:, cols].mean(axis=1)
        row = {"channel": ch}
        for label, E in (("before", est), ("after", after), ("control", ctrl), ("personalization", after_pers)):
            e = E[live][:, cols].mean(axis=1)
            row[f"r_{label}"] = float(np.corrcoef(tr, e)[0, 1]) if e.std() > 0 and tr.std() > 0 else 0.0
            row[f"bias_{label}"] = float((e - tr).mean())
        rows.append(row)
    return {"fps": fps, "neutral_seconds": neutral, "frames": int(len(est)), "rows": rows,
            "mean_abs_bias_before": float(np.mean([abs(r["bias_before"]) for r in rows])),
            "mean_abs_bias_after": float(np.mean([abs(r["bias_after"]) for r in rows])),
            "mean_abs_bias_control": float(np.mean([abs(r["bias_control"]) for r in rows])),
            "mean_abs_bias_personalization": float(np.mean([abs(r["bias_personalization"]) for r in rows])),
            "offsets_personalization": {c: float(pers.offset[rig.names.index(c)])
                                        for c in ("jawOpen", "mouthSmile_L", "mouthSmile_R") if c in rig.names},
            "offsets": {c: float(cal.offset[rig.names.index(c)]) for c in ("jawOpen", "mouthSmile_L", "mouthSmile_R")
                        if c in rig.names}}


def _personalized(rig, person, frames: int = 120, seed: int = 0):
    """``personalize_session`` of a planted session of ``person``: sparse random expressions
    (the device's coefficients) on the person's rig, 0.01 units of noise per coordinate."""
    from blendrig.personalize import personalize_session

    rng = np.random.default_rng(seed)
    W = rng.random((frames, rig.K)) ** 3 * (rng.random((frames, rig.K)) < 0.3)
    F = person.neutral + np.einsum("tk,kvc->tvc", W, np.asarray(person.deltas, np.float64))
    F = (F + rng.normal(scale=0.01, size=F.shape)).astype(np.float32)
    return personalize_session(rig, F, W, names=rig.names, max_targets=0)


def run(C, quick: bool) -> dict:
    """Print the three tables; return their record."""
    t0 = time.perf_counter()
    lat = latency(4.0 if quick else 8.0)
    C.print_table(lat, [("driver", "driver", "s"), ("run", "run", "s"), ("frames", "frames", "d"),
                        ("received", "received", "d"), ("skipped_by_source", "dropped by camera", "d"),
                        ("median_ms", "median ms", ".1f"), ("p90_ms", "p90 ms", ".1f"), ("max_ms", "max ms", ".1f"),
                        ("landmarks_ms", "MediaPipe ms", ".1f"), ("before_driver_ms", "decode+detect+landmarks ms", ".1f"),
                        ("driver_ms", "driver ms", ".2f"),
                        ("filter", "filter", "s")],
                  title="\nlatency: a frame's arrival (30 fps, real time) to its VMC bundle on a loopback socket")
    steady = {r["driver"]: r["median_ms"] for r in lat if r["run"] == "steady"}
    if steady.get("arkit"):
        print(f"  fit / arkit (baseline) median: {steady['fit'] / steady['arkit']:.2f}x; every stage but MediaPipe "
              f"(fit, landmarks given): {steady.get('fit (landmarks given)', float('nan')):.1f} ms median")
    flt = filters()
    C.print_table(flt["rows"], [("filter", "filter", "s"), ("jitter_jaw", "jitter jawOpen (std)", ".4f"),
                                ("jitter_mean", "jitter all curves (mean std)", ".4f"),
                                ("jitter_ratio", "vs raw", ".2f"), ("lag_frames", "lag (frames)", "d"),
                                ("jaw_open_level", "jaw open reads", ".2f")],
                  title=f"\nfilters on a planted take ({flt['fps']:.0f} fps, still face 3 s with {flt['noise_grey_levels']:g} "
                        "grey levels of noise, then the jaw opens in 3 frames): fit driver")
    cal = calibration()
    C.print_table(cal["rows"], [("channel", "curve", "s"), ("r_before", "r before", ".3f"), ("r_after", "r after", ".3f"),
                                ("bias_before", "bias before", "+.3f"), ("bias_after", "bias after", "+.3f"),
                                ("r_control", "r control", ".3f"), ("bias_control", "bias control", "+.3f"),
                                ("r_personalization", "r from personalization", ".3f"),
                                ("bias_personalization", "bias from personalization", "+.3f")],
                  title=f"\ncalibration on {cal['neutral_seconds']:g} s of neutral: a person whose neutral is the "
                        "rig's + 0.25 jawOpen + 0.3 smiles (fit driver); control: the same take on the rig's own "
                        "neutral, not calibrated (the driver's own errors)")
    print(f"  mean |bias| {cal['mean_abs_bias_before']:.3f} -> {cal['mean_abs_bias_after']:.3f} "
          f"(control {cal['mean_abs_bias_control']:.3f}); offsets found {cal['offsets']}")
    print(f"  from the personalization (no neutral seconds): mean |bias| {cal['mean_abs_bias_before']:.3f} -> "
          f"{cal['mean_abs_bias_personalization']:.3f}; offsets {cal['offsets_personalization']}")
    print(f"  (live measurements took {time.perf_counter() - t0:.0f} s)")
    return {"latency": lat, "filters": flt, "calibration": cal, "latency_median_ms_fit": steady.get("fit"),
            "latency_median_ms_fit_landmarks_given": steady.get("fit (landmarks given)")}
