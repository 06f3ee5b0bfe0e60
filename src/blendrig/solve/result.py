"""The fixed return type of the weight solvers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SolveResult", "SolveWarning"]


class SolveWarning(UserWarning):
    """A solve went ahead with a repair the caller should know about (say, a rank-deficient rig)."""


@dataclass(frozen=True, eq=False)
class SolveResult:
    """What :func:`blendrig.solve.solve_weights` returns. A field that does not apply is None.

    For a single frame (input (V, 3)) the leading T is dropped everywhere: ``weights`` is (K,),
    ``rmse``, ``max_error``, ``objective`` and ``iterations`` are 0-d.

    Attributes
    ----------
    weights : (T, K) array
        Solved slider values in the rig's target order; rows of skipped frames are NaN.
    rmse : (T,) array
        Per frame, the square root of the mean over the observed vertices of the squared
        Euclidean distance between the frame and the solved face (unweighted, in rig units).
    max_error : (T,) array
        Per frame, the largest vertex distance.
    iterations : (T,) int array or None
        Active-set iterations (bounded or L1 solves) or Gauss-Newton iterations (nonlinear
        rigs); None for the closed-form unconstrained solve.
    skipped : (S,) int array
        Indices of frames skipped because they contain NaN (their rows are NaN).
    objective : (T,) array
        The minimized objective per frame: ``sum_v c_v |f_v - face_v(w)|^2 + l2 |w - w0|^2 +
        l1 |w|_1`` (see solve_weights).
    names : tuple of str
        The target names, in the column order of ``weights``.
    method : str
        "linear", "bounded" or "nonlinear".
    converged : (T,) bool array or None
        False where an iterative solver stopped short of the optimum (its iteration cap, or a
        line search that found no descent).
    head_pose : blendrig.transform.Similarity or None
        The head motion rigid alignment removed, batched over frames (rig space → frame
        space: ``frame ≈ head_pose.apply(face)``; ``head_pose.matrix()`` gives the (T, 4, 4)
        homogeneous matrices); NaN for frames it skipped; None without ``rigid``.
    """

    weights: np.ndarray
    rmse: np.ndarray
    max_error: np.ndarray
    iterations: np.ndarray | None
    skipped: np.ndarray
    objective: np.ndarray
    names: tuple[str, ...]
    method: str
    converged: np.ndarray | None = None
    head_pose: object | None = None

    def __post_init__(self) -> None:
        for key in ("weights", "rmse", "max_error", "iterations", "skipped",
                    "objective", "converged"):
            value = getattr(self, key)
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value = value.view()
                value.flags.writeable = False
                object.__setattr__(self, key, value)

    @property
    def worst_frame(self) -> int | None:
        """Index of the frame with the largest RMSE (None when every frame was skipped)."""
        return _nanargmax(self.rmse)

    @property
    def worst_vertex_frame(self) -> int | None:
        """Index of the frame holding the largest vertex error (None when every frame was
        skipped); not always :attr:`worst_frame`: one bad vertex need not make a bad RMSE."""
        return _nanargmax(self.max_error)

    def __repr__(self) -> str:
        shape = self.weights.shape
        rmse = np.atleast_1d(self.rmse)
        mean = float(np.nanmean(rmse)) if rmse.size and not np.all(np.isnan(rmse)) else float("nan")
        return (f"SolveResult(method={self.method!r}, weights={shape}, mean rmse={mean:.4g}, "
                f"skipped={len(self.skipped)}, head_pose={'yes' if self.head_pose is not None else 'no'})")


def _nanargmax(values) -> int | None:
    v = np.atleast_1d(values)
    if v.size == 0 or np.all(np.isnan(v)):
        return None
    return int(np.nanargmax(v))
