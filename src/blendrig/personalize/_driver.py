"""A driver for an added target: its weight as a function of the device's coefficients.

A shape the template lacks usually shows up in combination (the planted mouth shape of the
experiment is active with ``w_jawOpen · w_mouthFunnel``; FACS correctives are products of two
weights), so a driver is ``y ≈ b + Σ_k l_k w_k + Σ_(a,b) c_ab w_a w_b``: every linear term, and
the few channel products that explain what the linear terms leave. The products are chosen by
orthogonal matching pursuit over all pairs of used channels (squares included): each round
takes the product whose part outside the span of ``[1 | W]`` and of the products already taken
correlates most with what is left of ``y``, until one explains less than ``min_gain`` of it.

Augmentation uses the linear part ``b + l·w`` to move what the device's targets can express
into the neutral and their deltas (see :func:`blendrig.personalize.augment`); retargeting uses the
whole driver to set an added target's weight from another performer's coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError

__all__ = ["DriverPolynomial", "fit_driver", "MAX_PAIRS", "MIN_GAIN"]

# Products a driver may take, and the least share of the remaining variance one must explain.
MAX_PAIRS = 6
MIN_GAIN = 0.01
# Ridge on the linear terms, in virtual frames (see fit_driver).
RIDGE = 1.0


@dataclass(frozen=True)
class DriverPolynomial:
    """A fitted driver over channel indices (it becomes a :class:`blendrig.rig.Driver`, over
    target names, on the rig): ``y ≈ bias + W @ linear + Σ c · W[:, a] · W[:, b]`` over
    ``pairs = ((a, b, c), ...)``."""

    bias: float
    linear: np.ndarray
    pairs: tuple

    def __call__(self, W: np.ndarray) -> np.ndarray:
        y = self.bias + W @ self.linear
        for a, b, c in self.pairs:
            y = y + c * W[:, a] * W[:, b]
        return y

    def affine(self, W: np.ndarray) -> np.ndarray:
        """The bias and linear terms alone (what the device's targets can express)."""
        return self.bias + W @ self.linear


def _span(X: np.ndarray) -> np.ndarray:
    """An orthonormal basis (n, r) of the columns of X (rank by the eigenvalues of XᵀX; X is
    tall and skinny, so this costs two thin products instead of an SVD of X)."""
    e, V = np.linalg.eigh(X.T @ X)
    keep = e > max(float(e.max()), 1e-300) * 1e-12
    U = X @ (V[:, keep] / np.sqrt(e[keep]))
    # one re-orthonormalization pass restores what squaring the condition number cost
    e2, V2 = np.linalg.eigh(U.T @ U)
    return U @ (V2 / np.sqrt(np.maximum(e2, 1e-300)))


def fit_driver(W, y, *, max_pairs: int = MAX_PAIRS, min_gain: float = MIN_GAIN,
               ridge: float = RIDGE, pairs=None) -> DriverPolynomial:
    """Fit ``y`` (n,) on the device coefficients ``W`` (n, K) and chosen channel products.

    Parameters
    ----------
    W : (n, K) array   the device's coefficients on the fitting frames
    y : (n,) array     the added target's weights on the same frames
    max_pairs : most products taken
    min_gain : stop when the best product explains less than this share of the variance the
               linear terms leave
    ridge : ridge on the linear terms (centred), in virtual frames; the bias and the products
            are free. A channel that moves over the session costs next to nothing, but what the
            session cannot tell apart — the difference of two channels that always move
            together, like Live Link's eyeLookUp_L and _R — stays near 0 instead of taking two
            large opposite coefficients
    pairs : the products to use, as (a, b) column pairs (no selection), e.g. a driver's own
            ``pairs`` refitted to new weights
    """
    W = np.asarray(W, np.float64)
    y = np.asarray(y, np.float64)
    if W.ndim != 2:
        raise BlendrigError(f"W must have shape (n, K); got {W.shape}")
    if y.shape != (W.shape[0],):
        raise BlendrigError(f"y must have shape ({W.shape[0]},); got {y.shape}")
    if not (np.isfinite(W).all() and np.isfinite(y).all()):
        raise BlendrigError("W and y must be finite")
    if int(max_pairs) != max_pairs or max_pairs < 0:
        raise BlendrigError(f"max_pairs must be an integer >= 0; got {max_pairs!r}")
    n, K = W.shape
    if pairs is not None:
        chosen = [(int(a), int(b)) for a, b, *_ in pairs]
        if any(not (0 <= a < K and 0 <= b < K) for a, b in chosen):
            raise BlendrigError(f"pairs must index the {K} columns of W; got {chosen}")
        return _solve(W, y, chosen, ridge)
    Q = _span(np.hstack([np.ones((n, 1)), W]))
    r = y - Q @ (Q.T @ y)
    left = float(r @ r)
    used = np.flatnonzero(W.std(axis=0) > 0)
    cand = [(int(a), int(b)) for i, a in enumerate(used) for b in used[i:]]
    chosen: list[tuple[int, int]] = []
    yc = y - y.mean()
    if cand and max_pairs and left > 1e-12 * float(yc @ yc):
        # P (pairs, n), never changed: with every q orthogonal to [1 | W] and to the earlier q,
        # p's part outside the span has q·p⊥ = q·p, so each round is two products with P and
        # the squared norms of those parts drop by (q·p)²
        # float32: P only ranks the candidates (its rounding, ~1e-7 of a column, stays far
        # below the thresholds); the fit below uses the exact products
        Wt = np.ascontiguousarray(W.T, np.float32)
        P = Wt[[a for a, _ in cand]] * Wt[[b for _, b in cand]]
        full = np.einsum("ij,ij->i", P, P, dtype=np.float64)
        QP = (P @ Q.astype(np.float32)).astype(np.float64)
        nrm = full - np.einsum("ij,ij->i", QP, QP)
        basis: list[np.ndarray] = []
        for _ in range(int(max_pairs)):
            ok = nrm > 1e-5 * full
            if not ok.any():
                break
            score = np.where(ok, (P @ r.astype(np.float32)).astype(np.float64) ** 2 / np.where(ok, nrm, 1.0), 0.0)
            j = int(np.argmax(score))
            if score[j] < min_gain * left:
                break
            chosen.append(cand[j])
            q = W[:, cand[j][0]] * W[:, cand[j][1]]
            q -= Q @ (Q.T @ q)
            for b_ in basis:
                q -= b_ * (b_ @ q)
            q /= np.linalg.norm(q)
            basis.append(q)
            r = r - q * (q @ r)
            nrm = nrm - (P @ q.astype(np.float32)).astype(np.float64) ** 2
            nrm[j] = 0.0
    return _solve(W, y, chosen, ridge)


def _solve(W: np.ndarray, y: np.ndarray, chosen: list, ridge: float) -> DriverPolynomial:
    """The driver's coefficients for the products ``chosen`` (ridge on the linear terms)."""
    K = W.shape[1]
    X = np.hstack([W] + [(W[:, a] * W[:, b])[:, None] for a, b in chosen])
    mean = X.mean(axis=0)
    Xc = X - mean
    G = Xc.T @ Xc
    reg = np.zeros(len(G))
    reg[:K] = ridge
    G[np.diag_indices_from(G)] += np.maximum(reg, 1e-12 * max(float(np.trace(G)) / len(G), 1e-300))
    c = np.linalg.solve(G, Xc.T @ (y - y.mean()))
    c = np.concatenate([[y.mean() - mean @ c], c])
    return DriverPolynomial(float(c[0]), c[1:K + 1].copy(), tuple((a, b, float(v)) for (a, b), v in zip(chosen, c[K + 1:])))
