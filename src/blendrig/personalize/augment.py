"""Blendshape augmentation: add targets for what the personalized rig cannot express
(paper 000 §3.2, eqs. 7–12).

One step:

1. the worst frame ``k = argmax_j MSE(F_j, F_l)`` outside the excluded frames (eq. 7);
2. a temporary target, the residual at k: ``tmpB = F_k − F_l,k`` (eq. 8);
3. temporary weights for every frame, the least-squares scale of tmpB in each frame's residual
   (eq. 9; exactly 1 at frame k);
4. refit all targets by linear regression with K+1 columns (§3.1.1 again, the new column's
   ridge prior being tmpB);
5. recompute the weights (eqs. 10–12): the new target's weight by the pseudo-inverse of its
   delta applied to what the old targets leave (``w' = B'⁺ F'``), then every weight by the exact
   box-constrained solve of :func:`blendrig.solve_weights` from the device's slider ranges.

Each step also moves the part of the new weight that the device's coefficients explain
linearly into the neutral and the deltas (:func:`_reparameterize`; no face changes), and the
returned rig carries a driver per added target (``rig.drivers``, see
:func:`blendrig.personalize.retarget.fit_drivers`), so :func:`blendrig.personalize.retarget` and
:func:`blendrig.map_to_rig` can set it from
another performer's coefficients.

Steps repeat until the Table-3 error (the sum of the ten largest frame MSEs) has fallen by
``target_fraction`` of its value before augmentation (the paper: 80%) or ``max_targets`` targets
were added. Each added target is named ``aug_<n>`` and flagged ``"augmented"`` in the rig.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..validate import as_array
from ..analysis.metrics import top_frames
from ..errors import BlendrigError
from ..rig import Rig
from ..threads import one_blas_thread
from . import lsq
from ._driver import fit_driver

__all__ = ["AugmentStep", "AugmentationResult", "augment", "top_frames", "RESOLVE_MODES"]

RESOLVE_MODES = ("bounded", "pinv")


@dataclass(frozen=True)
class AugmentStep:
    """One added target: its name, the frame it came from and Table 3 before and after."""

    name: str
    frame: int
    top10_before: list
    top10_after: list
    error_before: float
    error_after: float
    seconds: float

    def as_dict(self) -> dict:
        return {"name": self.name, "frame": self.frame, "top10_before": self.top10_before,
                "top10_after": self.top10_after, "error_before": self.error_before,
                "error_after": self.error_after, "seconds": self.seconds}


@dataclass(frozen=True, eq=False)
class AugmentationResult:
    """The result of :func:`augment`.

    Attributes
    ----------
    rig : Rig                 the rig with the added targets (flagged "augmented") and their
                              drivers (``rig.drivers``)
    weights : (T, K+n)        the recomputed weights
    steps : list of AugmentStep
    mse_before, mse_after : (T,) per-frame MSE before and after augmentation
    reduction : float         1 − (Table-3 error after) / (before)
    stopped_by : "fraction", "count", "gain" (the last candidate cut the Table-3 error by less
                 than ``min_gain`` of its starting value, and was not kept) or "none" (nothing
                 left to add)
    drivers : :class:`blendrig.personalize.retarget.DriverFitResult` or None
                 each added target's driver score (held-out R²) and whether it was kept
    """

    rig: Rig
    weights: np.ndarray
    steps: list = field(default_factory=list)
    mse_before: np.ndarray | None = None
    mse_after: np.ndarray | None = None
    reduction: float = 0.0
    stopped_by: str = "count"
    drivers: object = None

    @property
    def added(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.steps)


def _theta(rig: Rig, offset) -> np.ndarray:
    th = np.empty((rig.K + 1, 3 * rig.V))
    th[0] = (rig.neutral - offset).reshape(-1)
    th[1:] = rig.deltas.reshape(rig.K, -1)
    return th


def _project_weights(frames, offset, E: np.ndarray) -> np.ndarray:
    """``Eᵀ X`` (n, 3V) for frame weights E (T, n), chunk by chunk."""
    return _residual_pass(frames, offset, None, None, None, E)[1]


# Frames per chunk of the passes over the capture (float64 scratch of 128 frames x 3,660
# coordinates: 3.7 MB, a core's share of the cache).
PASS_FRAMES = 128


def _parts(T: int) -> list:
    """The capture split into one contiguous part per worker thread (``lsq.parallel_map``)."""
    n = max(1, min(lsq._workers(), T // PASS_FRAMES)) if T else 1
    edges = [T * i // n for i in range(n + 1)]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _residual_pass(frames, offset, tmp, base, k, extra_of):
    """One pass over the capture for a step's eqs. 8–9 and its refit's right-hand side.

    Per chunk of ``X = F − n0`` (float64, one scratch buffer per thread): the temporary
    weights ``tw = (X·tmp − base) / |tmp|²`` (``base`` (T,) the current fit's part; exactly 1
    at frame ``k``), then ``Σ_j e_j X_j`` over the chunk's rows ``e = extra_of(tw_chunk, s, e)``,
    so the projection and the sums share one read of the frames. With ``tmp`` None,
    ``extra_of`` is the (T, n) array of rows itself. The parts run on one thread per core (BLAS
    on one thread each) and are added in a fixed order. Returns (tw (T,) or None, XtE (n, 3V))."""
    T, V = frames.shape[0], frames.shape[1]
    off = np.asarray(offset, np.float64).reshape(-1)
    flat = frames.reshape(T, -1)
    tw = None if tmp is None else np.empty(T)
    nrm = None if tmp is None else float(tmp @ tmp)

    def run(part):
        a, b = part
        buf = np.empty((min(PASS_FRAMES, b - a), 3 * V))
        acc = None
        for s in range(a, b, PASS_FRAMES):
            e = min(b, s + PASS_FRAMES)
            X = buf[:e - s]
            np.subtract(flat[s:e], off, out=X, casting="unsafe")
            if tmp is None:
                Ec = extra_of[s:e]
            else:
                tw[s:e] = (X @ tmp - base[s:e]) / nrm
                if s <= k < e:
                    tw[k] = 1.0
                Ec = extra_of(tw[s:e], s, e)
            if acc is None:
                acc = np.zeros((Ec.shape[1], 3 * V))
            if np.any(Ec):
                acc += Ec.T @ X
        return acc

    with one_blas_thread():
        results = lsq.parallel_map(run, _parts(T))
    out = results[0]
    for more in results[1:]:
        out = out + more
    return tw, out


def _project_all(frames, offset, basis) -> np.ndarray:
    """``(F_j − n0) · basis_i`` (T, n) in float64, in parts on one thread per core (what
    ``lsq.project(..., dtype=np.float64)`` returns, with one scratch buffer per thread)."""
    T, V = frames.shape[0], frames.shape[1]
    off = np.asarray(offset, np.float64).reshape(-1)
    flat = frames.reshape(T, -1)
    Bt = np.ascontiguousarray(np.asarray(basis, np.float64).T)
    out = np.empty((T, Bt.shape[1]))

    def run(part):
        a, b = part
        buf = np.empty((min(PASS_FRAMES, b - a), 3 * V))
        for s in range(a, b, PASS_FRAMES):
            e = min(b, s + PASS_FRAMES)
            X = buf[:e - s]
            np.subtract(flat[s:e], off, out=X, casting="unsafe")
            np.matmul(X, Bt, out=out[s:e])

    with one_blas_thread():
        lsq.parallel_map(run, _parts(T))
    return out


def _reparameterize(theta: np.ndarray, w_new: np.ndarray, W_dev: np.ndarray,
                    usable: np.ndarray) -> tuple[np.ndarray, list]:
    """Give the new target the part of its weight that the device's targets cannot express.

    The refit has a gauge freedom: the weights ``w`` of the new delta ``d`` and
    ``w − (b + W·l)`` give the same face on every frame once ``b·d`` joins the neutral and
    ``l_k·d`` joins delta k. Eq. 9's weights sit in the gauge where they are orthogonal to
    ``[1 | W]`` — for a shape active with ``w_a·w_b`` that is ``w_a·w_b`` minus its linear
    fit, so the neutral carries a share of the new shape and the weight is negative on part of
    the session (and clipped by the bounded solve). The driver fit on the session
    (:func:`._driver.fit_driver`: linear terms plus channel products) tells which affine part
    belongs to the device's targets; it is moved there, in place in ``theta`` (rows: neutral,
    the device's deltas, the added deltas, the new one last). Returns the new weights and the
    driver's channel products (column pairs of ``W_dev``) and the coefficients ``c`` (one per
    row of ``theta``) of the move ``theta += c[:, None] * d_new``, so that projections of the
    frames on ``theta`` follow it without another pass over the capture.
    """
    drv = fit_driver(W_dev[usable], w_new[usable])
    d_new = theta[-1]
    coef = np.zeros(theta.shape[0])
    coef[0] = drv.bias
    coef[1:1 + W_dev.shape[1]] = drv.linear
    theta += coef[:, None] * d_new
    return w_new - drv.affine(W_dev), [(a, b) for a, b, _ in drv.pairs], coef


def _bounded_weights(P: np.ndarray, theta: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """The exact box-constrained weights of every frame (what :func:`blendrig.solve_weights`
    returns for the rig ``theta``), from the frames' projections ``P = (F − n0)·Θᵀ`` (T, K+1)
    that the step has already formed: ``Dᵀ(f − b0) = P[:, 1:] − Θ[1:]·θ0``, so the re-solve
    costs no pass over the capture. Returns (T, K) weights, NaN on frames whose projections are
    not finite (NaN in the capture). A rank-deficient rig (unused targets keep zero deltas) gets
    the solver's own ridge."""
    from ..solve.bounded import solve_box_qp
    from ..solve.linear import RANK_RTOL, RIDGE

    D = theta[1:]
    G = D @ D.T
    G = 0.5 * (G + G.T)
    eig = np.linalg.eigvalsh(G)
    top = float(eig[-1]) if eig.size else 0.0
    if eig.size and not (top > 0 and eig[0] > RANK_RTOL * top):
        G = G + (RIDGE * top if top > 0 else 1.0) * np.eye(G.shape[0])
    g = P[:, 1:] - D @ theta[0]
    good = np.isfinite(g).all(axis=1)
    W = np.full(g.shape, np.nan)
    rows = np.flatnonzero(good)
    if rows.size:
        # the frames are independent: one part per core (the same optimum per frame)
        def run(part):
            sel = rows[part[0]:part[1]]
            W[sel] = solve_box_qp(G, np.ascontiguousarray(g[sel]), lo, hi)[0]

        lsq.parallel_map(run, _parts(rows.size) if rows.size >= 2 * PASS_FRAMES else [(0, rows.size)])
    return W


