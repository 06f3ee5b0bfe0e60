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
    transforms : array or None
        The per-frame similarity transforms that rigid alignment removed, as
        ``blendrig.solve.rigid.align_frames`` returns them, or None when ``rigid`` was not asked
        for.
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
        False where an iterative solver stopped at its iteration cap.
    """

    weights: np.ndarray
    rmse: np.ndarray
    max_error: np.ndarray
    iterations: np.ndarray | None
    transforms: np.ndarray | None
    skipped: np.ndarray
    objective: np.ndarray
    names: tuple[str, ...]
    method: str
    converged: np.ndarray | None = None

    def __post_init__(self) -> None:
        for key in ("weights", "rmse", "max_error", "iterations", "transforms", "skipped",
                    "objective", "converged"):
            value = getattr(self, key)
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value = value.view()
                value.flags.writeable = False
                object.__setattr__(self, key, value)

    @property
    def worst_frame(self) -> int | None:
        """Index of the frame with the largest RMSE (None when every frame was skipped)."""
        rmse = np.atleast_1d(self.rmse)
        if rmse.size == 0 or np.all(np.isnan(rmse)):
            return None
        return int(np.nanargmax(rmse))

    def __repr__(self) -> str:
        shape = self.weights.shape
        rmse = np.atleast_1d(self.rmse)
        mean = float(np.nanmean(rmse)) if rmse.size and not np.all(np.isnan(rmse)) else float("nan")
        return (f"SolveResult(method={self.method!r}, weights={shape}, mean rmse={mean:.4g}, "
                f"skipped={len(self.skipped)}, transforms={'yes' if self.transforms is not None else 'no'})")
