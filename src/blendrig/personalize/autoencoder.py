"""Blendshape generation by an autoencoder (paper 000 §3.1.2, Fig. 3, eqs. 5–6). Needs PyTorch.

The encoder maps a captured face F_j to a code z (K); a linear decoder B_a (K, 3V) with bias
B0 acts as the blendshapes: ``F_z = z B_a + B0`` (eq. 5) and ``F_w = W_j B_a + B0`` (eq. 6).
The paper's loss is ``MSE(W_j, z) + MSE(F_z, F_w)``; read literally it is minimized by B_a = 0
(both faces equal B0), so — as Fig. 3 says, the decoder "reconstructs the input" — each
decoded face is compared with the input: ``MSE(W_j, z) + MSE(F_z, F_j) + MSE(F_w, F_j)``.
Adam, learning rate 0.01, batch 52, the rate decayed every epoch (×``decay``). Frames are
centred on the template's neutral and the decoder starts from the template's deltas.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import BlendrigError, MissingDependencyError
from ..validate import renamed_keyword
from ..rig import Rig
from . import lsq

__all__ = ["Autoencoder"]


def _torch():
    try:
        import torch
    except ImportError:
        raise MissingDependencyError("torch", "learn") from None
    return torch


class Autoencoder:
    """scikit-learn style: hyper-parameters here, :meth:`fit` returns self.

    Training stops at ``epochs``, or earlier once it has converged: when the epoch loss has
    not fallen by ``tol`` (relative) over the last ``patience`` epochs. ``tol=0`` trains every
    epoch.

    Attributes after fit: ``neutral_`` (V,3), ``deltas_`` (K,V,3), ``loss_`` (per epoch),
    ``converged_`` (stopped by the tolerance, not the epoch cap), ``epochs_`` (trained),
    ``seconds_per_epoch_``.
    """

    def __init__(self, epochs: int = 50, lr: float = 0.01, batch: int = 52, decay: float = 0.99,
                 hidden: int = 256, seed: int = 0, tol: float = 1e-3, patience: int = 5):
        if int(epochs) != epochs or epochs < 1:
            raise BlendrigError(f"epochs must be a positive integer; got {epochs!r}")
        if batch < 1 or lr <= 0 or not 0 < decay <= 1:
            raise BlendrigError("batch must be >= 1, lr > 0 and decay in (0, 1]")
        if not (np.isfinite(tol) and tol >= 0) or int(patience) != patience or patience < 1:
            raise BlendrigError(f"tol must be a number >= 0 and patience a positive integer; got {tol!r}, {patience!r}")
        self.epochs, self.lr, self.batch, self.decay = int(epochs), float(lr), int(batch), float(decay)
        self.hidden, self.seed = int(hidden), int(seed)
        self.tol, self.patience = float(tol), int(patience)

    def fit(self, frames, weights, *, template: Rig, train=None, rows=None) -> "Autoencoder":
        """Train on the ``train`` frames (default all; ``rows`` is the deprecated name)."""
        rows = renamed_keyword(train, rows, "train", "rows")
        torch = _torch()
        frames = lsq.check_frames(frames, template.V)
        W = np.asarray(weights, np.float32)
        if W.shape != (len(frames), template.K):
            raise BlendrigError(f"weights must have shape ({len(frames)}, {template.K}); got {W.shape}")
        rows = np.arange(len(frames)) if rows is None else np.asarray(rows, np.int64)
        torch.manual_seed(self.seed)
        V3 = 3 * template.V
        off = template.neutral.reshape(-1).astype(np.float32)
        X = torch.from_numpy(np.asarray(frames[rows], np.float32).reshape(len(rows), -1) - off)
        Wt = torch.from_numpy(W[rows])
        K = template.K
        enc = torch.nn.Sequential(torch.nn.Linear(V3, self.hidden), torch.nn.Tanh(),
                                  torch.nn.Linear(self.hidden, K))
        Ba = torch.nn.Parameter(torch.from_numpy(template.deltas.reshape(K, -1).astype(np.float32)))
        b0 = torch.nn.Parameter(X.mean(0) - Wt.mean(0) @ Ba.detach())
        opt = torch.optim.Adam(list(enc.parameters()) + [Ba, b0], lr=self.lr)
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=self.decay)
        mse = torch.nn.functional.mse_loss
        gen = torch.Generator().manual_seed(self.seed)
        self.loss_ = []
        t0 = time.perf_counter()
        for _ in range(self.epochs):
            perm = torch.randperm(len(rows), generator=gen)
            total = 0.0
            for s in range(0, len(rows), self.batch):
                idx = perm[s:s + self.batch]
                x, w = X[idx], Wt[idx]
                z = enc(x)
                fz = z @ Ba + b0          # eq. 5
                fw = w @ Ba + b0          # eq. 6
                loss = mse(z, w) + mse(fz, x) + mse(fw, x)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(idx)
            sched.step()
            self.loss_.append(total / len(rows))
            p = self.patience
            if self.tol and len(self.loss_) > p and min(self.loss_[-p:]) > (1 - self.tol) * min(self.loss_[:-p]):
                self.converged_ = True  # no epoch of the last `patience` beat the best before them
                break
        else:
            self.converged_ = False
        self.epochs_ = len(self.loss_)
        self.seconds_per_epoch_ = (time.perf_counter() - t0) / self.epochs_
        self.neutral_ = template.neutral + b0.detach().numpy().astype(np.float64).reshape(-1, 3)
        self.deltas_ = Ba.detach().numpy().astype(np.float64).reshape(K, -1, 3)
        self._offset = np.asarray(template.neutral, np.float64)
        return self

    def rig(self, template: Rig) -> Rig:
        """The template with the AE's neutral and deltas (the decoder as blendshapes)."""
        return template.replace(neutral=self.neutral_, deltas=self.deltas_, masks=None)

    def frame_mse(self, frames, weights) -> np.ndarray:
        """Per-frame MSE of the AE face F_w = W B_a + B0 (eq. 6) against ``frames``."""
        if not hasattr(self, "deltas_"):
            raise BlendrigError("fit the autoencoder first")
        K = self.deltas_.shape[0]
        th = np.vstack([(self.neutral_ - self._offset).reshape(1, -1), self.deltas_.reshape(K, -1)])
        return lsq.frame_mse(frames, lsq.design(np.asarray(weights, np.float64)), th, self._offset)
