"""Example-based facial rigging (paper 001 §8.1 after Li, Weise & Pauly 2010, [LWP10]).

From a generic rig (neutral A0, targets A_i) and a new person's neutral B0 with a few example
expressions S_j of that person (same topology as B0), build the person's whole rig B_i. Plain
deformation transfer (:func:`blendrig.transfer.transfer_rig`) uses only B0; here the examples
steer the result, and deformation transfer is the regularizer of an under-determined fit.

Everything per triangle t is in the gradient domain of B0: ``G = F F0⁻¹ − I`` (the deformation
gradient offset of a shape, :mod:`.gradients`), G^A_i of the generic targets, G^S_j of the
examples. With the examples' weights α (m, K) fixed, the targets' gradients minimize (LWP10's
energy: the fit of the examples plus the closeness to the transferred target)::

    Σ_j |Σ_i α_ji G_i − G^S_j|²  +  β Σ_i ω_i |G_i − Ĝ_i|²,
    ω_i = ((1 + |G^A_i|) / (κ + |G^A_i|))^θ            (LWP10: κ = 0.1, θ = 2)

so a triangle that the generic target leaves still keeps to the prior more strongly. The prior
Ĝ_i is deformation transfer, ``G^A_i``, optionally through a per-triangle map learned from the
examples (``learn_map``, our addition: ``Ĝ_i = G^A_i X_t``, X_t the 3×3 least-squares map
that carries the generic combination Σ_i α_ji G^A_i onto each example's gradient, ridge toward
the identity, i.e. toward plain transfer where the examples do not move the triangle). It is
how the examples tell the targets they do not contain: a person whose face is made so that
the generic motion reads differently on it (a different local frame) gets that correction on
every target. LWP10's own prior is ``learn_map=False``.

The per-triangle problem is K×K but its data term has rank m (the examples), so it is solved
in closed form through the push-through identity: ``G_i = Ĝ_i + ω_i⁻¹ Σ_j α_ji Y_j`` with
``(β I + α Ω⁻¹ αᵀ) Y = G^S − α Ĝ`` (m×m per triangle). The vertices come back from the
gradients by one screened Poisson solve per target (factored once for all targets), whose
screening pulls the low frequencies (where gradients are blind: translation, slow drift) to
the vertex-domain counterpart of the same fit (the examples' residual handed to the targets
by their weights, ridge ``gamma``).

With the targets fixed, each example's weights are re-estimated (LWP10's alternation) by the
bounded solve :func:`blendrig.solve.solve_weights` with an L2 term toward the prior weights
α* (LWP10's weight prior: given by the user, or the example solved on the transferred rig)
and an L1 term (paper 001 §7.6's sparsity prior), the chosen targets' weights then refit
without the L1 shrinkage: an example then hands its residual to the few targets it is made
of, not a little of it to every target. Iterate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import BlendrigError
from ..rig import Rig
from ..validate import as_array, progress_callback
from .gradients import PoissonSystem, frame_inverses, frames

__all__ = ["rig_from_examples", "ExampleRigResult"]

#: LWP10's per-triangle prior weight: ω = ((1 + |G|) / (κ + |G|))^θ.
KAPPA = 0.1
THETA = 2.0


@dataclass(frozen=True, eq=False)
class ExampleRigResult:
    """What :func:`rig_from_examples` built and measured.

    Attributes
    ----------
    rig : Rig
        The person's rig (the generic rig's names, limits and metadata; its targets fitted).
    weights : (m, K) array
        The examples' estimated weights (last iteration).
    prior_weights : (m, K) array
        The weights the weight solve was pulled toward (given, or from the transferred rig).
    residuals : (iterations + 1,) array
        RMS distance of the examples from the rig at their weights (rig units): entry 0 is
        plain deformation transfer at the prior weights, then one entry per iteration.
    example_rmse : (m,) array
        Per example, the final RMS distance (rig units).
    transfer : Rig
        Plain deformation transfer of the generic rig onto the neutral (the baseline).
    seconds : float
    """

    rig: Rig
    weights: np.ndarray
    prior_weights: np.ndarray
    residuals: np.ndarray
    example_rmse: np.ndarray
    transfer: Rig
    seconds: float


def _offsets(inv, positions, faces) -> np.ndarray:
    """Gradient offsets ``F F0⁻¹ − I`` of shapes (k, V, 3): (k, M, 3, 3)."""
    return np.matmul(frames(positions, faces), inv) - np.eye(3)


def _prior_weight(GA) -> np.ndarray:
    """LWP10's ω (K, M) from the generic targets' gradient offsets (K, M, 3, 3)."""
    n = np.sqrt(np.einsum("kmab,kmab->km", GA, GA))
    return ((1.0 + n) / (KAPPA + n)) ** THETA


def _combine(alpha, G) -> np.ndarray:
    """Σ_i α_ji G_i: (m, K) weights of (K, M, 3, 3) per-triangle matrices, (m, M, 3, 3), as one
    matrix product (einsum would not use BLAS)."""
    return (alpha @ G.reshape(G.shape[0], -1)).reshape((alpha.shape[0],) + G.shape[1:])


def _learned_map(GA, GS, alpha, ridge) -> np.ndarray:
    """Per triangle the 3×3 X minimizing Σ_j |P_j X − G^S_j|² + λ|X − I|², P_j = Σ_i α_ji G^A_i
    (the generic combination the weights make of each example); λ = ``ridge`` times the mean
    of Σ_j |P_j|² over triangles, so X stays the identity (plain transfer) where the examples
    hardly move the triangle. (M, 3, 3)."""
    m, M = alpha.shape[0], GA.shape[1]
    # the examples' rows stacked per triangle: (M, 3m, 3)
    P = _combine(alpha, GA).transpose(1, 0, 2, 3).reshape(M, 3 * m, 3)
    S = GS.transpose(1, 0, 2, 3).reshape(M, 3 * m, 3)
    Pt = P.transpose(0, 2, 1)
    PtP = Pt @ P
    lam = ridge * max(float(np.trace(PtP, axis1=1, axis2=2).mean()), 1e-300)
    eye = np.eye(3)
    return np.linalg.solve(PtP + lam * eye, Pt @ S + lam * eye)


def _fit_gradients(prior, omega, GS, alpha, beta) -> np.ndarray:
    """argmin Σ_j |Σ_i α_ji G_i − G^S_j|² + β Σ_i ω_i |G_i − Ĝ_i|² per triangle, (K, M, 3, 3)."""
    m, (K, M) = alpha.shape[0], omega.shape
    R = GS - _combine(alpha, prior)  # (m, M, 3, 3) the examples' misfit under the prior
    inv_w = 1.0 / omega  # (K, M)
    # per triangle α Ω⁻¹ αᵀ + β I, (M, m, m)
    N = (alpha[None] * inv_w.T[:, None, :]) @ alpha.T + beta * np.eye(m)
    Y = np.linalg.solve(N, R.reshape(m, M, 9).transpose(1, 0, 2))  # (M, m, 9)
    step = (alpha.T @ Y.transpose(1, 0, 2).reshape(m, M * 9)).reshape(K, M, 3, 3)
    step *= inv_w[..., None, None]
    return prior + step


def _vertex_fit(T, E, alpha, gamma) -> np.ndarray:
    """The vertex-domain fit: targets T (K, V, 3) changed least so the examples E (m, V, 3) are
    met at weights α (ridge ``gamma`` relative to |α|²)."""
    m = alpha.shape[0]
    r = E - _combine(alpha, T)
    N = alpha @ alpha.T
    N = N + gamma * max(float(np.trace(N)) / m, 1e-12) * np.eye(m)
    Y = np.linalg.solve(N, r.reshape(m, -1)).reshape(r.shape)
    return T + _combine(alpha.T, Y)


class _Screened:
    """``(L + μ I) u = rhs + μ u_ref``: the gradient system of the neutral, screened, factored
    once (L from :class:`PoissonSystem`'s per-triangle corner coefficients)."""

    def __init__(self, system: PoissonSystem, screen: float):
        from scipy.sparse.linalg import splu

        f, C, w = system._f, system._C, system._w
        local = w[:, None, None] * np.einsum("mar,mbr->mab", C, C)
        rows = np.repeat(f, 3, axis=1).ravel()
        cols = np.tile(f, (1, 3)).ravel()
        V = system.V
        L = sp.csc_matrix((local.ravel(), (rows, cols)), shape=(V, V))
        diag = L.diagonal()
        self.mu = screen * float(diag[diag > 0].mean()) if np.any(diag > 0) else screen
        lu = splu((L + self.mu * sp.identity(V, format="csc")).tocsc(),
                  permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
        # the factors for PoissonSystem's multi-RHS sweeps (SuperLU's own solve is slow here)
        self._L, self._U = lu.L.tocsc(), lu.U.tocsc()
        self._L.sort_indices()
        self._U.sort_indices()
        self._perm_r, self._perm_c = lu.perm_r, lu.perm_c
        self.system = system

    def solve(self, G, ref) -> np.ndarray:
        """Displacements (k, V, 3) whose gradients are nearest G (k, M, 3, 3), screened to ref."""
        k, V = ref.shape[0], ref.shape[1]
        rhs = self.system.rhs(G) + self.mu * ref.transpose(1, 0, 2).reshape(V, 3 * k)
        u = PoissonSystem.back_substitute(self, rhs)
        return u.reshape(V, k, 3).transpose(1, 0, 2)


def _examples(examples, V) -> np.ndarray:
    if isinstance(examples, (list, tuple)):
        examples = [as_array(e, f"examples[{i}]", (V, 3)) for i, e in enumerate(examples)]
        if not examples:
            raise BlendrigError("examples must hold at least one expression; got none")
        examples = np.stack(examples)
    return as_array(examples, "examples", (None, V, 3))


def rig_from_examples(generic: Rig, neutral, examples, weights=None, *, iterations: int = 3,
                      beta: float = 0.01, weight_l2: float = 0.01, weight_l1: float = 0.02, gamma: float = 1e-3,
                      screen: float = 1e-3, learn_map: bool = True, map_ridge: float = 0.02,
                      bounds=True, progress=None) -> ExampleRigResult:
    """The person's whole rig from a generic rig, the person's neutral and a few examples.

    Parameters
    ----------
    generic : Rig
        The generic rig (linear: its K targets; in-betweens and combinations are neither
        fitted nor kept in the result).
    neutral : (V, 3) array
        The person's neutral, same topology as ``generic``.
    examples : (m, V, 3) array or sequence of (V, 3)
        The person's example expressions (scans registered to the neutral's topology).
    weights : (m, K) array, optional
        Approximate weights of each example (LWP10's user-given prior). Default: each example
        solved on the transferred rig.
    iterations : int
        Alternations of (targets | weights) and (weights | targets).
    beta : float
        Weight of the closeness to the prior (LWP10's regularizer) against the examples' fit.
    weight_l2, weight_l1 : float
        Weights of the pull of the weight solve toward the prior weights and of its L1 term
        (paper 001 §7.6's sparsity prior: an example leaves the targets it does not use
        alone; the chosen targets' weights are then refit without it), relative to the median
        squared norm of a target (so they are unit-free).
    gamma, screen : float
        Ridge of the vertex-domain fit; screening of the Poisson reconstruction (relative to
        the gradient system's mean diagonal).
    learn_map : bool
        Learn the per-triangle map of the transfer from the examples (see the module text);
        False is LWP10's plain transfer prior.
    map_ridge : float
        Ridge of the learned map toward the identity (relative).
    bounds : True, False or (K, 2) array
        Bounds of the weight solve (True: the rig's limits).
    progress : callable, optional
        ``progress(done, total, message=None)`` over the iterations.

    Returns
    -------
    ExampleRigResult
    """
    from ..solve import solve_weights
    from ..solve.bounds import resolve_bounds
    from .deform import transfer_rig

    t0 = time.perf_counter()
    if not isinstance(generic, Rig):
        raise BlendrigError(f"generic must be a Rig; got {type(generic).__name__}")
    if generic.K == 0:
        raise BlendrigError("generic must have at least one target; got 0")
    if generic.M == 0:
        raise BlendrigError("generic has no faces; example-based rigging works on triangles")
    progress = progress_callback(progress)
    base = generic.replace(inbetweens=(), combinations=()) if (generic.inbetweens or generic.combinations) else generic
    neutral = as_array(neutral, "neutral", (base.V, 3))
    E = _examples(examples, base.V) - neutral[None]
    m, K = E.shape[0], base.K
    if weights is not None:
        weights = as_array(weights, "weights", (m, K))
    for name, value in (("beta", beta), ("gamma", gamma), ("screen", screen), ("map_ridge", map_ridge)):
        if not (isinstance(value, (int, float, np.number)) and np.isfinite(value) and value > 0):
            raise BlendrigError(f"{name} must be a finite number > 0; got {value!r}")
    for name, value in (("weight_l2", weight_l2), ("weight_l1", weight_l1)):
        if not (isinstance(value, (int, float, np.number)) and np.isfinite(value) and value >= 0):
            raise BlendrigError(f"{name} must be a finite number >= 0; got {value!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise BlendrigError(f"iterations must be an integer >= 1; got {iterations!r}")

    dt = transfer_rig(base, neutral).rig
    T = np.asarray(dt.deltas, dtype=np.float64)
    faces = base.faces
    system = PoissonSystem(neutral, faces)
    inv_b = system.inverses
    inv_a, _ = frame_inverses(base.neutral, faces)
    GA = _offsets(inv_a, base.neutral[None] + np.asarray(base.deltas, np.float64), faces)
    GS = _offsets(inv_b, neutral[None] + E, faces)
    omega = _prior_weight(GA)
    screened = _Screened(system, screen)
    # unit-free: relative to a typical target's squared norm (the data term of a unit weight)
    unit = float(np.median(np.sum(T ** 2, axis=(1, 2)))) or 1.0
    l2, l1 = weight_l2 * unit, weight_l1 * unit

    scans = neutral[None] + E
    lo, hi = resolve_bounds(base, bounds)

    def fit_weights(rig, target):
        # the first fit (no prior yet) with a token l2: a target that is zero on the face
        # would otherwise be repaired by the solver with a warning
        reg = 1e-6 * unit if target is None else l2
        W = np.array(solve_weights(rig, scans, bounds=np.stack([lo, hi], 1), l2=reg, l2_target=target,
                                     l1=l1).weights, dtype=np.float64)
        if l1 == 0:
            return W
        # L1 chooses the targets each example uses; their weights are then refit without it
        # (its shrinkage would leave the examples short of their scans)
        for j in range(m):
            keep = np.abs(W[j]) > 1e-9
            box = np.stack([np.where(keep, lo, 0.0), np.where(keep, hi, 0.0)], 1)
            W[j] = solve_weights(rig, scans[j], bounds=box, l2=reg,
                                 l2_target=None if target is None else target[j]).weights
        return W

    def rms(D, alpha):
        r = E - _combine(alpha, D)
        return np.sqrt(np.mean(np.sum(r ** 2, axis=2), axis=1))

    prior_w = fit_weights(dt, None) if weights is None else weights
    alpha = prior_w.copy()
    residuals = [float(np.sqrt(np.mean(rms(T, alpha) ** 2)))]
    D = T
    for it in range(iterations):
        prior = np.matmul(GA, _learned_map(GA, GS, alpha, map_ridge)) if learn_map else GA
        G = _fit_gradients(prior, omega, GS, alpha, beta)
        ref = _vertex_fit(T, E, alpha, gamma)
        D = screened.solve(G, ref)
        rig = dt.replace(deltas=D)
        alpha = fit_weights(rig, prior_w)
        residuals.append(float(np.sqrt(np.mean(rms(D, alpha) ** 2))))
        if progress is not None:
            progress(it + 1, iterations, f"examples RMS {residuals[-1]:.4g}")
    rig = dt.replace(deltas=D).with_metadata(fitted_to_examples=int(m))
    return ExampleRigResult(rig=rig, weights=alpha, prior_weights=np.asarray(prior_w), residuals=np.asarray(residuals),
                            example_rmse=rms(D, alpha), transfer=dt, seconds=time.perf_counter() - t0)
