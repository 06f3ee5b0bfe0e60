"""``solve_weights``: blendshape weights from captured 3D geometry (dense frames or markers).

Performance-driven animation from 3D capture (paper 001 §5.2) fits, per frame, the weights whose
face is closest to the captured one; with slider limits this is the convex QP solved exactly by
:mod:`blendrig.solve.bounded`; rigs with in-betweens or combination shapes are not linear in the
weights and go through :mod:`blendrig.solve.nonlinear`. Head motion is removed first when asked
(:mod:`blendrig.solve.rigid`), and :func:`frame_errors` measures any weights against frames the
way the solver does.
"""

from __future__ import annotations

import numpy as np

from ..validate import (as_array, check_choice, nonnegative, progress_callback, 
                        vertex_ids as check_ids)
from ..errors import BlendrigError, ShapeError
from ..rig import Rig
from ..threads import blas_threads
from .bounds import resolve_bounds
from .linear import check_nan, linear_system, penalty, solve_unconstrained
from .result import SolveResult

__all__ = ["solve_weights", "frame_errors"]

NAN_MODES = ("skip", "error")


# The rigid options solve_weights checks itself, with what each must be (align_frames' own
# checks cover robust and loss, and unknown names).
_RIGID_NUMBERS = {"trim": (0.0, 0.9, True), "tuning": (0.0, np.inf, False), "tol": (0.0, np.inf, False)}


def _rigid_options(rigid: dict, rig: Rig) -> dict:
    """``rigid={...}`` with each value checked, so a wrong type is a BlendrigError naming the
    option (never a TypeError from inside the alignment)."""
    out = {}
    for key, value in rigid.items():
        label = f"rigid[{key!r}]"
        if key == "vertex_ids":
            out[key] = check_ids(value, label, rig.V, min_count=3)
        elif key == "scale":
            if not isinstance(value, (bool, np.bool_)):
                raise BlendrigError(f"{label} must be True or False; got {value!r:.40}")
            out[key] = bool(value)
        elif key == "max_iter":
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise BlendrigError(f"{label} must be a positive integer; got {value!r:.40}")
            out[key] = int(value)
        elif key in _RIGID_NUMBERS:
            lo, hi, closed = _RIGID_NUMBERS[key]
            if key == "tuning" and value is None:
                out[key] = None
                continue
            ok = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
            v = float(value) if ok else float("nan")
            if not (np.isfinite(v) and (lo <= v if closed else lo < v) and v <= hi):
                rng = f"in [{lo:g}, {hi:g}]" if closed else "a finite number > 0"
                raise BlendrigError(f"{label} must be {rng}; got {value!r:.40}")
            out[key] = v
        else:
            out[key] = value  # names and the remaining options: align_observed checks them
    return out


def _confidences(confidences, V: int, vertices) -> np.ndarray | None:
    if confidences is None:
        return None
    L = V if vertices is None else len(vertices)
    c = as_array(confidences, "confidences", (None,))
    if c.shape[0] == V and vertices is not None and L != V:
        c = c[vertices]
    if c.shape != (L,):
        expect = f"({V},)" if vertices is None else f"({L},) (one per marker) or ({V},)"
        raise ShapeError(f"confidences must have shape {expect}; got {np.shape(confidences)}")
    if np.any(c < 0) or not np.any(c > 0):
        raise BlendrigError("confidences must be >= 0 and not all zero")
    return c


def _frames(rig: Rig, frames, verts):
    """(T, V or L, 3) float array and whether the input was a single frame."""
    V = rig.V
    arr = np.asarray(frames)
    if arr.dtype.kind not in "fiu":
        raise ShapeError(f"frames must be a numeric array; got {arr.dtype}")
    single = arr.ndim == 2
    if single:
        arr = arr[None]
    L = V if verts is None else len(verts)
    allowed = (V,) if verts is None else (L, V)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[1] not in allowed:
        expect = (f"(T, {V}, 3) or ({V}, 3)" if verts is None
                  else f"(T, {L}, 3) (the markers) or (T, {V}, 3)")
        raise ShapeError(f"frames must have shape {expect} to match the rig; got {np.shape(frames)}")
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float64)
    return arr, single


