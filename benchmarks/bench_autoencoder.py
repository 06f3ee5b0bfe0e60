#!/usr/bin/env python
"""The autoencoder generation (paper 000 §3.1.2) to convergence, as users call it (issue 28).

The session: the paper's size (1,220 vertices, 4,500 frames; ``--frames 3800`` is the issue's
session), an ARKit-sized synthetic template (:func:`blendrig.experiments.synthetic.arkit_face`,
51 targets, metres) and a planted person on it (:func:`make_person`: deltas changed region by
region, a mouth shape the template lacks, 1% capture noise, broken frames every 300), driven by
the real Live Link take (4,030 frames; longer sessions continue it backwards). The last 20% of
the frames are held out (``--heldout 0.2``).

Measured in one run:

* ``personalize_session(..., heldout=0.2, autoencoder_epochs=300)`` — what
  ``blendrig personalize --heldout 0.2 --autoencoder 300`` runs — in this process (steady
  state, after one warm-up call), and the same in a fresh process (torch's import included);
* the autoencoder's own time to convergence (its early stopping), epochs, held-out RMSE against
  the template's and the exact LR's, and the same fit with a torch thread per core (the
  default is one);
* the named baseline: the trainer this replaces (batches of 52, raw faces, one rate, a Python
  number per step; kept below as ``old_fit``), ``--old-epochs`` epochs (default 2), its time per
  epoch and its held-out RMSE after them. The issue's ``--autoencoder 30`` took 30 of those
  epochs; that time is the per-epoch time x 30 (labelled as such).

Goal (issue 28): <= 30 s to convergence on two cores, and the AE beating the template on the
held-out frames. Writes bench-results/autoencoder-*.json.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import SHARED, cpu_times, machine_info, print_table, steal_since, write_json  # noqa: E402

GOAL_S = 30.0
CAP = 300


def take(T: int):
    """(weights (T, 52), names): the Live Link take, continued backwards past its end."""
    from blendrig.io import load_weights

    path = SHARED / "livelinkface" / "alex_rom_3.csv"
    if path.exists():
        anim = load_weights(path)
    else:  # the embedded sample window (1,800 frames)
        from blendrig.data import sample_session

        anim = sample_session()
    W = np.asarray(anim.weights, np.float64)
    while len(W) < T:
        W = np.vstack([W, W[::-1]])
    return W[:T], anim.names


def session(T: int = 4500, V: int = 1220, seed: int = 0):
    from blendrig.experiments.personalization import make_capture, make_person
    from blendrig.experiments.synthetic import arkit_face
    from blendrig.personalize import capture_weights

    tpl = arkit_face(V)
    W_dev, names = take(T)
    W = capture_weights(tpl, W_dev, names)
    ident = tpl.neutral + 0.004 * np.sin(3 * tpl.neutral[:, [1, 0, 2]] / 0.05)  # another face
    person = make_person(tpl, ident, seed=seed)
    F = make_capture(person, W, tpl.names, seed=seed + 1)[0]
    return tpl, W, F


def old_fit(frames, W, template, rows, epochs, seed=0, lr=0.01, batch=52, decay=0.99, hidden=256):
    """The trainer before issue 28 (the baseline): batches of 52 raw (unscaled) faces, one
    learning rate, a ``loss.item()`` per step. Returns (seconds per epoch, neutral, deltas)."""
    import torch

    torch.manual_seed(seed)
    K = template.K
    off = template.neutral.reshape(-1).astype(np.float32)
    X = torch.from_numpy(np.asarray(frames[rows], np.float32).reshape(len(rows), -1) - off)
    Wt = torch.from_numpy(np.asarray(W[rows], np.float32))
    enc = torch.nn.Sequential(torch.nn.Linear(X.shape[1], hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, K))
    Ba = torch.nn.Parameter(torch.from_numpy(template.deltas.reshape(K, -1).astype(np.float32)))
    b0 = torch.nn.Parameter(X.mean(0) - Wt.mean(0) @ Ba.detach())
    opt = torch.optim.Adam(list(enc.parameters()) + [Ba, b0], lr=lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=decay)
    mse = torch.nn.functional.mse_loss
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for _ in range(epochs):
        perm = torch.randperm(len(rows), generator=gen)
        total = 0.0
        for s in range(0, len(rows), batch):
            idx = perm[s:s + batch]
            x, w = X[idx], Wt[idx]
            z = enc(x)
            loss = mse(z, w) + mse(z @ Ba + b0, x) + mse(w @ Ba + b0, x)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        sched.step()
    per_epoch = (time.perf_counter() - t0) / epochs
    neutral = template.neutral + b0.detach().numpy().astype(np.float64).reshape(-1, 3)
    return per_epoch, neutral, Ba.detach().numpy().astype(np.float64).reshape(K, -1, 3)


def rmse_of(frames, W, neutral, deltas, rows) -> float:
    from blendrig.personalize import lsq

    th = np.vstack([(neutral - neutral).reshape(1, -1), np.asarray(deltas).reshape(len(deltas), -1)])
    m = lsq.frame_mse(frames, lsq.design(W), th, neutral)
    return float(np.sqrt(m[rows].mean()))


FRESH = """
import sys, time, json
sys.path.insert(0, {here!r})
from bench_autoencoder import session
tpl, W, F = session({T}, {V})
t0 = time.perf_counter()
from blendrig.personalize import personalize_session
s = personalize_session(tpl, F, W, heldout={heldout}, autoencoder_epochs={cap}, max_targets=0)
total = time.perf_counter() - t0
ae = next(r for r in s.table2 if r["method"] == "autoencoder")
print(json.dumps({{"call_s": total, "ae_s": ae["seconds"], "epochs": ae["epochs"]}}))
"""


def fresh(T, V, heldout) -> dict:
    """The session call in a fresh process (torch imported inside it, as a script calls it)."""
    import json

    code = FRESH.format(here=str(Path(__file__).resolve().parent), T=T, V=V, heldout=heldout, cap=CAP)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4500)
    ap.add_argument("--vertices", type=int, default=1220)
    ap.add_argument("--heldout", type=float, default=0.2)
    ap.add_argument("--old-epochs", type=int, default=2, help="epochs of the old trainer timed (default 2)")
    ap.add_argument("--no-fresh", action="store_true", help="skip the fresh-process run")
    args = ap.parse_args()
    import torch

    from blendrig.personalize import personalize_session
    from blendrig.personalize.autoencoder import Autoencoder

    T, V = args.frames, args.vertices
    tpl, W, F = session(T, V)
    c0 = cpu_times()
    # as users call it, steady state (one warm-up call first: the sums' threads, numba's cache)
    personalize_session(tpl, F[:600], W[:600], heldout=args.heldout, autoencoder_epochs=1, max_targets=0)
    t0 = time.perf_counter()
    s = personalize_session(tpl, F, W, heldout=args.heldout, autoencoder_epochs=CAP, max_targets=0)
    call_s = time.perf_counter() - t0
    rows = {r["method"]: r for r in s.table2}
    ae_row, lr_row, tpl_row = rows["autoencoder"], rows["linear regression"], rows["template"]
    usable = np.flatnonzero(s.usable)
    held = np.setdiff1d(s.heldout, s.personalization.excluded)
    ae = s.autoencoder
    # the same fit on every core (the default is one torch thread; see autoencoder.THREADS)
    import os

    one = Autoencoder(epochs=CAP, threads=len(os.sched_getaffinity(0))).fit(F, W, template=tpl, train=usable)
    # the baseline
    old_epoch_s, old_n, old_d = old_fit(F, W, tpl, usable, args.old_epochs)
    steal = steal_since(c0)
    first = None if args.no_fresh else fresh(T, V, args.heldout)
    record = {
        "size": {"frames": T, "vertices": V, "targets": tpl.K, "heldout": args.heldout},
        "torch": torch.__version__, "torch_threads_default": torch.get_num_threads(),
        "session_call_s": call_s,
        "ae_s": ae.seconds_, "ae_epochs": ae.epochs_, "ae_best_epoch": ae.best_epoch_,
        "ae_converged": ae.converged_, "ae_s_per_epoch": ae.seconds_per_epoch_,
        "ae_all_cores_s": one.seconds_, "ae_all_cores_epochs": one.epochs_,
        "rmse_heldout": {"template": tpl_row["rmse_heldout"], "lr": lr_row["rmse_heldout"],
                         "ae": ae_row["rmse_heldout"],
                         "old_ae_after_%d_epochs" % args.old_epochs: rmse_of(F, W, old_n, old_d, held)},
        "old_s_per_epoch": old_epoch_s, "old_epochs_timed": args.old_epochs,
        "old_30_epochs_s": 30 * old_epoch_s, "old_30_epochs_measured": args.old_epochs == 30,
        "ratio_s_per_epoch_old_over_new": old_epoch_s / ae.seconds_per_epoch_,
        "ratio_old30_over_new_to_convergence": 30 * old_epoch_s / ae.seconds_,
        "first_call_fresh_process": first,
        "host_steal": steal, "goal_s": GOAL_S,
        "goal_met": bool(ae.seconds_ <= GOAL_S and ae.converged_),
        "beats_template_heldout": bool(ae_row["rmse_heldout"] < tpl_row["rmse_heldout"]),
    }
    print_table([
        {"what": "AE to convergence (session call)", "s": ae.seconds_, "epochs": ae.epochs_,
         "s_epoch": ae.seconds_per_epoch_, "rmse": ae_row["rmse_heldout"]},
        {"what": "AE, a torch thread per core", "s": one.seconds_, "epochs": one.epochs_,
         "s_epoch": one.seconds_ / one.epochs_, "rmse": None},
        {"what": f"old trainer, {args.old_epochs} epochs", "s": old_epoch_s * args.old_epochs,
         "epochs": args.old_epochs, "s_epoch": old_epoch_s, "rmse": record["rmse_heldout"][
             "old_ae_after_%d_epochs" % args.old_epochs]},
        {"what": "template", "s": None, "epochs": None, "s_epoch": None, "rmse": tpl_row["rmse_heldout"]},
        {"what": "exact LR", "s": lr_row["seconds"], "epochs": None, "s_epoch": None, "rmse": lr_row["rmse_heldout"]},
    ], [("what", "", "s"), ("s", "seconds", ".2f"), ("epochs", "epochs", "d"), ("s_epoch", "s/epoch", ".3f"),
        ("rmse", "held-out RMSE", ".3e")], title=f"autoencoder, {T} frames x {V} vertices x {tpl.K} targets")
    print(f"session call (steady state): {call_s:.1f} s; fresh process: "
          + ("skipped" if first is None else f"{first['call_s']:.1f} s (AE {first['ae_s']:.1f} s, {first['epochs']} epochs)"))
    how = "measured" if args.old_epochs == 30 else f"extrapolated from {args.old_epochs}"
    print(f"per epoch: old / new = {record['ratio_s_per_epoch_old_over_new']:.1f}x; the issue's 30 old epochs "
          f"({30 * old_epoch_s:.0f} s, {how}) / new to convergence = {record['ratio_old30_over_new_to_convergence']:.1f}x")
    if steal is not None:
        print(f"host steal: {100 * steal['steal_fraction']:.1f} % of the CPU time (a shared VM's noise)")
    print(f"goal <= {GOAL_S:g} s to convergence: {'met' if record['goal_met'] else 'NOT met'}; "
          f"AE beats the template on held-out frames: {record['beats_template_heldout']}")
    print(f"wrote {write_json('autoencoder', {'machine': machine_info(), **record})}")


if __name__ == "__main__":
    main()
