#!/usr/bin/env python
"""Personalization speed (issue 4): LR generation, one augmentation step, peak memory, AE epoch.

Sizes: the paper's session (4,500 frames x 1,220 vertices x 52 targets; LR 575 s, AE 888 s for
5,000 epochs on a GPU) and the ICT face region (4,030 frames x 9,409 vertices x 57 targets,
float32 capture). Synthetic planted sessions of those sizes (the algorithm's cost depends only
on the sizes). Goals on two CPU cores: LR < 0.1 s / < 1 s, one augmentation step < 0.5 s / < 3 s,
peak memory growth < 2 GB beyond the loaded capture at 9.4k vertices. The augmentation step is
timed in ``AUG_RUNS`` (9) calls per size and judged by its slowest (issue 32: under the goal in
every run); min / median / max are printed.
"""

from __future__ import annotations

import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cpu_times, machine_info, median_time, print_table, steal_since, write_json  # noqa: E402

from blendrig import Rig  # noqa: E402
from blendrig.personalize import augment, fit_lr  # noqa: E402

PAPER_LR_S, PAPER_AE_S, PAPER_EPOCHS = 575.2768, 888.3696, 5000
AUG_RUNS = 9


def session(T, V, K, seed=0):
    rng = np.random.default_rng(seed)
    neutral = rng.normal(size=(V, 3))
    deltas = rng.normal(scale=0.1, size=(K, V, 3))
    faces = np.stack([np.arange(V - 2), np.arange(1, V - 1), np.arange(2, V)], axis=1)
    tpl = Rig(neutral, deltas, tuple(f"t{k}" for k in range(K)), faces)
    W = rng.random((T, K)) ** 3
    F = np.empty((T, V, 3), np.float32)
    B = np.vstack([neutral.reshape(1, -1), (deltas * 1.1).reshape(K, -1)])
    for s in range(0, T, 256):
        w = W[s:s + 256]
        F[s:s + 256] = (np.hstack([np.ones((len(w), 1)), w]) @ B).reshape(-1, V, 3)
        F[s:s + 256] += (w[:, 0] * w[:, 1])[:, None, None] * 0.2 * np.sin(neutral)
    return tpl, W, F


