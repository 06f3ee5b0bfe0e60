"""Retargeting by parallel parameterization (paper 000 §5, Figs. 18–20).

Source and target rigs share the meaning of their coefficients, so another performer's
coefficients W_b drive the personalized rig directly: ``F = B0 + Σ_k w_bk D_k``. Channels are
matched by name across conventions (:func:`blendrig.names.map_names`). Targets added by
augmentation (flagged ``"augmented"``) have no device channel; they stay at 0 unless the caller
gives their weights.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError
from ..evaluate import evaluate
from ..rig import Rig

__all__ = ["retarget", "retarget_weights"]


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
    base = [i for i, n in enumerate(rig.names) if "augmented" not in rig.flags(n)]
    out = np.zeros((W.shape[0], rig.K))
    if names is None:
        if W.shape[1] == rig.K:
            out[:] = W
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
    return out[0] if single else out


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
