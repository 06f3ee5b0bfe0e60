"""Expression cloning (paper 001 §5.3): weights of one rig as weights of another.

* Parallel parameterization: the weights are copied by name, through the naming conventions
  (:func:`blendrig.names.map_names`, as :func:`blendrig.map_to_rig` does), or through a mapping
  file for custom rigs (CSV ``source,target,scale``: ``target += scale * source``).
* Linear expression cloning: from p corresponding poses, source weights ``W`` (p, n) and target
  weights ``V`` (p, m), the map ``v = E w``. Paper 001 §5.3 writes ``W = EV``,
  ``E = W Vᵀ (V Vᵀ)⁻¹`` with poses as columns; its text asks for the map from source to target,
  so here the roles read ``V = E W``: ``E = V Wᵀ (W Wᵀ + λI)⁻¹`` in the paper's column layout
  (p ≥ n poses make ``W Wᵀ`` invertible; λ > 0 regularizes it when the poses are few or
  correlated). λ is chosen on held-out poses (k-fold).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, FormatError, ShapeError
from ..validate import as_array

__all__ = ["read_mapping", "clone_by_mapping", "LinearCloning", "fit_linear_cloning"]

# candidate regularization strengths, relative to the mean diagonal of W Wᵀ
L2_GRID = (0.0, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)


def read_mapping(path) -> list[tuple[str, str, float]]:
    """Rows ``(source, target, scale)`` of a mapping CSV (header ``source,target,scale``; the
    scale column may be left out or empty: 1)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise FormatError(p, "a mapping CSV must be UTF-8 text") from None
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    if not rows:
        raise FormatError(p, "the mapping is empty; expected a header source,target,scale and rows")
    head = [c.strip().lower() for c in rows[0]]
    if head[:2] != ["source", "target"] or (len(head) > 2 and head[2] not in ("scale", "")):
        raise FormatError(p, f"the header must be source,target,scale; got {','.join(rows[0])}")
    out = []
    for i, r in enumerate(rows[1:], start=2):
        if len(r) < 2 or len(r) > 3 or not r[0].strip() or not r[1].strip():
            raise FormatError(p, f"line {i}: expected source,target[,scale]; got {','.join(r)!r}")
        try:
            scale = float(r[2]) if len(r) > 2 and r[2].strip() else 1.0
        except ValueError:
            raise FormatError(p, f"line {i}: scale must be a number; got {r[2]!r}") from None
        if not np.isfinite(scale):
            raise FormatError(p, f"line {i}: scale must be finite; got {r[2]!r}")
        out.append((r[0].strip(), r[1].strip(), scale))
    if not out:
        raise FormatError(p, "the mapping has a header but no rows")
    return out


def _lookup(names, what: str):
    from ..names import canonical

    exact = {n: i for i, n in enumerate(names)}
    meaning = {}
    for i, n in enumerate(names):
        c = canonical(n)
        if c is not None:
            meaning.setdefault(c, i)

    def find(name: str) -> int:
        if name in exact:
            return exact[name]
        c = canonical(name)
        if c is not None and c in meaning:
            return meaning[c]
        raise BlendrigError(f"the mapping names {name!r}, which is not a {what} "
                            f"({len(names)} names: {', '.join(list(names)[:6])}...)")

    return find


def clone_by_mapping(weights, source_names, target_names, mapping) -> np.ndarray:
    """Target weights (T, m) from source weights (T, n) by a mapping's rows
    ``(source, target, scale)`` (``target += scale * source``; names matched exactly, else by
    their ARKit meaning). Targets no row names stay 0."""
    src = tuple(str(n) for n in source_names)
    tgt = tuple(str(n) for n in target_names)
    W = as_array(weights, "weights", (None, len(src)))
    fs, ft = _lookup(src, "source curve"), _lookup(tgt, "target of the rig")
    M = np.zeros((len(src), len(tgt)))
    for s, t, scale in mapping:
        M[fs(s), ft(t)] += scale
    return W @ M


@dataclass(frozen=True, eq=False)
class LinearCloning:
    """The linear cloning map ``v = E w (+ b)`` (see the module docstring).

    Attributes
    ----------
    matrix : (m, n) array          E
    l2 : float                     the regularization chosen (absolute)
    held_out_error : float         RMS target-weight error on held-out poses at that strength
    errors : dict of float to float   held-out RMS error per candidate strength
    """

    matrix: np.ndarray
    l2: float
    held_out_error: float
    errors: dict

    def apply(self, weights) -> np.ndarray:
        """Target weights (T, m) of source weights (T, n)."""
        W = as_array(weights, "weights", (None, self.matrix.shape[1]))
        return W @ self.matrix.T


def _solve(W, V, lam):
    n = W.shape[1]
    G = W.T @ W + lam * np.eye(n)
    # E = V^T W (W^T W + λI)^-1 (poses as rows here); lstsq copes with a singular G at λ = 0
    return np.linalg.lstsq(G, W.T @ V, rcond=None)[0].T


def fit_linear_cloning(source_poses, target_poses, *, l2=None, folds: int = 5, seed: int = 0) -> LinearCloning:
    """Learn E from corresponding poses (paper 001 §5.3).

    Parameters
    ----------
    source_poses : (p, n) array
    target_poses : (p, m) array
    l2 : float, optional
        The regularization λ; default chosen among ``L2_GRID`` × mean(diag WᵀW) by the RMS
        error on held-out poses (``folds``-fold cross-validation).
    """
    W = as_array(source_poses, "source_poses", ("p", None))
    V = as_array(target_poses, "target_poses", ("p", None))
    p, n = W.shape
    if p < 2:
        raise ShapeError(f"source_poses needs at least 2 corresponding poses; got {p}")
    if l2 is None and p < n:
        raise BlendrigError(f"linear cloning needs p >= n corresponding poses (paper 001 §5.3): "
                            f"{p} poses for {n} source channels; give more or set l2 > 0")
    scale = max(float(np.mean(np.einsum("pk,pk->k", W, W))), 1e-12)
    if l2 is not None:
        lam = float(l2)
        if not np.isfinite(lam) or lam < 0:
            raise BlendrigError(f"l2 must be a finite number >= 0; got {l2!r}")
        E = _solve(W, V, lam)
        return LinearCloning(E, lam, float("nan"), {})
    k = max(2, min(folds, p))
    order = np.random.default_rng(seed).permutation(p)
    parts = np.array_split(order, k)
    errors = {}
    for rel in L2_GRID:
        lam = rel * scale
        sq = 0.0
        for part in parts:
            train = np.setdiff1d(order, part)
            E = _solve(W[train], V[train], lam)
            sq += float(((W[part] @ E.T - V[part]) ** 2).sum())
        errors[lam] = float(np.sqrt(sq / V.size))
    best = min(errors, key=lambda lam: (errors[lam], -lam))
    return LinearCloning(_solve(W, V, best), best, errors[best], errors)
