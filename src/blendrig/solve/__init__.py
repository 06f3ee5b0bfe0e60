"""Solving for blendshape weights.

* :func:`solve_weights` — dense 3D frames or markers → weights (T, K): unconstrained, box-bounded
  (the exact QP optimum within slider limits), L2 / L1 regularized, per-vertex confidences; rigs
  with in-betweens or combination shapes by projected Gauss–Newton.
* :func:`blendrig.solve.bounded.solve_box_qp` — the batched exact box-QP on normal equations.
* :class:`SolveResult` — the fixed return type.
"""

from .bounded import box_qp_objective, kkt_violation, solve_box_qp
from .result import SolveResult, SolveWarning
from .weights import solve_weights

__all__ = ["solve_weights", "SolveResult", "SolveWarning", "solve_box_qp", "box_qp_objective",
           "kkt_violation"]
