"""The paper's expression classifier: a Gaussian mixture over 68 normalized landmarks.

Paper 004 (Cho et al., "Expression Recognition Driven Virtual Human Animation"), sec. 2.3 and
3: one Gaussian component per expression (neutral, happiness, sadness, surprise, anger,
disgust; M = 6), diagonal covariances, D = 136 (68 points x 2), trained per user from T = 90
frames per expression by maximum-likelihood EM (eqs. 3-5); at run time the posterior of each
component, Pr(i | x, lambda), is the weight of the matching expression target of the rig.

Features (:func:`features`) are the 68 points with the similarity part of the head motion
removed: centred, scaled to unit RMS radius and rotated onto the model's reference shape
(orthogonal Procrustes). Out-of-plane head turns are not removed; the paper's setting is a user
facing the webcam.

Training (:func:`train_emotion`) starts EM from the labelled frames (component i = the frames
labelled i, a hard E-step) and then runs the paper's EM updates over all frames. Every variance
gets a floor (``floor`` x the mean per-dimension variance of the data) so that a coordinate that
hardly moves within an expression cannot make the density infinitely sharp.

In 136 dimensions the posteriors are mostly near 0 or 1 (a frame is far likelier under one
component than under the others), so the weights switch rather than blend; the paper smooths
them with a Kalman filter (sec. 4), which the capture pipeline applies.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import BlendrigError, FormatError, ShapeError
from ..io.atomic import atomic_path
from ..validate import json_values
from . import layout68

__all__ = ["EXPRESSIONS", "EmotionModel", "train_emotion", "features", "em_diagonal",
           "expression_rig", "label_of", "RECIPES", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_LOG_2PI = float(np.log(2.0 * np.pi))

#: The paper's six expressions (FACS / EMFACS prototypes), the component order of a model.
EXPRESSIONS = ("neutral", "happiness", "sadness", "surprise", "anger", "disgust")
_ALIASES = {
    "neutral": ("ne", "neu", "neutral"), "happiness": ("ha", "hap", "happy", "happiness", "joy"),
    "sadness": ("sa", "sad", "sadness"), "surprise": ("su", "sur", "surprise", "surprised"),
    "anger": ("an", "ang", "angry", "anger"), "disgust": ("di", "dis", "disgust", "disgusted"),
}
_LABEL = {a: e for e, names in _ALIASES.items() for a in names}


def label_of(text) -> str:
    """The expression a label names (``"su"``, ``"Happy"``, ``"anger"`` ...)."""
    key = str(text).strip().lower()
    if key not in _LABEL:
        raise BlendrigError(f"label must name one of {', '.join(EXPRESSIONS)} (or a short form such as "
                            f"'ha', 'su'); got {text!r}")
    return _LABEL[key]


def _check_lm(lm68, name: str = "lm68") -> np.ndarray:
    a = np.asarray(lm68, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (layout68.N_POINTS, 2):
        raise ShapeError(f"{name} must have shape (T, 68, 2) (iBUG 68 points per frame); got {np.shape(lm68)}")
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a).all(axis=(1, 2)))
        raise ShapeError(f"{name} has NaN or inf points in {len(bad)} frames (first: {bad[:5].tolist()})")
    return a


def _centred(a: np.ndarray) -> np.ndarray:
    """(T,68,2) centred at the centroid and scaled to unit RMS radius."""
    c = a - a.mean(axis=1, keepdims=True)
    r = np.sqrt((c ** 2).sum(axis=2).mean(axis=1))
    if np.any(r <= 1e-12):
        bad = np.flatnonzero(r <= 1e-12)
        raise ShapeError(f"lm68 has all 68 points at one place in frames {bad[:5].tolist()}")
    return c / r[:, None, None]


def features(lm68, reference) -> np.ndarray:
    """Similarity-normalized landmark features.

    Parameters
    ----------
    lm68 : (T, 68, 2) or (68, 2)
    reference : (68, 2)
        Centred, unit-RMS shape every frame is rotated onto.

    Returns
    -------
    (T, 136) float
        Points after removing translation, scale and in-plane rotation (x0, y0, x1, y1, ...).
    """
    c = _centred(_check_lm(lm68))
    ref = np.asarray(reference, dtype=np.float64)
    if ref.shape != (layout68.N_POINTS, 2):
        raise ShapeError(f"reference must have shape (68, 2); got {ref.shape}")
    # the rotation R maximizing tr(R^T sum_j ref_j c_j^T) in 2D: angle atan2(cross, dot)
    dot = np.einsum("tjk,jk->t", c, ref)
    cross = np.einsum("tj,j->t", c[:, :, 0], ref[:, 1]) - np.einsum("tj,j->t", c[:, :, 1], ref[:, 0])
    th = np.arctan2(cross, dot)
    cs, sn = np.cos(th), np.sin(th)
    x = cs[:, None] * c[:, :, 0] - sn[:, None] * c[:, :, 1]
    y = sn[:, None] * c[:, :, 0] + cs[:, None] * c[:, :, 1]
    return np.stack([x, y], axis=2).reshape(len(c), -1)


def _procrustes_mean(lm: np.ndarray, iters: int = 5) -> np.ndarray:
    """Generalized Procrustes mean of (T,68,2) shapes: centred, unit RMS, eye line along +x."""
    c = _centred(lm)
    ref = c.mean(axis=0)
    for _ in range(iters):
        eye = ref[42:48].mean(0) - ref[36:42].mean(0)  # keep the mean upright (right eye -> left eye along +x)
        th = -np.arctan2(eye[1], eye[0])
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        ref = _centred((ref @ R.T)[None])[0]
        ref = features(lm, ref).reshape(-1, 68, 2).mean(axis=0)
        ref = _centred(ref[None])[0]
    return ref


# --------------------------------------------------------------------------- EM (eqs. 3-5)
def _log_densities(X, means, variances) -> np.ndarray:
    """log g(x_t | mu_i, Sigma_i) for diagonal Sigma_i: (T, M)."""
    prec = 1.0 / variances
    quad = (X ** 2) @ prec.T - 2.0 * X @ (means * prec).T + ((means ** 2) * prec).sum(axis=1)
    return -0.5 * (X.shape[1] * _LOG_2PI + np.log(variances).sum(axis=1) + quad)


def _responsibilities(X, weights, means, variances) -> tuple[np.ndarray, np.ndarray]:
    """Pr(i | x_t, lambda) (T, M) and log p(x_t | lambda) (T,), eq. 1 in the log domain."""
    with np.errstate(divide="ignore"):
        lw = np.log(weights)
    a = _log_densities(X, means, variances) + lw
    top = a.max(axis=1, keepdims=True)
    lse = top[:, 0] + np.log(np.exp(a - top).sum(axis=1))
    return np.exp(a - lse[:, None]), lse


def em_diagonal(X, weights, means, variances, *, n_iter: int = 100, tol: float = 1e-8,
                floor: float = 0.0) -> dict:
    """Maximum-likelihood EM for a diagonal-covariance Gaussian mixture (paper 004, eqs. 3-5).

    Parameters
    ----------
    X : (T, D) float
        Training vectors.
    weights : (M,), means : (M, D), variances : (M, D)
        The starting parameters lambda.
    n_iter : int
        Most EM iterations; stops earlier when the mean log-likelihood gains less than ``tol``.
    floor : float
        Added to every re-estimated variance (eq. 5), as scikit-learn's ``reg_covar``.

    Returns
    -------
    dict
        ``weights`` (M,), ``means`` (M, D), ``variances`` (M, D), ``log_likelihood`` (list of the
        mean log p(x_t | lambda) before each iteration and after the last), ``n_iter``.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or len(X) == 0 or not np.isfinite(X).all():
        raise ShapeError(f"X must be a finite (T, D) array with T >= 1; got shape {X.shape}")
    T, D = X.shape
    w = np.array(weights, dtype=np.float64)
    mu = np.array(means, dtype=np.float64)
    var = np.array(variances, dtype=np.float64)
    M = len(w)
    if w.shape != (M,) or mu.shape != (M, D) or var.shape != (M, D):
        raise ShapeError(f"weights, means, variances must have shapes (M,), (M, {D}), (M, {D}); "
                         f"got {w.shape}, {mu.shape}, {var.shape}")
    if np.any(var <= 0) or np.any(w < 0) or not np.isclose(w.sum(), 1.0):
        raise BlendrigError("variances must be > 0 and weights >= 0 summing to 1")
    if int(n_iter) < 0 or not floor >= 0:
        raise BlendrigError(f"n_iter must be >= 0 and floor >= 0; got {n_iter}, {floor}")
    resp, lse = _responsibilities(X, w, mu, var)
    history = [float(lse.mean())]
    done = 0
    for done in range(1, int(n_iter) + 1):
        n = resp.sum(axis=0) + 10 * np.finfo(float).eps  # sum_t Pr(i|x_t): guards an empty component
        w = n / T                                                         # eq. 3
        mu = (resp.T @ X) / n[:, None]                                    # eq. 4
        var = (resp.T @ (X ** 2)) / n[:, None] - mu ** 2 + floor          # eq. 5
        var = np.maximum(var, floor if floor > 0 else 1e-300)  # eq. 5 can round below 0 by ~1e-16
        resp, lse = _responsibilities(X, w, mu, var)
        history.append(float(lse.mean()))
        if abs(history[-1] - history[-2]) < tol:
            break
    return {"weights": w, "means": mu, "variances": var, "log_likelihood": history, "n_iter": done}


