"""Solving for blendshape weights.

* :func:`solve_weights` — dense 3D frames or markers → weights (T, K): unconstrained, box-bounded
  (the exact QP optimum within slider limits), L2 / L1 regularized, per-vertex confidences; rigs
  with in-betweens or combination shapes by projected Gauss–Newton; head motion removed first
  with ``rigid=``.
* :func:`frame_errors` — per-frame RMSE / worst vertex of any weights against frames.
* :func:`blendrig.solve.bounded.solve_box_qp` — the batched exact box-QP on normal equations.
* :class:`SolveResult` — the fixed return type.
* :mod:`~blendrig.solve.rigid` — similarity alignment (Procrustes), head motion removal,
  :func:`rigid_vertices`; :func:`head_channels` — a head pose as yaw/pitch/roll + x/y/z curves,
  :func:`remove_head_motion` — frames back in the rig's frame.
* :func:`solve_landmarks` — weights and head pose from 2D landmarks under a camera.
* :class:`Manipulator` — direct manipulation (pins → weights, least surprise, or the MAP under a
  :class:`WeightPrior` learned from a take).
* :func:`kalman_filter`, :func:`rts_smoother` — temporal filtering of weight curves.

``import blendrig.solve`` loads numpy code only: the compiled (numba) kernels — the few-frame
active-set QP, the Kalman filter — and the landmark solver load with the first call that needs
them.
"""

from __future__ import annotations

import importlib

# The plain solve's modules are imported here (numpy only); the rest on first use of one of
# their names: compiled kernels (filters), the landmark solver, alignment (rigid, head).
from .result import SolveResult, SolveWarning
from .bounded import box_qp_objective, kkt_violation, solve_box_qp
from .manipulate import Manipulator, manipulate  # eager: the function shadows its module's name
from .weights import frame_errors, solve_weights

_LAZY = {
    "kalman_filter": "filters", "rts_smoother": "filters", "smooth_weights": "filters",
    "solve_landmarks": "landmarks", "LandmarkResult": "landmarks",
    "procrustes": "rigid", "align_frames": "rigid", "Similarity": "rigid",
    "rigid_vertices": "rigid", "head_channels": "head", "remove_head_motion": "head",
    "WeightPrior": "prior",
}

__all__ = ["solve_weights", "frame_errors", "SolveResult", "SolveWarning", "solve_box_qp",
           "box_qp_objective", "kkt_violation", "procrustes", "align_frames", "Similarity",
           "rigid_vertices", "head_channels", "remove_head_motion", "solve_landmarks",
           "LandmarkResult", "Manipulator", "manipulate", "kalman_filter", "rts_smoother",
           "smooth_weights", "WeightPrior"]


def __getattr__(name: str):
    home = _LAZY.get(name)
    if home is None:
        raise AttributeError(f"module 'blendrig.solve' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{home}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
