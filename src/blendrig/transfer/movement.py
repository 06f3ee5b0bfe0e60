"""Movement matching (Seol et al. 2012; paper 001 §5.3 and Fig. 8): retargeting under limits.

Where the target cannot follow the source, clipping each frame to the limits flattens the motion
and leaves a kink where it hits the limit. Movement matching instead matches the temporal
derivatives of each channel in least squares under the limits (a space-time Poisson problem):

    minimize  sum_t (w_t - w_{t-1} - (s_t - s_{t-1}))^2 + l2 * sum_t (w_t - s_t)^2
    subject to  lo_t <= w_t <= hi_t

(the small ``l2`` term pulls the curve back to the source after it leaves a limit; without it
the level of a curve is decided by the limits alone).

Limits are the rig's slider limits, fixed limits given as expressions (``jawOpen<=0.6``) and
limits that depend on other weights (``jawOpen<=1-0.3*mouthSmile_L``, the paper's example).
A dependent limit bounds its left-hand target by a linear expression of others: those are
retargeted first and the dependent one after, under its now known per-frame bound, so the
problem stays one bounded tridiagonal least squares per channel. The bounded solves run by a
primal-dual active-set method on the tridiagonal system (an M-matrix, on which it converges in
finitely many steps), all channels of one level in one sparse solve per step.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..errors import BlendrigError
from ..validate import as_array

__all__ = ["Limit", "parse_limit", "movement_match", "clip_frames", "derivative_error", "MatchResult"]

# the position pull of the default objective (per frame, against derivative terms of weight 1):
# a curve that left a limit returns to the source over about 1/sqrt(L2) = 10 frames
L2 = 0.01
MAX_STEPS = 200
# bound ties below this are no violation (weights are O(1))
TIE = 1e-10


@dataclass(frozen=True)
class Limit:
    """``target <= bias + sum coef * name`` (``upper``) or ``>=`` (not ``upper``)."""

    target: str
    upper: bool
    bias: float
    terms: tuple[tuple[str, float], ...] = ()

    def bound(self, columns) -> np.ndarray:
        """The per-frame bound (T,) given ``columns``: name -> (T,) weights."""
        out = self.bias
        for name, c in self.terms:
            out = out + c * np.asarray(columns[name])
        return np.asarray(out, dtype=np.float64)

    def __str__(self) -> str:
        rhs = f"{self.bias:g}" + "".join(f"{c:+g}*{n}" for n, c in self.terms)
        return f"{self.target}{'<=' if self.upper else '>='}{rhs}"


def _linear(node, text: str):
    """(bias, {name: coef}) of a linear expression's AST."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value), {}
    if isinstance(node, ast.Name):
        return 0.0, {node.id: 1.0}
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        b, t = _linear(node.operand, text)
        s = -1.0 if isinstance(node.op, ast.USub) else 1.0
        return s * b, {k: s * v for k, v in t.items()}
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub)):
        b1, t1 = _linear(node.left, text)
        b2, t2 = _linear(node.right, text)
        s = 1.0 if isinstance(node.op, ast.Add) else -1.0
        t = dict(t1)
        for k, v in t2.items():
            t[k] = t.get(k, 0.0) + s * v
        return b1 + s * b2, t
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Mult, ast.Div)):
        b1, t1 = _linear(node.left, text)
        b2, t2 = _linear(node.right, text)
        if isinstance(node.op, ast.Div):
            if t2 or b2 == 0:
                raise BlendrigError(f"limit {text!r}: divide only by a nonzero number")
            return b1 / b2, {k: v / b2 for k, v in t1.items()}
        if t1 and t2:
            raise BlendrigError(f"limit {text!r} is not linear (a product of two weights)")
        if t2:
            b1, t1, b2, t2 = b2, t2, b1, t1
        return b1 * b2, {k: v * b2 for k, v in t1.items()}
    raise BlendrigError(f"limit {text!r} does not parse: use NAME<=EXPR or NAME>=EXPR with EXPR "
                        "a linear expression of numbers and target names (1-0.3*mouthSmile_L)")


