"""What ``blendrig analyze`` measures of a rig's parameterization (paper 001 §7): mutual
coherence (Fig. 11), sparsity of blendshape vs PCA encodings of an animation (Fig. 14), the face
norm of each frame with its outliers (§7.9), and compression curves (§7.10). The page is
:func:`blendrig.report.rig.write_rig_report`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..rig import Rig
from .coherence import Coherence, Encodings, encodings, mutual_coherence
from .compress import METHODS, compression_curve, face_size

__all__ = ["RigAnalysis", "analyze_rig", "CURVE_FRACTIONS"]

#: Tolerances of the compression curves, as fractions of the face size.
CURVE_FRACTIONS = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


@dataclass(frozen=True, eq=False)
class RigAnalysis:
    """What :func:`analyze_rig` measured (None where it needs an animation that was not given)."""

    coherence: Coherence
    encodings: Encodings | None
    norms: np.ndarray | None
    outliers: np.ndarray | None
    norm_threshold: float | None
    curves: dict = field(default_factory=dict)
    units: str | None = None


def analyze_rig(rig: Rig, weights=None, *, curves: bool = True) -> RigAnalysis:
    """Coherence of ``rig``; with ``weights`` (T, K) also the encodings and the frame norms;
    with ``curves`` the compression curves of every method at :data:`CURVE_FRACTIONS`."""
    from .pca import WeightsPCA, rig_pca
    from .probability import chi2_isf

    coh = mutual_coherence(rig)
    enc = norms = out = thr = None
    if weights is not None:
        enc = encodings(rig, weights)
        W = np.asarray(weights, np.float64)
        model = rig_pca(rig, W)
        # the norm cᵀΛ⁻¹c of each frame under the PCA of the animation itself (§7.9; the frames
        # lie in the model's span, so this is probability.expression_norm without faces): the
        # frames the rest of the take makes improbable stand out against χ² with r dof
        C = WeightsPCA(rig, model).to_coefficients(W)
        eps = 1e-3 * float(model.variances[0]) if model.r else 1.0
        norms = (C * C / (model.variances + eps)).sum(axis=1)
        thr = float(chi2_isf(1e-3, model.r))
        out = np.flatnonzero(norms > thr)
    cur = {}
    if curves and rig.K:
        size = face_size(rig)
        tols = [f * size for f in CURVE_FRACTIONS]
        cur = {m: compression_curve(rig, m, tols) for m in METHODS}
    return RigAnalysis(coh, enc, norms, out, thr, cur, rig.units)
