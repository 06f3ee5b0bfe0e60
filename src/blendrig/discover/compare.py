"""SPLOCS against PCA and ICA (paper 001 §7.7, §8.3): reconstruction error, locality, the match
of each component to known targets, and heat-map images of the components."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, MissingDependencyError
from ..validate import as_array
from .geodesic import Geodesics

__all__ = ["Basis", "pca_basis", "ica_basis", "locality", "reconstruction_rmse", "best_matches",
           "component_sheet", "compare"]


@dataclass(frozen=True, eq=False)
class Basis:
    """Components (K, V, 3) and their weights (T, K) over a rest face (V, 3), by ``method``."""

    method: str
    components: np.ndarray
    weights: np.ndarray
    rest: np.ndarray


def pca_basis(frames, n_components: int, *, rest=None) -> Basis:
    """The first K principal components of the frames' displacements from ``rest`` (default
    the mean), scaled by their standard deviations."""
    X0 = as_array(frames, "frames", (None, None, 3))
    T, V = X0.shape[:2]
    rest = X0.mean(axis=0) if rest is None else as_array(rest, "rest", (V, 3))
    X = (X0 - rest).reshape(T, -1)
    # the SVD through the (T, T) Gram matrix: T frames are far fewer than 3V coordinates
    lam, vec = np.linalg.eigh(X @ X.T)
    order = np.argsort(lam)[::-1]
    lam, vec = np.maximum(lam[order], 0.0), vec[:, order]
    s = np.sqrt(lam)
    K = min(n_components, int(np.count_nonzero(s > s[0] * 1e-9)) if s.size and s[0] > 0 else 0)
    vt = (vec[:, :K].T @ X) / s[:K, None]
    sd = s[:K] / np.sqrt(max(T - 1, 1))
    comp = (vt[:K] * sd[:, None]).reshape(K, V, 3)
    W = X @ vt[:K].T / np.where(sd > 0, sd, 1.0)
    return Basis("pca", comp, W, rest)


def ica_basis(frames, n_components: int, *, rest=None, seed: int = 0) -> Basis:
    """Independent components (scikit-learn's FastICA, as in [CFP03] of paper 001 §7.7) of the
    displacements: the mixing matrix's columns as components."""
    try:
        from sklearn.decomposition import FastICA
    except ImportError:
        raise MissingDependencyError("scikit-learn", "analysis") from None
    X0 = as_array(frames, "frames", (None, None, 3))
    T, V = X0.shape[:2]
    rest = X0.mean(axis=0) if rest is None else as_array(rest, "rest", (V, 3))
    X = (X0 - rest).reshape(T, -1)
    K = min(n_components, T - 1)
    ica = FastICA(n_components=K, random_state=seed, whiten="unit-variance", max_iter=400, tol=1e-3)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # convergence notes: the comparison reports the error anyway
        S = ica.fit_transform(X)
    comp = ica.mixing_.T.reshape(K, V, 3)
    mean = ica.mean_.reshape(V, 3)
    return Basis("ica", comp, S, rest + mean)


def reconstruction_rmse(basis: Basis, frames) -> float:
    """RMSE (frames' units) of ``rest + weights @ components`` against the frames, over all
    frames and vertices."""
    X0 = as_array(frames, "frames", (None, None, 3))
    K, V = basis.components.shape[:2]
    rec = basis.rest + (basis.weights @ basis.components.reshape(K, -1)).reshape(-1, V, 3)
    e = X0 - rec
    return float(np.sqrt((e * e).sum(axis=2).mean()))


def locality(components, faces, rest, radius: float, *, geodesic: str = "heat") -> np.ndarray:
    """(K,) fraction of each component's energy Σ‖c_i‖² within geodesic ``radius`` of its
    largest displacement (1: fully local; a global PCA mode is far below; 0 for a zero one)."""
    C = np.asarray(components, np.float64)
    mag2 = (C * C).sum(axis=2)
    centers = mag2.argmax(axis=1)
    d = Geodesics(rest, faces, geodesic)(centers, limit=radius)
    tot = mag2.sum(axis=1)
    inside = np.where(d <= radius, mag2, 0.0).sum(axis=1)
    return np.where(tot > 0, inside / np.where(tot > 0, tot, 1.0), 0.0)


def best_matches(components, deltas, names) -> list[dict]:
    """For each component, the known target whose per-vertex displacement profile
    (‖d_i‖ over vertices) is most like the component's (cosine similarity of the profiles)."""
    a = np.sqrt((np.asarray(components) ** 2).sum(axis=2))
    b = np.sqrt((np.asarray(deltas) ** 2).sum(axis=2))
    an = np.linalg.norm(a, axis=1)
    bn = np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        S = (a @ b.T) / np.outer(an, bn)
    S = np.nan_to_num(S)
    j = S.argmax(axis=1)
    return [{"component": k, "target": names[j[k]], "similarity": float(S[k, j[k]])} for k in range(len(a))]


def component_sheet(basis: Basis, faces, path, *, n: int = 12, units: str | None = None) -> Path:
    """A contact sheet of the first ``n`` components as heat maps of ‖c_i‖ on the rest face."""
    from ..render import render_grid

    C = basis.components[:n]
    mag = np.sqrt((C * C).sum(axis=2))
    mag = mag / np.where(mag.max(axis=1, keepdims=True) > 0, mag.max(axis=1, keepdims=True), 1.0)
    frames = np.repeat(basis.rest[None], len(C), axis=0)
    render_grid(frames, faces, colors=list(mag), titles=[f"{basis.method} {k}" for k in range(len(C))],
                vmin=0.0, vmax=1.0, colorbar_label="relative displacement", tile_size=(200, 220),
                path=path)
    return Path(path)


def compare(frames, faces, splocs_result, *, radius: float | None = None, seed: int = 0) -> list[dict]:
    """Rows ``{method, components, rmse, locality_mean, locality_min}`` for SPLOCS (the given
    result), PCA and ICA with as many components; locality within ``radius`` (default the
    result's d_max)."""
    from .splocs import Splocs

    if not isinstance(splocs_result, Splocs):
        raise BlendrigError(f"splocs_result must be a Splocs; got {type(splocs_result).__name__}")
    K = splocs_result.components.shape[0]
    r = splocs_result.d_max if radius is None else float(radius)
    bases = [Basis("splocs", np.asarray(splocs_result.components), np.asarray(splocs_result.weights),
                   np.asarray(splocs_result.rest)),
             pca_basis(frames, K, rest=None), ica_basis(frames, K, seed=seed)]
    rows = []
    for b in bases:
        loc = locality(b.components, faces, splocs_result.rest, r)
        rows.append({"method": b.method, "components": int(b.components.shape[0]),
                     "rmse": reconstruction_rmse(b, frames), "locality_mean": float(loc.mean()),
                     "locality_min": float(loc.min()), "basis": b})
    return rows
