"""Retargeting by parallel parameterization (paper 000 §5, Figs. 18–20).

Source and target rigs share the meaning of their coefficients, so another performer's
coefficients W_b drive the personalized rig directly: ``F = B0 + Σ_k w_bk D_k``. Channels are
matched by name across conventions (:func:`blendrig.names.map_names`). Targets added by
augmentation (flagged ``"augmented"``) have no device channel: :func:`fit_drivers` learns each
one's weight as a function of the device's coefficients on the capture session (linear terms
plus the few channel products that explain the rest — a shape the template lacks often appears
only in combination, like a mouth shape active with jawOpen·mouthFunnel) and records it in the
rig (``rig.drivers``; :func:`blendrig.personalize.augment` does this for the targets it adds); without a
driver an added target stays at 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ..evaluate import evaluate
from ..rig import Driver, Rig
from ._driver import MAX_PAIRS, fit_driver

__all__ = ["retarget", "retarget_weights", "fit_drivers", "learn_drivers", "DriverFitResult", "driver_weights",
           "MIN_R2"]



def retarget_weights(rig: Rig, weights, names=None) -> np.ndarray:
    """The source coefficients (T, K_s) as (T, rig.K) slider values of ``rig``.

    With ``names`` the channels are matched by name; a channel matching no target is an error
    (augmented targets get 0). Without names the columns must be the rig's non-augmented
    targets, in order.
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    W = np.asarray(weights, np.float64)
    single = W.ndim == 1
    W = W[None] if single else W
    if W.ndim != 2:
        raise BlendrigError(f"weights must have shape (T, K) or (K,); got {np.shape(weights)}")
    base = [i for i, n in enumerate(rig.names) if "augmented" not in rig.flags.get(n, ())]
    out = np.zeros((W.shape[0], rig.K))
    if names is None:
        if W.shape[1] == rig.K:
            out[:] = W
            return out[0] if single else out
        elif W.shape[1] == len(base):
            out[:, base] = W
        else:
            raise BlendrigError(f"weights must have {len(base)} columns (the rig's device targets) "
                                f"or {rig.K}; got {W.shape[1]}")
    else:
        from ..names import map_names

        names = tuple(map(str, names))
        if len(names) != W.shape[1]:
            raise BlendrigError(f"weights have {W.shape[1]} columns but {len(names)} names")
        mapping = map_names(names, rig.names)
        if mapping.unmatched_source:
            raise BlendrigError(f"source channels match no target of the rig: "
                                f"{', '.join(mapping.unmatched_source[:10])}")
        out = mapping.apply(W)
    out = rig.drive(out)
    return out[0] if single else out


# A driver is kept when it predicts its target's solved weight this well (R², on frames it was
# not fitted on): below it, the driven weight is mostly wrong, and a retargeted take would show
# the shape where the source had none.
MIN_R2 = 0.5
# Contiguous blocks of the cross-validated score when no held-out frames are given.
SCORE_FOLDS = 5


@dataclass(frozen=True, eq=False)
class DriverFitResult:
    """What :func:`learn_drivers` returns: the rig (with the drivers that predict), and per
    augmented target its driver's held-out R² and whether it was kept."""

    rig: Rig
    scores: dict
    kept: tuple[str, ...]
    dropped: tuple[str, ...]
    scored_on: str


def fit_drivers(rig: Rig, device_weights, train=None, *, max_pairs: int = MAX_PAIRS, pairs=None,
                score=None, min_r2: float | None = None) -> Rig:
    """:func:`learn_drivers`, returning only the rig."""
    return learn_drivers(rig, device_weights, train, max_pairs=max_pairs, pairs=pairs, score=score,
                         min_r2=min_r2).rig


def _r2(pred: np.ndarray, truth: np.ndarray) -> float:
    ss = float(np.sum((truth - truth.mean()) ** 2))
    return 1.0 - float(np.sum((pred - truth) ** 2)) / ss if ss > 0 else float("nan")


