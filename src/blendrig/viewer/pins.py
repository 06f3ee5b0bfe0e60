"""Pin-and-drag on a rig that is not linear in its sliders (in-betweens, combination shapes).

:class:`blendrig.solve.Manipulator` solves the linear case (its pins' rows precomputed once per
pin set). A rig with in-betweens or combinations is solved here through the library's
nonlinear fit instead: :func:`blendrig.solve.solve_weights` on the pinned vertices with
``l2`` toward the pose the drag started from (the same least-surprise objective,
``|f_pins(w) − y|² + l2 |w − w0|²`` within the slider limits, paper 001 §5.5), which for such
a rig is projected Gauss–Newton through ``expand_weights`` (:mod:`blendrig.solve.nonlinear`).
The face it evaluates is the one the page draws, in-betweens and combinations included.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import BlendrigError
from ..evaluate import evaluate
from ..rig import Rig
from ..solve.manipulate import DragSession

__all__ = ["NonlinearPins"]


class NonlinearPins(DragSession):
    """:class:`blendrig.solve.Manipulator`'s interface (set_weights, pin, drag, commit,
    current_positions, pin_error) over a rig with in-betweens or combinations.

    Parameters
    ----------
    rig : Rig
    l2 : float
        Weight of ``l2 |w − w0|²`` (rig units² per weight²), > 0.
    """

    def __init__(self, rig: Rig, *, l2: float):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        if not (np.isfinite(l2) and l2 > 0):
            raise BlendrigError(f"l2 must be a finite number > 0; got {l2!r}")
        self.rig, self.K, self.l2 = rig, rig.K, float(l2)
        lim = rig.limits if rig.limits is not None else np.tile([0.0, 1.0], (rig.K, 1))
        self.lo, self.hi = np.asarray(lim, float)[:, 0], np.asarray(lim, float)[:, 1]
        self.converged_ = True
        self.set_weights(np.zeros(rig.K))
        self.pin([])

    def set_weights(self, weights) -> "NonlinearPins":
        """The pose w0 the next drag starts from (clipped into the slider limits)."""
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.K,):
            raise BlendrigError(f"weights must have shape ({self.K},); got {w.shape}")
        self.weights0_ = np.clip(w, self.lo, self.hi)
        self.weights_ = self.weights0_.copy()
        return self

    def pin(self, vertex_ids) -> "NonlinearPins":
        """Pin vertices (P,) where the current face has them."""
        ids = np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.rig.V):
            raise BlendrigError(f"vertex_ids must be vertex indices 0..{self.rig.V - 1}")
        self.vertex_ids_ = ids
        # the pinned vertices' rig (subset sorts its vertices: _order puts them in pin order)
        self._pins = self.rig.subset(ids) if ids.size else None
        self._order = np.searchsorted(np.unique(ids), ids)
        self.targets_ = self.current_positions()
        return self

    def current_positions(self) -> np.ndarray:
        """The pinned vertices on the current face (every term evaluated), (P, 3)."""
        if self._pins is None:
            return np.zeros((0, 3))
        return evaluate(self._pins, self.weights_)[self._order]

    def drag(self, positions) -> np.ndarray:
        """The weights whose face (in-betweens and combinations included) best meets the pins
        at ``positions`` (P, 3), near w0; kept in ``weights_``."""
        from ..solve.result import SolveWarning
        from ..solve import solve_weights

        y = np.asarray(positions, dtype=np.float64)
        if y.shape != (len(self.vertex_ids_), 3):
            raise BlendrigError(f"positions must have shape ({len(self.vertex_ids_)}, 3); got {y.shape}")
        self.targets_ = y
        ys = np.empty_like(y)
        ys[self._order] = y  # in the pinned rig's (sorted) vertex order
        with warnings.catch_warnings():
            # a few pins never determine every weight: l2 is the regularization meant
            warnings.simplefilter("ignore", SolveWarning)
            res = solve_weights(self._pins, ys[None], l2=self.l2, l2_target=self.weights0_,
                                bounds=np.stack([self.lo, self.hi], axis=1))
        self.weights_ = np.asarray(res.weights, dtype=np.float64).reshape(self.K)
        self.converged_ = bool(np.all(res.converged)) if res.converged is not None else True
        return self.weights_.copy()

