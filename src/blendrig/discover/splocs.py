"""Blendshape discovery: sparse localized deformation components (SPLOCS; paper 001 §8.3,
Neumann et al. 2013).

From a mesh sequence M (T frames), find K components C (K, V, 3) and weights W (T, K) that
minimize (§8.3)

    ½ ‖X − W C‖²  +  λ Σ_k Σ_i Λ_ki ‖C_k,i‖₂          X = M − rest (scaled to unit std)

The penalty is an ℓ1 norm over vertices of the ℓ2 length of each vertex's displacement (a
group lasso: a vertex is pushed to not move at all, and once it moves its three coordinates
are not penalized further). Λ_ki is the support map of component k: 0 within geodesic
distance d_min of its centre, rising to 1 at d_max (:func:`.geodesic.support_weights`).

As in the original: greedy initialization (each component starts at the vertex the residual
moves most), then alternation — weights by bounded least squares with C fixed
(:func:`blendrig.solve.bounded.solve_box_qp`), each weight column scaled to a maximum of 1
(its scale moved into C), and components by ADMM with C fixed at W: the C-step solves
``(WᵀW + ρI) C = WᵀX + ρ(Z − U)`` (one K×K factorization per alternation), the Z-step is the
group soft-threshold of ``C + U`` by ``λΛ/ρ``; centres and support maps follow each
component's largest displacement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..validate import as_array, progress_callback, readonly
from .geodesic import Geodesics, support_weights

__all__ = ["Splocs", "splocs"]


@dataclass(frozen=True, eq=False)
class Splocs:
    """The result of :func:`splocs`.

    Attributes
    ----------
    components : (K, V, 3) array   displacements in the frames' units
    weights : (T, K) array         within ``bounds``, each column's largest size 1 (or 0)
    rest : (V, 3) array            the face the components displace (given, or the mean)
    centers : (K,) int             each component's centre vertex
    rmse : float                   RMSE of the reconstruction over all frames and vertices
    energies : (n,) array          the objective after each alternation (scaled units)
    bounds : (lo, hi)
    d_min, d_max : float           support radii used (frames' units)
    """

    components: np.ndarray
    weights: np.ndarray
    rest: np.ndarray
    centers: np.ndarray
    rmse: float
    energies: np.ndarray
    bounds: tuple[float, float]
    d_min: float
    d_max: float

    def reconstruct(self) -> np.ndarray:
        """(T, V, 3) the frames the model gives back."""
        K, V = self.components.shape[:2]
        return self.rest + (self.weights @ self.components.reshape(K, -1)).reshape(-1, V, 3)

    def to_rig(self, faces, *, prefix: str = "component", units: str | None = None, uvs=None):
        """A :class:`blendrig.Rig`: the rest face as neutral, one target per component, slider
        limits = the weight bounds."""
        from ..rig import Rig

        K = self.components.shape[0]
        names = tuple(f"{prefix}_{k:02d}" for k in range(K))
        limits = np.tile(np.array(self.bounds, np.float64), (K, 1))
        return Rig(self.rest, self.components, names, faces, uvs=uvs, limits=limits, units=units)


def _shrink(A: np.ndarray, thresh: np.ndarray) -> np.ndarray:
    """Group soft-threshold of each vertex (K, V, 3) by ``thresh`` (K, V)."""
    n = np.sqrt((A * A).sum(axis=2))
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(n > thresh, 1.0 - thresh / np.where(n > 0, n, 1.0), 0.0)
    return A * f[:, :, None]


def _support(geo, C: np.ndarray, d_min: float, d_max: float):
    centers = np.sqrt((C * C).sum(axis=2)).argmax(axis=1)
    d = geo(centers, limit=d_max)
    return centers, support_weights(d, d_min, d_max)


def splocs(frames, faces, n_components: int = 50, *, rest=None, d_min: float = 0.04,
           d_max: float = 0.2, sparsity: float = 0.03, iterations: int = 10, admm_iterations: int = 10,
           rho: float = 10.0, bounds: tuple[float, float] | None = None, geodesic: str = "heat",
           progress=None) -> Splocs:
    """Sparse localized deformation components of a mesh sequence (paper 001 §8.3).

    Parameters
    ----------
    frames : (T, V, 3) array
        The sequence (finite; at least 2 frames).
    faces : (M, 3) int array
        Its triangles (for the geodesic distances).
    n_components : int
        K, at most T (a component needs a frame that moves it).
    rest : (V, 3) array, optional
        The face the components displace, e.g. a neutral: weights are then in [0, 1]. Default
        the mean frame (the original's centring), weights in [−1, 1].
    d_min, d_max : float
        Support radii as fractions of the rest face's bounding-box diagonal (0 <= d_min < d_max).
    sparsity : float
        λ per frame: the group penalty is ``sparsity · T · Σ Λ‖C_k,i‖`` in units of the data's
        standard deviation (>= 0; 0 gives unpenalized, non-local components).
    iterations : int
        Alternations of weights and components (>= 1).
    admm_iterations : int
        ADMM steps per alternation (>= 1).
    rho : float
        The ADMM penalty ρ (> 0).
    bounds : (lo, hi), optional
        Weight bounds; default (0, 1) with ``rest``, else (−1, 1).
    geodesic : "heat" or "graph"
        How the support maps measure distance (:mod:`.geodesic`): the heat method (default;
        close to the true geodesic) or shortest paths along edges (faster, zig-zag longer).
    progress : callable, optional
        ``progress(done, total, message=None)`` after the initialization of each component and
        after each alternation.

    Returns
    -------
    Splocs
    """
    from ..solve.bounded import solve_box_qp

    X0 = as_array(frames, "frames", (None, None, 3))
    T, V = X0.shape[:2]
    if T < 2:
        raise ShapeError(f"frames must hold at least 2 frames to discover components; got {T}")
    K = n_components
    if not (isinstance(K, (int, np.integer)) and K >= 1):
        raise BlendrigError(f"n_components must be a positive integer; got {K!r}")
    if K > T:
        raise BlendrigError(f"n_components={K} is more than the {T} frames allow (at most {T})")
    for name, v, low in (("iterations", iterations, 1), ("admm_iterations", admm_iterations, 1)):
        if not (isinstance(v, (int, np.integer)) and v >= low):
            raise BlendrigError(f"{name} must be an integer >= {low}; got {v!r}")
    if not (np.isfinite(sparsity) and sparsity >= 0):
        raise BlendrigError(f"sparsity must be a finite number >= 0; got {sparsity!r}")
    if not (np.isfinite(rho) and rho > 0):
        raise BlendrigError(f"rho must be > 0; got {rho!r}")
    progress = progress_callback(progress)
    if rest is None:
        rest_arr = X0.mean(axis=0)
        lo, hi = (-1.0, 1.0) if bounds is None else bounds
    else:
        rest_arr = as_array(rest, "rest", (V, 3))
        lo, hi = (0.0, 1.0) if bounds is None else bounds
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi and lo <= 0 < hi):
        raise BlendrigError(f"bounds must be finite with lo <= 0 < hi; got {(lo, hi)!r}")
    geo = Geodesics(rest_arr, faces, geodesic)
    size = float(np.linalg.norm(np.ptp(rest_arr, axis=0)))
    dmin, dmax = float(d_min) * size, float(d_max) * size
    support_weights(0.0, dmin, dmax)  # validates the radii
    X = (X0 - rest_arr).reshape(T, -1)
    scale = float(np.sqrt(np.mean(X * X))) or 1.0  # the RMS of the displacements
    X = X / scale
    lam = float(sparsity) * T
    total = K + iterations

    # greedy initialization: each component where the residual moves most. The residual's
    # per-vertex energy E_v = Σ_t ‖R_tv‖² is kept up to date in O(V): removing w c_v (c_v the
    # least-squares fit of R_v on w) lowers E_v by ‖w‖² ‖c_v‖².
    R = X.copy()
    Rv = R.reshape(T, V, 3)
    E = np.einsum("tvc,tvc->v", Rv, Rv)
    W = np.zeros((T, K))
    C = np.zeros((K, V, 3))
    for k in range(K):
        c = int(E.argmax())
        _, _, vt = np.linalg.svd(Rv[:, c, :], full_matrices=False)
        w = Rv[:, c, :] @ vt[0]
        # the sign that puts the largest swing where the bounds reach furthest, so the scaled
        # weights keep their peak of 1 (a one-sided [0, 1] would clip a negative peak to 0)
        peak = w[np.abs(w).argmax()]
        if (peak < 0) == (hi >= -lo):
            w = -w
        w = np.clip(w / (abs(peak) or 1.0), lo, hi)
        ww = float(w @ w)
        if ww > 0:
            d = geo(c, limit=dmax)[0]
            near = np.flatnonzero(d < dmax)
            ck = np.einsum("t,tvc->vc", w, Rv[:, near]) / ww
            Rv[:, near] -= w[:, None, None] * ck[None]
            E[near] = np.maximum(E[near] - ww * (ck * ck).sum(axis=1), 0.0)
            C[k, near] = ck
        W[:, k] = w
        if progress is not None:
            progress(k + 1, total)
    del R, Rv
    xx = float((X * X).sum())
    centers, Lam = _support(geo, C, dmin, dmax)
    energies = []
    I = np.eye(K)
    for it in range(iterations):
        # weights: bounded least squares per frame with C fixed
        Cm = C.reshape(K, -1)
        G = Cm @ Cm.T + 1e-9 * (np.trace(Cm @ Cm.T) / K + 1e-30) * I
        W, _, _ = solve_box_qp(G, X @ Cm.T, np.full(K, lo), np.full(K, hi))
        top = np.abs(W).max(axis=0)
        scale_k = np.where(top > 0, top, 1.0)
        W = W / scale_k
        C = C * scale_k[:, None, None]
        # components: ADMM on the group-lasso problem with W fixed
        WtW = W.T @ W
        Ainv = np.linalg.inv(WtW + rho * I)  # K×K, well conditioned by ρ
        WX = W.T @ X
        Z = C.copy()
        U = np.zeros_like(C)
        thresh = lam * Lam / rho
        for _ in range(admm_iterations):
            Cn = (Ainv @ (WX + rho * (Z - U).reshape(K, -1))).reshape(K, V, 3)
            Z = _shrink(Cn + U, thresh)
            U += Cn - Z
        C = Z
        centers, Lam = _support(geo, C, dmin, dmax)
        Cm = C.reshape(K, -1)
        # ½‖X − WC‖² without forming the residual: ‖X‖² − 2⟨WᵀX, C⟩ + ⟨WᵀW, CCᵀ⟩
        fit = xx - 2 * float((WX * Cm).sum()) + float((WtW * (Cm @ Cm.T)).sum())
        energies.append(0.5 * fit + lam * float((Lam * np.sqrt((C * C).sum(axis=2))).sum()))
        # alternation with inexact ADMM steps need not descend every time: keep the best
        if energies[-1] <= min(energies):
            kept = (C.copy(), centers)
        if progress is not None:
            progress(K + it + 1, total, message=None)
    # the weights that go with the best components
    C, centers = kept
    Cm = C.reshape(K, -1)
    G = Cm @ Cm.T + 1e-9 * (np.trace(Cm @ Cm.T) / K + 1e-30) * I
    W, _, _ = solve_box_qp(G, X @ Cm.T, np.full(K, lo), np.full(K, hi))
    comp = C * scale
    recon = (W @ comp.reshape(K, -1)).reshape(T, V, 3)
    err = (X0 - rest_arr) - recon
    rmse = float(np.sqrt((err * err).sum(axis=2).mean()))
    return Splocs(readonly(comp), readonly(W), readonly(rest_arr.copy()), readonly(centers.astype(np.int64)),
                  rmse, np.array(energies), (float(lo), float(hi)), dmin, dmax)