def learn_drivers(rig: Rig, device_weights, train=None, *, max_pairs: int = MAX_PAIRS, pairs=None,
                  score=None, min_r2: float | None = MIN_R2) -> DriverFitResult:
    """Learn a driver for every augmented target of ``rig`` and keep those that predict.

    ``device_weights`` (T, rig.K) holds the device's coefficients in the base columns and the
    solved weights of the augmented targets in theirs (``augment(...).weights`` with the base
    columns replaced by the device's). Each driver regresses the added target's weight over
    the ``train`` frames on ``[1 | w]`` and the few channel products that explain what that
    leaves (:func:`blendrig.personalize._driver.fit_driver`). ``pairs`` ({target: [(a, b), ...]},
    indices into the non-augmented targets) fixes a target's products instead of choosing them.

    Each driver is scored by R² of its driven weight against the solved weight on frames it was
    not fitted on: the ``score`` frames (held-out frames) when at least ``SCORE_FOLDS``·2 are
    given, else ``SCORE_FOLDS`` contiguous blocks of the training frames, each predicted by a
    driver fitted on the others (products chosen again per block). A driver scoring below
    ``min_r2`` (default ``MIN_R2``; None keeps every driver) is not attached: the target is
    flagged "undriven", left for a solver or an animator to set (``map_to_rig`` says so).
    """
    W = np.asarray(device_weights, np.float64)
    if W.shape[-1] != rig.K or W.ndim != 2:
        raise BlendrigError(f"device_weights must have shape (T, {rig.K}); got {W.shape}")
    train = np.arange(len(W)) if train is None else np.asarray(train, np.int64)
    held = np.zeros(0, np.int64) if score is None else np.asarray(score, np.int64)
    aug = [i for i, n in enumerate(rig.names) if "augmented" in rig.flags.get(n, ())]
    base = [i for i in range(rig.K) if i not in aug]
    Wb = W[:, base]
    scores, kept, dropped = {}, [], []
    on = "held-out frames" if len(held) >= 2 * SCORE_FOLDS else f"{SCORE_FOLDS}-fold blocks of the training frames"
    for i in aug:
        name = rig.names[i]
        fixed = None if pairs is None else pairs.get(name)
        d = fit_driver(Wb[train], W[train, i], max_pairs=max_pairs, pairs=fixed)
        if len(held) >= 2 * SCORE_FOLDS:
            r2 = _r2(d(Wb[held]), W[held, i])
        else:
            pred = np.empty(len(train))
            for blk in np.array_split(np.arange(len(train)), SCORE_FOLDS):
                rest = np.setdiff1d(np.arange(len(train)), blk)
                dk = fit_driver(Wb[train[rest]], W[train[rest], i], max_pairs=max_pairs, pairs=fixed)
                pred[blk] = dk(Wb[train[blk]])
            r2 = _r2(pred, W[train, i])
        scores[name] = r2
        if min_r2 is not None and not r2 >= min_r2:
            dropped.append(name)
            rig = rig.with_driver(name, None).with_flags(name, "undriven")
            continue
        kept.append(name)
        rig = rig.with_driver(name, Driver(
            d.bias, tuple((rig.names[base[j]], float(v)) for j, v in enumerate(d.linear) if v != 0),
            tuple((rig.names[base[a]], rig.names[base[b]], v) for a, b, v in d.pairs), r2))
    return DriverFitResult(rig, scores, tuple(kept), tuple(dropped), on)


def driver_weights(rig: Rig, weights) -> np.ndarray:
    """Deprecated: ``rig.drive(weights)`` (the driven targets' columns set by their drivers)."""
    return rig.drive(weights)


def retarget(rig: Rig, weights, names=None, *, dtype=None) -> np.ndarray:
    """Drive ``rig`` with another performer's coefficients; returns frames (T, V, 3) (or (V, 3)).

    Parameters
    ----------
    rig : Rig
        Usually the personalized rig; call it again with the template for the side-by-side.
    weights : (T, K_s) or (K_s,) array
        The source performer's coefficients.
    names : K_s str, optional
        The source's channel names (any convention).
    """
    return evaluate(rig, retarget_weights(rig, weights, names), dtype=dtype)