def augment(*args, **kwargs) -> "AugmentationResult":
    with one_blas_thread():  # small products throughout; the passes share out their own threads
        return _augment(*args, **kwargs)


def _augment(
    rig: Rig,
    frames,
    weights,
    *,
    exclude=(),
    train=None,
    target_fraction: float = 0.8,
    max_targets: int = 5,
    min_gain: float = 0.02,
    ridge: float = 1.0,
    resolve: str = "bounded",
    prefix: str = "aug_",
    top: int = 10,
    mse=None,
    tie=None,
    reparameterize: bool = True,
    min_r2: float | None = None,
    progress=None,
) -> AugmentationResult:
    """Add targets one at a time until the worst frames are reproduced (paper 000 §3.2).

    Parameters
    ----------
    rig : Rig
        The personalized rig (e.g. ``personalize(...).rig``), linear.
    frames : (T, V, 3) array
        The captured meshes.
    weights : (T, K) array
        Their coefficients on ``rig``'s targets.
    exclude : frame indices
        Broken frames: never chosen as the worst frame, never fitted.
    train : frame indices, optional
        Frames used for fitting and for choosing the worst frame (default all).
    target_fraction : float in (0, 1]
        Stop when the sum of the ``top`` largest MSEs has fallen by this fraction.
    max_targets : int
        Stop after this many added targets.
    min_gain : float in [0, 1)
        Stop when a candidate target cuts the Table-3 error by less than this fraction of its
        value before augmentation; the candidate is dropped. Once the worst frames sit at the
        capture's noise floor, a new target would only fit one noisy frame. 0 disables the rule.
    ridge : float
        Ridge of each refit toward the current deltas (the new column toward its residual).
    resolve : "bounded" or "pinv"
        Weights after each refit: the pseudo-inverse of eq. 12 followed by the exact bounded
        solve of all weights, or the pseudo-inverse alone (the old weights kept).
    mse : (T,) array, optional
        The per-frame MSE of ``rig`` with ``weights`` when the caller has it (saves a pass).
    tie : the left/right tie of the generation (``personalize(...).fit.tie_map``), optional
        Kept in every refit, so the pairs' asymmetry stays where the generation put it.
    reparameterize : bool
        Move the part of each new target's weight that the device's coefficients explain
        linearly into the neutral and the device targets' deltas (every frame's face is
        unchanged; see :func:`_reparameterize`). False keeps the paper's weights as they come.
    min_r2 : float, optional
        Keep an added target's driver only when it predicts the solved weight this well (R²)
        on frames it was not fitted on (default
        :data:`blendrig.personalize.retarget.MIN_R2`); see
        :func:`blendrig.personalize.retarget.learn_drivers`.
    progress : callable, optional
        ``progress(done, max_targets, message=None)`` after each added target (see
        :func:`blendrig.validate.progress_callback`).
    """
    from ..validate import progress_callback

    progress_callback(progress)
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if rig.inbetweens or rig.combinations:
        raise BlendrigError("augment needs a linear rig (no in-betweens or combination shapes)")
    if resolve not in RESOLVE_MODES:
        raise BlendrigError(f"resolve must be one of {', '.join(map(repr, RESOLVE_MODES))}; got {resolve!r}")
    if not 0 < float(target_fraction) <= 1:
        raise BlendrigError(f"target_fraction must be in (0, 1]; got {target_fraction}")
    if int(max_targets) != max_targets or max_targets < 0:
        raise BlendrigError(f"max_targets must be an integer >= 0; got {max_targets!r}")
    if not 0 <= float(min_gain) < 1:
        raise BlendrigError(f"min_gain must be in [0, 1); got {min_gain}")
    if min_r2 is None:
        from .retarget import MIN_R2 as min_r2
    frames = lsq.check_frames(frames, rig.V)
    T = frames.shape[0]
    W_dev = as_array(weights, "weights", (T, rig.K), copy=True)
    usable = np.zeros(T, bool)
    usable[np.arange(T) if train is None else np.asarray(train, np.int64)] = True
    usable[np.asarray(exclude, np.int64)] = False
    if not usable.any():
        raise BlendrigError("no frames left to augment from (all excluded)")
    offset = np.asarray(rig.neutral, np.float64)
    theta = _theta(rig, offset)
    W = W_dev.copy()               # the weights that reconstruct each frame (Table 3)
    W_aug = np.zeros((T, 0))       # the added targets' weights
    A = lsq.design(W)
    if mse is None:
        mse = lsq.frame_mse(frames, A, theta, offset)
    else:
        mse = as_array(mse, "mse", (T,), finite=False, copy=True)
    mse0 = mse.copy()
    base = sum(t["mse"] for t in top_frames(mse, usable, top))
    steps: list[AugmentStep] = []
    chosen: dict = {}  # name -> channel products of its driver (from the reparameterization)
    stopped = "count"
    existing = set(rig.names)
    lo_dev = np.minimum(rig.limits[:, 0], W.min(axis=0))
    hi_dev = np.maximum(rig.limits[:, 1], W.max(axis=0))
    groups = np.where(usable, 0, -1)
    # the device columns [1 | W] never change: their normal sums are formed once, and each step
    # adds only the rows of the added targets' weights
    dev = lsq.accumulate(frames, lsq.design(W_dev), offset, groups, 1)[0] if max_targets else None
    sq = lsq.frame_sq(frames, offset) if max_targets else None  # |F_j − n0|², for each step's MSE
    n = 0
    while n < max_targets:
        if base <= 0 or 1 - sum(t["mse"] for t in top_frames(mse, usable, top)) / base >= target_fraction:
            stopped = "fraction"
            break
        t0 = time.perf_counter()
        kept = (rig, theta, W, W_aug, A, mse, lo_dev, hi_dev)
        before = top_frames(mse, usable, top)
        k = before[0]["frame"]  # eq. 7
        tmp = lsq.residuals(frames, A, theta, offset, [k], np.float64)[0]  # eq. 8
        nrm = float(tmp @ tmp)
        if nrm <= 0:
            stopped = "none"
            break
        # eq. 9: each frame's residual projected on tmpB: (X_j − a_j Θ)·tmpB / |tmpB|²;
        # refit by LR with one more column. The device's targets keep the device's
        # coefficients as their column (so the rig keeps their meaning for retargeting);
        # the added targets bring the weights solved for them. One pass over the capture
        # gives both the new column and its sums with the frames.
        def extra_of(t, s, e, W_aug=W_aug):
            return np.hstack([W_aug[s:e], t[:, None]]) * usable[s:e, None]

        tw, XtE = _residual_pass(frames, offset, tmp, A @ (theta @ tmp), k, extra_of)
        A1 = np.hstack([lsq.design(W_dev), W_aug, tw[:, None]])
        Au = A1[usable]
        normal = lsq.Normal(Au.T @ Au, np.vstack([dev.AtX, XtE]), dev.sq_cols, dev.count)
        prior = np.vstack([theta, tmp[None]])
        with one_blas_thread():
            theta1, _ = lsq.solve(normal, float(ridge), prior, tie=tie)
        # eqs. 10–12: F' = F_j − (B0 + Σ_i B_i w_i), then w' = B'⁺ F'. One pass projects every
        # frame on all of Θ' (the new delta last, float64): its last column gives w', the
        # bounded re-solve below needs the rest, and the frames' MSE follows from it too.
        d_new = theta1[-1]
        dn = float(d_new @ d_new)
        P = _project_all(frames, offset, theta1)
        w_new = (P[:, -1] - A1[:, :-1] @ (theta1[:-1] @ d_new)) / max(dn, 1e-300)
        if reparameterize:
            w_new, products, coef = _reparameterize(theta1, w_new, W_dev, usable)
            P += P[:, -1:] * coef[None]
        else:
            products = None
        n += 1
        name = f"{prefix}{n}"
        while name in existing:
            name += "_"
        existing.add(name)
        ws = w_new[usable]
        lim = (float(min(0.0, ws.min())), float(max(1.0, ws.max())))
        new_rig = rig.with_target(name, d_new.reshape(-1, 3), limits=lim).replace(
            neutral=offset + theta1[0].reshape(-1, 3),
            deltas=theta1[1:].reshape(-1, rig.V, 3)).with_flags(name, "augmented")
        W_aug = np.hstack([W_aug, w_new[:, None]])
        W = np.hstack([W_dev, W_aug])
        lo_dev = np.append(lo_dev, lim[0])
        hi_dev = np.append(hi_dev, lim[1])
        if resolve == "bounded":
            Wb = _bounded_weights(P, theta1, lo_dev, hi_dev)
            ok = np.isfinite(Wb).all(axis=1)
            W[ok] = Wb[ok]
            W_aug = W[:, W_dev.shape[1]:].copy()
        rig = new_rig
        theta = theta1
        A = lsq.design(W)
        mse = lsq.mse_from_projections(sq, P, A, theta, rig.V)  # no pass over the capture
        after = top_frames(mse, usable, top)
        gain = (sum(t["mse"] for t in before) - sum(t["mse"] for t in after)) / base
        if gain < float(min_gain):
            rig, theta, W, W_aug, A, mse, lo_dev, hi_dev = kept
            stopped = "gain"
            break
        if products is not None:
            chosen[name] = products
        steps.append(AugmentStep(name, int(k), before, after, sum(t["mse"] for t in before),
                                 sum(t["mse"] for t in after), time.perf_counter() - t0))
        if progress is not None:
            progress(len(steps), int(max_targets), message=f"added {name} (worst frame {int(k)})")
    else:
        if base > 0 and 1 - sum(t["mse"] for t in top_frames(mse, usable, top)) / base >= target_fraction:
            stopped = "fraction"
    final = sum(t["mse"] for t in top_frames(mse, usable, top))
    reduction = 1.0 - final / base if base > 0 else 0.0
    drivers = None
    if steps:
        # each added target's driver, for retargeting: its solved weight as a function of the
        # device's coefficients over the fitting frames (the products the reparameterization
        # chose, refitted to the final weights), kept when it predicts frames it was not fitted
        # on (the held-out frames, else blocks of the training frames)
        from .retarget import learn_drivers

        held = np.ones(T, bool)
        held[np.arange(T) if train is None else np.asarray(train, np.int64)] = False
        held[np.asarray(exclude, np.int64)] = False
        drivers = learn_drivers(rig, np.hstack([W_dev, W[:, W_dev.shape[1]:]]), np.flatnonzero(usable),
                                pairs=chosen or None, score=np.flatnonzero(held), min_r2=min_r2)
        rig = drivers.rig
    return AugmentationResult(rig, W, steps, mse0, mse, float(reduction), stopped, drivers)


augment.__doc__ = _augment.__doc__
augment.__wrapped__ = _augment  # help() and inspect.signature show the parameters