# --------------------------------------------------------------------------- the model
class EmotionModel:
    """A trained per-user expression classifier (see the module docstring).

    Attributes
    ----------
    labels : tuple of str
        The expression of each component, in :data:`EXPRESSIONS` order (those trained).
    weights : (M,), means : (M, 136), variances : (M, 136)
        The mixture lambda.
    reference : (68, 2)
        The shape every frame is rotated onto (:func:`features`).
    layout : str
        The landmark layout the model reads (:data:`blendrig.capture.layout68.LAYOUT`).
    info : dict
        Training facts: frames per label, EM iterations, training accuracy, the floor.
    """

    def __init__(self, labels, weights, means, variances, reference, *, layout: str = layout68.LAYOUT,
                 info: dict | None = None):
        self.labels = tuple(str(s) for s in labels)
        M, D = len(self.labels), 2 * layout68.N_POINTS
        self.weights = np.asarray(weights, dtype=np.float64)
        self.means = np.asarray(means, dtype=np.float64)
        self.variances = np.asarray(variances, dtype=np.float64)
        self.reference = np.asarray(reference, dtype=np.float64)
        if (self.weights.shape != (M,) or self.means.shape != (M, D) or self.variances.shape != (M, D)
                or self.reference.shape != (layout68.N_POINTS, 2)):
            raise ShapeError(f"EmotionModel needs weights ({M},), means and variances ({M}, {D}), reference "
                             f"(68, 2); got {self.weights.shape}, {self.means.shape}, {self.variances.shape}, "
                             f"{self.reference.shape}")
        if np.any(self.variances <= 0) or not np.all(np.isfinite(self.means)):
            raise BlendrigError("EmotionModel variances must be > 0 and means finite")
        self.layout = str(layout)
        self.info = dict(info or {})

    def __repr__(self) -> str:
        return f"EmotionModel(labels={self.labels}, layout={self.layout!r})"

    def features(self, lm68) -> np.ndarray:
        """(T, 68, 2) landmarks -> (T, 136) features in this model's frame."""
        return features(lm68, self.reference)

    def posteriors(self, lm68) -> np.ndarray:
        """Pr(expression | frame) for each frame.

        Parameters
        ----------
        lm68 : (T, 68, 2) or (68, 2)
            iBUG-68 points (pixels or any unit: the features remove scale).

        Returns
        -------
        (T, M) float
            Rows sum to 1; column i is ``labels[i]``.
        """
        return _responsibilities(self.features(lm68), self.weights, self.means, self.variances)[0]

    def classify(self, lm68) -> list[str]:
        """The most probable label of each frame."""
        return [self.labels[i] for i in self.posteriors(lm68).argmax(axis=1)]

    def save(self, path) -> Path:
        """Write the model as ``.npz`` (atomically); returns the path."""
        path = Path(path)
        with atomic_path(path, suffix=".npz.tmp") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, kind=np.array("blendrig-emotion"), version=np.array(FORMAT_VERSION),
                         layout=np.array(self.layout), labels=np.array(self.labels), weights=self.weights,
                         means=self.means, variances=self.variances, reference=self.reference,
                         info=np.array(json.dumps(json_values(self.info, "info"))))
        return path

    @classmethod
    def load(cls, path) -> "EmotionModel":
        """Read a model written by :meth:`save`; a model for another landmark layout is refused."""
        path = Path(path)
        data = layout68.read_model(path, "blendrig-emotion", "emotion model", "blendrig capture train",
                                   FORMAT_VERSION)
        layout = layout68.LAYOUT
        missing = [k for k in ("labels", "weights", "means", "variances", "reference") if k not in data]
        if missing:
            raise FormatError(path, f"missing fields: {', '.join(missing)}")
        try:
            info = json.loads(str(data["info"])) if "info" in data else {}
            return cls(data["labels"].tolist(), data["weights"], data["means"], data["variances"],
                       data["reference"], layout=layout, info=info)
        except (BlendrigError, ValueError) as exc:
            raise FormatError(path, f"damaged model file ({exc})") from None


