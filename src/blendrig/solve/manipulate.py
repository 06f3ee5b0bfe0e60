"""Direct manipulation: pose a face by dragging points on it (Lewis & Anjyo 2010).

The artist pins vertices and drags them; the software finds the slider values whose face best
meets the pins (paper 001 §5.5, paper 002 "Direct Manipulation"). With far fewer pinned
coordinates than sliders the inverse problem is under-determined, so it is regularized by the
"least surprise" principle of [LA10]: the blendshape sliders are a semantic parameterization,
so the change of expression is measured by the change of the weights, and the solve is

    minimize  Σ_p |b0_p + D_p w − y_p|²  +  l2 |w − w0|²     subject to  lo ≤ w ≤ hi,

with y_p the wanted pin positions, w0 the weights when the drag started, and [lo, hi] the
slider limits. On the normal equations that is the K×K box-constrained QP

    ½ wᵀ G w − gᵀ w,   G = D_Pᵀ D_P + l2 I,   g = D_Pᵀ (y − b0_P) + l2 w0,

solved exactly by :func:`blendrig.solve.bounded.solve_box_qp`. :class:`Manipulator` keeps the
deltas in a vertex-major layout so pinning gathers 3·P rows at once, builds G once per pin set
and, per drag update, forms only g (3P·K flops) and solves the QP from the previous update's
solution — well under a millisecond on the 57-target ICT rig (benchmarks/bench_manipulate.py).
"""

from __future__ import annotations

import warnings

import numpy as np

from ..validate import as_array, vertex_ids as vertex_ids_check
from ..errors import BlendrigError
from ..evaluate import basis
from ..rig import Rig
from .bounds import resolve_bounds
from .bounded import solve_box_qp

__all__ = ["Manipulator", "manipulate", "default_l2"]

# Default l2 as a fraction of the mean over targets of the largest squared vertex displacement:
# then a pin error of 10% of a typical target's reach costs as much as a unit weight change.
L2_FRACTION = 1e-2


def default_l2(rig: Rig) -> float:
    """The default least-surprise weight ``l2`` for ``rig`` (in the rig's units² per weight²)."""
    key = ("manipulate_l2",)
    if key not in rig.cache:
        reach = np.sqrt(np.max(np.sum(rig.deltas.astype(np.float64) ** 2, axis=2), axis=1))
        rig.cache[key] = float(L2_FRACTION * np.mean(reach ** 2)) if rig.K else 1.0
    return rig.cache[key]


class DragSession:
    """What every pin-and-drag solver shares: ``commit`` and ``pin_error`` over its
    ``set_weights``, ``weights_``, ``current_positions`` and ``targets_``."""

    def commit(self) -> np.ndarray:
        """End the drag: the current weights become w0 for the next one. Returns them."""
        self.set_weights(self.weights_)
        return self.weights_.copy()

    def pin_error(self) -> np.ndarray:
        """Distance of each pinned vertex from its wanted position, (P,)."""
        return np.linalg.norm(self.current_positions() - self.targets_, axis=1)


