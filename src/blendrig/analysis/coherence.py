"""Mutual coherence of a rig's targets (paper 001 §7.1, Fig. 11) and the sparsity of the
blendshape versus the PCA encoding of one animation (§7.6, Fig. 14)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ..evaluate import linear_basis
from ..rig import Rig
from ..validate import as_array
from .pca import rig_pca

__all__ = ["Coherence", "mutual_coherence", "hoyer_sparsity", "active_fraction", "Encodings",
           "encodings"]

# Coherence at or above this counts as a duplicate pair (identical up to scale).
DUPLICATE = 1.0 - 1e-9


@dataclass(frozen=True, eq=False)
class Coherence:
    """The coherence matrix of a rig and what stands out in it.

    Attributes
    ----------
    matrix : (K, K) array
        ``b_iᵀb_j / (‖b_i‖‖b_j‖)`` (Fig. 11; signed, 1 on the diagonal); NaN in the row and column
        of a target that does not move.
    names : K str
    max : float
        Largest absolute off-diagonal entry (the rig's mutual coherence; 0 for K < 2).
    pair : (str, str) or None
        The targets where it occurs.
    duplicates : tuple of (str, str)
        Pairs with coherence 1 (one target is a multiple of the other).
    still : tuple of str
        Targets with a zero delta (left out of ``max``).
    """

    matrix: np.ndarray
    names: tuple[str, ...]
    max: float
    pair: tuple[str, str] | None
    duplicates: tuple[tuple[str, str], ...]
    still: tuple[str, ...]


def mutual_coherence(rig: Rig) -> Coherence:
    """Coherence of every pair of targets, ``b_iᵀb_j / (‖b_i‖‖b_j‖)`` (paper 001 Fig. 11).

    A rig with duplicate targets has coherence 1: reported in ``duplicates``, not an error.
    """
    B = linear_basis(rig)
    norms = np.linalg.norm(B, axis=0)
    moving = norms > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        M = (B.T @ B) / np.outer(norms, norms)
    M[~moving, :] = np.nan
    M[:, ~moving] = np.nan
    np.fill_diagonal(M, np.where(moving, 1.0, np.nan))
    np.clip(M, -1.0, 1.0, out=M)
    K = rig.K
    off = np.abs(M.copy())
    np.fill_diagonal(off, np.nan)
    best, pair = 0.0, None
    if K >= 2 and np.isfinite(off).any():
        i, j = np.unravel_index(np.nanargmax(off), off.shape)
        best, pair = float(off[i, j]), (rig.names[min(i, j)], rig.names[max(i, j)])
    iu, ju = np.nonzero(np.triu(np.nan_to_num(off) >= DUPLICATE, 1))
    dups = tuple((rig.names[a], rig.names[b]) for a, b in zip(iu, ju))
    still = tuple(n for n, m in zip(rig.names, moving) if not m)
    M.flags.writeable = False
    return Coherence(M, rig.names, best, pair, dups, still)


def hoyer_sparsity(codes) -> np.ndarray:
    """Hoyer's sparsity ``(√n − ‖x‖₁/‖x‖₂) / (√n − 1)`` of each row of ``codes`` (T, n):
    1 for one active entry, 0 for all entries equal in size; scale-invariant, so weights and
    PCA coefficients compare. A zero row counts as sparsest (1). Needs n ≥ 2."""
    X = as_array(codes, "codes", (None, None))
    n = X.shape[1]
    if n < 2:
        raise BlendrigError(f"codes must have at least 2 columns for a sparsity; got {n}")
    l1 = np.abs(X).sum(axis=1)
    l2 = np.sqrt((X * X).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(l2 > 0, l1 / l2, 1.0)
    return (np.sqrt(n) - ratio) / (np.sqrt(n) - 1)


def active_fraction(codes, relative: float = 0.05) -> float:
    """Fraction of entries of ``codes`` (T, n) whose size exceeds ``relative`` times the
    largest size in the whole array (Fig. 14's "how many weights are active")."""
    X = np.abs(as_array(codes, "codes", (None, None)))
    if not 0 < relative < 1:
        raise BlendrigError(f"relative must be in (0, 1); got {relative!r}")
    top = X.max() if X.size else 0.0
    return float(np.mean(X > relative * top)) if top > 0 else 0.0


@dataclass(frozen=True, eq=False)
class Encodings:
    """One animation encoded by the rig's weights and by a PCA of the same dimension (Fig. 14).

    Attributes
    ----------
    weights : (T, K) the blendshape encoding
    pca : (T, r) the PCA coefficients of the same faces (r = the rank of the animation, ≤ K)
    sparsity_blendshape, sparsity_pca : float  mean Hoyer sparsity over frames
    active_blendshape, active_pca : float      fraction of entries above 5 % of the largest
    zeros_blendshape, zeros_pca : float        fraction of entries that are zero (below 1e-9 of
                                               the largest): the sense in which a capture's
                                               weights stay sparser than PCA's even where
                                               PCA's energy compaction wins the other measures
    """

    weights: np.ndarray
    pca: np.ndarray
    sparsity_blendshape: float
    sparsity_pca: float
    active_blendshape: float
    active_pca: float
    zeros_blendshape: float = 0.0
    zeros_pca: float = 0.0


def encodings(rig: Rig, weights) -> Encodings:
    """Blendshape and PCA encodings of the faces ``weights`` (T, K) make (paper 001 Fig. 14):
    the PCA is fitted to those faces (through the rig's linear part), with as many components
    as the animation's rank allows (at most K)."""
    W = as_array(weights, "weights", (None, rig.K))
    if len(W) < 2:
        raise BlendrigError(f"weights must hold at least 2 frames to compare encodings; got {len(W)}")
    n = min(rig.K, len(W) - 1)
    model = rig_pca(rig, W)
    model = model.truncated(min(n, model.r))
    from .pca import WeightsPCA

    C = WeightsPCA(rig, model).to_coefficients(W)
    return Encodings(W, C, float(hoyer_sparsity(W).mean()), float(hoyer_sparsity(C).mean())
                     if C.shape[1] >= 2 else 1.0, active_fraction(W), active_fraction(C),
                     1.0 - active_fraction(W, 1e-9), 1.0 - active_fraction(C, 1e-9))