def train_emotion(lm68, labels: Sequence[str], *, em_iter: int = 20, tol: float = 1e-6,
                  floor: float = 1e-2) -> EmotionModel:
    """Train the paper's per-user GMM from labelled frames.

    Parameters
    ----------
    lm68 : (N, 68, 2) float
        iBUG-68 points of N frames (about 90 per expression in the paper).
    labels : (N,) str
        Expression of each frame: one of :data:`EXPRESSIONS` or a short form (``"su"``,
        ``"happy"``, ``"ha"``, ...). At least two expressions, each with at least 2 frames.
    em_iter : int
        EM iterations (eqs. 3-5) after the labelled start; 0 keeps the labelled estimate.
    floor : float
        Variance floor as a fraction of the mean per-dimension variance of all frames.

    Returns
    -------
    EmotionModel
    """
    lm = _check_lm(lm68)
    if isinstance(labels, str):
        raise BlendrigError("labels must be a sequence of N labels, not one str")
    labs = [label_of(s) for s in labels]
    if len(labs) != len(lm):
        raise ShapeError(f"labels must have one entry per frame: lm68 has {len(lm)} frames, labels {len(labs)}")
    present = tuple(e for e in EXPRESSIONS if e in labs)
    counts = {e: labs.count(e) for e in present}
    if len(present) < 2 or min(counts.values()) < 2:
        raise BlendrigError(f"train_emotion needs at least 2 expressions with at least 2 frames each; got {counts}")
    if not (np.isfinite(floor) and floor > 0) or int(em_iter) < 0:
        raise BlendrigError(f"floor must be > 0 and em_iter >= 0; got floor={floor}, em_iter={em_iter}")
    reference = _procrustes_mean(lm)
    X = features(lm, reference)
    lab = np.array([present.index(s) for s in labs])
    abs_floor = float(floor * X.var(axis=0).mean())
    # the labelled start: eqs. 3-5 with Pr(i | x_t) = 1 for the frames labelled i
    w0 = np.array([counts[e] for e in present], float) / len(X)
    mu0 = np.stack([X[lab == i].mean(axis=0) for i in range(len(present))])
    var0 = np.stack([X[lab == i].var(axis=0) for i in range(len(present))]) + abs_floor
    fit = em_diagonal(X, w0, mu0, var0, n_iter=em_iter, tol=tol, floor=abs_floor)
    model = EmotionModel(present, fit["weights"], fit["means"], fit["variances"], reference)
    accuracy = float(np.mean(model.posteriors(lm).argmax(axis=1) == lab))
    model.info = {"frames": counts, "em_iterations": fit["n_iter"], "train_accuracy": accuracy,
                  "variance_floor": abs_floor, "log_likelihood": fit["log_likelihood"][-1]}
    return model


