"""Personalization's LR (paper 000 §3.1.1, eq. 4) over a capture larger than memory.

The LR rig solves normal equations whose sums ``AᵀA``, ``AᵀX`` and ``Σ X²`` run over frames
(:mod:`blendrig.personalize.lsq`), and the ridge's cross-validation needs the same sums per
contiguous block of frames (:class:`blendrig.personalize._ridge.FoldSums`). Both are sums, so
they are a *reduction* over frame chunks: each chunk (read from a memory-mapped ``.npy`` /
``.npz`` or a folder of frames, :mod:`blendrig.batch.frames`) gives its own per-block sums with
the existing :func:`~blendrig.personalize.lsq.accumulate`, the chunks' sums are added in a fixed
order, and :func:`~blendrig.personalize.fit_lr` solves from them (``normals=``) exactly as it
does in memory. Memory: one chunk of frames (float64) plus the sums, ``blocks·(K+1)·3V``
numbers, whatever the capture's length.

With a Dask ``client`` the chunks are summed on the workers (each reads its own frames) and the
partial sums are added pairwise on the cluster; without one they are summed here, one chunk
after the other.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..personalize import _ridge, lsq
from ..rig import Rig
from .frames import FrameSource, open_frames

__all__ = ["normal_sums", "fit_lr_chunked", "fold_layout", "DEFAULT_CHUNK_BYTES"]

#: float64 bytes of frames per chunk by default (lsq's own chunk: the one float64 copy).
DEFAULT_CHUNK_BYTES = lsq.CHUNK_BYTES


def fold_layout(train: np.ndarray, T: int, folds: int = 5) -> tuple[np.ndarray, int]:
    """(group of each frame (T,), number of blocks): the cross-validation blocks of
    :class:`blendrig.personalize._ridge.FoldSums` (and :func:`~blendrig.personalize.fit_lr`)."""
    n = _ridge.fold_count(len(train), folds)
    return _ridge.fold_groups(train, n, T), n


def _source(frames) -> FrameSource | np.ndarray:
    if isinstance(frames, (FrameSource, np.ndarray)):
        return frames
    return open_frames(frames)


def _read(src, start: int, stop: int) -> np.ndarray:
    return src.read(start, stop) if isinstance(src, FrameSource) else src[start:stop]


def _chunk_sums(src, start: int, stop: int, A, offset, groups, n, skin=None) -> list:
    """The per-block sums of frames ``start:stop`` (a task: reads only those frames); ``skin``
    (skin, names, muted): the frames are posed faces of a hybrid rig whose skinning at the
    weights (``A``'s columns past the first) is undone first."""
    X = _read(src, start, stop)
    if skin is not None:
        from ..skinning import unskin

        X = unskin(skin[0], skin[1], skin[2], A[:, 1:], X)
    return lsq.accumulate(X, A, offset, groups, n)


def _add(a: list, b: list) -> list:
    return [x + y for x, y in zip(a, b)]


def normal_sums(frames, design, offset, groups, n_groups: int, *, chunk_frames: int | None = None,
                client=None, progress=None, skin=None) -> list:
    """The normal sums per group of frames (``lsq.Normal`` each), chunk by chunk.

    Parameters
    ----------
    frames : FrameSource, (T, V, 3) array (a memory map is fine) or a path for :func:`open_frames`
    design : (T, n) the design rows ``[1 | W]``
    offset : (V, 3) the reference subtracted from every frame (the template's neutral)
    groups : (T,) int, the group of each frame (-1: not used); n_groups its count
    chunk_frames : frames per chunk (default: :data:`DEFAULT_CHUNK_BYTES` of float64)
    client : distributed.Client, optional: sum the chunks on its workers
    progress : callable, optional: ``progress(done, total, message=None)`` after each chunk
        summed here (with a ``client``, once when the sum is in)
    skin : (Skin, target names, muted), optional: the frames are posed faces of a hybrid rig;
        each chunk's skinning at its weights (``design``'s columns past the first) is undone
        before it is summed (:func:`blendrig.skinning.unskin`)

    Returns the same sums as ``lsq.accumulate(frames, ...)`` on the whole capture (to rounding:
    the chunks are added in a fixed order, whatever the workers' timing).
    """
    from ..validate import progress_callback

    progress_callback(progress)
    src = _source(frames)
    T, V = src.shape[0], src.shape[1]
    A = np.asarray(design, np.float64)
    g = np.asarray(groups)
    if A.shape[0] != T or g.shape != (T,):
        raise ShapeError(f"design and groups must have one row per frame ({T}); got {A.shape[0]} and {g.shape}")
    if chunk_frames is None:
        chunk_frames = max(1, DEFAULT_CHUNK_BYTES // (24 * V))
    if int(chunk_frames) < 1:
        raise BlendrigError(f"chunk_frames must be >= 1; got {chunk_frames}")
    off = np.asarray(offset, np.float64)
    bounds = [(s, min(T, s + int(chunk_frames))) for s in range(0, T, int(chunk_frames))]
    bounds = [(s, e) for s, e in bounds if (g[s:e] >= 0).any()]
    if not bounds:
        raise BlendrigError("no frame is in any group (nothing to sum)")
    if client is None:
        total = None
        for i, (s, e) in enumerate(bounds, start=1):
            part = _chunk_sums(src, s, e, A[s:e], off, g[s:e], n_groups, skin)
            total = part if total is None else _add(total, part)
            del part
            if progress is not None:
                progress(i, len(bounds))
        return total
    if isinstance(src, np.ndarray):
        raise BlendrigError("normal_sums with a client needs frames the workers can read: a FrameSource or a path")
    off_f = client.scatter(off, broadcast=True)
    parts = [client.submit(_chunk_sums, src, s, e, A[s:e], off_f, g[s:e], n_groups, skin, pure=False)
             for s, e in bounds]
    while len(parts) > 1:  # pairwise, in order: the sum does not depend on which chunk ends first
        parts = [client.submit(_add, parts[i], parts[i + 1], pure=False) if i + 1 < len(parts) else parts[i]
                 for i in range(0, len(parts), 2)]
    out = parts[0].result()
    if progress is not None:
        progress(len(bounds), len(bounds))
    return out


def fit_lr_chunked(template: Rig, frames, weights, *, names=None, ridge="auto", tie="auto", train=None,
                   folds: int = 5, chunk_frames: int | None = None, client=None, progress=None):
    """:func:`blendrig.personalize.fit_lr` over a capture read chunk by chunk.

    Parameters
    ----------
    template : Rig             linear (no in-betweens or combinations), the capture's topology
    frames : path, FrameSource or (T, V, 3) array (a memory map)
    weights : (T, K_c) the device's coefficients (``names`` their channels, any convention)
    ridge, tie, train, folds : as for ``fit_lr``
    chunk_frames, client, progress : see :func:`normal_sums` (``progress`` counts the chunks)

    Returns
    -------
    LRFitResult
        The same fit as ``fit_lr(template, frames_in_memory, weights, ...)`` (to rounding):
        its ``rig(template)`` is the person's LR rig.
    """
    from ..personalize import capture_weights, fit_lr
    from ..personalize.regression import _check_template

    _check_template(template)
    src = _source(frames)
    T, V = src.shape[0], src.shape[1]
    if V != template.V or len(src.shape) != 3 or src.shape[2] != 3:
        raise ShapeError(f"capture frames have shape {tuple(src.shape)}; the template has {template.V} vertices "
                         "(frames must be (T, V, 3) on the template's topology)")
    W = capture_weights(template, weights, names)
    if W.shape[0] != T:
        raise ShapeError(f"weights must have one row per frame ({T}); got {W.shape[0]} rows")
    rows = np.arange(T) if train is None else np.unique(np.asarray(train, np.int64))
    if rows.size and (rows.min() < 0 or rows.max() >= T):
        raise BlendrigError(f"train must hold frame indices in 0..{T - 1}")
    if len(rows) < 4:
        raise BlendrigError(f"the chunked LR needs at least 4 training frames; got {len(rows)}")
    A = lsq.design(W)
    offset = np.asarray(template.neutral, np.float64)
    groups, n = fold_layout(rows, T, folds)
    # a hybrid template's blendshapes are fitted in the bind pose (as personalize_session fits them)
    skin = None if template.skin is None else (template.skin, template.names, template.muted)
    parts = normal_sums(src, A, offset, groups, n, chunk_frames=chunk_frames, client=client, progress=progress,
                        skin=skin)
    # given the per-block sums, fit_lr needs no frames at all
    return fit_lr(template, None, W, ridge=ridge, train=rows, normals=parts, tie=tie, folds=folds)
