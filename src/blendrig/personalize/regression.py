"""Personalized blendshapes by linear regression from a capture session (paper 000 §3.1.1).

A capture session gives, per frame j, a face mesh F_j (V,3) and the device's coefficients W_j
(K,). The person's own rig — neutral B0 and deltas D — minimizes ``Σ_j MSE(F_j, F_l)`` with the
LR face ``F_l = B0 + Σ_k w_jk D_k`` (eq. 4). That is linear least squares in (B0, D), solved here
exactly from its normal equations (accumulated over the frames in chunks), not by epochs of
gradient descent.

Real coefficients make the problem ill-posed: a device channel that feeds two rig targets
(Live Link's browInnerUp drives ICT's browInnerUp_L and _R alike) gives two identical columns,
and left/right channels correlate above 0.99. The default therefore adds a ridge term pulling
each delta toward the template's, ``ridge · Σ_k |D_k − D_k^template|²`` — ``ridge`` counts
"virtual frames" showing the template's target at weight 1 — with its strength picked by
cross-validation over contiguous blocks of frames. ``ridge=0`` is the paper's plain LR (the
minimum-norm solution where the columns are degenerate). Targets the session never uses keep
the template's delta.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..validate import as_array
from ..errors import BlendrigError, ShapeError
from ..rig import Rig
from ..threads import one_blas_thread
from . import _ridge, lsq

from ._capture import USED_TOL, ColumnsResult, capture_weights, column_report, map_capture
from .broken import BrokenFramesResult, candidates, detect_broken, paper_rule

__all__ = ["RIDGE_GRID", "ColumnsResult", "LRFitResult", "PersonalizationResult", "column_report",
           "capture_weights", "map_capture", "fit_lr", "personalize", "EXCLUDE_MODES"]

# Candidate ridge strengths (virtual frames per target) tried by ridge="auto".
RIDGE_GRID = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)
# Candidate strengths of the left/right tie (virtual frames), tried by tie="auto".
TIE_GRID = (0.0, 10.0, 100.0, 1e3, 1e4, 1e5)
# Tie strength when "auto" has no held-out blocks to choose on.
DEFAULT_TIE = 1e3
# Ridge of the detection passes (before the strength is chosen on clean frames).
DETECT_RIDGE = 1.0
# Refits of the broken-frame judge at most (each without every candidate so far).
DETECT_PASSES = 4
# Coordinates the judge's frame errors and residuals are measured on at most (the vertices of
# a fixed random subset: a glitch and a missing shape both move many vertices, and the judge
# only ranks and compares frames; the fits themselves use every coordinate).
DETECT_COORDS = 8000
EXCLUDE_MODES = ("auto", "paper", "none")
# Ridge (virtual frames) holding a delta at the template's outside the template target's support.
LOCAL_RIDGE = 1e4
# Default support threshold of personalize (fraction of a target's largest displacement);
# e.g. 0.02. Off by default: on the planted ICT experiment it raised the LR error.
LOCALIZE = None


@dataclass(frozen=True, eq=False)
class LRFitResult:
    """A fitted linear model ``F = offset + [1 | W] Θ``.

    Attributes
    ----------
    theta : (K+1, 3V)     row 0 the neutral minus ``offset``, then the deltas
    offset : (V, 3)       the reference neutral subtracted from the frames (the template's)
    ridge : float         the strength used
    ridge_table : list of (ridge, held-out RMSE) from the cross-validation (empty when fixed)
    rank : int            rank of the solved system (K+1 minus fixed rows when full)
    fixed : tuple of str  targets held at the template's delta (never used in the session)
    seconds : float       wall time of the fit
    tie : float           strength of the left/right tie (0: none; see :mod:`._tie`)
    tie_table : list of (strength, held-out RMSE) from the cross-validation
    tie_map : the tie used (``blendrig.personalize._tie.Tie``, for refits such as augmentation) or None
    """

    theta: np.ndarray
    offset: np.ndarray
    ridge: float
    ridge_table: list = field(default_factory=list)
    rank: int = 0
    fixed: tuple[str, ...] = ()
    seconds: float = 0.0
    tie: float = 0.0
    tie_table: list = field(default_factory=list)
    tie_map: object = None

    @property
    def neutral(self) -> np.ndarray:
        return self.offset + self.theta[0].reshape(-1, 3)

    @property
    def deltas(self) -> np.ndarray:
        return self.theta[1:].reshape(self.theta.shape[0] - 1, -1, 3)

    def rig(self, template: Rig, names=None) -> Rig:
        """The template with this fit's neutral and deltas (its masks dropped: the fit learned
        the masked deltas). ``names`` renames the targets; it must have one name per template
        target (the fit has exactly the template's targets)."""
        names = template.names if names is None else tuple(names)
        if len(names) != template.K or self.theta.shape[0] != template.K + 1:
            raise BlendrigError(f"rig(): names must give one name per template target "
                                f"({template.K}); got {len(names)}")
        return template.replace(neutral=self.neutral, deltas=self.deltas, masks=None, names=names)


def _total(parts: list) -> "lsq.Normal":
    """The sum of ``parts`` as a new Normal (the caller's parts stay as they were); the (n, 3V)
    sums are added in column halves on the sum threads."""
    if len(parts) == 1:
        return parts[0]
    AtX = np.empty_like(parts[0].AtX)
    sq = np.empty_like(parts[0].sq_cols)

    def add(cols: slice) -> None:
        np.add(parts[0].AtX[:, cols], parts[1].AtX[:, cols], out=AtX[:, cols])
        np.add(parts[0].sq_cols[cols], parts[1].sq_cols[cols], out=sq[cols])
        for p in parts[2:]:
            AtX[:, cols] += p.AtX[:, cols]
            sq[cols] += p.sq_cols[cols]

    C = AtX.shape[1]
    w = lsq._workers()
    lsq.parallel_map(add, [slice(C * i // w, C * (i + 1) // w) for i in range(w)])
    return lsq.Normal(sum(p.AtA for p in parts), AtX, sq, sum(p.count for p in parts))


def _one_sum(frames, A, offset, rows, T) -> "lsq.Normal":
    groups = np.full(T, -1)
    groups[rows] = 0
    return lsq.accumulate(frames, A, offset, groups, 1)[0]


def _check_normals(normals, n: int, C: int) -> list:
    """Validate precomputed normal sums: a non-empty list of ``lsq.Normal`` of n rows, C coordinates."""
    if isinstance(normals, lsq.Normal):
        normals = [normals]
    if not isinstance(normals, (list, tuple)) or not normals:
        raise BlendrigError(f"normals must be a non-empty list of normal sums; got {type(normals).__name__}")
    for i, p in enumerate(normals):
        if not isinstance(p, lsq.Normal):
            raise BlendrigError(f"normals[{i}] must be a normal sum (lsq.Normal); got {type(p).__name__}")
        if p.AtA.shape != (n, n) or p.AtX.shape != (n, C) or p.sq_cols.shape != (C,):
            raise ShapeError(f"normals[{i}] must have AtA ({n}, {n}), AtX ({n}, {C}) and sq_cols ({C},) "
                             f"for this template and weights; got {p.AtA.shape}, {p.AtX.shape}, {p.sq_cols.shape}")
    return list(normals)


def _theta_of(rig: Rig, offset) -> np.ndarray:
    th = np.empty((rig.K + 1, 3 * rig.V))
    th[0] = (rig.neutral - offset).reshape(-1)
    th[1:] = rig.deltas.reshape(rig.K, -1)
    return th


def support_penalty(deltas, fraction: float, strength: float | None = None) -> np.ndarray:
    """Extra ridge (K, V): ``strength`` where ``|d_k(v)| < fraction · max_v |d_k(v)|``, else 0."""
    d = np.linalg.norm(np.asarray(deltas, np.float64), axis=2)
    peak = d.max(axis=1, keepdims=True)
    return np.where(d < float(fraction) * np.maximum(peak, 1e-300), LOCAL_RIDGE if strength is None else strength, 0.0)


def fit_lr(
    template: Rig,
    frames,
    weights,
    *,
    ridge="auto",
    train=None,
    prior=None,
    folds: int = 5,
    grid=RIDGE_GRID,
    normals: list | None = None,
    localize: float | None = None,
    tie="auto",
) -> LRFitResult:
    """Fit the person's neutral and deltas to captured frames (paper 000 eq. 4), exactly.

    Parameters
    ----------
    template : Rig
        Gives the vertex count, the reference neutral and the ridge prior (its deltas).
    frames : (T, V, 3) array (float32 is fine; never copied whole), or None
        None when ``normals`` are given: the fit then needs only those sums (a capture larger
        than memory, summed chunk by chunk or on a cluster, :mod:`blendrig.batch.lr`).
    weights : (T, K) array, the template's columns (see :func:`capture_weights`)
    ridge : "auto" or float >= 0
        "auto": cross-validate over ``grid``; 0: the paper's plain LR.
    train : (n,) int, optional
        Frames used for the fit (default all).
    prior : (K, V, 3), optional
        What the ridge pulls toward (default the template's deltas).
    folds : int
        Contiguous blocks of the cross-validation.
    normals : list of ``lsq.Normal``, optional
        Precomputed sums of the ``train`` frames per cross-validation block (the blocks of
        ``_ridge.fold_groups``; one block when the ridge is fixed is fine): saves the pass over
        the frames, which may then be None.
    localize : float, optional
        With a ridge, also hold each delta at the template's (``LOCAL_RIDGE`` virtual frames)
        on the vertices where the template's target moves less than this fraction of its
        largest displacement: a target moves where the template's does, so capture noise is
        not learned into it across the whole face (see :func:`support_penalty`). The local
        solve has no left/right tie: with ``localize``, "auto" turns the tie off (the result
        reports 0) and an explicit tie strength is an error.
    tie : "auto", float >= 0 or None
        Strength (virtual frames) of the left/right tie of every _L/_R pair of targets: their
        asymmetry ``(d_L − M d_R)`` is pulled toward the template's while their symmetric part
        is learned from the data (see :mod:`blendrig.personalize._tie`; capture coefficients drive
        the two halves almost alike, so the data cannot tell the asymmetry). "auto": chosen on
        the held-out blocks from ``TIE_GRID`` (with the ridge), off with ``ridge=0``; None or
        0: off.
    """
    t0 = time.perf_counter()
    rows = train
    if frames is None:
        if normals is None:
            raise BlendrigError("frames may be None only when normals (the per-block normal sums) are given")
        W = as_array(weights, "weights", (None, template.K))
    else:
        frames = lsq.check_frames(frames, template.V)
        W = as_array(weights, "weights", (frames.shape[0], template.K))
    T, K = W.shape
    rows = np.arange(T) if rows is None else np.asarray(rows, np.int64)
    if normals is not None:
        normals = _check_normals(normals, K + 1, 3 * template.V)
    offset = np.asarray(template.neutral, np.float64)
    pri = np.zeros((K + 1, 3 * template.V))
    pri[1:] = (template.deltas if prior is None else as_array(prior, "prior", (K, template.V, 3))).reshape(K, -1)
    used = np.abs(W[rows]).max(axis=0) > USED_TOL if len(rows) else np.zeros(K, bool)
    fixed = np.concatenate([[False], ~used])
    auto = isinstance(ridge, str)
    if auto and ridge != "auto":
        raise BlendrigError(f"ridge must be 'auto' or a number >= 0; got {ridge!r}")
    if not auto:
        ridge = float(ridge)
        if not np.isfinite(ridge) or ridge < 0:
            raise BlendrigError(f"ridge must be 'auto' or a finite number >= 0; got {ridge}")
    n_free = int((~fixed).sum())
    if (not auto and ridge == 0) and len(rows) < n_free:
        raise BlendrigError(
            f"{len(rows)} frames cannot determine a neutral and {n_free - 1} deltas "
            f"(fewer frames than unknowns: underdetermined); regularization is required: use "
            f"ridge > 0 or ridge='auto' (--ridge auto)")
    if len(rows) == 0:
        raise BlendrigError("no frames left to fit (all were excluded)")
    A = lsq.design(W)
    table: list = []
    tie_auto = isinstance(tie, str)
    if tie_auto and tie != "auto":
        raise BlendrigError(f"tie must be 'auto', a number >= 0 or None; got {tie!r}")
    tie_obj = None
    if tie is not None and not (tie_auto and not auto and ridge == 0):
        if not tie_auto and (not np.isfinite(float(tie)) or float(tie) < 0):
            raise BlendrigError(f"tie must be 'auto', a finite number >= 0 or None; got {tie}")
        from ._tie import make_tie

        tie_obj = make_tie(template.names, template.neutral, free=used,
                           strength=0.0 if tie_auto else float(tie))
        if tie_obj is not None and not tie_auto and tie_obj.strength == 0:
            tie_obj = None
    tie_table: list = []
    if auto:
        nf = _ridge.fold_count(len(rows), folds)
        if normals is not None and len(normals) != nf:
            raise BlendrigError(f"normals must hold the sums of the {nf} cross-validation blocks of "
                                f"{len(rows)} training frames (folds={folds}); got {len(normals)}")
        if nf > 1:
            groups = _ridge.fold_groups(rows, nf, T)
            parts = lsq.accumulate(frames, A, offset, groups, nf) if normals is None else normals
            total = _total(parts)
            ridge, table, tie_obj, tie_table = _ridge.choose(
                parts, total, pri, fixed, grid, len(rows), tie_obj, tie_auto, TIE_GRID)
        else:
            ridge = DETECT_RIDGE
            total = _total(normals) if normals is not None else _one_sum(frames, A, offset, rows, T)
    elif normals is not None:
        total = _total(normals)
    else:
        total = _one_sum(frames, A, offset, rows, T)
    if tie_obj is not None and tie_auto and not tie_table:
        tie_obj = tie_obj.with_strength(DEFAULT_TIE)
    with one_blas_thread():
        theta, rank = lsq.solve(total, ridge, pri, fixed, tie_obj)
    if localize is not None and ridge > 0:
        # the support penalty is per vertex, the tie couples each vertex with its mirror: the
        # local solve has no tie, so the fit reports none (asked for explicitly, it is an error)
        if tie_obj is not None and not tie_auto:
            raise BlendrigError("localize and a left/right tie cannot be combined; pass tie=None "
                                "(or tie='auto', which localize turns off)")
        tie_obj, tie_table = None, []
        extra = np.zeros((K + 1, template.V))
        extra[1:] = support_penalty(template.deltas if prior is None else prior, localize)
        theta = lsq.solve_local(total, ridge, pri, extra, fixed)
    names = tuple(template.names[k] for k in np.flatnonzero(~used))
    return LRFitResult(theta, offset, float(ridge), table, rank, names, time.perf_counter() - t0,
                 0.0 if tie_obj is None else tie_obj.strength, tie_table, tie_obj)


@dataclass(frozen=True, eq=False)
class PersonalizationResult:
    """The result of :func:`personalize`.

    Attributes
    ----------
    rig : Rig                 the person's rig (the template's names, faces, limits)
    fit : LRFitResult
    weights : (T, K)          the capture's coefficients on the template's targets
    excluded : (n,) int       frames kept out of the fit (broken, by the rule chosen, or given)
    broken : BrokenFramesResult | None
    columns : ColumnsResult
    train : (m,) int          frames the fit used
    mse_template, mse_lr : (T,) per-frame MSE of the template as it is and of the LR face
    """

    rig: Rig
    fit: LRFitResult
    weights: np.ndarray
    excluded: np.ndarray
    broken: BrokenFramesResult | None
    columns: ColumnsResult
    train: np.ndarray
    mse_template: np.ndarray
    mse_lr: np.ndarray


def _check_template(template: Rig) -> None:
    if not isinstance(template, Rig):
        raise BlendrigError(f"template must be a Rig; got {type(template).__name__}")
    if template.inbetweens or template.combinations:
        raise BlendrigError("personalize needs a linear template (no in-betweens or combination "
                            "shapes); remove them from the template first")


def _same_triangles(a: np.ndarray, b: np.ndarray) -> bool:
    """The same set of triangles, whatever their order and starting corner."""
    if a.shape != b.shape:
        return False
    key = lambda f: np.unique(np.sort(np.asarray(f, np.int64), axis=1), axis=0)  # noqa: E731
    return np.array_equal(key(a), key(b))


def check_capture(template: Rig, frames, faces=None) -> np.ndarray:
    """Validate a capture against the template: same vertex count and, when the capture brings
    its triangles, the same topology."""
    arr = lsq.check_frames(frames, template.V)
    if faces is not None:
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or not _same_triangles(f, template.faces):
            raise BlendrigError(
                f"the capture's topology differs from the template's (capture: {len(f)} "
                f"triangles, template: {template.M}, or the same count on other vertices); "
                "carrying a template onto another topology is not supported here")
    return arr


def personalize(
    template: Rig,
    frames,
    weights,
    *,
    names=None,
    faces=None,
    ridge="auto",
    exclude="auto",
    train=None,
    detect_options: dict | None = None,
    localize: float | None = LOCALIZE,
    tie="auto",
    bind_pose: bool = False,
) -> PersonalizationResult:
    """Build the person's rig from a capture session (paper 000 §3.1.1, with broken frames
    removed and a cross-validated ridge toward the template).

    Parameters
    ----------
    template : Rig
        Same topology as the capture (a linear rig: no in-betweens or combinations).
    frames : (T, V, 3) array
        The captured meshes (float32 is enough; never copied whole).
    weights : (T, K_c) array
        The device's coefficients per frame; ``names`` gives their channel names (any
        convention), else the columns must be the template's targets.
    faces : (M, 3) int, optional
        The capture's triangles, when known: must match the template's.
    ridge : "auto" or float >= 0
        See :func:`fit_lr`; 0 is the paper's plain LR.
    exclude : "auto", "paper", "none" or frame indices
        Broken frames: detected ("auto", see :mod:`blendrig.personalize.broken`; the take's
        continuity decides when the coefficients follow each other in time, see
        :func:`is_take`, else the recurrence test), the paper's
        multiples of 300 ± 5 ("paper"), none, or the given frames.
    train : frame indices, optional
        The frames to learn from (default all); the others are only scored (held out).
    localize : float or None
        See :func:`fit_lr` (default ``LOCALIZE``; None: a plain ridge; no effect with ridge 0).
    tie : "auto", float or None
        The left/right tie of :func:`fit_lr` (default "auto": chosen on held-out blocks).
    bind_pose : bool
        For a hybrid template (a ``skin`` of driven joints, paper 001 §3.4): True when ``frames``
        are already in its bind pose. Default False: they are posed faces, and the skinning at
        each frame's weights is undone first (:func:`blendrig.skinning.unskin`), so the
        blendshapes are fitted where the rig adds them; the rig keeps the skin.
    """
    _check_template(template)
    if not isinstance(bind_pose, (bool, np.bool_)):
        raise BlendrigError(f"bind_pose must be True or False; got {bind_pose!r:.40}")
    frames = check_capture(template, frames, faces)
    W = capture_weights(template, weights, names)
    T = frames.shape[0]
    if W.shape[0] != T:
        raise ShapeError(f"weights must have one row per frame ({T}); got {W.shape[0]} rows")
    if template.skin is not None and not bind_pose:
        from ..skinning import unskin

        frames = unskin(template.skin, template.names, template.muted, W, frames)
    train = np.arange(T) if train is None else np.unique(np.asarray(train, np.int64))
    if train.size and (train.min() < 0 or train.max() >= T):
        raise BlendrigError(f"train must hold frame indices in 0..{T - 1}")
    cols = column_report(W[train], template.names)
    A = lsq.design(W)
    offset = np.asarray(template.neutral, np.float64)
    report = None
    fold_sums = _ridge.FoldSums(frames, A, offset, train)
    if isinstance(exclude, str):
        if exclude not in EXCLUDE_MODES:
            raise BlendrigError(f"exclude must be one of {', '.join(map(repr, EXCLUDE_MODES))} "
                                f"or frame indices; got {exclude!r}")
        if exclude == "paper":
            excluded = paper_rule(T)
        elif exclude == "none":
            excluded = np.zeros(0, np.int64)
        else:
            excluded, report = _detect(template, frames, W, A, offset, train, detect_options or {},
                                       fold_sums)
    else:
        excluded = np.unique(np.asarray(exclude, np.int64))
        if excluded.size and (excluded.min() < 0 or excluded.max() >= T):
            raise BlendrigError(f"exclude must hold frame indices in 0..{T - 1}")
    rows = np.setdiff1d(train, excluded)
    fit = fit_lr(template, frames, W, ridge=ridge, train=rows, normals=fold_sums.without(excluded),
                 localize=localize, tie=tie)
    rig = fit.rig(template).with_metadata(personalized={
        "ridge": fit.ridge, "tie": fit.tie, "excluded_frames": [int(i) for i in excluded],
        "unused_targets": list(fit.fixed)})
    mse_lr, mse_t = lsq.frame_mses(frames, A, [fit.theta, _theta_of(template, offset)], offset)
    return PersonalizationResult(rig, fit, W, excluded, report, cols, rows, mse_t, mse_lr)


# A session is a take (frames in time order at video rate) when the device's coefficients
# follow themselves from frame to frame: the median lag-1 correlation of the channels that move
# is above this (a real 30 fps take: above 0.9; shuffled frames or separate scans: about 0).
TAKE_CORRELATION = 0.5


def is_take(weights) -> bool:
    """Whether the coefficients (T, K) look like a take in time order (see ``TAKE_CORRELATION``);
    the broken-frame test then uses the take's continuity."""
    W = np.asarray(weights, np.float64)
    if len(W) < 8:
        return False
    a, b = W[:-1], W[1:]
    sa, sb = a.std(axis=0), b.std(axis=0)
    moving = (sa > 1e-9) & (sb > 1e-9)
    if not moving.any():
        return False
    c = ((a - a.mean(0)) * (b - b.mean(0))).mean(0)[moving] / (sa[moving] * sb[moving])
    return bool(np.median(c) > TAKE_CORRELATION)


def _detect(template, frames, W, A, offset, train, options, sums) -> tuple[np.ndarray, BrokenFramesResult]:
    """Broken frames judged by a fit that has seen none of the candidates (see
    :mod:`blendrig.personalize.broken`): fit, take the outlier frames as candidates, refit
    without every candidate, take the candidates of that fit, and repeat until they settle
    (at most ``DETECT_PASSES`` refits); the last fit's residuals decide which are broken."""
    opts = dict(options)
    if opts.get("temporal", "auto") == "auto":
        opts["temporal"] = is_take(W)
    z, ratio = opts.get("z", 10.0), opts.get("ratio", 4.0)
    usable = np.ones(len(W), bool)  # held-out frames are judged too (by the train fit)
    # the judge looks at a fixed random subset of the vertices, copied out once
    V = template.V
    if 3 * V > DETECT_COORDS:
        verts = np.sort(np.random.default_rng(0).choice(V, DETECT_COORDS // 3, replace=False))
        seen, seen_off = np.ascontiguousarray(frames[:, verts]), offset[verts]
        coords = (verts[:, None] * 3 + np.arange(3)).ravel()
    else:
        seen, seen_off, coords = frames, offset, slice(None)
    out = np.zeros(0, np.int64)
    for _ in range(DETECT_PASSES):
        rows = np.setdiff1d(train, out)
        fit = fit_lr(template, frames, W, ridge=DETECT_RIDGE, train=rows,
                     normals=sums.without(out), tie=None)
        theta = fit.theta[:, coords]
        mse = lsq.frame_mse(seen, A, theta, seen_off)
        cand, _ = candidates(mse, usable, z, ratio)
        # a frame once a candidate stays out of the judge: otherwise the fit bends back to it
        new = np.union1d(out, cand)
        if len(new) == len(out):
            break
        out = new
    report = detect_broken(mse, lambda idx: lsq.residuals(seen, A, theta, seen_off, idx), usable, **opts)
    return report.broken, report
