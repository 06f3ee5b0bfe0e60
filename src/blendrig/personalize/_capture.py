"""The capture's coefficients on the template's targets, and a report of their degenerate
columns (private; re-exported by :mod:`blendrig.personalize`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..validate import as_array
from ..errors import BlendrigError, ShapeError
from ..rig import Rig

# A column whose |w| never exceeds this is "never used".
USED_TOL = 1e-6


@dataclass(frozen=True)
class ColumnsResult:
    """Degenerate columns of the weights: identical pairs, near-collinear pairs, unused ones."""

    duplicates: tuple[tuple[str, str], ...]
    collinear: tuple[tuple[str, str, float], ...]
    unused: tuple[str, ...]

    def as_dict(self) -> dict:
        return {"duplicates": [list(p) for p in self.duplicates],
                "collinear": [{"a": a, "b": b, "r": r} for a, b, r in self.collinear],
                "unused": list(self.unused)}


def column_report(weights, names, *, threshold: float = 0.99) -> ColumnsResult:
    """Report identical, near-collinear (|corr| > ``threshold``) and never-used weight columns.

    Parameters
    ----------
    weights : (T, K) array
    names : K str
    """
    W = as_array(weights, "weights", (None, len(names)))
    used = np.abs(W).max(axis=0) > USED_TOL if len(W) else np.zeros(len(names), bool)
    unused = tuple(n for n, u in zip(names, used) if not u)
    idx = np.flatnonzero(used)
    dup, col = [], []
    if len(idx) > 1:
        Wu = W[:, idx]
        Z = Wu - Wu.mean(axis=0)
        sd = np.sqrt(np.einsum("ij,ij->j", Z, Z))
        C = (Z.T @ Z) / np.maximum(np.outer(sd, sd), 1e-300)
        # identical within 1e-9 everywhere (what np.allclose(rtol=0, atol=1e-9) tests), one
        # vectorized column comparison per column instead of one call per pair
        same = np.zeros((len(idx), len(idx)), bool)
        for a in range(len(idx) - 1):
            same[a, a + 1:] = np.abs(Wu[:, a + 1:] - Wu[:, a:a + 1]).max(axis=0) <= 1e-9
        for a, b in zip(*np.triu_indices(len(idx), 1)):
            na, nb = names[idx[a]], names[idx[b]]
            if same[a, b]:
                dup.append((na, nb))
            elif abs(C[a, b]) > threshold and sd[a] > 0 and sd[b] > 0:
                col.append((na, nb, round(float(C[a, b]), 6)))
    return ColumnsResult(tuple(dup), tuple(col), unused)


def capture_weights(template: Rig, weights, names=None) -> np.ndarray:
    """The capture's coefficients as (T, K) columns of ``template`` (see :func:`map_capture`)."""
    return map_capture(template, weights, names)[0]


def map_capture(template: Rig, weights, names=None) -> tuple[np.ndarray, tuple[str, ...]]:
    """The capture's coefficients as (T, K) columns of ``template``, and the dropped channels.

    With ``names`` (the capture's channel names, any convention) the channels are matched with
    :func:`blendrig.names.map_names` (a whole channel feeds both halves of a split target). A
    known ARKit channel the template lacks (ICT has no ``tongueOut``) is dropped and returned;
    a name that is neither a template target nor an ARKit channel is an error. Without names
    the columns must be the template's targets, in order.
    """
    W = np.asarray(weights, dtype=np.float64)
    if W.ndim != 2:
        raise ShapeError(f"weights must have shape (T, K); got {W.shape}")
    dropped: tuple[str, ...] = ()
    if names is None:
        if W.shape[1] != template.K:
            raise ShapeError(f"weights must have shape (T, {template.K}) (one column per template "
                             f"target) or come with their names; got {W.shape}")
        out = W
    else:
        names = tuple(str(n) for n in names)
        if len(names) != W.shape[1]:
            raise ShapeError(f"weights have {W.shape[1]} columns but {len(names)} names")
        from ..names import canonical, map_names, split_half

        mapping = map_names(names, template.names)
        unknown = [n for n in mapping.unmatched_source if canonical(n) is None and split_half(n) is None]
        if unknown:
            raise BlendrigError(
                f"capture weights have {len(unknown)} channel(s) with unknown names that match no "
                f"template target: {', '.join(unknown[:10])} (the template's targets: "
                f"{', '.join(template.names[:6])}, ...)")
        dropped = tuple(mapping.unmatched_source)
        out = mapping.apply(W)
    if not np.isfinite(out).all():
        raise ShapeError("weights contain NaN or inf values; all values must be finite")
    return np.ascontiguousarray(out), dropped
