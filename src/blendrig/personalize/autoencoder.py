"""Blendshape generation by an autoencoder (paper 000 §3.1.2, Fig. 3, eqs. 5–6). Needs PyTorch.

The encoder maps a captured face F_j to a code z (K); a linear decoder B_a (K, 3V) with bias
B0 acts as the blendshapes: ``F_z = z B_a + B0`` (eq. 5) and ``F_w = W_j B_a + B0`` (eq. 6).
The paper's loss is ``MSE(W_j, z) + MSE(F_z, F_w)``; read literally it is minimized by B_a = 0
(both faces equal B0), so — as Fig. 3 says, the decoder "reconstructs the input" — each
decoded face is compared with the input: ``MSE(W_j, z) + MSE(F_z, F_j) + MSE(F_w, F_j)``.
Adam at learning rate 0.01, the rate decayed every epoch (×``decay``), as in the paper.

Where this differs from the paper, and why:

* **Unit-free faces.** The frames are centred on the template's neutral and divided by their
  RMS displacement over the training frames (``scale_``), so the learning rate and the balance
  of the weight and face terms mean the same for a face in metres (ARKit) as in centimetres
  (ICT). In metres the raw face terms are ~1e-6 against ~1e-2 for the weight term and an Adam
  step of 0.01 is a centimetre: the decoder learned little and drifted (issue 28: a 1,220-vertex
  session after 30 epochs ended at 4x the template's RMSE; bench_autoencoder.py's copy of that
  trainer, 1 epoch at 800 x 300: 2.3e-2 against the template's 5.0e-3).
* **Batches of 128** (the paper: 52): each step a BLAS-sized product. Measured at 3,800 x
  1,220 (one thread, shared machine): 128 converged in 52 epochs (17 s), 256 in 122 (43 s), 64
  in 39 epochs but at 1.0 s each (43 s), to the same held-out error; ``batch=52`` is the paper's.
* **Early stopping on frames it does not train on.** ``validation`` (10%) of the training
  frames, in two contiguous blocks (neighbouring frames of a take are near copies, so random
  frames would not be unseen), are scored every epoch by the face the rig gives (eq. 6, the
  decoder as blendshapes); training stops when that error has not improved by ``tol`` (0.2%)
  (relative) for ``patience`` (5) epochs, and the decoder of the best epoch is kept. The paper
  trains 5,000 epochs. Without validation frames the epoch loss decides (same rule).
* The decoder starts from the template's deltas (the paper does not say how it starts), and
  the encoder is 3V → 64 (tanh) → K (the paper does not give its encoder).
* **The encoder's steps scaled to its layers.** Each encoder layer's learning rate is the
  paper's over √(its inputs): one Adam step moves every weight by about the rate, so a first
  layer of 3V inputs at 0.01 would swing its outputs by ~√3V·0.01 per step and the codes (and,
  through eq. 5, the decoder) would thrash for the first epochs. The decoder keeps the paper's
  rate. The code starts at the mean coefficients (the last layer at zero weights).

Speed: float32, torch's threads set for the duration of the fit (``THREADS``, one by default:
see there; the caller's setting is restored), the epoch's frames gathered once into a shuffled
buffer so each step is a slice, the two face terms expanded so no (batch, 3V) face is ever
formed (one (K, 3V) product of the codes with the frames per step instead of two decoded
batches and their residuals), and no Python number per step; the validation error comes
from the validation frames' normal-equation sums (a (K+1)² · 3V product per epoch, not a pass
over the frames).
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..errors import BlendrigError, MissingDependencyError
from ..rig import Rig
from . import lsq

__all__ = ["Autoencoder", "PAPER"]

# The paper's own hyper-parameters (§3.1.2): what ``Autoencoder(**PAPER)`` trains with.
PAPER = {"batch": 52, "lr": 0.01, "epochs": 5000}
# Torch threads of a fit unless ``threads`` says otherwise. One: torch's OpenMP threads meet at
# a barrier after every operation, and when another process holds a core the other thread
# waits for it. Measured on the project's shared 2-core machine (other sessions busy), epochs
# of the 4,500 x 1,220 session in one process, alternating: 1 thread 6.2 s and 0.79 s, 2
# threads 8.2 s and 6.1 s; the old trainer's epoch at 800 x 300: 0.62 / 0.50 s on one thread,
# 6.9 s on two; benchmarks/bench_autoencoder.py to convergence (77 epochs): 36.8 s on one
# thread, 103.9 s on two. On an idle machine more threads can pay for a large mesh: pass
# ``threads``.
THREADS = 1


def _torch():
    try:
        import torch
    except ImportError:
        raise MissingDependencyError("torch", "learn") from None
    return torch


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def validation_rows(rows: np.ndarray, fraction: float) -> np.ndarray:
    """Positions (into ``rows``) of the validation frames: ``fraction`` of them in two
    contiguous runs, at a quarter and three quarters of the way (empty when too few)."""
    n = len(rows)
    m = int(round(float(fraction) * n))
    if fraction <= 0 or m < 2 or n - m < 2:
        return np.zeros(0, np.int64)
    half = m // 2
    starts = [int(0.25 * n) - half // 2, int(0.75 * n) - (m - half) // 2]
    return np.concatenate([np.arange(starts[0], starts[0] + half),
                           np.arange(starts[1], starts[1] + m - half)]).astype(np.int64)


class Autoencoder:
    """scikit-learn style: hyper-parameters here, :meth:`fit` returns self.

    Parameters
    ----------
    epochs : most epochs (a cap: training normally stops earlier, see ``tol``)
    lr, decay : Adam's learning rate and its decay per epoch (the paper: 0.01, "conditional
        decay every epoch")
    batch : frames per step (default 128; the paper's is 52)
    hidden : width of the encoder's hidden layer (the paper does not give its encoder)
    seed : the initialization and the shuffling
    tol, patience : stop once the validation error (else the epoch loss) has not fallen by
        ``tol`` (relative) below its best for ``patience`` epochs; ``tol=0`` trains every epoch
    validation : fraction of the training frames held back to decide when to stop (0: none)
    threads : torch threads during the fit (default ``THREADS``: one; at most the usable cores)

    Attributes after fit: ``neutral_`` (V,3), ``deltas_`` (K,V,3) (the best epoch's decoder),
    ``loss_`` (training loss per epoch), ``val_rmse_`` (RMSE per epoch of the rig's face on the
    validation frames, in the frames' units; empty without), ``best_epoch_`` (1-based),
    ``converged_`` (stopped by the tolerance, not the epoch cap), ``epochs_`` (trained),
    ``seconds_`` (training wall time), ``seconds_per_epoch_``, ``scale_`` (the unit of the
    normalized faces).
    """

    def __init__(self, epochs: int = 300, lr: float = 0.01, batch: int = 128, decay: float = 0.99,
                 hidden: int = 64, seed: int = 0, tol: float = 2e-3, patience: int = 5,
                 validation: float = 0.1, threads: int | None = None):
        if isinstance(epochs, bool) or int(epochs) != epochs or epochs < 1:
            raise BlendrigError(f"epochs must be a positive integer; got {epochs!r}")
        if int(batch) != batch or batch < 1 or not lr > 0 or not 0 < decay <= 1:
            raise BlendrigError(f"batch must be an integer >= 1, lr > 0 and decay in (0, 1]; got "
                                f"batch={batch!r}, lr={lr!r}, decay={decay!r}")
        if int(hidden) != hidden or hidden < 1:
            raise BlendrigError(f"hidden must be a positive integer; got {hidden!r}")
        if not (np.isfinite(tol) and tol >= 0) or int(patience) != patience or patience < 1:
            raise BlendrigError(f"tol must be a number >= 0 and patience a positive integer; got {tol!r}, {patience!r}")
        if not 0 <= float(validation) < 0.5:
            raise BlendrigError(f"validation must be a fraction in [0, 0.5); got {validation!r}")
        if threads is not None and (int(threads) != threads or threads < 1):
            raise BlendrigError(f"threads must be a positive integer or None; got {threads!r}")
        self.epochs, self.lr, self.batch, self.decay = int(epochs), float(lr), int(batch), float(decay)
        self.hidden, self.seed = int(hidden), int(seed)
        self.tol, self.patience = float(tol), int(patience)
        self.validation = float(validation)
        self.threads = None if threads is None else int(threads)

    def fit(self, frames, weights, *, template: Rig, train=None) -> "Autoencoder":
        """Train on the ``train`` frames (default all)."""
        rows = train
        if not isinstance(template, Rig):
            raise BlendrigError(f"template must be a Rig; got {type(template).__name__}")
        frames = lsq.check_frames(frames, template.V)
        W = np.asarray(weights, np.float32)
        if W.shape != (len(frames), template.K):
            raise BlendrigError(f"weights must have shape ({len(frames)}, {template.K}); got {W.shape}")
        rows = np.arange(len(frames)) if rows is None else np.asarray(rows, np.int64).ravel()
        if rows.size == 0:
            raise BlendrigError("train must hold at least one frame; got none")
        if rows.min() < 0 or rows.max() >= len(frames):
            raise BlendrigError(f"train must hold frame indices in 0..{len(frames) - 1}")
        if not np.isfinite(W[rows]).all():
            raise BlendrigError("weights must be finite on the training frames")
        torch = _torch()
        before = torch.get_num_threads()
        torch.set_num_threads(min(self.threads or THREADS, _cores()))
        # tiny gradients (a target's far-away vertices) square into subnormal floats in Adam's
        # state, each costing ~100x a normal multiply on x86: flushed to zero during the fit
        flushed = torch.set_flush_denormal(True)
        try:
            self._fit(torch, frames, W, template, rows)
        finally:
            torch.set_num_threads(before)
            if flushed:
                torch.set_flush_denormal(False)
        return self

    def _fit(self, torch, frames, W, template: Rig, rows: np.ndarray) -> None:
        t0 = time.perf_counter()
        K, V3 = template.K, 3 * template.V
        off = template.neutral.reshape(-1).astype(np.float32)
        val = validation_rows(rows, self.validation)
        fit_rows = np.delete(rows, val)
        val_rows = rows[val]
        X = np.asarray(frames[fit_rows], np.float32).reshape(len(fit_rows), -1)
        X -= off
        if not np.isfinite(X).all():
            raise BlendrigError("frames must be finite on the training frames")
        scale = float(np.sqrt(np.mean((X - X.mean(0)) ** 2)))
        scale = scale if scale > 0 else 1.0
        X /= scale
        Xt, Wt = torch.from_numpy(X), torch.from_numpy(np.ascontiguousarray(W[fit_rows]))
        n = len(fit_rows)
        # the validation frames enter only through their normal sums (normalized units)
        vnormal = None
        if len(val_rows):
            groups = np.full(len(frames), -1)
            groups[val_rows] = 0
            vn = lsq.accumulate(frames, lsq.design(W.astype(np.float64)), template.neutral, groups, 1)[0]
            vnormal = (torch.from_numpy((vn.AtA).astype(np.float32)),
                       torch.from_numpy((vn.AtX / scale).astype(np.float32)),
                       float(vn.sq_cols.sum()) / scale ** 2, vn.count)
        torch.manual_seed(self.seed)
        enc = torch.nn.Sequential(torch.nn.Linear(V3, self.hidden), torch.nn.Tanh(),
                                  torch.nn.Linear(self.hidden, K))
        with torch.no_grad():
            # the code starts at the mean coefficients (F_z at the mean face), not at random
            # codes whose faces would first pull the decoder away from the template
            enc[2].weight.zero_()
            enc[2].bias.copy_(Wt.mean(0))
        Ba = torch.nn.Parameter(torch.from_numpy(template.deltas.reshape(K, -1).astype(np.float32) / scale))
        b0 = torch.nn.Parameter(Xt.mean(0) - Wt.mean(0) @ Ba.detach())
        # each encoder layer's rate over √(its inputs): one Adam step moves every weight by about
        # the rate, so a layer of 3V inputs would move its outputs √3V times more than the
        # decoder's step moves a face (the decoder keeps the paper's rate)
        opt = torch.optim.Adam([{"params": list(m.parameters()), "lr": self.lr / np.sqrt(m.in_features)}
                                for m in (enc[0], enc[2])] + [{"params": [Ba, b0]}], lr=self.lr)
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=self.decay)
        mse = torch.nn.functional.mse_loss
        gen = torch.Generator().manual_seed(self.seed)
        xbuf, wbuf = torch.empty_like(Xt), torch.empty_like(Wt)
        xsq = torch.from_numpy(np.einsum("ij,ij->i", X, X, dtype=np.float64).astype(np.float32))
        sqbuf = torch.empty_like(xsq)
        b = min(self.batch, n)
        self.loss_, self.val_rmse_ = [], []
        best, best_state, best_epoch = np.inf, None, 0
        self.converged_ = False
        for epoch in range(self.epochs):
            perm = torch.randperm(n, generator=gen)
            torch.index_select(Xt, 0, perm, out=xbuf)
            torch.index_select(Wt, 0, perm, out=wbuf)
            total = torch.zeros((), dtype=torch.float64)
            torch.index_select(xsq, 0, perm, out=sqbuf)
            for s in range(0, n, b):
                x, w = xbuf[s:s + b], wbuf[s:s + b]
                z = enc(x)
                # MSE(F_z, F_j) + MSE(F_w, F_j) with F_z = z B_a + B0 (eq. 5), F_w = W B_a + B0
                # (eq. 6), expanded so no (batch, 3V) face is formed: |f − x|² summed over a
                # batch is c·G·c + 2 c·(B_a B0) + |B0|² − 2 (c·(B_a x) + B0·x) + |x|², with
                # G = B_a B_aᵀ (K, K); the two faces share (z + W)ᵀ x, one (K, 3V) product
                G = Ba @ Ba.t()
                h = Ba @ b0
                M = (z + w).t() @ x
                quad = ((z @ G) * z).sum() + ((w @ G) * w).sum() + 2 * (z + w).sum(0) @ h
                sse = (quad + 2 * len(x) * (b0 @ b0) - 2 * (Ba * M).sum()
                       - 4 * (b0 @ x.sum(0)) + 2 * sqbuf[s:s + b].sum())
                loss = mse(z, w) + sse / x.numel()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.detach() * len(x)
            sched.step()
            self.loss_.append(float(total) / n)
            if vnormal is not None:
                with torch.no_grad():
                    AtA, AtX, sq, cnt = vnormal
                    th = torch.cat([b0[None], Ba], 0)
                    sse = sq - 2 * float((th * AtX).sum()) + float((th * (AtA @ th)).sum())
                score = max(sse, 0.0) / cnt
                self.val_rmse_.append(float(np.sqrt(score / template.V)) * scale)  # the per-frame MSE's unit
            else:
                score = self.loss_[-1]
            if score < best * (1 - self.tol) or best_state is None:
                best, best_epoch = score, epoch + 1
                best_state = (Ba.detach().clone(), b0.detach().clone())
            elif self.tol and epoch + 1 - best_epoch >= self.patience:
                self.converged_ = True  # `patience` epochs without beating the best by tol
                break
        if self.tol == 0:
            best_state, best_epoch = (Ba.detach().clone(), b0.detach().clone()), len(self.loss_)
        Ba_best, b0_best = best_state
        self.epochs_ = len(self.loss_)
        self.best_epoch_ = best_epoch
        self.seconds_ = time.perf_counter() - t0
        self.seconds_per_epoch_ = self.seconds_ / self.epochs_
        self.scale_ = scale
        self.neutral_ = template.neutral + (b0_best.numpy().astype(np.float64) * scale).reshape(-1, 3)
        self.deltas_ = (Ba_best.numpy().astype(np.float64) * scale).reshape(K, -1, 3)
        self._offset = np.asarray(template.neutral, np.float64)

    def rig(self, template: Rig) -> Rig:
        """The template with the AE's neutral and deltas (the decoder as blendshapes)."""
        if not hasattr(self, "deltas_"):
            raise BlendrigError("fit the autoencoder first")
        return template.replace(neutral=self.neutral_, deltas=self.deltas_, masks=None)

    def frame_mse(self, frames, weights) -> np.ndarray:
        """Per-frame MSE of the AE face F_w = W B_a + B0 (eq. 6) against ``frames``."""
        if not hasattr(self, "deltas_"):
            raise BlendrigError("fit the autoencoder first")
        K = self.deltas_.shape[0]
        th = np.vstack([(self.neutral_ - self._offset).reshape(1, -1), self.deltas_.reshape(K, -1)])
        return lsq.frame_mse(frames, lsq.design(np.asarray(weights, np.float64)), th, self._offset)
