"""A learned prior on the weights for direct manipulation (paper 001 §5.5, §7.9; paper 002).

Least surprise ([LA10], :class:`~blendrig.solve.manipulate.Manipulator`) pulls a drag toward the
pose it started from. Anjyo, Todo & Lewis 2012 [ATJ12] and Lau et al. 2009 [LCXS09] learn the
regularizer from captured motion instead: a Gaussian on the weights, N(μ, Σ), whose mean and
covariance are a take's. The MAP of the pins (Gaussian pin noise) under it is

    minimize  Σ_p |b0_p + D_p w − y_p|²  +  l2 s (w − μ)ᵀ Σ⁻¹ (w − μ)     subject to  lo ≤ w ≤ hi,

a box QP with ``G = D_Pᵀ D_P + l2 s Σ⁻¹`` and ``g = D_Pᵀ (y − b0_P) + l2 s Σ⁻¹ μ`` (closed form
without the box); ``s`` is the mean of Σ's diagonal, so the prior is unit-free and ``l2`` means
what it means for least surprise. A dragged point then moves the sliders that move with it in the
take (a smile's corners together, a jaw with the lips) instead of the fewest.

:meth:`WeightPrior.from_pca` is the PCA model's MAP ([LCXS09]; paper 002 eq. 4–7): the face PCA
of the take (:func:`blendrig.analysis.pca.rig_pca`) keeps r components with variances λ; through
the exact weight ↔ coefficient map (:class:`~blendrig.analysis.pca.WeightsPCA`, paper 001 §7.8)
the coefficients' N(0, Λ) is a Gaussian on the weights of rank r, so the same QP gives the MAP
of the PCA model within the sliders' limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..validate import as_array, readonly

__all__ = ["WeightPrior"]

#: Shrinkage of the covariance toward its mean variance (keeps Σ⁻¹ finite for sliders the take
#: never moves, and the prior from over-trusting a short take).
SHRINK = 0.02


@dataclass(frozen=True, eq=False)
class WeightPrior:
    """A Gaussian N(mean, covariance) on a rig's K weights.

    Attributes
    ----------
    mean : (K,) array
    covariance : (K, K) array
        Symmetric positive definite (shrunk).
    names : tuple of str or None
        The targets the weights belong to (checked against a rig when given).
    source : str
        What it was learned from (shown by the viewer).
    """

    mean: np.ndarray
    covariance: np.ndarray
    names: tuple | None = None
    source: str = "take"

    def __post_init__(self):
        mean = as_array(self.mean, "mean", (None,), copy=True)
        K = mean.shape[0]
        cov = as_array(self.covariance, "covariance", (K, K), copy=True)
        cov = 0.5 * (cov + cov.T)
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise BlendrigError("covariance must be symmetric positive definite") from None
        if self.names is not None and len(self.names) != K:
            raise ShapeError(f"names must have {K} entries (one per weight); got {len(self.names)}")
        object.__setattr__(self, "mean", readonly(mean))
        object.__setattr__(self, "covariance", readonly(cov))
        object.__setattr__(self, "names", None if self.names is None else tuple(self.names))

    @property
    def K(self) -> int:
        return self.mean.shape[0]

    @property
    def precision(self) -> np.ndarray:
        """``s Σ⁻¹`` (K, K), s the mean variance: the unit-free quadratic of the prior."""
        s = float(np.trace(self.covariance)) / self.K
        return s * np.linalg.inv(self.covariance)

    @classmethod
    def from_weights(cls, weights, names=None, *, shrink: float = SHRINK, source: str = "take") -> "WeightPrior":
        """The mean and (shrunk) covariance of weights (T, K), T >= 2."""
        W = as_array(weights, "weights", (None, None))
        if W.shape[0] < 2:
            raise ShapeError(f"weights must hold at least 2 frames to learn a prior; got {W.shape[0]}")
        if not np.all(np.isfinite(W)):
            raise BlendrigError("weights must be finite to learn a prior (NaN or inf found)")
        if not (0 < shrink <= 1):
            raise BlendrigError(f"shrink must be in (0, 1]; got {shrink!r}")
        cov = np.cov(W, rowvar=False).reshape(W.shape[1], W.shape[1])
        return cls(W.mean(axis=0), _shrunk(cov, shrink), names, source)

    @classmethod
    def from_take(cls, take, rig=None, *, shrink: float = SHRINK) -> "WeightPrior":
        """The prior of a take (an :class:`blendrig.Animation`), mapped onto ``rig``'s targets by
        name when given (:func:`blendrig.map_to_rig`)."""
        if not (hasattr(take, "weights") and hasattr(take, "names")):
            raise BlendrigError(f"take must be an Animation (blendrig.load_weights); got {type(take).__name__}")
        if rig is not None:
            from ..animation.mapping import map_to_rig

            take = map_to_rig(take, rig)
        return cls.from_weights(take.weights, take.names, shrink=shrink)

    @classmethod
    def from_pca(cls, rig, weights, n_components: int, *, shrink: float = SHRINK) -> "WeightPrior":
        """The PCA model's Gaussian ([LCXS09]): the face PCA of ``weights`` (T, K) on ``rig``
        with ``n_components`` kept, as a Gaussian on the weights (see the module text)."""
        from ..analysis.pca import WeightsPCA, rig_pca

        model = rig_pca(rig, weights, n_components)
        conv = WeightsPCA(rig, model)
        mean = conv.to_weights(np.zeros(model.r))
        Wc = conv.to_weights(np.eye(model.r)) - mean  # (r, K): each component's weight change
        cov = Wc.T @ (model.variances[:, None] * Wc)
        return cls(mean, _shrunk(cov, shrink), tuple(rig.names), f"PCA of the take, {model.r} components")

    def check(self, rig) -> None:
        """Fail unless this prior is for ``rig``'s targets."""
        if self.K != rig.K:
            raise ShapeError(f"prior is for {self.K} weights; the rig has {rig.K} targets")
        if self.names is not None and tuple(self.names) != tuple(rig.names):
            raise BlendrigError("prior's target names differ from the rig's (learn it with "
                                "WeightPrior.from_take(take, rig) to map the take onto the rig)")

    def log_density(self, weights) -> np.ndarray:
        """Unnormalized log density −½ (w − μ)ᵀ Σ⁻¹ (w − μ) of weights (T, K) or (K,)."""
        w = np.asarray(weights, dtype=np.float64)
        d = w - self.mean
        return -0.5 * np.einsum("...k,kl,...l->...", d, np.linalg.inv(self.covariance), d)


def _shrunk(cov, shrink) -> np.ndarray:
    K = cov.shape[0]
    level = max(float(np.trace(cov)) / K, 1e-12)
    return (1 - shrink) * cov + shrink * level * np.eye(K)