def measure(label, T, V, K, runs):
    tpl, W, F = session(T, V, K)
    row = {"size": label, "frames": T, "vertices": V, "targets": K}
    lr_runs = runs if V > 5000 else max(runs, 9)   # a 0.1 s call: more runs for a steadier median
    row["lr_fixed_s"] = median_time(lambda: fit_lr(tpl, F, W, ridge=1.0), runs=lr_runs)["median"]
    auto = median_time(lambda: fit_lr(tpl, F, W, ridge="auto"), runs=lr_runs)
    row["lr_auto_s"], row["lr_auto_min_s"] = auto["median"], auto["min"]
    fit = fit_lr(tpl, F, W, ridge=1.0)
    rig = fit.rig(tpl)
    augment(rig, F[:64], W[:64], max_targets=1)  # compile the bounded solver
    from blendrig.personalize import lsq as _lsq

    mse = _lsq.frame_mse(F, _lsq.design(W), fit.theta, fit.offset)
    steps = []
    row["augment_call_s"] = median_time(
        lambda: steps.append(augment(rig, F, W, max_targets=1, target_fraction=1.0, min_gain=0.0, mse=mse).steps[0].seconds),
        runs=AUG_RUNS, warmup=0)["median"]
    row["augment_step_s"] = float(np.median(steps))
    row["augment_step_min_s"], row["augment_step_max_s"] = float(np.min(steps)), float(np.max(steps))
    row["augment_step_runs_s"] = steps
    row["augment_step_pinv_s"] = median_time(
        lambda: augment(rig, F, W, max_targets=1, target_fraction=1.0, min_gain=0.0, resolve="pinv"),
        runs=max(1, runs // 2), warmup=0)["median"]
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    fit_lr(tpl, F, W, ridge="auto")
    augment(rig, F, W, max_targets=1, target_fraction=1.0, min_gain=0.0)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    row["capture_mb"] = F.nbytes / 2**20
    row["peak_growth_mb"] = peak / 2**20
    return row, (tpl, W, F)


FIRST = """
import sys, time
sys.path.insert(0, {here!r})
from bench_personalize import session
tpl, W, F = session(4500, 1220, 52)
t0 = time.perf_counter()
from blendrig.personalize import fit_lr
fit_lr(tpl, F, W, ridge="auto")
print(time.perf_counter() - t0)
"""


def first_call() -> float:
    """The first ``fit_lr(..., ridge="auto")`` at paper size in a fresh process, its import
    included (numba's cache load, the sum threads, the thread-pool scan), as a script calls it."""
    out = subprocess.run([sys.executable, "-c", FIRST.format(here=str(Path(__file__).resolve().parent))],
                         capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def ae_epoch(tpl, W, F):
    """Seconds per autoencoder epoch at the paper's size, steady state, as bench_autoencoder
    times it: after one untimed warm-up fit (torch's first optimizer step imports and sets up
    what the rest reuse: seconds on this machine), the time an epoch adds, from fits of 2 and 6
    epochs (no early stop). The old figure, one 2-epoch fit's ``seconds_per_epoch_``, divided
    that first-use cost and the fit's fixed set-up (the copy and scale of the frames, the
    validation sums) by two epochs: 1.17 s/epoch against bench_autoencoder's 0.28. Returns
    (seconds per epoch, the fixed set-up of one fit in seconds, the first fit's seconds)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return None
    import time

    from blendrig.personalize.autoencoder import Autoencoder

    t0 = time.perf_counter()
    Autoencoder(epochs=1).fit(F, W, template=tpl)  # warm-up: torch's first use
    first = time.perf_counter() - t0
    two = Autoencoder(epochs=2, tol=0.0).fit(F, W, template=tpl).seconds_
    six = Autoencoder(epochs=6, tol=0.0).fit(F, W, template=tpl).seconds_
    per = (six - two) / 4
    return per, max(two - 2 * per, 0.0), first


def main() -> None:
    import os

    load_start = os.getloadavg()
    t0 = cpu_times()
    paper, data = measure("paper (4500x1220x52)", 4500, 1220, 52, runs=5)
    paper["host_steal"] = steal_since(t0)
    paper["load_average_after"] = os.getloadavg()
    paper["ratio_to_paper_lr"] = PAPER_LR_S / paper["lr_auto_s"]
    paper["lr_auto_first_call_s"] = first_call()
    ict, _ = measure("ICT face (4030x9409x57)", 4030, 9409, 57, runs=3)
    rows = [paper, ict]
    ae = ae_epoch(*data)
    sec_epoch, ae_setup, ae_first = ae if ae is not None else (None, None, None)
    print_table(rows, [("size", "size", "s"), ("lr_fixed_s", "LR fixed ridge s", ".3f"),
                       ("lr_auto_s", "LR auto ridge s", ".3f"), ("lr_auto_min_s", "(min)", ".3f"), ("augment_step_min_s", "aug step min s", ".3f"), ("augment_step_s", "median", ".3f"),
                       ("augment_step_max_s", f"max (of {AUG_RUNS})", ".3f"), ("augment_call_s", "augment() s", ".3f"),
                       ("augment_step_pinv_s", "aug step (pinv) s", ".3f"),
                       ("capture_mb", "capture MB", ".0f"), ("peak_growth_mb", "peak growth MB", ".0f")],
                title="personalization (median wall seconds)")
    print(f"load average (1 min) at the start {load_start[0]:.2f}, after the paper size "
          f"{paper['load_average_after'][0]:.2f} on {os.cpu_count()} cores: the goals are for a quiet "
          "machine; above ~1 the augmentation's wall times are other work's too")
    if paper["host_steal"] is not None:
        print(f"host steal while the paper size ran: {100 * paper['host_steal']['steal_fraction']:.1f} % of the "
              "CPU time (a shared VM's noise: figures from runs with much of it are high)")
    print(f"LR vs the paper's 575 s: {paper['ratio_to_paper_lr']:.0f}x faster; the first call in a fresh "
          f"process (import included): {paper['lr_auto_first_call_s']:.2f} s")
    if sec_epoch is not None:
        print(f"autoencoder: {sec_epoch:.3f} s/epoch at 4500x1220, steady state (paper: "
              f"{PAPER_AE_S / PAPER_EPOCHS:.3f} s/epoch on a GPU); each fit's fixed set-up {ae_setup:.2f} s; "
              f"the process's first fit (1 epoch, torch's first use) {ae_first:.2f} s")
    goals = {"lr_paper_s": 0.1, "lr_ict_s": 1.0, "augment_paper_s": 0.5, "augment_ict_s": 3.0, "peak_growth_gb": 2.0}
    measured = {"lr_paper_s": paper["lr_auto_s"], "lr_ict_s": ict["lr_auto_s"],
                # every run under the goal: the slowest of AUG_RUNS
                "augment_paper_s": paper["augment_step_max_s"], "augment_ict_s": ict["augment_step_max_s"],
                "peak_growth_gb": max(paper["peak_growth_mb"], ict["peak_growth_mb"]) / 1024}
    met = {k: bool(measured[k] < goals[k]) for k in goals}
    print("goals: " + "; ".join(f"{k} {measured[k]:.3g} < {goals[k]:g} ({'met' if met[k] else 'NOT met'}, "
                                f"x{measured[k] / goals[k]:.2f} of the goal)" for k in goals))
    path = write_json("personalize", {"machine": machine_info(), "rows": rows, "load_average_start": load_start,
                                      "load_average_end": os.getloadavg(), "goals": goals, "goals_met": met,
                                      "ae_seconds_per_epoch": sec_epoch, "ae_fit_setup_s": ae_setup,
                                      "ae_first_fit_1_epoch_s": ae_first,
                                      "paper": {"lr_s": PAPER_LR_S, "ae_s": PAPER_AE_S, "epochs": PAPER_EPOCHS}})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
