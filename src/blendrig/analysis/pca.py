"""PCA models of rigs and mesh sequences, and the exact conversion between blendshape weights
and PCA coefficients (paper 001 §7.8 eq. 8; paper 002 eqs. 5–7).

A PCA model is ``f = U c + e0`` (paper 002 eq. 4): ``U`` (3V, r) orthonormal eigenvectors of
the data covariance, ``e0`` the mean face. A blendshape rig is ``f = B w + f0`` (the delta form,
paper 002 eq. 3). Where both span the same space, eq. 8 ``B w + f0 = U c + e0`` gives

    w = (BᵀB)⁻¹Bᵀ(U c + e0 − f0)      c = Uᵀ(B w + f0 − e0)

and the matrices ``(BᵀB)⁻¹BᵀU`` (K, r), ``UᵀB`` (r, K) and the offsets are precomputed
(:class:`WeightsPCA`), so a conversion is one small affine map per frame.

Only the linear part of a rig (its K masked target deltas) takes part: in-betweens and
combination shapes are nonlinear in the weights and have no place in eq. 8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..evaluate import linear_basis
from ..rig import Rig
from ..validate import as_array, readonly

__all__ = ["PCAModel", "fit_pca", "rig_pca", "WeightsPCA"]


@dataclass(frozen=True, eq=False)
class PCAModel:
    """``f = U c + e0`` over faces of V vertices.

    Attributes
    ----------
    mean : (V, 3) array
        The mean face e0.
    components : (r, V, 3) array
        Orthonormal eigenvectors (rows of Uᵀ, each reshaped to a face), largest variance first.
    variances : (r,) array
        Eigenvalues λ_i of the data covariance (variance of each coefficient over the data).
    total_variance : float
        Trace of the data covariance (sum of all eigenvalues, the discarded ones included).
    """

    mean: np.ndarray
    components: np.ndarray
    variances: np.ndarray
    total_variance: float

    @property
    def r(self) -> int:
        return self.components.shape[0]

    @property
    def V(self) -> int:
        return self.mean.shape[0]

    @property
    def U(self) -> np.ndarray:
        """(3V, r) the eigenvectors as columns."""
        return self.components.reshape(self.r, -1).T

    @property
    def explained(self) -> np.ndarray:
        """(r,) cumulative fraction of the total variance explained by the first i+1 components."""
        return np.cumsum(self.variances) / self.total_variance if self.total_variance > 0 else np.ones(self.r)

    def coefficients(self, frames) -> np.ndarray:
        """c = Uᵀ(f − e0): (T, r) coefficients of (T, V, 3) faces (or (r,) of one (V, 3) face)."""
        f = np.asarray(frames, dtype=np.float64)
        one = f.ndim == 2
        f = as_array(f[None] if one else f, "frames", (None, self.V, 3))
        c = (f.reshape(len(f), -1) - self.mean.reshape(-1)) @ self.U
        return c[0] if one else c

    def reconstruct(self, coefficients) -> np.ndarray:
        """f = U c + e0: faces (T, V, 3) of (T, r) coefficients (or one (V, 3) face of (r,))."""
        c = np.asarray(coefficients, dtype=np.float64)
        one = c.ndim == 1
        c = as_array(c[None] if one else c, "coefficients", (None, self.r))
        f = (c @ self.components.reshape(self.r, -1) + self.mean.reshape(-1)).reshape(len(c), self.V, 3)
        return f[0] if one else f

    def truncated(self, r: int) -> "PCAModel":
        """The model with its first ``r`` components."""
        if not (isinstance(r, (int, np.integer)) and 1 <= r <= self.r):
            raise BlendrigError(f"r must be an integer in 1..{self.r}; got {r!r}")
        return PCAModel(self.mean, self.components[:r], self.variances[:r], self.total_variance)


def _n_for(variances: np.ndarray, total: float, n_components, variance) -> int:
    rank = int(np.count_nonzero(variances > max(variances[0], 0) * 1e-12)) if variances.size else 0
    if n_components is not None and variance is not None:
        raise BlendrigError("give n_components or variance, not both")
    if variance is not None:
        v = float(variance)
        if not 0 < v <= 1:
            raise BlendrigError(f"variance must be a fraction in (0, 1]; got {variance!r}")
        cum = np.cumsum(variances) / total if total > 0 else np.ones_like(variances)
        return max(1, min(rank, int(np.searchsorted(cum, v - 1e-12) + 1)))
    if n_components is None:
        return max(rank, 1)
    if not (isinstance(n_components, (int, np.integer)) and n_components >= 1):
        raise BlendrigError(f"n_components must be a positive integer; got {n_components!r}")
    if n_components > len(variances):
        raise BlendrigError(f"n_components={n_components} is more than the data allow: at most "
                            f"{len(variances)} (min(frames - 1, 3 * vertices))")
    return int(n_components)


def fit_pca(frames, n_components: int | None = None, *, variance: float | None = None) -> PCAModel:
    """PCA of a mesh sequence (paper 002 eq. 4), by a thin SVD of the centred frames.

    Parameters
    ----------
    frames : (T, V, 3) array
        At least two frames.
    n_components : int, optional
        Components kept (default: the numerical rank of the centred data).
    variance : float, optional
        Instead: the fewest components that explain this fraction of the variance.

    Returns
    -------
    PCAModel
    """
    X = as_array(frames, "frames", (None, None, 3))
    T, V = X.shape[:2]
    if T < 2:
        raise ShapeError(f"frames must hold at least 2 frames for a PCA; got {T}")
    mean = X.mean(axis=0)
    A = X.reshape(T, -1) - mean.reshape(-1)
    # the thin SVD of the (T, 3V) data: T is the small side for sequences and rigs alike
    _, s, vt = np.linalg.svd(A, full_matrices=False)
    lam = s * s / (T - 1)
    total = float(lam.sum())
    r = _n_for(lam[: T - 1], total, n_components, variance)
    comp = vt[:r].reshape(r, V, 3)
    return PCAModel(readonly(mean), readonly(comp), readonly(lam[:r].copy()), total)


def rig_pca(rig: Rig, weights=None, n_components: int | None = None, *,
            variance: float | None = None) -> PCAModel:
    """PCA model of a rig: of its K target faces and the neutral (the space the targets span,
    so eq. 8 holds exactly for every weight vector), or of the faces ``weights`` (T, K) make.

    Parameters
    ----------
    rig : Rig
    weights : (T, K) array, optional
        An animation evaluated through the rig's linear part as the data.
    n_components, variance : see :func:`fit_pca`
    """
    B = linear_basis(rig)
    f0 = rig.neutral.reshape(-1)
    if weights is None:
        data = np.concatenate([f0[None], f0[None] + B.T])
        return fit_pca(data.reshape(len(data), rig.V, 3), n_components, variance=variance)
    W = as_array(weights, "weights", (None, rig.K))
    T = len(W)
    if T < 2:
        raise ShapeError(f"weights must hold at least 2 frames for a PCA; got {T}")
    # The faces are f = B w + f0, so their covariance is B Σ_w Bᵀ: with B = QR (thin), the PCA
    # is Q times the SVD of the centred weights through R, never forming the (T, 3V) faces.
    wbar = W.mean(axis=0)
    Q, R = np.linalg.qr(B)
    _, s, vt = np.linalg.svd((W - wbar) @ R.T, full_matrices=False)
    lam = s * s / (T - 1)
    r = _n_for(lam[: T - 1], float(lam.sum()), n_components, variance)
    comp = (Q @ vt[:r].T).T.reshape(r, rig.V, 3)
    mean = (B @ wbar + f0).reshape(rig.V, 3)
    return PCAModel(readonly(mean), readonly(comp), readonly(lam[:r].copy()), float(lam.sum()))


class WeightsPCA:
    """Exact, precomputed conversion between a rig's weights and a PCA model's coefficients
    (paper 001 eq. 8; paper 002 eqs. 6, 7).

    ``to_coefficients(w) = (UᵀB) w + Uᵀ(f0 − e0)`` and
    ``to_weights(c) = (B⁺U) c + B⁺(e0 − f0)``, with ``B⁺ = (BᵀB)⁻¹Bᵀ`` (a pseudo-inverse, so a
    rig with dependent targets, e.g. duplicates, gets the minimum-norm weights). The round trip
    w → c → w is exact when the model spans the rig's targets (:func:`rig_pca` of the rig) and
    the targets are independent; c → w → c is exact when the model lies in their span.

    Parameters
    ----------
    rig : Rig
    model : PCAModel, optional
        Default :func:`rig_pca` of ``rig``.

    Attributes
    ----------
    to_c : (K, r) array   (UᵀB)ᵀ, so coefficients are ``w @ to_c + c0``
    c0 : (r,) array
    to_w : (r, K) array   (B⁺U)ᵀ, so weights are ``c @ to_w + w0``
    w0 : (K,) array
    residual : float
        Largest distance (rig units) of a target delta from the model's span: 0 when the
        model spans the rig.
    """

    def __init__(self, rig: Rig, model: PCAModel | None = None):
        B = linear_basis(rig)
        model = rig_pca(rig) if model is None else model
        if not isinstance(model, PCAModel):
            raise BlendrigError(f"model must be a PCAModel; got {type(model).__name__}")
        if model.V != rig.V:
            raise ShapeError(f"model has {model.V} vertices; the rig has {rig.V}")
        U = model.U
        d = rig.neutral.reshape(-1) - model.mean.reshape(-1)  # f0 − e0
        pinv = np.linalg.pinv(B, rcond=1e-10)  # (K, 3V)
        self.to_c = readonly((U.T @ B).T.copy())
        self.c0 = readonly(U.T @ d)
        self.to_w = readonly((pinv @ U).T.copy())
        self.w0 = readonly(-(pinv @ d))
        off = B - U @ (U.T @ B)
        self.residual = float(np.sqrt((off.reshape(rig.V, 3, rig.K) ** 2).sum(axis=1)).max()) if rig.K else 0.0
        self.K, self.r = rig.K, model.r

    def to_coefficients(self, weights) -> np.ndarray:
        """(T, r) PCA coefficients of (T, K) weights (or (r,) of (K,))."""
        w = np.asarray(weights, dtype=np.float64)
        as_array(w, "weights", (self.K,) if w.ndim == 1 else (None, self.K))
        return w @ self.to_c + self.c0

    def to_weights(self, coefficients) -> np.ndarray:
        """(T, K) weights of (T, r) coefficients (or (K,) of (r,))."""
        c = np.asarray(coefficients, dtype=np.float64)
        as_array(c, "coefficients", (self.r,) if c.ndim == 1 else (None, self.r))
        return c @ self.to_w + self.w0
