"""A person's rig from a capture session, end to end (paper 000 §§3–4): the one pipeline the
command line, the demo and a Python user call.

1. :func:`~blendrig.personalize.regression.personalize`: the exact (ridge) LR generation with
   broken frames excluded (§3.1.1);
2. optionally the autoencoder generation (§3.1.2, needs PyTorch), kept when its error on the
   usable training frames is lower (Table 2 compares the two);
3. :func:`~blendrig.personalize.augment.augment`: targets for what the rig cannot express
   (§3.2), each with a driver for retargeting.

The result keeps every intermediate (for the report) and says what happened as plain facts
(:meth:`SessionResult.summary`, the ``--json`` of ``blendrig personalize``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..analysis.metrics import table3_noise_bound, top_frames
from ..errors import BlendrigError
from ..rig import Rig
from .augment import Augmentation, augment
from .regression import Personalization, personalize

__all__ = ["SessionResult", "personalize_session", "GENERATIONS"]

GENERATIONS = ("linear regression", "autoencoder")


@dataclass(frozen=True, eq=False)
class SessionResult:
    """What :func:`personalize_session` returns.

    Attributes
    ----------
    rig : Rig                     the final rig: the generation's neutral and deltas plus the
                                  added targets (with their drivers)
    personalization : Personalization   the LR generation and the broken-frame detection
    augmentation : Augmentation
    method : str                  the generation kept: "linear regression" or "autoencoder"
    table2 : list of dict         {method, seconds (compute time), rmse (usable training frames),
                                  rmse_heldout (or None)}: the template, then each generation
                                  tried (paper 000 Table 2)
    mse_generation : (T,)         per-frame MSE of the kept generation (before augmentation)
    usable : (T,) bool            training frames that were not excluded (what RMSEs average)
    heldout : (H,) int            frames kept out of every fit and only scored
    autoencoder : the fitted :class:`Autoencoder` or None
    dropped_channels : tuple of str   capture channels the template lacks
    seconds : dict                wall time per stage
    """

    rig: Rig
    personalization: Personalization
    augmentation: Augmentation
    method: str
    table2: list
    mse_generation: np.ndarray
    usable: np.ndarray
    heldout: np.ndarray
    autoencoder: object = None
    dropped_channels: tuple = ()
    seconds: dict = field(default_factory=dict)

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
            "rmse_heldout": None,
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
        Also train the autoencoder of §3.1.2 this many epochs (0: not; needs the ``[learn]``
        extra) and keep whichever generation has the lower error on the usable training frames.
    seed : int
        The autoencoder's seed.
    tie : "auto", float or None
        The left/right tie of the generation (see :func:`blendrig.personalize.fit_lr`).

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
    W, dropped = map_capture(template, weights, names)
    T = len(W)
    n_train = T - int(round(float(heldout) * T))
    if n_train < 1:
        raise BlendrigError(f"heldout={heldout} leaves no frame to learn from ({T} frames)")
    train = np.arange(n_train)
    secs: dict = {}
    t0 = time.perf_counter()
    pers = personalize(template, frames, W, faces=faces, ridge=ridge, exclude=exclude, train=train,
                       tie=tie)
    secs["personalize"] = time.perf_counter() - t0
    usable = np.zeros(T, bool)
    usable[np.setdiff1d(train, pers.excluded)] = True
    held = np.zeros(T, bool)
    held[n_train:] = True
    held[pers.excluded] = False

    def row(method: str, seconds: float, mse: np.ndarray) -> dict:
        out = {"method": method, "seconds": seconds, "rmse": float(np.sqrt(np.nanmean(mse[usable])))}
        out["rmse_heldout"] = float(np.sqrt(np.nanmean(mse[held]))) if held.any() else None
        return out

    table2 = [row("template", 0.0, pers.mse_template), row(GENERATIONS[0], pers.fit.seconds, pers.mse_lr)]
    method, rig, mse_gen, ae = GENERATIONS[0], pers.rig, pers.mse_lr, None
    if autoencoder_epochs:
        from .autoencoder import Autoencoder

        t0 = time.perf_counter()
        ae = Autoencoder(epochs=int(autoencoder_epochs), seed=seed).fit(
            frames, W, train=np.flatnonzero(usable), template=template)
        mse_ae = ae.frame_mse(frames, W)
        secs["autoencoder"] = time.perf_counter() - t0
        table2.append(row(GENERATIONS[1], secs["autoencoder"], mse_ae))
        # the generation kept is the one with the lower error on frames neither was fitted on
        # (the held-out frames) when there are any, else on the training frames
        key = "rmse_heldout" if held.any() else "rmse"
        if table2[2][key] < table2[1][key]:
            method, rig, mse_gen = GENERATIONS[1], ae.rig(template), mse_ae
    t0 = time.perf_counter()
    aug = augment(rig, frames, W, exclude=pers.excluded, train=train, max_targets=int(max_targets),
                  target_fraction=float(target_fraction), ridge=max(pers.fit.ridge, 1e-6),
                  mse=mse_gen, tie=pers.fit.tie_map)
    secs["augment"] = time.perf_counter() - t0
    return SessionResult(aug.rig, pers, aug, method, table2, mse_gen, usable,
                         np.arange(n_train, T), ae, tuple(dropped), secs)
