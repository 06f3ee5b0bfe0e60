"""Convex (sum-to-one) weights: the box QP with the affine constraint Σ_k w_k = 1 (private;
used by :func:`blendrig.solve.solve_weights` with ``sum_to_one=True``).

Paper 001 §7.5 (eq. 7): whole-face blendshapes are restricted to convex combinations by
Σ_k w_k = 1 and w_k ≥ 0. In the delta form a rig's face is b0 + Σ w_k d_k; when the weights sum
to one this is Σ w_k (b0 + d_k), the whole-face combination of the targets B_k = b0 + d_k, so
the constraint is the same one written on the delta weights.

Each frame solves  min ½ wᵀGw − gᵀw (+ λ|w|₁)  s.t.  lo ≤ w ≤ hi,  1ᵀw = 1.  With a multiplier ν
for the equality, the KKT conditions are those of the plain box QP with g − ν·1 plus 1ᵀw = 1.
The box QP's minimizer w(ν) is continuous and 1ᵀw(ν) is piecewise linear and non-increasing in
ν (each piece belongs to one active set), so ν is the root of s(ν) = 1ᵀw(ν) − 1. It is found
per frame, all frames at once, by Newton's method on s with the slope of the current piece
(the held set's split solve, as in :mod:`blendrig.solve._pivoting`), kept inside a bracket by
bisection; each evaluation is an exact box QP (:func:`blendrig.solve.bounded.solve_prepared`).
On the root's linear piece the Newton step lands on the root, so the answer is the exact KKT
point up to round-off (1ᵀw = 1 to ``SUM_TOL``), not a clip or a renormalization. Each box QP
starts from the previous step's solution. The ARKit-size benchmark take (weights summing to ~3,
far off the simplex) needs seven steps, about 20x the plain bounded solve's time.
Without bounds (and L1) the answer has a closed form: w = u − ν H1 with u = H g, H = G⁻¹.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError

__all__ = ["solve_affine", "check_affine_bounds", "SUM_TOL"]

# A frame is done when |Σ w − 1| is below this (relative to 1 + Σ|w|).
SUM_TOL = 1e-13
# Root-finding steps per frame (each one box QP); a frame still off after them is not converged.
MAX_STEPS = 200


def check_affine_bounds(lo: np.ndarray, hi: np.ndarray) -> None:
    """Refuse bounds under which no weights sum to one (Σ lo > 1 or Σ hi < 1)."""
    low, high = float(np.sum(lo)), float(np.sum(hi))
    if low > 1.0 + 1e-12:
        raise BlendrigError(f"sum_to_one=True needs bounds whose minimums sum to at most 1; they "
                            f"sum to {low:.6g}: lower some minimums or pass bounds=False")
    if high < 1.0 - 1e-12:
        raise BlendrigError(f"sum_to_one=True needs bounds whose maximums sum to at least 1; they "
                            f"sum to {high:.6g}: raise some maximums or pass bounds=False")


def solve_affine(G, g, lo, hi, lam, H, max_iter, method):
    """Exact minimizers of the box QP with Σ w = 1, per row of ``g``.

    Parameters
    ----------
    G : (1, n, n) array         shared symmetric positive definite Hessian
    g : (t, n) array            linear terms
    lo, hi : (1, n) arrays      bounds (may be -inf / inf), already checked feasible
    lam : (1,) array            L1 weight
    H : (n, n) array            G⁻¹
    max_iter, method            passed to each box QP

    Returns
    -------
    w : (t, n), iterations : (t,) int (box-QP iterations summed over the root steps),
    converged : (t,) bool
    """
    from . import _pivoting
    from .bounded import solve_prepared

    t, n = g.shape
    a = H.sum(axis=1)  # H·1: how the unconstrained minimizer moves with ν
    slope = float(a.sum())  # 1ᵀH1 > 0: the steepest |ds/dν| on any piece
    u = g @ H
    nu = (u.sum(axis=1) - 1.0) / slope  # the root without bounds
    if not (np.isfinite(lo).any() or np.isfinite(hi).any() or np.any(lam)):
        w = u - nu[:, None] * a
        return w, np.zeros(t, np.int64), np.ones(t, bool)
    iters = np.zeros(t, np.int64)
    ok = np.ones(t, bool)
    Hx = np.eye(2 * n)  # H padded with an identity block, as the pivoting's split solves take it
    Hx[:n, :n] = H
    zero = np.zeros((1, n))
    kink = (lam[0] > 0) & (lo[0] < 0) & (hi[0] > 0)

    def box(nu_rows, rows, start=None):
        # warm: the previous ν's solution, whose active set is most of the new one's
        w_, it_, ok_ = solve_prepared(G, np.ascontiguousarray(g[rows] - nu_rows[:, None]), lo, hi,
                                      lam, start, False, max_iter, method, H=H)
        iters[rows] += it_
        ok[rows] &= ok_
        return w_, w_.sum(axis=1) - 1.0

    def falls(Wr):
        """|ds/dν| on each frame's current piece: with the held set B fixed, w moves by
        −(a − H_B H_BB⁻¹ a_B) per unit of ν (the split solve of a with zero targets)."""
        held = (Wr <= lo) | (Wr >= hi) | (kink & (Wr == 0.0))
        st = held.astype(np.int8)
        m = len(Wr)
        d, _ = _pivoting._split_solution(Hx, True, np.broadcast_to(a, (m, n)), np.arange(m), st,
                                         np.broadcast_to(zero, (m, n)), np.broadcast_to(zero, (m, n)),
                                         index=False)
        return d.sum(axis=1)

    W, f = box(nu, np.arange(t))
    tol = SUM_TOL * (1.0 + np.abs(W).sum(axis=1))
    done = np.abs(f) <= tol
    # the bracket [na, nb] with s(na) > 0 > s(nb) (s falls as ν grows)
    na = np.where(f > 0, nu, -np.inf)
    nb = np.where(f < 0, nu, np.inf)
    reach = np.full(t, 2.0 / slope)  # a flat piece: step |f| · reach, growing
    rows = np.flatnonzero(~done)
    # safeguarded Newton on the piecewise-linear s: on the root's piece the step is exact
    for _ in range(MAX_STEPS):
        if rows.size == 0:
            break
        fr, A, Bv = f[rows], na[rows], nb[rows]
        d = falls(W[rows])
        with np.errstate(divide="ignore", invalid="ignore"):
            trial = nu[rows] + fr / d
        flat = ~(d > 1e-14 * slope)
        trial[flat] = nu[rows][flat] + fr[flat] * reach[rows][flat]
        reach[rows[flat]] *= 4.0
        bracketed = np.isfinite(A) & np.isfinite(Bv)
        outside = ~((trial > A) & (trial < Bv))
        mid = bracketed & outside
        trial[mid] = 0.5 * (A[mid] + Bv[mid])
        collapsed = bracketed & ~((trial > A) & (trial < Bv))  # adjacent floats: nothing between
        Wr, fn = box(trial, rows, np.ascontiguousarray(W[rows]))
        W[rows], f[rows], nu[rows] = Wr, fn, trial
        pos, neg = fn > 0, fn < 0
        na[rows[pos]] = trial[pos]
        nb[rows[neg]] = trial[neg]
        hit = (np.abs(fn) <= tol[rows]) | collapsed
        done[rows[hit]] = True
        rows = rows[~hit]
    # a bracket that shrank to adjacent floats ends the search: s is continuous with slope at
    # most 1ᵀH1 there, so the sum is then off by round-off only
    ok &= np.abs(f) <= 1e3 * tol
    return W, iters, ok
