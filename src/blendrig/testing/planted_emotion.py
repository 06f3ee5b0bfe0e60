"""Planted truth for the expression model (paper 004): labelled frames, blends and slow
transitions of a rig's six expression targets, as 68 projected landmarks (no renders: fast).

Used by the tests and ``benchmarks/bench_emotion.py``: :func:`planted_expressions` (labelled
frames at 60-100 % of one expression, a little of two other targets, small head turns and rolls,
landmark noise), :func:`planted_blend` (a mix of expressions), :func:`planted_transition` (a
slow linear change from one expression to another), :func:`switch_rate` (how often the weights
jump), and :data:`SUBJECT`, a subject whose expressions are not :data:`~.emotion.RECIPES`.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig
from ..capture.emotion import EXPRESSIONS, expression_rig

__all__ = ["SUBJECT", "labelled_weights", "planted_expressions", "planted_blend", "planted_transition",
           "switch_rate"]

#: A planted subject's own expressions (ARKit channel weights), each unlike its recipe: an open
#: smile, a pout, a yawn-like surprise, an anger with the jaw pushed forward and lips stretched,
#: a one-sided disgust.
SUBJECT = {
    "neutral": {},
    "happiness": {"mouthSmileLeft": 0.8, "mouthSmileRight": 0.8, "jawOpen": 0.35, "mouthLowerDownLeft": 0.4,
                  "mouthLowerDownRight": 0.4, "cheekSquintLeft": 0.5, "cheekSquintRight": 0.5},
    "sadness": {"mouthFrownLeft": 1.0, "mouthFrownRight": 1.0, "browInnerUp": 1.0, "mouthPucker": 0.5,
                "mouthShrugLower": 0.6, "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3},
    "surprise": {"jawOpen": 0.9, "mouthFunnel": 0.4, "browOuterUpLeft": 0.8, "browOuterUpRight": 0.8,
                 "browInnerUp": 0.5},
    "anger": {"browDownLeft": 0.9, "browDownRight": 0.9, "jawForward": 0.5, "mouthStretchLeft": 0.6,
              "mouthStretchRight": 0.6, "mouthUpperUpLeft": 0.4, "mouthUpperUpRight": 0.4},
    "disgust": {"noseSneerLeft": 1.0, "noseSneerRight": 0.4, "mouthUpperUpLeft": 0.9, "mouthLeft": 0.5,
                "browDownLeft": 0.5, "mouthFrownLeft": 0.4},
}


def labelled_weights(rig: Rig, per: int, rng, *, low: float = 0.6, high: float = 1.0,
                     pose_sd=(3.0, 3.0, 5.0)) -> tuple[np.ndarray, list[str], np.ndarray]:
    """``per`` frames of each expression of :data:`~.emotion.EXPRESSIONS` on an expression rig:
    (weights (T, K) with the expression's target at ``low``..``high``, their labels, head poses
    (T, 3) in degrees (yaw, pitch, roll) drawn with ``pose_sd``) — what a rendered labelled set
    (:func:`blendrig.capture.ert.rig_frames`) is made from."""
    missing = [e for e in EXPRESSIONS if e not in rig.names]
    if missing:
        raise BlendrigError(f"rig must carry the expression targets (expression_rig); missing {missing}")
    if not (isinstance(per, int) and per >= 1):
        raise BlendrigError(f"per must be an integer >= 1; got {per!r}")
    if not 0 <= low <= high:
        raise BlendrigError(f"low and high must satisfy 0 <= low <= high; got {low}, {high}")
    W, labels = [], []
    for e in EXPRESSIONS:
        for _ in range(per):
            w = np.zeros(rig.K)
            w[rig.index(e)] = rng.uniform(low, high)
            W.append(w)
            labels.append(e)
    n = len(W)
    poses = np.column_stack([rng.normal(0, s, n) for s in pose_sd])
    return np.array(W), labels, poses


def _subject_rig(rig: Rig, recipes) -> Rig:
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    return expression_rig(rig, recipes=recipes)


def _points(rig: Rig, W, rng, pose_sd, noise):
    from ..capture.ert import rig_frames

    n = len(W)
    poses = np.column_stack([rng.normal(0, pose_sd[0], n), rng.normal(0, pose_sd[1], n),
                             rng.normal(0, pose_sd[2], n)])
    _, s = rig_frames(rig, np.asarray(W), poses, render=False)
    return s + rng.normal(0, noise, s.shape)


def planted_expressions(rig: Rig, per: int, seed: int, *, noise: float = 0.5, recipes=None,
                        pose_sd=(3.0, 3.0, 8.0), others: float = 0.2):
    """Labelled frames of the six expressions.

    Parameters
    ----------
    rig : Rig
        With ``metadata["landmarks_multipie68"]`` (the embedded sample rig).
    per : int
        Frames per expression.
    recipes : dict, optional
        The subject's expressions (e.g. :data:`SUBJECT`); default :data:`~.emotion.RECIPES`.
    pose_sd : (3,) degrees
        Head nod, turn, roll spread; ``noise``: landmark noise in pixels (256 px frames).
    others : float
        Up to this much of two random other targets in every frame.

    Returns
    -------
    lm68 : (6 per, 68, 2)
    labels : list of str
    weights : (6 per, K') the weights of the rig with its expression targets that made them
    rig : that rig
    """
    rig = _subject_rig(rig, recipes)
    rng = np.random.default_rng(seed)
    base = [k for k, n in enumerate(rig.names) if n not in EXPRESSIONS]
    W, labels = [], []
    for e in EXPRESSIONS:
        for _ in range(int(per)):
            w = np.zeros(rig.K)
            w[rig.index(e)] = rng.uniform(0.6, 1.0)
            w[rng.choice(base, 2)] += rng.uniform(0, others, 2)
            W.append(np.clip(w, 0, 1))
            labels.append(e)
    W = np.array(W)
    return _points(rig, W, rng, pose_sd, noise), labels, W, rig


def planted_blend(rig: Rig, mix: dict, *, recipes=None) -> np.ndarray:
    """(1, 68, 2) the face at ``mix`` ({expression: weight}), frontal, without noise."""
    rig = _subject_rig(rig, recipes)
    w = np.zeros(rig.K)
    for e, a in mix.items():
        w[rig.index(e)] = a
    return _points(rig, w[None], np.random.default_rng(0), (0, 0, 0), 0.0)


def planted_transition(rig: Rig, a: str, b: str, frames: int, *, seed: int = 0, noise: float = 0.5,
                       pose_sd=(1.0, 1.0, 2.0), recipes=None):
    """A slow linear change from expression ``a`` to ``b`` over ``frames`` frames.

    Returns
    -------
    lm68 : (frames, 68, 2)
    truth : (frames, 2) the weights of ``a`` and ``b`` (1 - s, s)
    """
    if int(frames) < 2:
        raise BlendrigError(f"frames must be >= 2; got {frames!r}")
    rig = _subject_rig(rig, recipes)
    s = np.linspace(0.0, 1.0, int(frames))
    W = np.zeros((len(s), rig.K))
    W[:, rig.index(a)] = 1.0 - s
    W[:, rig.index(b)] = s
    return _points(rig, W, np.random.default_rng(seed), pose_sd, noise), np.column_stack([1.0 - s, s])


def switch_rate(weights, step: float = 0.1) -> float:
    """The fraction of frame-to-frame steps in which some weight moves by more than ``step``
    ((T, M) weights): 0 for a slow change, about the number of jumps / T for weights that switch."""
    W = np.asarray(weights, np.float64)
    if W.ndim != 2 or len(W) < 2:
        raise BlendrigError(f"weights must have shape (T, M) with T >= 2; got {W.shape}")
    return float(np.mean(np.abs(np.diff(W, axis=0)).max(axis=1) > step))
