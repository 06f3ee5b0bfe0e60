"""An optional PyTorch backend: batched evaluation and the batched bounded solve, on CPU or GPU.

For linear rigs (no in-betweens or combination shapes): ``evaluate`` is one matrix product of
the weights with the rig's basis (:func:`blendrig.evaluate.basis`, masks applied); ``solve``
minimizes, per frame, ``|f − b0 − D w|² + l2 |w|²`` inside the slider limits (paper 001 §5.2,
the problem :func:`blendrig.solve.solve_weights` solves) with a batched primal active-set
method: every frame starts from its clamped unconstrained optimum; each iteration solves all
frames' free-variable systems as one batched solve, steps as far as the bounds allow (a blocked
variable joins the active set) and, where a step was whole, frees the active variable whose
multiplier has the wrong sign. A frame is done when its KKT conditions hold; a frame still
running after ``max_iter`` iterations is solved by the NumPy solver, so the result is the exact
optimum either way. Needs the ``[learn]`` extra (torch).
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError, MissingDependencyError
from ..rig import Rig

__all__ = ["device_of", "evaluate_torch", "solve_torch"]


def _torch():
    try:
        import torch
    except ImportError as exc:
        raise MissingDependencyError(f"the torch backend needs PyTorch (the [learn] extra); {exc}") from None
    return torch


def device_of(device: str = "cpu"):
    """A ``torch.device`` for "cpu", "cuda", "cuda:N" or "auto" (CUDA when present, else CPU);
    a BlendrigError for an unknown or absent device."""
    torch = _torch()
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise BlendrigError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto'; got {device!r} ({exc})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise BlendrigError(f"device {device!r}: no CUDA GPU is available here (use 'cpu' or 'auto')")
    if dev.type not in ("cpu", "cuda"):
        raise BlendrigError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto'; got {device!r}")
    return dev


def _linear(rig: Rig) -> None:
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if rig.inbetweens or rig.combinations:
        raise BlendrigError("the torch backend handles linear rigs (no in-betweens or combination "
                            "shapes); use blendrig.evaluate / solve_weights for this rig")


def _basis(rig: Rig, dev, dtype):
    from ..evaluate import basis

    torch = _torch()
    B = np.array(basis(rig, np.float64)[: 1 + rig.K])
    B[1:][np.asarray(rig.muted, bool)] = 0.0  # a muted target contributes nothing (as in evaluate)
    return torch.as_tensor(B, dtype=dtype, device=dev)


def evaluate_torch(rig: Rig, weights, *, device: str = "cpu", dtype=np.float64) -> np.ndarray:
    """Frames (T, V, 3) of a linear ``rig`` at ``weights`` (T, K), computed on ``device``.

    The same numbers as :func:`blendrig.evaluate.evaluate` (to rounding)."""
    from ..validate import as_array

    torch = _torch()
    _linear(rig)
    W = as_array(weights, "weights", (None, rig.K))
    td = torch.float32 if np.dtype(dtype) == np.float32 else torch.float64
    dev = device_of(device)
    B = _basis(rig, dev, td)
    Wt = torch.as_tensor(W, dtype=td, device=dev)
    out = B[0] + Wt @ B[1:]
    return out.cpu().numpy().reshape(len(W), rig.V, 3)


def solve_torch(rig: Rig, frames, *, bounds=True, l2: float = 0.0, device: str = "cpu",
                max_iter: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame bounded least-squares weights of a linear rig, batched on ``device``.

    Parameters
    ----------
    rig : Rig (linear)
    frames : (T, V, 3) array, finite
    bounds : True (the rig's limits), False, or (K, 2) array (see :func:`blendrig.solve.bounds.resolve_bounds`)
    l2 : float >= 0, weight toward zero
    max_iter : active-set iterations before the NumPy solver takes over (default 2K + 10)

    Returns
    -------
    weights : (T, K) float64, the exact optimum of each frame
    fallback : (n,) int, frames the NumPy solver finished
    """
    from ..solve.bounds import resolve_bounds
    from ..validate import as_array

    torch = _torch()
    _linear(rig)
    F = as_array(frames, "frames", (None, rig.V, 3))
    if not (np.isfinite(l2) and l2 >= 0):
        raise BlendrigError(f"l2 must be a finite number >= 0; got {l2}")
    lo_np, hi_np = resolve_bounds(rig, bounds)
    dev = device_of(device)
    td = torch.float64
    B = _basis(rig, dev, td)
    D = B[1:]                                                   # (K, 3V)
    H = D @ D.T + float(l2) * torch.eye(rig.K, dtype=td, device=dev)
    muted = torch.as_tensor(np.array(rig.muted, dtype=bool), device=dev)
    H[muted, muted] += 1.0  # a muted target's row of D is zero: held at 0, its system stays regular
    X = torch.as_tensor(F.reshape(len(F), -1), dtype=td, device=dev) - B[0]
    b = X @ D.T                                                 # (T, K)
    lo = torch.as_tensor(lo_np, dtype=td, device=dev).expand_as(b)
    hi = torch.as_tensor(hi_np, dtype=td, device=dev).expand_as(b)
    w = torch.linalg.solve(H, b.T).T.clamp(min=lo, max=hi)
    at_lo, at_hi = w <= lo, w >= hi
    T, K = b.shape
    done = torch.zeros(T, dtype=torch.bool, device=dev)
    tol = 1e-12 * max(float(torch.diagonal(H).abs().max()), 1.0)
    for _ in range(int(max_iter if max_iter is not None else 2 * K + 10)):
        run = ~done
        if not run.any():
            break
        idx = run.nonzero().squeeze(1)
        wi, al, ah, bi = w[idx], at_lo[idx], at_hi[idx], b[idx]
        free = ~(al | ah)
        fm = free.to(td)
        # the free variables' system with the active ones held: M = H on free×free, I elsewhere
        M = H * fm[:, :, None] * fm[:, None, :] + torch.diag_embed(1 - fm)
        fixed = wi * (1 - fm)
        rhs = (bi - fixed @ H) * fm + fixed
        p = torch.linalg.solve(M, rhs.unsqueeze(-1)).squeeze(-1)
        d = p - wi
        # the longest feasible step toward p (1 when p is inside the limits)
        lo_i, hi_i = lo[idx], hi[idx]
        ratio = torch.full_like(d, float("inf"))
        neg, pos = free & (d < -1e-300), free & (d > 1e-300)
        ratio[neg] = ((lo_i - wi)[neg] / d[neg]).clamp(min=0)
        ratio[pos] = ((hi_i - wi)[pos] / d[pos]).clamp(min=0)
        step, block = ratio.min(dim=1)
        step = step.clamp(max=1.0)
        wi = wi + step[:, None] * d
        blocked = step < 1.0
        rows = blocked.nonzero().squeeze(1)
        if rows.numel():
            j = block[rows]
            down = d[rows, j] < 0
            wi[rows, j] = torch.where(down, lo_i[rows, j], hi_i[rows, j])
            al[rows, j] |= down
            ah[rows, j] |= ~down
        # whole steps: free the active variable whose multiplier has the wrong sign (most first)
        whole = ~blocked
        g = wi @ H - bi                                          # gradient of ½wᵀHw − bᵀw
        wrong = torch.where(al, -g, torch.zeros_like(g)) + torch.where(ah, g, torch.zeros_like(g))
        worst, k = wrong.max(dim=1)
        release = whole & (worst > tol)
        r = release.nonzero().squeeze(1)
        if r.numel():
            al[r, k[r]] = False
            ah[r, k[r]] = False
        w[idx], at_lo[idx], at_hi[idx] = wi, al, ah
        done[idx[whole & ~release]] = True
    out = w.cpu().numpy()
    left = np.flatnonzero(~done.cpu().numpy())
    if left.size:
        from ..solve import solve_weights

        out[left] = solve_weights(rig, F[left], bounds=np.stack([lo_np, hi_np], axis=1), l2=l2).weights
    return out, left