def solve_weights(
    rig: Rig,
    frames,
    *,
    bounds=True,
    l2: float = 0.0,
    l2_target=None,
    l1: float = 0.0,
    vertex_ids=None,
    confidences=None,
    rigid=False,
    nan: str = "skip",
    dtype=None,
    max_iter: int | None = None,
    progress=None,
    sum_to_one: bool = False,
) -> SolveResult:
    """Weights that reproduce captured frames, one independent fit per frame.

    Each frame minimizes (paper 001 §5.2; L1 as the sparsity prior of §7.6)::

        Σ_v c_v |f_v − b0_v − Σ_k w_k d_kv|²  +  l2 |w − w0|²  +  l1 Σ_k |w_k|
        subject to  lo_k ≤ w_k ≤ hi_k    (and Σ_k w_k = 1 with ``sum_to_one``)

    over the observed vertices v. With no bounds and no L1 this is the closed-form least-squares
    solve (normal equations cached per rig); otherwise the exact optimum of the convex QP; rigs
    with in-betweens or combination shapes are solved by projected Gauss–Newton from the
    linear solution, and hybrid rigs (a ``skin`` of driven joints) by Gauss–Newton through the
    skinning (:mod:`blendrig.solve.skinned`). Muted targets get weight 0.

    Parameters
    ----------
    rig : Rig
    frames : (T, V, 3) or (V, 3) array
        Captured meshes in the rig's space and units; with ``vertex_ids`` also (T, L, 3) marker
        positions. NaN marks a missing marker or a dropped frame (see ``nan``). float32 input
        stays float32 until the per-chunk product.
    bounds : True, False or (K, 2) array
        True: the rig's slider limits; False: unconstrained; an array: (min, max) per target
        (may hold -inf / inf).
    l2 : float
        Weight of the Tikhonov term toward ``l2_target`` (default toward zero).
    l2_target : (K,) or (T, K) array, optional
        The pose w0 the L2 term pulls toward (e.g. the previous solve, or a neutral pose).
    l1 : float
        Weight of the L1 term; larger values give sparser weights.
    vertex_ids : (L,) int array, optional
        Marker vertex ids: fit only these vertices (partial observation).
    confidences : (V,) or (L,) array, optional
        Per-vertex weights c_v >= 0 (default 1).
    rigid : bool or dict
        Remove head motion first (paper 001 §5.3) with :func:`blendrig.solve.rigid.align_frames`.
        True: a rigid motion (no scale), robust (trimmed), on the rig's rigid vertices —
        ``metadata["rigid_vertices"]`` when the rig has them, else the vertices its targets
        move least (:func:`blendrig.solve.rigid.rigid_vertices`). A dict holds align_frames
        options that replace those defaults, e.g. ``{"vertex_ids": ids, "scale": True,
        "robust": "irls"}``. With markers, the rigid ids that are markers carry the
        alignment. The result's ``head_pose`` holds the fitted poses.
    nan : "skip" or "error"
        What to do with frames holding NaN or inf in an observed vertex: skip them (NaN rows,
        listed in ``result.skipped``) or raise.
    dtype : float64, float32 or None
        Precision of the per-frame products over vertices (solves are always float64).
        None (default): the frames' own — float32 frames get float32 products, each a sum of
        float32 blocks of 64 coordinates added in float64 (the optimum's objective agrees with
        the float64 solve's to about 1e-10 relative on a real take; ``rmse``, ``max_error``
        and ``objective`` are measured in float32, to about 1e-7), other frames float64.
        Where a rig's targets are local (a real face rig's are: facecap's move 18% of its
        vertex-target pairs), both products skip the exact zeros of the deltas, segment by
        segment (see :mod:`blendrig.solve.linear`): the same sums at a fraction of the work.
    max_iter : int, optional
        Iteration cap of the iterative solvers.
    progress : callable, optional
        ``progress(done, T)`` after each chunk of frames, with the number of frames finished so
        far (increasing, the last call gets T; see :func:`blendrig.validate.progress_callback`).
        The chunks are those the solver streams anyway, so the result is the same as without
        it (rigs with in-betweens or combinations: the same optimum, to rounding). Default:
        silent.
    sum_to_one : bool
        Convex weights (paper 001 §7.5, eq. 7): also hold Σ_k w_k = 1, the whole-face form's
        affine constraint (with weights summing to one, b0 + Σ w_k d_k is the combination
        Σ w_k B_k of the whole-face targets B_k = b0 + d_k). Exact, with or without ``bounds``
        (with the rig's [0, 1] limits the weights are convex); muted targets stay at 0. Bounds
        whose minimums sum above 1 (or maximums below 1) are refused. Rigs with in-betweens,
        combination shapes, pose correctives or a skin are not supported.

    Returns
    -------
    SolveResult
        ``weights (T, K)``, per-frame ``rmse``, ``max_error``, ``objective``, ``iterations``,
        ``skipped``, ``head_pose``; single-frame input drops the leading T.

    Examples
    --------
    >>> res = solve_weights(rig, evaluate(rig, w))      # doctest: +SKIP
    >>> np.allclose(res.weights, w)                     # doctest: +SKIP
    True
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    check_choice(nan, "nan", NAN_MODES)
    if dtype is None:
        dtype = np.float32 if getattr(frames, "dtype", None) == np.float32 else np.float64
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise BlendrigError(f"dtype must be float32 or float64; got {dtype}")
    if rigid is not False and rigid is not True and not isinstance(rigid, dict):
        raise BlendrigError(f"rigid must be True, False or a dict of align_frames options; got {rigid!r:.60}")
    if isinstance(rigid, dict):
        rigid = _rigid_options(rigid, rig)
    K = rig.K
    verts = None if vertex_ids is None else check_ids(vertex_ids, "vertex_ids", rig.V, unique=True)
    arr, single = _frames(rig, frames, verts)
    T = arr.shape[0]
    L = rig.V if verts is None else len(verts)
    conf = _confidences(confidences, rig.V, verts)
    lo, hi = resolve_bounds(rig, bounds)
    l2 = nonnegative(l2, "l2")
    l1 = nonnegative(l1, "l1")
    target = None
    if l2_target is not None:
        target = as_array(l2_target, "l2_target", (None,) * np.ndim(l2_target))
        if target.shape == (K,):
            target = np.broadcast_to(target, (T, K))
        elif single and target.shape == (1, K):
            pass
        elif target.shape != (T, K):
            raise ShapeError(f"l2_target must have shape ({K},) or ({T}, {K}); got {target.shape}")
    if max_iter is not None and (int(max_iter) != max_iter or max_iter < 1):
        raise BlendrigError(f"max_iter must be a positive integer; got {max_iter!r}")
    if not isinstance(sum_to_one, (bool, np.bool_)):
        raise BlendrigError(f"sum_to_one must be True or False; got {sum_to_one!r:.40}")
    sum_to_one = bool(sum_to_one)
    if sum_to_one:
        parts = nonlinear_parts(rig)
        if parts:
            raise BlendrigError(f"sum_to_one=True needs a rig linear in its weights; this one has {parts} "
                                "(in-betweens, combination shapes, pose correctives and skins are not)")
        from ._affine import check_affine_bounds

        keep = ~np.asarray(rig.muted, bool)
        check_affine_bounds(lo[keep], hi[keep])
    progress = progress_callback(progress)

    with blas_threads("solve", T):
        head_pose = None
        if rigid is not False:
            from .head import align_observed

            arr, head_pose = align_observed(rig, arr, verts, rigid)

        active = np.flatnonzero(~rig.muted)
        if rig.skin is not None:  # a hybrid rig: Gauss-Newton through the skin
            from .skinned import solve_skinned

            def run(frames_, target_):
                return solve_skinned(rig, frames_, active=active, lo=lo, hi=hi, l2=l2,
                                     target=target_, l1=l1, vertices=verts, confidences=conf,
                                     dtype=dtype, nan=nan, max_iter=max_iter)
        elif rig.inbetweens or rig.combinations or rig.correctives:
            from .nonlinear import solve_nonlinear

            def run(frames_, target_):
                return solve_nonlinear(rig, frames_, active=active, lo=lo, hi=hi, l2=l2,
                                       target=target_, l1=l1, vertices=verts, confidences=conf,
                                       dtype=dtype, nan=nan, max_iter=max_iter)
        else:
            from .bounded import PIVOT_MIN_FRAMES

            # one method for the whole take, so chunking never changes which one runs
            method = "pivoting+" if T >= PIVOT_MIN_FRAMES else "active-set"

            def run(frames_, target_):
                return _solve_linear_rig(rig, frames_, active, lo, hi, l2, target_, l1, verts,
                                         conf, dtype, nan, max_iter, method, progress, sum_to_one)
        if progress is None or not (rig.inbetweens or rig.combinations or rig.correctives or rig.skin is not None):
            out = run(arr, target)  # the linear solve reports its chunks itself
        else:
            out = _in_chunks(run, arr, target, _frames_per_chunk(L, dtype), progress, nan, verts)
    weights, rmse, worst, objective, iterations, converged, skipped, method = out
    if head_pose is not None and single:
        head_pose = head_pose[0]
    if single:
        pick = lambda a: None if a is None else a[0]  # noqa: E731
        weights, rmse, worst, objective = weights[0], rmse[0], worst[0], objective[0]
        iterations, converged = pick(iterations), pick(converged)
    return SolveResult(weights=weights, rmse=rmse, max_error=worst, iterations=iterations,
                       skipped=skipped, objective=objective, names=rig.names, method=method,
                       converged=converged, head_pose=head_pose)


def frame_errors(rig: Rig, frames, weights, vertex_ids=None, *, dtype=np.float64):
    """Per-frame RMSE and largest vertex distance of ``weights`` against ``frames``.

    The measure :class:`SolveResult` reports (``rmse``, ``max_error``), for any weights — say,
    after smoothing a solve — computed by the solver's own residual pass.

    Parameters
    ----------
    rig : Rig
    frames : (T, V, 3) or (T, L, 3) array (or one frame without the T)
        Captured meshes, or marker positions when ``vertex_ids`` has length L.
    weights : (T, K) array (or (K,))
        Slider values; rows holding NaN give NaN errors.
    vertex_ids : (L,) int array, optional
        Measure only these vertices (markers).
    dtype : float64 or float32
        Precision of the products over vertices.

    Returns
    -------
    rmse, max_error : (T,) arrays (0-d for one frame), in the rig's units
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    verts = None if vertex_ids is None else check_ids(vertex_ids, "vertex_ids", rig.V, unique=True)
    arr, single = _frames(rig, frames, verts)
    T = arr.shape[0]
    W = as_array(weights, "weights", (None,) * np.ndim(weights), finite=False)
    if single and W.shape == (rig.K,):
        W = W[None]
    if W.shape != (T, rig.K):
        raise ShapeError(f"weights must have shape ({T}, {rig.K}) to match the frames and the rig; "
                         f"got {np.shape(weights)}")
    if np.isinf(W).any():
        raise ShapeError("weights must not contain inf")
    from ..evaluate import expand_weights, is_nonlinear, n_terms

    if rig.skin is not None:  # a hybrid rig: measured on the skinned faces
        return _skinned_errors(rig, arr, W, verts, single)
    nonlinear = is_nonlinear(rig)
    n_all = n_terms(rig)
    system = linear_system(rig, np.arange(n_all if nonlinear else rig.K), verts, None, dtype)
    seen = arr if verts is None or arr.shape[1] == len(verts) else arr[:, verts]
    skip = ~np.isfinite(W).all(axis=1) | ~np.isfinite(seen.reshape(T, -1)).all(axis=1)
    terms = np.zeros((T, n_all if nonlinear else rig.K))
    ok = ~skip
    if ok.any():
        terms[ok] = expand_weights(rig, W[ok]) if nonlinear else W[ok]
    with blas_threads("solve", T):
        rmse, worst, _ = system.residuals(arr, terms, skip)
    if single:
        return rmse[0], worst[0]
    return rmse, worst