# --------------------------------------------------------------------------- expression basis
#: How each expression target is built from ARKit-style targets when the rig lacks it (sec. 3.1's
#: "expression basis"): the EMFACS prototype of the expression (Ekman & Friesen's action units,
#: AU) spelled in ARKit channels, with the weight of each channel. neutral is the rest face.
RECIPES: dict[str, dict[str, float]] = {
    "neutral": {},
    # AU6 cheek raiser + AU12 lip corner puller (the Duchenne smile)
    "happiness": {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0, "cheekSquintLeft": 0.6,
                  "cheekSquintRight": 0.6, "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3},
    # AU1 inner brow raiser + AU4 brow lowerer + AU15 lip corner depressor (+ AU17 chin raiser)
    "sadness": {"browInnerUp": 0.8, "browDownLeft": 0.3, "browDownRight": 0.3, "mouthFrownLeft": 0.8,
                "mouthFrownRight": 0.8, "mouthShrugLower": 0.3},
    # AU1 + AU2 outer brow raiser + AU5 upper lid raiser + AU26 jaw drop
    "surprise": {"browInnerUp": 1.0, "browOuterUpLeft": 1.0, "browOuterUpRight": 1.0,
                 "eyeWideLeft": 0.8, "eyeWideRight": 0.8, "jawOpen": 0.5},
    # AU4 + AU5 + AU7 lid tightener + AU23/24 lip tightener / presser
    "anger": {"browDownLeft": 1.0, "browDownRight": 1.0, "eyeWideLeft": 0.3, "eyeWideRight": 0.3,
              "eyeSquintLeft": 0.4, "eyeSquintRight": 0.4, "mouthPressLeft": 0.6, "mouthPressRight": 0.6},
    # AU9 nose wrinkler + AU10 upper lip raiser + AU15 (+ AU4 a little)
    "disgust": {"noseSneerLeft": 1.0, "noseSneerRight": 1.0, "mouthUpperUpLeft": 0.6,
                "mouthUpperUpRight": 0.6, "mouthFrownLeft": 0.3, "mouthFrownRight": 0.3,
                "browDownLeft": 0.3, "browDownRight": 0.3},
}


def _existing(rig, expression: str) -> str | None:
    """The rig's own target for ``expression`` (its name in any case, or an alias of 3+ letters)."""
    names = {n.lower(): n for n in rig.names}
    for alias in _ALIASES[expression]:
        if len(alias) >= 3 and alias in names:
            return names[alias]
    return None


def _channel_columns(rig) -> dict[str, list[int]]:
    """ARKit channel -> the rig's target columns (ICT's browInnerUp_L/_R both feed browInnerUp)."""
    from ..names import canonical, split_half

    cols: dict[str, list[int]] = {}
    for k, name in enumerate(rig.names):
        arkit = canonical(name) or (split_half(name) or (None,))[0]
        if arkit is not None:
            cols.setdefault(arkit, []).append(k)
    return cols


def expression_rig(rig):
    """``rig`` with the six expression targets of :data:`EXPRESSIONS` (added where missing).

    A target the rig already has under the expression's name (any case; ``happy``, ``sad``,
    ``angry``, ``surprised``, ``disgusted``, ``joy`` too) is kept. A missing one is the rig's own
    mesh at the weights of :data:`RECIPES` (clipped to each target's limits, drivers applied,
    in-betweens and combinations evaluated), minus the neutral; ``neutral`` is a zero delta, so
    the six posteriors can be the six weights as in the paper. New targets are flagged
    ``("expression",)`` and their recipes stored in ``metadata["expression_recipes"]``.

    Raises
    ------
    BlendrigError
        When a missing expression's recipe finds none of its ARKit-style targets in the rig.
    """
    from ..evaluate import evaluate
    from ..rig import Rig

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a blendrig Rig; got {type(rig).__name__}")
    cols = _channel_columns(rig)
    todo, used = [], {}
    for e in EXPRESSIONS:
        if _existing(rig, e) is not None:
            continue
        w = np.zeros(rig.K)
        hit = {}
        for channel, amount in RECIPES[e].items():
            for k in cols.get(channel, ()):
                w[k] = np.clip(amount, rig.limits[k, 0], rig.limits[k, 1])
                hit[rig.names[k]] = float(w[k])
        if RECIPES[e] and not hit:
            raise BlendrigError(f"the rig has no {e!r} target and none of the targets its recipe uses "
                                f"({', '.join(RECIPES[e])}); add an {e!r} target or ARKit-style targets")
        todo.append((e, w))
        used[e] = hit
    out = rig
    for e, w in todo:
        delta = np.zeros((rig.V, 3)) if not w.any() else (
            evaluate(rig, rig.drive(w) if rig.drivers else w) - rig.neutral)
        out = out.with_target(e, delta).with_flags(e, "expression")
    if used:
        recipes = dict(rig.metadata.get("expression_recipes", {}))
        recipes.update(used)
        out = out.with_metadata(expression_recipes=recipes)
    return out