class Manipulator(DragSession):
    """Incremental direct-manipulation solver for one rig.

    Parameters
    ----------
    rig : Rig
        A linear rig (no in-betweens or combination shapes).
    l2 : float, optional
        Weight of the least-surprise term ``l2 |w − w0|²``, in the rig's units² per weight²
        (default :func:`default_l2`). Smaller follows the pins more, larger changes less.
    bounds : True, False or (K, 2) array
        True: the rig's slider limits; False: none; an array: (min, max) per target.
    weights : (K,) array, optional
        The current pose w0 (default ``rig.default_weights``, else zeros).
    prior : WeightPrior, optional
        A prior learned from a take (:class:`blendrig.solve.prior.WeightPrior`): the
        regularizer becomes ``l2 s (w − μ)ᵀ Σ⁻¹ (w − μ)`` (the MAP under the take's Gaussian)
        instead of least change ``l2 |w − w0|²``.

    Examples
    --------
    >>> m = Manipulator(rig)                                     # doctest: +SKIP
    >>> m.pin([1225, 3661])             # pins hold their current positions
    >>> w = m.drag([[0, -1.2, 10.5], m.targets_[1]])   # move the first pin
    >>> m.commit()                      # the dragged pose becomes the new w0
    """

    def __init__(self, rig: Rig, *, l2: float | None = None, bounds=True, weights=None, prior=None):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        if rig.inbetweens or rig.combinations or rig.correctives:
            raise BlendrigError("Manipulator needs a linear rig; this one has in-betweens, combination "
                                "shapes or pose correctives: use manipulate() (the nonlinear fit, one "
                                "drag) or blendrig.viewer.pins.NonlinearPins (a drag session)")
        self.rig = rig
        self.K = rig.K
        a = _l2_value(default_l2(rig) if l2 is None else l2, l2)
        self.l2 = a
        self.prior = prior
        if prior is not None:
            from .prior import WeightPrior

            if not isinstance(prior, WeightPrior):
                raise BlendrigError(f"prior must be a WeightPrior or None; got {type(prior).__name__}")
            prior.check(rig)
            self._R = prior.precision  # the quadratic of the regularizer (identity: least change)
            self._Rmu = self._R @ prior.mean
        self.lo, self.hi = resolve_bounds(rig, bounds)
        B = basis(rig, np.float64)
        # vertex-major deltas (V, 3, K): the pins' rows are one contiguous gather
        self._D = np.ascontiguousarray(B[1:1 + rig.K].reshape(rig.K, rig.V, 3).transpose(1, 2, 0))
        self._b0 = np.asarray(rig.neutral, dtype=np.float64)
        w0 = rig.default_weights if weights is None else weights
        self.set_weights(np.zeros(rig.K) if w0 is None else w0)
        self.pin([])

    # ------------------------------------------------------------------ state
    def set_weights(self, weights) -> "Manipulator":
        """Set the current pose w0 (clipped into the bounds); the next drag starts from it."""
        w = as_array(weights, "weights", (self.K,), copy=True)
        self.weights0_ = np.clip(w, self.lo, self.hi)
        self.weights_ = self.weights0_.copy()
        self._g0 = self.l2 * (self.weights0_ if self.prior is None else self._Rmu)
        return self

    def pin(self, vertex_ids, positions=None) -> "Manipulator":
        """Choose the pinned vertices (and precompute G for them).

        Parameters
        ----------
        vertex_ids : (P,) int array
        positions : (P, 3) array, optional
            Where the pins want their vertices; default where the current face has them, so
            pins that are not dragged hold the face in place.
        """
        ids = vertex_ids_check(vertex_ids, "vertex_ids", self.rig.V, min_count=0)
        self.vertex_ids_ = ids
        P = len(ids)
        self._A = self._D[ids].reshape(3 * P, self.K)  # (3P, K)
        self._base = self._b0[ids].reshape(-1)
        self._G = self._A.T @ self._A + self.l2 * (np.eye(self.K) if self.prior is None else self._R)
        self.targets_ = self.current_positions() if positions is None else self._targets(positions)
        return self

    def _targets(self, positions) -> np.ndarray:
        P = len(self.vertex_ids_)
        return as_array(positions, "positions", (P, 3), copy=True)

    def current_positions(self) -> np.ndarray:
        """The pinned vertices on the current face, (P, 3)."""
        P = len(self.vertex_ids_)
        return (self._base + self._A @ self.weights_).reshape(P, 3)

    # ------------------------------------------------------------------ solving
    def drag(self, positions) -> np.ndarray:
        """One drag update: the weights whose face best meets the pins at ``positions``.

        Parameters
        ----------
        positions : (P, 3) array
            Wanted positions of the pinned vertices, in the order given to :meth:`pin`.

        Returns
        -------
        (K,) array
            The new weights (also kept in ``weights_``); w0 stays the pose the drag started
            from until :meth:`commit`.
        """
        y = self._targets(positions)
        self.targets_ = y
        g = self._A.T @ (y.reshape(-1) - self._base) + self._g0
        # one frame: solve_box_qp runs short batches serially on this thread
        w, _, ok = solve_box_qp(self._G, g[None], self.lo, self.hi, w0=self.weights_[None],
                                warm=False)
        self.weights_ = w[0]
        self.converged_ = bool(ok[0])
        return self.weights_.copy()


def _l2_value(a, given) -> float:
    """``a`` as the drag's l2: a finite number > 0 (``given``: what the caller passed, for the message)."""
    try:
        a = float(a)
    except (TypeError, ValueError):
        raise BlendrigError(f"l2 must be a number > 0; got {given!r}") from None
    if not np.isfinite(a) or a <= 0:
        raise BlendrigError(f"l2 must be a finite number > 0; got {given!r}")
    return a


def manipulate(rig: Rig, vertex_ids, positions, weights=None, *, l2: float | None = None,
               bounds=True, prior=None) -> np.ndarray:
    """One-shot direct manipulation: the weights (K,) whose face best meets pins
    ``vertex_ids`` (P,) at ``positions`` (P, 3), starting from ``weights`` (K,) (least
    surprise, or the MAP under ``prior``, a :class:`blendrig.solve.prior.WeightPrior`; see
    :class:`Manipulator` for the parameters)."""
    if isinstance(rig, Rig) and (rig.inbetweens or rig.combinations or rig.correctives):
        if prior is not None:
            raise BlendrigError("prior= needs a rig that is linear in its sliders; this rig has "
                                "in-betweens, combination shapes or pose correctives")
        return _manipulate_nonlinear(rig, vertex_ids, positions, weights, l2, bounds)
    m = Manipulator(rig, l2=l2, bounds=bounds, weights=weights, prior=prior)
    m.pin(vertex_ids)
    return m.drag(positions)


def _manipulate_nonlinear(rig: Rig, vertex_ids, positions, weights, l2, bounds) -> np.ndarray:
    """:func:`manipulate` on a rig that is not linear in its sliders (in-betweens, combinations,
    pose correctives): the same least-surprise objective ``|f_pins(w) − y|² + l2 |w − w0|²``
    within the bounds, solved by the nonlinear fit (:mod:`blendrig.solve.nonlinear`, projected
    Gauss–Newton through every term's derivative) on the pinned vertices alone."""
    from .weights import solve_weights
    from .result import SolveWarning

    ids = vertex_ids_check(vertex_ids, "vertex_ids", rig.V)
    y = as_array(positions, "positions", (len(ids), 3))
    a = _l2_value(default_l2(rig.replace(inbetweens=(), combinations=(), correctives=())) if l2 is None else l2, l2)
    lo, hi = resolve_bounds(rig, bounds)
    w0 = np.zeros(rig.K) if weights is None else as_array(weights, "weights", (rig.K,))
    w0 = np.clip(w0, lo, hi)
    uniq, first = np.unique(ids, return_index=True)
    pins = rig.subset(uniq)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveWarning)  # a few pins never fix every weight
        res = solve_weights(pins, y[first][None], l2=a, l2_target=w0, bounds=np.stack([lo, hi], axis=1))
    return np.asarray(res.weights, dtype=np.float64).reshape(rig.K)
