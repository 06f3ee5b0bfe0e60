"""The "probability" and norm of an expression under a PCA model (paper 001 §7.9), and the
outlier frames of a tracked sequence it flags.

The face norm is ``‖f‖²_B = f̄ᵀC⁻¹f̄ = cᵀΛ⁻¹c`` (§7.9) with f̄ the face minus the mean. A model
fitted to finitely many faces has a singular C (rank r < 3V), so C is regularized:
``C_ε = U Λ Uᵀ + ε I``, whose inverse is ``U (Λ + ε)⁻¹ Uᵀ + (I − U Uᵀ)/ε``; a face off the model's
span pays its residual ``‖f̄ − U c‖² / ε``.

The high-dimension caveat of §7.9 (Fig. 17): in r dimensions the Gaussian's mass lies far from
its mode. A typical face drawn from the model has a squared norm near r (a χ² variable with r
degrees of freedom), not near 0, so "close to the mean" is not what "probable" means here and
the MAP face (the mean) is an atypical one. Outliers are therefore judged against the χ²
distribution of the norm, not against a small distance from the mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from .pca import PCAModel

__all__ = ["expression_norm", "log_density", "outlier_frames", "Outliers", "outside_unit_sphere",
           "chi2_sf", "chi2_isf"]


def chi2_sf(x, dof):
    """P(χ²_dof > x), by the regularized incomplete gamma function (scipy.special: importing
    scipy.stats would cost seconds)."""
    from scipy.special import gammaincc

    return gammaincc(np.asarray(dof, np.float64) / 2.0, np.asarray(x, np.float64) / 2.0)


def chi2_isf(p, dof):
    """The x with P(χ²_dof > x) = p."""
    from scipy.special import gammainccinv

    return 2.0 * gammainccinv(np.asarray(dof, np.float64) / 2.0, np.asarray(p, np.float64))


def _epsilon(model: PCAModel, regularization: float) -> float:
    try:
        reg = float(regularization)
    except (TypeError, ValueError):
        reg = float("nan")
    if not (reg > 0 and np.isfinite(reg)):
        raise BlendrigError(f"regularization must be a positive number; got {regularization!r}")
    scale = float(model.variances[0]) if model.r and model.variances[0] > 0 else 1.0
    return reg * scale


def expression_norm(model: PCAModel, frames, *, regularization: float = 1e-3) -> np.ndarray:
    """Squared face norm ``f̄ᵀ C_ε⁻¹ f̄`` of each frame (paper 001 §7.9).

    Parameters
    ----------
    model : PCAModel
    frames : (T, V, 3) or (V, 3) array
    regularization : float
        ε of ``C_ε = UΛUᵀ + εI`` as a fraction of the largest eigenvalue λ_1 (> 0).

    Returns
    -------
    (T,) array (a float for one frame)

    Notes
    -----
    In high dimensions a typical face has a squared norm near r (the χ² mean), the mode (the
    mean face) is atypical: see the module docstring and :func:`outside_unit_sphere`.
    """
    if not isinstance(model, PCAModel):
        raise BlendrigError(f"model must be a PCAModel; got {type(model).__name__}")
    eps = _epsilon(model, regularization)
    f = np.asarray(frames, dtype=np.float64)
    one = f.ndim == 2
    c = model.coefficients(f[None] if one else f)
    fbar = (f[None] if one else f).reshape(len(c), -1) - model.mean.reshape(-1)
    resid = np.maximum((fbar * fbar).sum(axis=1) - (c * c).sum(axis=1), 0.0)
    norm = (c * c / (model.variances + eps)).sum(axis=1) + resid / eps
    return float(norm[0]) if one else norm


def log_density(model: PCAModel, frames, *, regularization: float = 1e-3) -> np.ndarray:
    """Log of the Gaussian density of each frame within the model's span:
    ``−½ cᵀ(Λ+ε)⁻¹c − ½ Σ log 2π(λ_i+ε)`` minus ``½ residual/ε`` off it (the density of §7.9,
    with its normalization; relative values are what matter)."""
    norm = np.atleast_1d(expression_norm(model, frames, regularization=regularization))
    eps = _epsilon(model, regularization)
    out = -0.5 * norm - 0.5 * float(np.log(2 * np.pi * (model.variances + eps)).sum())
    return float(out[0]) if np.ndim(frames) == 2 else out


def outside_unit_sphere(dimensions) -> np.ndarray:
    """Probability that a unit-variance Gaussian sample in d dimensions lies outside the unit
    hypersphere (paper 001 Fig. 17): ``P(χ²_d > 1)``."""
    d = np.asarray(dimensions)
    if d.size == 0 or np.any(d < 1) or np.any(d != np.round(d)):
        raise BlendrigError(f"dimensions must be positive integers; got {dimensions!r}")
    return chi2_sf(1.0, d)


@dataclass(frozen=True)
class Outliers:
    """Frames whose squared norm is improbable under the model.

    Attributes
    ----------
    norms : (T,) squared face norms
    threshold : float   the χ²_r quantile the norms were compared with
    frames : (n,) int   indices of the outliers, largest norm first
    dof : int           degrees of freedom (the model's r)
    """

    norms: np.ndarray
    threshold: float
    frames: np.ndarray
    dof: int


def outlier_frames(model: PCAModel, frames, *, p: float = 1e-3, regularization: float = 1e-3,
                   threshold: float | None = None) -> Outliers:
    """Frames of a tracked sequence that the model finds improbable (paper 001 §7.9).

    A frame is an outlier when its squared norm exceeds the (1 − p) quantile of χ² with r
    degrees of freedom, the distribution of the norm of a typical frame (not "far from the
    mean": in r dimensions a typical face is at squared distance ≈ r, see the module notes).

    Parameters
    ----------
    model : PCAModel
    frames : (T, V, 3) array
    p : float
        False-alarm probability per frame for a frame the model explains (0 < p < 1).
    regularization : float
        See :func:`expression_norm`.
    threshold : float, optional
        A squared-norm threshold of your own instead of the χ² quantile.
    """
    if threshold is None:
        if not (isinstance(p, (int, float)) and 0 < p < 1):
            raise BlendrigError(f"p must be a probability in (0, 1); got {p!r}")
        threshold = float(chi2_isf(p, model.r))
    elif not (np.isfinite(threshold) and threshold > 0):
        raise BlendrigError(f"threshold must be a positive number; got {threshold!r}")
    norms = np.atleast_1d(expression_norm(model, frames, regularization=regularization))
    idx = np.flatnonzero(norms > threshold)
    idx = idx[np.argsort(-norms[idx], kind="stable")]
    return Outliers(norms, float(threshold), idx, model.r)