def parse_limit(text: str, names=None) -> Limit:
    """A limit from text: ``jawOpen<=1-0.3*mouthSmile_L``, ``jawOpen<=0.6``, ``browDown_L>=0.1``.

    ``names``: the rig's targets; every name in the limit must be one of them."""
    if not isinstance(text, str):
        raise BlendrigError(f"a limit must be a string like 'jawOpen<=0.6'; got {type(text).__name__}")
    m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z0-9_.]*)\s*(<=|>=)\s*(.+?)\s*", text)
    if not m:
        raise BlendrigError(f"limit {text!r} does not parse: expected NAME<=EXPR or NAME>=EXPR")
    target, op, expr = m.groups()
    try:
        tree = ast.parse(expr, mode="eval").body
    except SyntaxError:
        raise BlendrigError(f"limit {text!r} does not parse: {expr!r} is not an expression") from None
    bias, terms = _linear(tree, text)
    if not np.isfinite(bias) or not all(np.isfinite(v) for v in terms.values()):
        raise BlendrigError(f"limit {text!r}: numbers must be finite")
    if target in terms:
        raise BlendrigError(f"limit {text!r} names {target} on both sides")
    if names is not None:
        known = set(names)
        for n in [target, *terms]:
            if n not in known:
                import difflib

                close = difflib.get_close_matches(n, list(known), n=3)
                hint = f"; did you mean {', '.join(close)}?" if close else ""
                raise BlendrigError(f"limit {text!r} names an unknown target {n!r}{hint}")
    return Limit(target, op == "<=", float(bias), tuple((k, float(v)) for k, v in terms.items() if v != 0))


def _order(limits, names) -> list[list[int]]:
    """Channels in levels: a dependent channel comes after the channels its limits read."""
    idx = {n: i for i, n in enumerate(names)}
    needs = {i: set() for i in range(len(names))}
    for lim in limits:
        needs[idx[lim.target]].update(idx[n] for n, _ in lim.terms)
    levels, done = [], set()
    while len(done) < len(names):
        ready = [i for i in range(len(names)) if i not in done and needs[i] <= done]
        if not ready:
            cyc = sorted(names[i] for i in range(len(names)) if i not in done and needs[i])
            raise BlendrigError(f"the limits depend on each other in a cycle: {', '.join(cyc)}")
        levels.append(ready)
        done.update(ready)
    return levels


def _bounds(level, limits, names, lo, hi, solved, T):
    L = np.repeat(lo[None, level], T, axis=0)
    H = np.repeat(hi[None, level], T, axis=0)
    cols = {n: solved[:, i] for i, n in enumerate(names)}
    pos = {k: j for j, k in enumerate(level)}
    idx = {n: i for i, n in enumerate(names)}
    for lim in limits:
        j = pos.get(idx[lim.target])
        if j is None:
            continue
        b = lim.bound(cols)
        if lim.upper:
            H[:, j] = np.minimum(H[:, j], b)
        else:
            L[:, j] = np.maximum(L[:, j], b)
    # contradictory limits (min above max): the max wins, so the result stays under every
    # upper limit (the dependent ones are the ones a user names)
    L = np.minimum(L, H)
    return L, H


def clip_frames(source, names, lo, hi, limits=()) -> np.ndarray:
    """Per-frame clipping to the same limits (the baseline): (T, K)."""
    S = np.asarray(source, dtype=np.float64)
    out = S.copy()
    for level in _order(limits, names):
        L, H = _bounds(level, limits, names, lo, hi, out, S.shape[0])
        out[:, level] = np.clip(S[:, level], L, H)
    return out


