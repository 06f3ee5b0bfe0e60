"""Solving for blendshape weights.

* :func:`solve_weights` — dense 3D frames or markers → weights (T, K): unconstrained, box-bounded
  (the exact QP optimum within slider limits), L2 / L1 regularized, per-vertex confidences; rigs
  with in-betweens or combination shapes by projected Gauss–Newton.
* :func:`blendrig.solve.bounded.solve_box_qp` — the batched exact box-QP on normal equations.
* :class:`SolveResult` — the fixed return type.
* :mod:`~blendrig.solve.rigid` — similarity alignment (Procrustes), head motion removal.
* :func:`solve_landmarks` — weights and head pose from 2D landmarks under a camera.
* :class:`Manipulator` — direct manipulation (pins → weights, least surprise).
* :func:`kalman_filter`, :func:`rts_smoother` — temporal filtering of weight curves.
"""

from .bounded import box_qp_objective, kkt_violation, solve_box_qp
from .result import SolveResult, SolveWarning
from .filters import kalman_filter, rts_smoother, smooth_weights
from .landmarks import LandmarkResult, solve_landmarks
from .manipulate import Manipulator, manipulate
from .rigid import Similarity, align_frames, procrustes
from .weights import solve_weights

__all__ = ["solve_weights", "SolveResult", "SolveWarning", "solve_box_qp", "box_qp_objective",
           "kkt_violation", "procrustes", "align_frames", "Similarity", "solve_landmarks",
           "LandmarkResult", "Manipulator", "manipulate", "kalman_filter", "rts_smoother",
           "smooth_weights"]
