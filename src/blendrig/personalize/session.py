"""A person's rig from a capture session, end to end (paper 000 §§3–4): the one pipeline the
command line, the demo and a Python user call.

1. :func:`~blendrig.personalize.regression.personalize`: the exact (ridge) LR generation with
   broken frames excluded (§3.1.1);
2. optionally the autoencoder generation (§3.1.2, needs PyTorch), trained until it converges
   (early stopping, see :class:`~blendrig.personalize.autoencoder.Autoencoder`) and kept when
   its error is lower on the held-out frames — frames neither generation was fitted on — when
   the session has any, else on the usable training frames (Table 2 compares the two);
3. :func:`~blendrig.personalize.augment.augment`: targets for what the rig cannot express
   (§3.2), each with a driver for retargeting.

The result keeps every intermediate (for the report) and says what happened as plain facts
(:meth:`SessionResult.summary`, the ``--json`` of ``blendrig personalize``).

``paper=True`` runs the method as paper 000 writes it (:data:`PAPER`); each difference of the
default from it is listed there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..analysis.metrics import table3_noise_bound, top_frames
from ..errors import BlendrigError
from ..rig import Rig
from .augment import AugmentationResult, augment
from .regression import PersonalizationResult, personalize

__all__ = ["SessionResult", "personalize_session", "GENERATIONS", "PAPER"]

GENERATIONS = ("linear regression", "autoencoder")

#: What ``paper=True`` sets, each beside what the default does instead and why.
PAPER = {
    # eq. 4 is plain least squares; the default pulls each delta toward the template's with a
    # ridge chosen on held-out blocks (degenerate columns, such as one device channel feeding
    # two targets, otherwise get arbitrary opposite deltas)
    "ridge": 0.0,
    # §4.2.2 ignores the frames within 5 of every multiple of 300; the default detects broken
    # frames from the fit's residuals and the take's continuity
    "exclude": "paper",
    # the paper has no left/right tie; the default ties each _L/_R pair's asymmetry to the
    # template's (strength chosen on held-out blocks)
    "tie": None,
    # eqs. 10–12: only the added target's weight is recomputed, by the pseudo-inverse; the
    # default re-solves every weight within the sliders' ranges (box-constrained)
    "resolve": "pinv",
    # the paper keeps eq. 9's weights as they come; the default moves the part of each added
    # target that the device's coefficients explain into the neutral and their deltas (no face
    # changes; the added target's weight becomes what the device cannot express)
    "reparameterize": False,
    # the paper adds targets until the error has fallen by 80%; the default also stops when a
    # candidate target cuts the Table-3 error by less than 2% of its start (fitting noise)
    "min_gain": 0.0,
    # the paper refits with the new target by the same plain LR; the default keeps the ridge
    "augment_ridge": 0.0,
    # §3.1.2: batches of 52 frames (the default: 128, BLAS-sized steps that converged in the
    # fewest seconds)
    "autoencoder_batch": 52,
}


@dataclass(frozen=True, eq=False)
class SessionResult:
    """What :func:`personalize_session` returns.

    Attributes
    ----------
    rig : Rig                     the final rig: the generation's neutral and deltas plus the
                                  added targets (with their drivers)
    personalization : PersonalizationResult   the LR generation and the broken-frame detection
    augmentation : AugmentationResult
    method : str                  the generation kept: "linear regression" or "autoencoder"
    table2 : list of dict         {method, seconds (compute time), rmse (usable training frames),
                                  rmse_heldout (or None), epochs (trained; None for the template
                                  and LR), best_epoch, converged}: the template, then each
                                  generation tried (paper 000 Table 2)
    mse_generation : (T,)         per-frame MSE of the kept generation (before augmentation)
    usable : (T,) bool            training frames that were not excluded (what RMSEs average)
    heldout : (H,) int            frames kept out of every fit and only scored
    autoencoder : the fitted :class:`Autoencoder` or None
    dropped_channels : tuple of str   capture channels the template lacks
    seconds : dict                wall time per stage
    paper : bool                  run with ``paper=True`` (the method as the paper writes it)
    """

    rig: Rig
    personalization: PersonalizationResult
    augmentation: AugmentationResult
    method: str
    table2: list
    mse_generation: np.ndarray
    usable: np.ndarray
    heldout: np.ndarray
    autoencoder: object = None
    dropped_channels: tuple = ()
    seconds: dict = field(default_factory=dict)
    paper: bool = False

    def rmse(self, mse: np.ndarray, frames: np.ndarray | None = None) -> float:
        """RMSE over ``frames`` (default the usable training frames) of a per-frame MSE curve."""
        rows = self.usable if frames is None else frames
        return float(np.sqrt(np.nanmean(np.asarray(mse)[rows])))

    def summary(self) -> dict:
        """The facts as JSON-ready values (the keys of ``blendrig personalize --json``)."""
        pers, aug = self.personalization, self.augmentation
        ae = next((r for r in self.table2 if r["method"] == "autoencoder"), None)
        out = {
            "method": self.method,
            "rmse_template": self.rmse(pers.mse_template), "rmse_lr": self.rmse(pers.mse_lr),
            "rmse_ae": None if ae is None else ae["rmse"], "rmse_final": self.rmse(aug.mse_after),
            "added_targets": list(aug.added),
            "table3_reduction": aug.reduction,
            "table3_noise_bound": table3_noise_bound(aug, pers.excluded),
            "top10_before": top_frames(aug.mse_before, self.usable),
            "top10_after": top_frames(aug.mse_after, self.usable),
            "augmentation": [{"name": s.name, "top10_before": s.top10_before, "top10_after": s.top10_after}
                             for s in aug.steps],
            "stopped_by": aug.stopped_by,
            "table2": self.table2, "excluded_frames": [int(i) for i in pers.excluded],
            "seconds_generation": pers.fit.seconds, "ridge": pers.fit.ridge, "tie": pers.fit.tie,
            "unused_targets": list(pers.fit.fixed), "dropped_channels": list(self.dropped_channels),
            "duplicate_columns": [list(p) for p in pers.columns.duplicates],
            "collinear_columns": len(pers.columns.collinear),
            "rmse_heldout": None, "paper": self.paper,
            "autoencoder_epochs": None if ae is None else ae.get("epochs"),
            "autoencoder_converged": None if ae is None else ae.get("converged"),
        }
        if len(self.heldout):
            held = np.zeros(len(self.usable), bool)
            held[self.heldout] = True
            held[pers.excluded] = False
            if held.any():
                out["rmse_heldout"] = {
                    "template": self.rmse(pers.mse_template, held), "lr": self.rmse(pers.mse_lr, held),
                    "ae": None if ae is None else ae["rmse_heldout"],
                    "final": self.rmse(aug.mse_after, held)}
        return out


def personalize_session(
    template: Rig,
    frames,
    weights,
    *,
    names=None,
    faces=None,
    ridge="auto",
    exclude="auto",
    heldout: float = 0.0,
    max_targets: int = 5,
    target_fraction: float = 0.8,
    autoencoder_epochs: int = 0,
    seed: int = 0,
    tie="auto",
    paper: bool = False,
    progress=None,
) -> SessionResult:
    """The person's rig from a capture session (see the module docstring).

    Parameters
    ----------
    template : Rig
        Same topology as the capture; linear (no in-betweens or combinations).
    frames : (T, V, 3) array
        The captured meshes (float32 is enough; never copied whole).
    weights : (T, K_c) array
        The device's coefficients per frame, with their channel ``names`` (any convention), or
        the template's targets in order without names.
    faces : (M, 3) int, optional
        The capture's triangles, when known (checked against the template's).
    ridge, exclude : see :func:`blendrig.personalize.personalize`.
    heldout : float in [0, 1)
        Fraction of the last frames kept out of every fit and only scored.
    max_targets, target_fraction : see :func:`blendrig.personalize.augment`.
    autoencoder_epochs : int
        Also train the autoencoder of §3.1.2 for at most this many epochs (0: not; needs the
        ``[learn]`` extra). It stops earlier once it has converged (its error on validation
        blocks of the training frames stopped falling; the best epoch's decoder is kept), and
        is kept instead of the LR generation when its error is lower on the held-out frames
        (neither generation was fitted on them) when there are any, else on the usable
        training frames.
    seed : int
        The autoencoder's seed.
    tie : "auto", float or None
        The left/right tie of the generation (see :func:`blendrig.personalize.fit_lr`).
    paper : bool
        Run the method exactly as paper 000 writes it: every setting of :data:`PAPER` (plain
        LR ``ridge=0``, the paper's ``exclude="paper"``, no tie, eqs. 10–12's pseudo-inverse
        weights, eq. 9's weights kept as they come, the 80% stop alone, the plain LR refit, the
        autoencoder's batches of 52). ``ridge``, ``exclude`` and ``tie`` must then be left at
        their defaults or given the paper's value. ``max_targets`` stays a cap (the paper adds
        until the 80% is reached; its experiment needed one). What it still does beyond the
        paper: targets the session never uses keep the template's delta (plain LR leaves them
        undetermined), and each added target gets a driver for retargeting (no face changes).
    progress : callable, optional
        ``progress(done, total, message=None)`` after each stage (the LR generation, the
        autoencoder when asked, each added target, the augmentation's end): ``total`` is the
        most stages the run may take (see :func:`blendrig.validate.progress_callback`).

    Returns
    -------
    SessionResult
    """
    from ._capture import map_capture

    if int(max_targets) != max_targets or max_targets < 0:
        raise BlendrigError(f"max_targets must be an integer >= 0; got {max_targets!r}")
    if not 0 < float(target_fraction) <= 1:
        raise BlendrigError(f"target_fraction must be in (0, 1]; got {target_fraction}")
    if not 0 <= float(heldout) < 1:
        raise BlendrigError(f"heldout must be a fraction in [0, 1); got {heldout}")
    if int(autoencoder_epochs) != autoencoder_epochs or autoencoder_epochs < 0:
        raise BlendrigError(f"autoencoder_epochs must be an integer >= 0; got {autoencoder_epochs!r}")
    if not isinstance(template, Rig):
        raise BlendrigError(f"template must be a Rig; got {type(template).__name__}")
    if not isinstance(paper, (bool, np.bool_)):
        raise BlendrigError(f"paper must be True or False; got {paper!r}")
    from ..validate import progress_callback

    progress_callback(progress)
    stages = 2 + int(bool(autoencoder_epochs)) + int(max_targets)
    done = [0]

    def stage(message: str) -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], stages, message=message)

    aug_opts: dict = {"ridge": None}
    ae_opts: dict = {}
    if paper:
        for name, given, default in (("ridge", ridge, "auto"), ("exclude", exclude, "auto"), ("tie", tie, "auto")):
            if not (isinstance(given, str) and given == default) and not _same(given, PAPER[name]):
                raise BlendrigError(f"paper=True sets {name}={PAPER[name]!r} (the paper's); got "
                                    f"{name}={given!r}: leave it at its default or drop paper=True")
        ridge, exclude, tie = PAPER["ridge"], PAPER["exclude"], PAPER["tie"]
        aug_opts = {"ridge": PAPER["augment_ridge"], "resolve": PAPER["resolve"],
                    "reparameterize": PAPER["reparameterize"], "min_gain": PAPER["min_gain"]}
        ae_opts = {"batch": PAPER["autoencoder_batch"]}
    W, dropped = map_capture(template, weights, names)
    if template.skin is not None:
        # a hybrid template (paper 001 §3.4): its blendshapes are fitted to the frames in the bind
        # pose, the skinning at each frame's weights undone; the rig keeps the skin and poses them
        from ..skinning import unskin

        frames = unskin(template.skin, template.names, template.muted, W, frames)
    T = len(W)
    n_train = T - int(round(float(heldout) * T))
    if n_train < 1:
        raise BlendrigError(f"heldout={heldout} leaves no frame to learn from ({T} frames)")
    train = np.arange(n_train)
    secs: dict = {}
    t0 = time.perf_counter()
    pers = personalize(template, frames, W, faces=faces, ridge=ridge, exclude=exclude, train=train,
                       tie=tie, bind_pose=True)
    secs["personalize"] = time.perf_counter() - t0
    stage(f"LR generation: {len(pers.excluded)} frame(s) excluded")
    usable = np.zeros(T, bool)
    usable[np.setdiff1d(train, pers.excluded)] = True
    held = np.zeros(T, bool)
    held[n_train:] = True
    held[pers.excluded] = False

    def row(method: str, seconds: float, mse: np.ndarray, fitted=None) -> dict:
        out = {"method": method, "seconds": seconds, "rmse": float(np.sqrt(np.nanmean(mse[usable])))}
        out["rmse_heldout"] = float(np.sqrt(np.nanmean(mse[held]))) if held.any() else None
        out["epochs"] = None if fitted is None else int(fitted.epochs_)
        out["best_epoch"] = None if fitted is None else int(fitted.best_epoch_)
        out["converged"] = None if fitted is None else bool(fitted.converged_)
        return out

    table2 = [row("template", 0.0, pers.mse_template), row(GENERATIONS[0], pers.fit.seconds, pers.mse_lr)]
    method, rig, mse_gen, ae = GENERATIONS[0], pers.rig, pers.mse_lr, None
    if autoencoder_epochs:
        from .autoencoder import Autoencoder

        t0 = time.perf_counter()
        ae = Autoencoder(epochs=int(autoencoder_epochs), seed=seed, **ae_opts).fit(
            frames, W, train=np.flatnonzero(usable), template=template)
        mse_ae = ae.frame_mse(frames, W)
        secs["autoencoder"] = time.perf_counter() - t0
        table2.append(row(GENERATIONS[1], secs["autoencoder"], mse_ae, ae))
        stage(f"autoencoder: {int(ae.epochs_)} epochs")
        # the generation kept is the one with the lower error on frames neither was fitted on
        # (the held-out frames) when there are any, else on the training frames
        key = "rmse_heldout" if held.any() else "rmse"
        if table2[2][key] < table2[1][key]:
            method, rig, mse_gen = GENERATIONS[1], ae.rig(template), mse_ae
    t0 = time.perf_counter()
    if aug_opts["ridge"] is None:
        aug_opts["ridge"] = max(pers.fit.ridge, 1e-6)
    aug = augment(rig, frames, W, exclude=pers.excluded, train=train, max_targets=int(max_targets),
                  target_fraction=float(target_fraction), mse=mse_gen, tie=pers.fit.tie_map,
                  progress=None if progress is None else (lambda k, total, message=None: stage(message)),
                  **aug_opts)
    done[0] = stages - 1  # the targets not added are stages not taken
    stage(f"augmentation: {len(aug.steps)} target(s) added")
    secs["augment"] = time.perf_counter() - t0
    return SessionResult(aug.rig, pers, aug, method, table2, mse_gen, usable,
                         np.arange(n_train, T), ae, tuple(dropped), secs, bool(paper))


def _same(given, value) -> bool:
    """Whether an option given with ``paper=True`` is the paper's own value."""
    if value is None:
        return given is None
    if isinstance(value, str):
        return isinstance(given, str) and given == value
    try:
        return not isinstance(given, str) and float(given) == float(value)
    except (TypeError, ValueError):
        return False