def _bounded_tridiagonal(S, L, H, l2):
    """Movement matching of the channels S (T, n) under per-frame bounds L, H (T, n)."""
    T, n = S.shape
    # per channel (column-major blocks): H = DᵀD + l2 I, g = DᵀD s + l2 s
    main = np.full(T, 2.0 + l2)
    main[0] = main[-1] = 1.0 + l2
    if T == 1:
        main[:] = l2 if l2 > 0 else 1.0
    D = sp.diags([np.full(T - 1, -1.0), main, np.full(T - 1, -1.0)], [-1, 0, 1], format="csr")
    A = sp.block_diag([D] * n, format="csr")
    s = S.T.ravel()
    lo, hi = L.T.ravel(), H.T.ravel()
    g = A @ s  # (DᵀD + l2 I) s: the derivative and position targets of the source
    diag = A.diagonal()
    w = np.clip(s, lo, hi)
    at_lo, at_hi = w <= lo, w >= hi
    at_lo &= ~at_hi
    for _ in range(MAX_STEPS):
        fixed = at_lo | at_hi
        w = np.where(at_lo, lo, np.where(at_hi, hi, w))
        free = np.flatnonzero(~fixed)
        if free.size:
            fx = np.flatnonzero(fixed)
            rhs = g[free] - A[free][:, fx] @ w[fx]
            w[free] = splu(A[free][:, free].tocsc()).solve(rhs)
        r = A @ w - g  # gradient: >= 0 where held at lo, <= 0 where held at hi
        trial = w - r / diag
        # a tolerance: weights that sit on a bound with a zero gradient (a curve at 0 with the
        # limit at 0, most of a take) would otherwise flip in and out on rounding noise
        new_lo = trial < lo - TIE
        new_hi = (trial > hi + TIE) & ~new_lo
        if np.array_equal(new_lo, at_lo) and np.array_equal(new_hi, at_hi):
            break
        at_lo, at_hi = new_lo, new_hi
    else:
        raise BlendrigError(f"movement matching did not settle in {MAX_STEPS} active-set steps")
    return np.clip(w, lo, hi).reshape(n, T).T


@dataclass(frozen=True, eq=False)
class MatchResult:
    """Attributes: ``weights`` (T, K) retargeted; ``clipped`` (T, K) per-frame clipping of the
    same source; ``limited_frames`` frames where the source is over some limit;
    ``derivative_error`` and ``derivative_error_clipping``: RMS of (Δw - Δs) over frames and
    channels for each."""

    weights: np.ndarray
    clipped: np.ndarray
    limited_frames: int
    derivative_error: float
    derivative_error_clipping: float


def derivative_error(weights, source) -> float:
    """RMS over frames and channels of the temporal derivative's error ``Δw - Δs``."""
    d = np.diff(np.asarray(weights), axis=0) - np.diff(np.asarray(source), axis=0)
    return float(np.sqrt(np.mean(d ** 2))) if d.size else 0.0


def movement_match(source, names, lo, hi, limits=(), *, l2: float = L2) -> MatchResult:
    """Retarget ``source`` (T, K) weights under limits by movement matching.

    Parameters
    ----------
    source : (T, K) array
        The source motion as the target rig's weights (after cloning).
    names : K str
    lo, hi : (K,) arrays
        Fixed limits (the rig's slider limits; -inf / inf for none).
    limits : sequence of Limit
        Expression limits (:func:`parse_limit`), fixed or dependent.
    l2 : float
        The pull toward the source positions (see the module docstring).
    """
    names = tuple(names)
    S = as_array(source, "source", (None, len(names)))
    lo = as_array(lo, "lo", (len(names),), finite=False)
    hi = as_array(hi, "hi", (len(names),), finite=False)
    if not np.isfinite(l2) or l2 <= 0:
        raise BlendrigError(f"l2 must be a finite number > 0; got {l2!r}")
    known = set(names)
    for lim in limits:
        for n in [lim.target, *(t for t, _ in lim.terms)]:
            if n not in known:
                raise BlendrigError(f"limit {lim} names an unknown target {n!r}")
    T = S.shape[0]
    out = S.copy()
    over = np.zeros(T, bool)
    for level in _order(limits, names):
        L, H = _bounds(level, limits, names, lo, hi, out, T)
        over |= ((S[:, level] < L - 1e-12) | (S[:, level] > H + 1e-12)).any(axis=1)
        if T:
            out[:, level] = _bounded_tridiagonal(S[:, level], L, H, l2)
    clipped = clip_frames(S, names, lo, hi, limits)
    return MatchResult(out, clipped, int(over.sum()), derivative_error(out, S), derivative_error(clipped, S))
