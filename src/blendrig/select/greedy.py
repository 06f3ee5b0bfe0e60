"""Automatic base-expression selection (paper 003 §6.2).

Given a neutral and E "random expressions" of one topology, pick the few that reconstruct all
the others:

0. carry every expression — the ones that will become bases included — onto the neutral once
   (:func:`blendrig.select.align.align_scans`; default a rigid fit on the least-moving
   vertices, ``rigid="procrustes"`` the paper's whole-face similarity): real scans each carry a
   few degrees of head motion, and a base left in its own pose adds that motion to everything
   it helps rebuild;
1. start from the neutral alone (a model with no base);
2. reconstruct every unselected expression with the current model (:meth:`LocalModel.fit_mesh`
   or, for comparison, a whole-face :class:`GlobalModel`) and measure each reconstruction
   against its target with the normalized Procrustes disparity (scale-free, as in the paper;
   :func:`blendrig.solve.rigid.procrustes_disparity`) — and, for people, the aligned RMS vertex
   distance in mesh units (:func:`blendrig.solve.rigid.aligned_rms`);
3. add the expression with the largest disparity to the bases (with no base yet, this is the
   expression farthest from the neutral) and go to 2.

The maximum disparity over the unselected after the k-th addition is e_k (e_0: the neutral
alone). The paper stops "when all the errors are small enough and the rate of error changing is
small"; so does this, after addition k, when BOTH hold:

    (e_{k−1} − e_k) / e_{k−1}  <  rate          (default 0.1; the paper stopped at 10 bases of
                                                 66, neutral included, at a rate of 0.0878)
    max aligned RMS over the unselected  <=  tol · face size
                                                (default tol 0.005: 0.5% of the neutral's
                                                 bounding-box diagonal, about 1.5 mm on a face)

— the base that gave the small rate is kept — or when the error has vanished (below 1e-6 of the
face size: nothing is left to rebuild), or when ``max_bases`` are chosen, or when every
expression is a base (both "count"). ``rate=0`` turns the rule off (count only). A small rate alone is not enough: a set of expressions
that three bases span exactly can show a rate under 0.1 after two bases with the error still
at most of its first value.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..validate import as_array, check_choice, progress_callback
from ..errors import BlendrigError, ShapeError
from ..solve.rigid import procrustes, procrustes_disparity
from .align import ALIGN, align_scans, face_size
from .local import POSES, GlobalModel, LocalModel, Patches, make_patches

__all__ = ["SelectionResult", "select_bases", "reconstruction_errors", "MODELS", "POSES", "ALIGN",
           "DEFAULT_RATE", "DEFAULT_TOL", "PAPER_SETTINGS"]

MODELS = ("local", "global")
DEFAULT_RATE = 0.1
DEFAULT_TOL = 0.005
# an error below this fraction of the face size is no error: selection stops whatever the rate
_VANISHED = 1e-6


@dataclass(frozen=True, eq=False)
class SelectionResult:
    """The outcome of :func:`select_bases`.

    Attributes
    ----------
    order : (k,) int             indices into the expressions, in the order they were added
    names : tuple of k str       their names
    errors : (k,) float          max normalized Procrustes disparity over the unselected after
                                 each addition (Fig. 2's curve)
    errors_units : (k,) float    max aligned RMS distance (mesh units) over the unselected
    errors_peak : (k,) float     the largest single-vertex distance (mesh units, after the
                                 similarity alignment) over the unselected: the top of paper
                                 003's Fig. 4 heat maps
    initial_error, initial_error_units, initial_error_peak : float   the same for the
                                 neutral alone (e_0)
    rates : (k,) float           (e_{k−1} − e_k) / e_{k−1} after each addition
    stopped_by : "rate" (the paper's rule held: error <= tol and change rate < rate, or the
                                 error vanished) or "count"
    final_errors, final_errors_units : (E,) float  every expression's error under the final
                                 model (the selected ones are ≈ 0)
    model : "local" or "global"
    seconds : (k,) float         wall time of each iteration (fit + measure)
    final_model : LocalModel or GlobalModel
                                 the model on the selected bases (what ``final_errors`` measured;
                                 :func:`reconstruction_errors` with it on ``aligned`` gives heat
                                 maps)
    aligned : (E, V, 3)          every expression carried onto the neutral (what was selected
                                 from; the bases are ``aligned[order]``)
    transforms : Similarity      batch of E, neutral frame -> each expression's own frame
    face_size : float            the neutral's bounding-box diagonal (mesh units)
    settings : dict              the effective model, align, pose, rate, tol, lambda_o, paper,
                                 patches
    """

    order: np.ndarray
    names: tuple
    errors: np.ndarray
    errors_units: np.ndarray
    initial_error: float
    initial_error_units: float
    rates: np.ndarray
    stopped_by: str
    final_errors: np.ndarray
    final_errors_units: np.ndarray
    model: str
    seconds: np.ndarray
    final_model: object = None
    aligned: np.ndarray | None = None
    transforms: object = None
    face_size: float = float("nan")
    settings: dict | None = None
    errors_peak: np.ndarray | None = None
    initial_error_peak: float = float("nan")

    @property
    def errors_relative(self) -> np.ndarray:
        """(k,) ``errors_units`` as fractions of the face size (what ``tol`` is compared with)."""
        return self.errors_units / self.face_size

    def bases_to_reach(self, threshold: float, *, units: bool = False) -> int | None:
        """Fewest bases (neutral not counted) whose max error is <= ``threshold``; None if never."""
        curve = np.concatenate([[self.initial_error_units if units else self.initial_error],
                                self.errors_units if units else self.errors])
        hit = np.flatnonzero(curve <= threshold)
        return int(hit[0]) if hit.size else None


def reconstruction_errors(model, targets, *, rigid: bool = True, pose: str = "face"):
    """Reconstruct ``targets`` (T, V, 3) with ``model`` and measure each reconstruction.

    ``rigid``: one whole-face similarity per target before the fit (False for targets already
    in the neutral's frame, as :func:`select_bases` passes them); ``pose``: "patch" fits a rigid
    pose per patch too (a :class:`LocalModel` only; see :meth:`LocalModel.fit_mesh`).

    Returns
    -------
    disparity : (T,)   normalized Procrustes disparity (reconstruction vs target)
    rms : (T,)         aligned RMS distance in mesh units
    per_vertex : (T, V) per-vertex distance after the similarity alignment (heat maps)
    mesh : (T, V, 3)   the reconstructions (in the targets' frames)
    """
    Y = np.asarray(targets, dtype=np.float64)
    fit = model.fit_mesh(Y, rigid=rigid, **({} if pose == "face" else {"pose": pose}))
    disp = np.atleast_1d(procrustes_disparity(Y, fit.mesh))
    # per-vertex map: the reconstruction carried onto the target by its best similarity
    H = procrustes(fit.mesh, Y)
    d = np.linalg.norm(H.apply(fit.mesh) - Y, axis=-1)
    rms = np.sqrt(np.mean(d * d, axis=-1))
    return disp, rms, d, fit.mesh


def _build(kind: str, neutral, bases, patches, lambda_o: float):
    if kind == "local":
        return LocalModel(neutral, bases, patches, lambda_o=lambda_o)
    return GlobalModel(neutral, bases)


PAPER_SETTINGS = {"model": "local", "align": "procrustes", "pose": "patch"}
"""What ``paper=True`` sets (paper 003 as written); see :func:`select_bases`."""


def _settings(paper: bool, model, align, pose) -> dict:
    """The effective model / align / pose: explicit arguments, else the preset's, else the
    defaults."""
    base = dict(PAPER_SETTINGS) if paper else {"model": "local", "align": "stable", "pose": "face"}
    for key, value in (("model", model), ("align", align), ("pose", pose)):
        if value is not None:
            base[key] = value
    if base["align"] is True:
        base["align"] = "stable"
    elif base["align"] is False:
        base["align"] = "none"
    check_choice(base["model"], "model", MODELS)
    check_choice(base["align"], "rigid", ALIGN)
    check_choice(base["pose"], "pose", POSES)
    if base["pose"] == "patch" and base["model"] != "local":
        raise BlendrigError("pose='patch' (a rigid pose per patch, paper 003 §6.1) needs "
                            f"model='local'; got model={base['model']!r}")
    return base


def select_bases(neutral, expressions, *, names=None, model: str | None = None,
                 patches: Patches | None = None, faces=None, uvs=None, n_patches: int = 100,
                 overlap: float = 0.2, rate: float = DEFAULT_RATE, tol: float = DEFAULT_TOL,
                 max_bases: int | None = None, min_bases: int = 1, lambda_o: float = 7.0,
                 rigid=None, pose: str | None = None, paper: bool = False,
                 progress=None) -> SelectionResult:
    """Greedy base-expression selection (paper 003 §6.2; see the module docstring).

    Parameters
    ----------
    neutral : (V, 3) array
    expressions : (E, V, 3) array      the random expressions (the neutral not among them), E >= 2
    names : sequence of E str, optional  (default ``"expr<i>"``)
    model : "local" or "global"        patch model (§5, the default) or an ordinary whole-face
                                        model
    patches : Patches, optional         for "local"; default :func:`make_patches` with
                                        ``faces``/``uvs`` (UV grid) or a spatial grid,
                                        ``n_patches`` and ``overlap``
    rate : float >= 0                  stop when the change rate falls below it (and the error
                                        is below ``tol``); 0: never by the rule, by count only
    tol : float >= 0                   "small enough": the max aligned RMS error over the
                                        unselected, as a fraction of the face size (the
                                        neutral's bounding-box diagonal; default 0.005, 0.5%;
                                        inf: the change rate alone decides)
    max_bases : int, optional          at most this many bases (neutral not counted)
    min_bases : int                    never stop by the rule before this many
    lambda_o : float                   overlap weight λ_O of the local fit (paper: 7)
    rigid : "stable", "procrustes" or "none"
                                        how every scan — bases included — is carried onto the
                                        neutral once before selection (:mod:`.align`; default
                                        "stable": rigid, on the least-moving vertices). True /
                                        False mean "stable" / "none"; the result's
                                        ``settings["align"]`` records it
    pose : "face" or "patch"           local fit: the scans' one alignment only and the sparse
                                        linear least squares (default "face"), or a rigid pose
                                        [R_i | T_i] per patch fitted with the weights (§6.1's
                                        energy E_M + E_O on the 3D scan;
                                        :meth:`LocalModel.fit_mesh`; 45-85x slower, see
                                        ``paper``)
    paper : bool                       paper 003 as written; each difference from the default:

                                        * ``rigid="procrustes"`` — the paper's Procrustes
                                          analysis (one whole-face similarity per scan) instead
                                          of a rigid fit on the stable vertices, which keeps an
                                          expression's own motion whole;
                                        * ``pose="patch"`` — §6.1's per-patch pose in every
                                          reconstruction of the loop instead of none. Not the
                                          default, by a measured comparison on the 57 ICT
                                          expressions (``benchmarks/bench_select.py
                                          --patch-pose``): the patches' own rigid motion
                                          absorbs error the bases cannot rebuild, so its
                                          curve reads about half the error its bases give as
                                          a blendshape rig, and those bases rebuild the rest
                                          worse (after 6: 1.14x the aligned RMS, 1.30x the
                                          disparity of the default's bases) at 45-85x the
                                          time. It is the right measure only for a rig that
                                          will be driven with a pose per patch (§6.1's
                                          tracker);
                                        * ``model="local"`` — forced (the default too).

                                        The stop (``rate`` 0.1, ``tol``), the error (max
                                        Procrustes disparity over the unselected), the first
                                        pick (farthest from the neutral), 100 patches with 20%
                                        overlap, λ_M = 1 and λ_O = 7 are the paper's in both.
                                        Arguments given explicitly override the preset.
    progress : callable, optional      ``progress(k, cap, message="base k: NAME (max error E)")``
                                       after each addition (k = 1, 2, ..., len(order); ``cap``
                                       the most bases the run may select; see
                                       :func:`blendrig.validate.progress_callback`)

    Returns
    -------
    SelectionResult
    """
    cfg = _settings(bool(paper), model, rigid, pose)
    model = cfg["model"]
    progress_callback(progress)
    X = as_array(neutral, "neutral", (None, 3))
    V = X.shape[0]
    E_arr = np.asarray(expressions, dtype=np.float64)
    if E_arr.ndim != 3 or E_arr.shape[1:] != (V, 3):
        raise ShapeError(f"expressions must have shape (E, {V}, 3) to match the neutral "
                         f"(one topology); got {E_arr.shape}")
    Y = as_array(E_arr, "expressions", (None, V, 3))
    E = Y.shape[0]
    if E < 2:
        raise BlendrigError(f"base selection needs at least two expressions besides the neutral; got {E}")
    names = tuple(f"expr{i}" for i in range(E)) if names is None else tuple(map(str, names))
    if len(names) != E:
        raise BlendrigError(f"names must have one entry per expression ({E}); got {len(names)}")
    if not (np.isfinite(_number(rate)) and _number(rate) >= 0):
        raise BlendrigError(f"rate must be a finite number >= 0; got {rate!r}")
    if not (_number(tol) >= 0):  # NaN fails this too; inf is the rate alone
        raise BlendrigError(f"tol must be a number >= 0 (inf: the change rate alone); got {tol!r}")
    rate, tol = float(rate), float(tol)
    cap = E if max_bases is None else int(max_bases)
    if cap < 1:
        raise BlendrigError(f"max_bases must be >= 1; got {max_bases!r}")
    cap = min(cap, E)
    size = face_size(X)
    if not size > 0:
        raise BlendrigError("the neutral's vertices all coincide; it has no size")
    moved = np.abs(Y - X).max(axis=(1, 2))
    if np.all(moved <= 1e-12 * size):
        raise BlendrigError("all expressions are identical to the neutral; there is nothing to select")
    if model == "local" and patches is None:
        patches = make_patches(X, faces=faces, uvs=uvs, n_patches=n_patches, overlap=overlap)
    Ya, H = align_scans(X, Y, cfg["align"])   # every scan in the neutral's frame, bases included
    if np.all(np.abs(Ya - X).max(axis=(1, 2)) <= 1e-9 * size):
        raise BlendrigError("the expressions differ from the neutral only by a rigid motion (or "
                            "scale); aligned, there is nothing to select")
    fit = dict(pose=cfg["pose"]) if model == "local" else {}

    chosen: list[int] = []
    errs, errs_u, errs_p, rates, secs = [], [], [], [], []
    e_prev = e0 = e0_u = e0_p = None
    stopped = "count"
    free = np.ones(E, dtype=bool)
    while True:
        t0 = time.perf_counter()
        m = _build(model, X, Ya[chosen], patches, lambda_o)
        idx = np.flatnonzero(free)
        # no base yet: the neutral itself is compared with every scan (§6.2), no pose fitted
        d, rms, per_v, _ = reconstruction_errors(m, Ya[idx], rigid=False, **(fit if chosen else {}))
        e, e_u, e_p = float(d.max()), float(rms.max()), float(per_v.max())
        if e_prev is None:
            e0, e0_u, e0_p = e, e_u, e_p
        else:
            errs.append(e)
            errs_u.append(e_u)
            errs_p.append(e_p)
            r = (e_prev - e) / e_prev if e_prev > 0 else 0.0
            rates.append(r)
            secs.append(time.perf_counter() - t0)
            _report(progress, len(chosen), cap, names[chosen[-1]], e)
            vanished = e_u <= _VANISHED * size
            if rate > 0 and len(chosen) >= min_bases and ((r < rate and e_u <= tol * size) or vanished):
                stopped = "rate"
                break
            if len(chosen) >= cap:
                break
        e_prev = e
        pick = int(idx[np.argmax(d)])
        chosen.append(pick)
        free[pick] = False
        if not free.any():  # everything is a base: the error over the (empty) rest is 0
            errs.append(0.0)
            errs_u.append(0.0)
            errs_p.append(0.0)
            rates.append(1.0)
            secs.append(0.0)
            _report(progress, len(chosen), cap, names[chosen[-1]], 0.0)
            break
    final = _build(model, X, Ya[chosen], patches, lambda_o)
    fd, fr, _, _ = reconstruction_errors(final, Ya, rigid=False, **fit)
    settings = dict(cfg, rate=float(rate), tol=float(tol), lambda_o=float(lambda_o),
                    paper=bool(paper), patches=None if patches is None else patches.P)
    return SelectionResult(np.array(chosen, dtype=np.int64), tuple(names[i] for i in chosen),
                     np.array(errs), np.array(errs_u), float(e0), float(e0_u), np.array(rates),
                     stopped, fd, fr, model, np.array(secs), final, Ya, H, size, settings,
                     np.array(errs_p), float(e0_p))


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def _report(progress, k: int, cap: int, name: str, error: float) -> None:
    if progress is not None:
        progress(k, cap, message=f"base {k}: {name} (max error {error:.4g})")