def _skinned_errors(rig: Rig, arr, W, verts, single):
    from .skinned import skinned_faces

    T = arr.shape[0]
    ids = np.arange(rig.V) if verts is None else verts
    seen = arr if arr.shape[1] == len(ids) else arr[:, ids]
    rmse, worst = np.full(T, np.nan), np.full(T, np.nan)
    ok = np.isfinite(W).all(axis=1) & np.isfinite(seen.reshape(T, -1)).all(axis=1)
    if ok.any():
        d2 = np.sum((np.asarray(seen[ok], np.float64) - skinned_faces(rig, W[ok], ids)) ** 2, axis=2)
        rmse[ok], worst[ok] = np.sqrt(d2.mean(axis=1)), np.sqrt(d2.max(axis=1))
    if single:
        return rmse[0], worst[0]
    return rmse, worst


def _frames_per_chunk(L: int, dtype) -> int:
    """Frames per chunk of :meth:`LinearSystem.stream` for L observed vertices (read at call
    time, so the chunks reported to ``progress`` are the very chunks the stream solves)."""
    from . import linear

    per = max(1, linear.CHUNK_BYTES // max(1, 3 * L * np.dtype(dtype).itemsize))
    return max(per, linear.MIN_FRAMES) if 3 * L >= linear.LARGE_FRAME else per


def _in_chunks(run, frames, target, per, progress, nan, verts):
    """``run`` over consecutive chunks of ``per`` frames, ``progress(done, T)`` after each; the
    per-chunk outputs are joined into what one ``run`` over all frames returns."""
    T = frames.shape[0]
    if T <= per:
        out = run(frames, target)
        progress(T, T)
        return out
    parts, starts = [], range(0, T, per)
    for start in starts:
        stop = min(T, start + per)
        try:
            parts.append(run(frames[start:stop], None if target is None else target[start:stop]))
        except BlendrigError:
            if nan == "error":
                # the chunk's message counts its own frames only: count them over the whole take
                seen = frames if verts is None or frames.shape[1] == len(verts) else frames[:, verts]
                check_nan(~np.isfinite(seen.reshape(T, -1)).all(axis=1), nan)
            raise
        progress(stop, T)
    cols = list(zip(*parts))
    join = lambda k: None if cols[k][0] is None else np.concatenate(cols[k])  # noqa: E731
    skipped = np.concatenate([s + start for s, start in zip(cols[6], starts)]).astype(np.int64)
    return (join(0), join(1), join(2), join(3), join(4), join(5), skipped, cols[7][0])


def _solve_linear_rig(rig, frames, active, lo, hi, l2, target, l1, verts, conf, dtype, nan,
                      max_iter, method, progress=None, sum_to_one=False):
    from .bounded import solve_prepared

    T, K = frames.shape[0], rig.K
    n = len(active)
    system = linear_system(rig, active, verts, conf, dtype)
    system.warn_rank(l2)
    t_act = None if target is None else np.asarray(target)[:, active]
    lo_a, hi_a = lo[active], hi[active]
    constrained = bool(l1) or np.isfinite(lo_a).any() or np.isfinite(hi_a).any() or sum_to_one
    G = (system.G + l2 * np.eye(n))[None]
    H = system.inverse(l2) if constrained and (method != "active-set" or sum_to_one) else None
    lo2, hi2, lam = lo_a[None], hi_a[None], np.full(1, 0.5 * l1)
    iters = np.zeros(T, np.int64)
    conv = np.ones(T, bool)

    def solve_chunk(h, idx):
        tgt = None if t_act is None else t_act[idx]
        g = h if not l2 or tgt is None else h + l2 * tgt
        if not constrained:
            return solve_unconstrained(system, h, l2, tgt)
        if sum_to_one:
            from ._affine import solve_affine

            w, it, ok = solve_affine(G, np.ascontiguousarray(g), lo2, hi2, lam, H, max_iter, method)
            iters[idx] = it
            conv[idx] = ok
            return w
        # objective ×½: ½wᵀGw − gᵀw + (l1/2)|w|₁ has the same minimizer
        w, it, ok = solve_prepared(G, np.ascontiguousarray(g), lo2, hi2, lam, None, False,
                                   max_iter, method, H=H)
        iters[idx] = it
        conv[idx] = ok
        return w

    def on_bad():
        if nan == "error":
            # count every bad frame for the message (only on this error path)
            seen = frames if verts is None or frames.shape[1] == len(verts) else frames[:, verts]
            check_nan(~np.isfinite(seen.reshape(T, -1)).all(axis=1), nan)

    Wa, bad, rmse, worst, wsse = system.stream(frames, solve_chunk, on_bad, progress)
    skipped = np.flatnonzero(bad)
    ok = ~bad
    if n == K:  # every target solved (active is 0..K-1): Wa is the weights, NaN rows and all
        weights = Wa
    else:
        weights = np.zeros((T, K))
        weights[:, active] = Wa
        weights[bad] = np.nan
    if skipped.size:
        objective = np.full(T, np.nan)
        objective[ok] = wsse[ok] + penalty(Wa[ok], l2, None if t_act is None else t_act[ok], l1)
    else:
        objective = wsse + penalty(Wa, l2, t_act, l1)
    if not constrained:
        return weights, rmse, worst, objective, None, None, skipped, "linear"
    iters[bad] = 0
    return weights, rmse, worst, objective, iters, conv, skipped, "bounded"


def nonlinear_parts(rig) -> str:
    """What makes ``rig``'s face nonlinear in its weights, as a phrase ('' for a linear rig):
    its in-betweens, combination shapes, pose correctives and driven joints, by name."""
    def few(names):
        names = list(names)
        return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")

    out = []
    if rig.inbetweens:
        out.append(f"in-betweens {few(b.name for b in rig.inbetweens)}")
    if rig.combinations:
        out.append(f"combination shapes {few(c.name for c in rig.combinations)}")
    if rig.correctives:
        out.append(f"pose correctives {few(c.name for c in rig.correctives)}")
    if rig.skin is not None:
        out.append(f"driven joints {few(j.name for j in rig.skin.joints)}")
    return "; ".join(out)
