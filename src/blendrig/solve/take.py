"""A solved take: its rigid set, its smoothing, its error summary, and its writing.

``blendrig solve`` and ``blendrig batch solve`` finish a take with :func:`finish_take`, so a
take solved by a batch (in one piece or in chunks) is smoothed, written and summed up exactly
as the command does it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError

__all__ = ["smooth_solved", "error_summary", "TakeErrorResult", "rigid_set_of", "finish_take",
           "FinishedTakeResult"]


def smooth_solved(weights, times, *, method: str = "rts", process_noise=None, measurement_noise=None,
                  limits=None, skipped=()) -> np.ndarray:
    """Solved curves (T, K) smoothed by :func:`blendrig.solve.filters.smooth_weights` (times used
    when there are two or more), the ``skipped`` frames (unsolved) left NaN.

    ``limits`` (K, 2): the smoothed weights are held inside them (None: unbounded)."""
    from .filters import DEFAULT_MEASUREMENT_NOISE, DEFAULT_PROCESS_NOISE, smooth_weights

    times = np.asarray(times, dtype=np.float64)
    W = smooth_weights(weights, method=method, times=times if len(times) > 1 else None,
                       process_noise=DEFAULT_PROCESS_NOISE if process_noise is None else process_noise,
                       measurement_noise=DEFAULT_MEASUREMENT_NOISE if measurement_noise is None
                       else measurement_noise, limits=limits)
    W = np.array(W, dtype=np.float64)
    W[np.asarray(skipped, dtype=np.int64)] = np.nan  # keep unsolved frames out
    return W


@dataclass(frozen=True)
class TakeErrorResult:
    """A take's errors in a few numbers (None where no frame was solved).

    Attributes
    ----------
    rmse : float or None          RMSE over the solved frames (of the per-frame RMSE)
    worst_frame : int or None     the frame of the largest per-frame RMSE
    max_error : float or None     the largest vertex error of any frame
    worst_vertex_frame : int or None   the frame holding it
    """

    rmse: float | None
    worst_frame: int | None
    max_error: float | None
    worst_vertex_frame: int | None


def _total(values: np.ndarray) -> tuple[float | None, int | None]:
    ok = np.isfinite(values)
    if not ok.any():
        return None, None
    return float(np.sqrt(np.mean(values[ok] ** 2))), int(np.nanargmax(values))


def error_summary(rmse, max_error=None) -> TakeErrorResult:
    """The summary of per-frame ``rmse`` (T,) and ``max_error`` (T,) (NaN: unsolved frames)."""
    r = np.asarray(rmse, dtype=np.float64)
    if r.ndim != 1:
        raise BlendrigError(f"rmse must have shape (T,); got {r.shape}")
    total, worst_frame = _total(r)
    if max_error is None:
        return TakeErrorResult(total, worst_frame, None, None)
    m = np.asarray(max_error, dtype=np.float64)
    if m.shape != r.shape:
        raise BlendrigError(f"max_error must have shape {r.shape} like rmse; got {m.shape}")
    _, worst_vertex_frame = _total(m)
    top = float(np.nanmax(m)) if np.isfinite(m).any() else None
    return TakeErrorResult(total, worst_frame, top, worst_vertex_frame)


def rigid_set_of(rig, rig_path, *, rigid_vertices=None, markers=None) -> tuple[np.ndarray, str]:
    """The rigid vertex set of a rig read from ``rig_path`` (ids, where they came from):
    :func:`blendrig.solve.rigid.rigid_set` with ``rigid_vertices`` (a file of ids the user
    named) and the ``vertex_indices.json`` beside the rig's file."""
    from ..io.take import RIGID_KEYS, read_vertex_ids, rigid_ids_beside
    from .rigid import rigid_set

    given = None
    if rigid_vertices is not None:
        given = (read_vertex_ids(rigid_vertices, "rigid", RIGID_KEYS), str(rigid_vertices))
    return rigid_set(rig, given=given, beside=lambda: rigid_ids_beside(rig_path), markers=markers,
                     rig_name=str(rig_path))


@dataclass(frozen=True)
class FinishedTakeResult:
    """What :func:`finish_take` did.

    Attributes
    ----------
    weights : (T, K) array     the curves written (smoothed when asked; NaN rows unsolved)
    rmse, max_error : (T,)     per-frame errors of those curves
    errors : TakeErrorResult   their summary
    channels : dict            the head-pose channels written (empty without a head pose)
    kind : str                 what was written
    notes : tuple of str       what the output format could not keep (one line each)
    """

    weights: np.ndarray
    rmse: np.ndarray
    max_error: np.ndarray
    errors: TakeErrorResult
    channels: dict
    kind: str
    notes: tuple


def finish_take(rig, weights, rmse, max_error, times, output, *, skipped=(), head=None, markers=None,
                smooth=None, bounded: bool = True, frames=None, source=None, per_frame=None,
                frames_name=None) -> FinishedTakeResult:
    """Smooth (optionally), write and sum up solved curves: the end of ``blendrig solve``.

    Parameters
    ----------
    rig : Rig
    weights : (T, K); rmse, max_error : (T,)   the solve's per-frame results
    times : (T,) seconds; output : path        the take's file (:func:`blendrig.io.take.write_take`)
    skipped : frame indices not solved
    head : Similarity of T, optional           the head pose (written as channels)
    markers : (L,) vertex ids of a marker solve
    smooth : dict, optional                    :func:`smooth_solved`'s options (method,
                                               process_noise, measurement_noise); the errors
                                               are then measured again against ``frames``
    bounded : bool                             hold smoothed curves to the rig's limits
    frames : (T, V, 3) array or a function giving it (read only for ``smooth``)
    source : the rig's own file (a glb/gltf edited in place)
    per_frame : path, optional                 a CSV of every frame's errors (and head pose)
    frames_name : the input named when no frame could be solved
    """
    from ..io.take import write_per_frame, write_take
    from .head import head_channels, remove_head_motion
    from .weights import frame_errors

    W = np.array(weights, dtype=np.float64)
    rmse = np.asarray(rmse, dtype=float)
    worst = np.asarray(max_error, dtype=float)
    T = len(W)
    if rmse.shape != (T,) or worst.shape != (T,):
        raise BlendrigError(f"rmse and max_error must have shape ({T},) like weights; got {rmse.shape} "
                            f"and {worst.shape}")
    skipped = np.asarray(skipped, dtype=np.int64)
    channels = head_channels(head) if head is not None else {}
    if smooth:
        W = smooth_solved(W, times, limits=rig.limits if bounded else None, skipped=skipped, **smooth)
        F = frames() if callable(frames) else frames
        if F is None:
            raise BlendrigError("frames are needed to measure the smoothed curves; got None")
        seen = F if head is None else remove_head_motion(F, head)
        rmse, worst = frame_errors(rig, seen, W, vertex_ids=markers)
    written = write_take(rig, output, times, W, channels, source=source, frames=frames_name)
    if per_frame is not None:
        from ..transform import rotation_angle

        cols = {"frame": np.arange(T), "time": times, "rmse": rmse, "max_error": worst,
                "skipped": np.isin(np.arange(T), skipped).astype(int)}
        if head is not None:
            cols["head_rotation_deg"] = rotation_angle(head.rotation)
            cols.update(channels)
        write_per_frame(per_frame, cols)
    return FinishedTakeResult(W, np.asarray(rmse, float), np.asarray(worst, float),
                              error_summary(rmse, worst), channels, written.kind, written.notes)
