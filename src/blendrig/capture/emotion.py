"""The paper's expression classifier: a Gaussian mixture over 68 normalized landmarks.

Paper 004 (Cho et al., "Expression Recognition Driven Virtual Human Animation"), sec. 2.3 and
3: one Gaussian component per expression (neutral, happiness, sadness, surprise, anger,
disgust; M = 6), diagonal covariances, D = 136 (68 points x 2), trained per user from T = 90
frames per expression by maximum-likelihood EM (eqs. 3-5); at run time the posterior of each
component, Pr(i | x, lambda), is the weight of the matching expression target of the rig.

Features (:func:`features`) are the 68 points with the similarity part of the head motion
removed: centred, scaled to unit RMS radius and rotated onto the model's reference shape
(orthogonal Procrustes). Out-of-plane head turns are not removed by default (the paper's user
faces the webcam); a model trained with ``frontal=True`` first undoes the head's turn and nod
(:func:`frontalize`: the rotation fitted to the eye corners and the nose through a 3D template
head, the points turned back). That keeps a head turned 20-35 degrees from reading as another
expression, at the price of more frame-to-frame jitter on a frontal face (the pose fitted to 13
noisy points); ``benchmarks/bench_emotion.py`` measures both.

Training (:func:`train_emotion`) starts EM from the labelled frames (component i = the frames
labelled i, a hard E-step) and then runs the paper's EM updates over all frames. Every variance
gets a floor (``floor`` x the mean per-dimension variance of the data) so that a coordinate that
hardly moves within an expression cannot make the density infinitely sharp.

Weights that blend. In 136 dimensions the posteriors are all-or-nothing: a frame is hundreds of
nats likelier under one component than under the next (a face halfway between happiness and
surprise gets [1, 0, 0, 0, 0, 0] or [0, 0, 0, 1, 0, 0], never a mix), so the avatar switches
instead of blending, and a temperature that would soften that (1/tau on the log densities) would
have to be in the hundreds, which blurs pure expressions too. The default weights
(:meth:`EmotionModel.mixture`, ``method="mixture"``) therefore fit the frame as a mix of the six
expression shapes directly: the convex combination of the components' means closest to the
frame's features, each coordinate weighted by the inverse of the mixture's pooled variance,

    w = argmin_w  sum_d (x_d - sum_i w_i mu_id)^2 / s_d^2,   w_i >= 0,  sum_i w_i = 1,

solved exactly (every face of the simplex, M <= 6). A 50/50 face gets about 0.5 / 0.5; a pure
expression nearly all of its own weight (its intensity, the rest on neutral, whose target is the
rest face). ``method="posterior"`` is the paper's eq. 1, as written.

Per-subject expression shapes (sec. 3.1: "build the same number of expression basis with the
shape of corresponding expression of the subject"): :func:`fit_expression_recipes` fits, for each
expression, the ARKit channel weights of a rig whose 68 points move from the rig's neutral as the
subject's own points move from their neutral (the model's means); :func:`expression_rig` builds
the targets from those recipes in place of :data:`RECIPES` (the same recipes apply to any rig with
ARKit-style targets). ``blendrig capture train`` stores them in the model.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import BlendrigError, FormatError, ShapeError
from ..atomic import atomic_path
from ..validate import json_values
from . import layout68

__all__ = ["EXPRESSIONS", "EmotionModel", "train_emotion", "features", "em_diagonal",
           "expression_rig", "label_of", "RECIPES", "FORMAT_VERSION", "WEIGHT_METHODS", "simplex_fit",
           "fit_expression_recipes", "PAPER_FLOOR", "frontalize", "sample_template", "POSE_POINTS"]

FORMAT_VERSION = 1
_LOG_2PI = float(np.log(2.0 * np.pi))
#: How a frame's expression weights are found: the mix of the six shapes (default) or eq. 1.
WEIGHT_METHODS = ("mixture", "posterior")
#: The variance floor of ``train_emotion(paper=True)``: the paper's EM has none; this one only
#: keeps eq. 5 from dividing by zero on a coordinate that never moves (a fraction of the mean
#: per-dimension variance, as ``floor``).
PAPER_FLOOR = 1e-9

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


#: The points whose 3D template places the head (eye corners, nose bridge and base): they move
#: least with an expression; the brows, lips and the jaw's contour (which slides over a turned
#: face) are left out of the pose.
POSE_POINTS = (27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 39, 42, 45)


def sample_template() -> np.ndarray:
    """(68, 3) the embedded sample rig's 68 points at rest, in the picture's axes (x right,
    y down, z away from the camera): the head shape :func:`frontalize` turns points with."""
    from ..data import sample_rig

    rig = sample_rig()
    return np.asarray(rig.neutral, np.float64)[np.asarray(rig.metadata["landmarks_multipie68"])] * [1.0, -1.0, -1.0]


def frontalize(lm68, template) -> np.ndarray:
    """The 68 points as a frontal view would show them: the head's turn and nod undone.

    The head's rotation R and scale s are fitted to :data:`POSE_POINTS` through a weak
    perspective camera (least squares of the 2x3 projection of the template's points, its rows
    made orthonormal); each point gets the template's depth under that rotation and is turned
    back by R^T. A frontal face is left as it was up to a similarity (which :func:`features`
    removes); translation, scale and in-plane roll of the input change nothing.

    Parameters
    ----------
    lm68 : (T, 68, 2) or (68, 2)
    template : (68, 3)
        A head's 68 points in the picture's axes (:func:`sample_template`).

    Returns
    -------
    (T, 68, 2) float
    """
    a = _check_lm(lm68)
    X = np.asarray(template, dtype=np.float64)
    if X.shape != (layout68.N_POINTS, 3) or not np.isfinite(X).all():
        raise ShapeError(f"template must be a finite (68, 3) array; got shape {X.shape}")
    pose = list(POSE_POINTS)
    Xc = X - X[pose].mean(axis=0)
    pc = a - a[:, pose].mean(axis=1, keepdims=True)                       # (T, 68, 2)
    G = np.linalg.pinv(Xc[pose])                                          # (3, P)
    M = np.einsum("dp,tpk->tkd", G, pc[:, pose])                          # (T, 2, 3): p ~ M x
    U, S, Vt = np.linalg.svd(M, full_matrices=False)
    R2 = U @ Vt                                                           # rows orthonormal
    scale = S.mean(axis=1)
    if np.any(scale <= 1e-12):
        bad = np.flatnonzero(scale <= 1e-12)
        raise ShapeError(f"lm68 has its eye and nose points on one line or point in frames {bad[:5].tolist()}")
    R = np.concatenate([R2, np.cross(R2[:, 0], R2[:, 1])[:, None]], axis=1)  # (T, 3, 3)
    depth = scale[:, None] * np.einsum("td,jd->tj", R[:, 2], Xc)          # the template's depths
    Q = np.concatenate([pc, depth[:, :, None]], axis=2)                   # camera frame, (T, 68, 3)
    return np.einsum("tjk,tkd->tjd", Q, R)[:, :, :2] / scale[:, None, None]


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


# --------------------------------------------------------------------------- blending
def simplex_fit(A, B) -> np.ndarray:
    """The convex weights closest to each row of ``B``: ``argmin |A w - b|^2`` over ``w >= 0``,
    ``sum(w) = 1``, exactly.

    Parameters
    ----------
    A : (D, M) float
        The M shapes as columns (M <= 10: every face of the simplex is tried).
    B : (T, D) float
        The frames.

    Returns
    -------
    (T, M) float
        Rows on the simplex.
    """
    return _Simplex(A).fit(B)


class _Simplex:
    """:func:`simplex_fit` for one ``A``. The minimum on the affine hull of each face S of the
    simplex is a fixed linear map of ``c = A^T b`` (the KKT system [G_SS 1; 1^T 0] [w; l] =
    [c_S; 1], G = A^T A), so all 2^M - 1 of them are one product, set up once (a model keeps
    one): the answer is the feasible one (w >= 0) of least |A w - b|^2."""

    CHUNK = 4096  # frames at a time: (chunk, 2^M - 1, M) candidates

    def __init__(self, A):
        A = np.asarray(A, dtype=np.float64)
        if A.ndim != 2 or not 1 <= A.shape[1] <= 10 or not np.isfinite(A).all():
            raise ShapeError(f"A must be a finite (D, M) array with 1 <= M <= 10; got shape {A.shape}")
        self.A = A
        M = A.shape[1]
        self.G = A.T @ A
        self.tol = 1e-10 * max(1.0, float(np.abs(self.G).max()))
        F = 2 ** M - 1
        L = np.zeros((M, F, M))                   # candidate w of face f = c @ L[:, f] + off[f]
        off = np.zeros((F, M))
        for f, mask in enumerate(range(1, 2 ** M)):
            S = [i for i in range(M) if mask >> i & 1]
            k = len(S)
            K = np.zeros((k + 1, k + 1))
            K[:k, :k] = self.G[np.ix_(S, S)]
            K[:k, k] = K[k, :k] = 1.0
            Kinv = np.linalg.pinv(K)
            L[np.ix_(S, [f], S)] = Kinv[:k, :k].T[:, None, :]
            off[f, S] = Kinv[:k, k]
        self.L = L.reshape(M, F * M)
        self.off = off

    def fit(self, B) -> np.ndarray:
        B = np.asarray(B, dtype=np.float64)
        if B.ndim != 2 or B.shape[1] != self.A.shape[0] or not np.isfinite(B).all():
            raise ShapeError(f"B must be a finite (T, {self.A.shape[0]}) array; got shape {B.shape}")
        return np.concatenate([self._fit(B[i:i + self.CHUNK]) for i in range(0, len(B), self.CHUNK)]
                              or [np.zeros((0, self.A.shape[1]))])

    def _fit(self, B) -> np.ndarray:
        T, M = len(B), self.A.shape[1]
        C = B @ self.A                                               # (T, M)
        W = (C @ self.L).reshape(T, -1, M) + self.off                # (T, F, M), 0 off each face
        # |A w - b|^2 - |b|^2 = w^T G w - 2 c^T w; faces with a negative weight are out
        val = np.einsum("tfi,ij,tfj->tf", W, self.G, W) - 2.0 * np.einsum("tfi,ti->tf", W, C)
        val[np.any(W < -1e-12, axis=2)] = np.inf
        # the smallest value, the smallest face among near-ties (a vertex before an edge on it)
        pick = np.argmax(val <= val.min(axis=1, keepdims=True) + self.tol, axis=1)
        out = np.maximum(W[np.arange(T), pick], 0.0)
        return out / out.sum(axis=1, keepdims=True)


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
    recipes : dict or None
        The subject's own expression shapes as ARKit channel weights per expression
        (:func:`fit_expression_recipes`; ``blendrig capture train`` stores them), or None: the
        rig's targets are then built by :data:`RECIPES`.
    """

    def __init__(self, labels, weights, means, variances, reference, *, layout: str = layout68.LAYOUT,
                 info: dict | None = None, recipes: dict | None = None, template=None):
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
        self.recipes = None if recipes is None else _check_recipes(recipes, "recipes")
        self.template = None if template is None else np.asarray(template, dtype=np.float64)
        if self.template is not None and (self.template.shape != (layout68.N_POINTS, 3)
                                          or not np.isfinite(self.template).all()):
            raise ShapeError(f"EmotionModel template must be a finite (68, 3) array; got {self.template.shape}")

    def __repr__(self) -> str:
        return f"EmotionModel(labels={self.labels}, layout={self.layout!r})"

    def features(self, lm68) -> np.ndarray:
        """(T, 68, 2) landmarks -> (T, 136) features in this model's frame."""
        if self.template is not None:
            lm68 = frontalize(lm68, self.template)
        return features(lm68, self.reference)

    def posteriors(self, lm68, *, temperature: float = 1.0) -> np.ndarray:
        """Pr(expression | frame) for each frame (eq. 1), optionally tempered.

        Parameters
        ----------
        lm68 : (T, 68, 2) or (68, 2)
            iBUG-68 points (pixels or any unit: the features remove scale).
        temperature : float
            > 0; the log of each component's weighted density is divided by it before
            normalizing (1: the paper's posteriors; larger: flatter).

        Returns
        -------
        (T, M) float
            Rows sum to 1; column i is ``labels[i]``.
        """
        if not (isinstance(temperature, (int, float, np.floating)) and np.isfinite(temperature)
                and temperature > 0):
            raise BlendrigError(f"temperature must be a number > 0; got {temperature!r}")
        X = self.features(lm68)
        if temperature == 1.0:
            return _responsibilities(X, self.weights, self.means, self.variances)[0]
        with np.errstate(divide="ignore"):
            a = (_log_densities(X, self.means, self.variances) + np.log(self.weights)) / float(temperature)
        a = np.exp(a - a.max(axis=1, keepdims=True))
        return a / a.sum(axis=1, keepdims=True)

    def pooled_variance(self) -> np.ndarray:
        """(136,) the components' variances averaged with the mixture weights."""
        return self.weights @ self.variances

    def mixture(self, lm68) -> np.ndarray:
        """The mix of the expression shapes closest to each frame (see the module docstring).

        Parameters
        ----------
        lm68 : (T, 68, 2) or (68, 2)

        Returns
        -------
        (T, M) float
            Convex weights (>= 0, rows sum to 1); column i is ``labels[i]``.
        """
        s = np.sqrt(self.pooled_variance())
        key = getattr(self, "_simplex", None)
        if key is None or not (np.array_equal(key[0], s) and np.array_equal(key[1], self.means)):
            key = self._simplex = (s, self.means.copy(), _Simplex((self.means / s).T))
        return key[2].fit(self.features(lm68) / s)

    def expression_weights(self, lm68, method: str = "mixture") -> np.ndarray:
        """The weights of the expression targets per frame: :meth:`mixture` (``"mixture"``,
        default: they blend) or :meth:`posteriors` (``"posterior"``: the paper's eq. 1)."""
        from ..validate import check_choice

        check_choice(method, "method", WEIGHT_METHODS)
        return self.mixture(lm68) if method == "mixture" else self.posteriors(lm68)

    def classify(self, lm68, method: str = "posterior") -> list[str]:
        """The label of each frame with the largest weight (:meth:`expression_weights`; default
        the most probable component)."""
        return [self.labels[i] for i in self.expression_weights(lm68, method).argmax(axis=1)]

    def save(self, path) -> Path:
        """Write the model as ``.npz`` (atomically); returns the path."""
        path = Path(path)
        with atomic_path(path, suffix=".npz.tmp") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, kind=np.array("blendrig-emotion"), version=np.array(FORMAT_VERSION),
                         layout=np.array(self.layout), labels=np.array(self.labels), weights=self.weights,
                         means=self.means, variances=self.variances, reference=self.reference,
                         info=np.array(json.dumps(json_values(self.info, "info"))),
                         **({} if self.recipes is None else {"recipes": np.array(json.dumps(self.recipes))}),
                         **({} if self.template is None else {"template": self.template}))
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
            recipes = json.loads(str(data["recipes"])) if "recipes" in data else None
            return cls(data["labels"].tolist(), data["weights"], data["means"], data["variances"],
                       data["reference"], layout=layout, info=info, recipes=recipes,
                       template=data.get("template"))
        except (BlendrigError, ValueError) as exc:
            raise FormatError(path, f"damaged model file ({exc})") from None


def train_emotion(lm68, labels: Sequence[str], *, em_iter: int = 20, tol: float = 1e-6,
                  floor: float | None = None, paper: bool = False, frontal: bool = False,
                  template=None, progress=None) -> EmotionModel:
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
    floor : float, optional
        Variance floor as a fraction of the mean per-dimension variance of all frames; default
        1e-2 (``paper=True``: :data:`PAPER_FLOOR`).
    frontal : bool
        Undo the head's turn and nod before the features (:func:`frontalize` with
        ``template``, default :func:`sample_template`). Off by default (the paper's user faces
        the webcam, and the pose fit adds jitter to a frontal face); on, a head turned 20
        degrees or more keeps its expression (``benchmarks/bench_emotion.py`` measures both).
    paper : bool
        The paper's estimate as written: maximum likelihood with no variance floor beyond
        :data:`PAPER_FLOOR` (kept only so that eq. 5 cannot reach zero). The default's floor
        of 1e-2 keeps a coordinate that hardly moves in the training frames (90 frames of one
        face) from deciding a new frame alone; what else differs from the paper is the same
        both ways: EM starts from the labelled frames (the paper does not say how it starts;
        this start makes component i expression i) and runs ``em_iter`` iterations at most.
    progress : callable, optional
        ``progress(done, 2, message=None)`` after the features (frontalized when asked) and
        after EM (see :func:`blendrig.validate.progress_callback`).

    Returns
    -------
    EmotionModel
    """
    from ..validate import progress_callback

    progress_callback(progress)
    if not isinstance(paper, bool):
        raise BlendrigError(f"paper must be True or False; got {paper!r}")
    if floor is None:
        floor = PAPER_FLOOR if paper else 1e-2
    if not isinstance(frontal, bool):
        raise BlendrigError(f"frontal must be True or False; got {frontal!r}")
    if paper and frontal:
        raise BlendrigError("paper=True reads the 68 points as they are (the paper's user faces the webcam); "
                            "drop frontal=True")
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
    if frontal:
        template = sample_template() if template is None else template
        lm = frontalize(lm, template)
    else:
        template = None
    reference = _procrustes_mean(lm)
    X = features(lm, reference)
    if progress is not None:
        progress(1, 2, message=f"features of {len(X)} frames")
    lab = np.array([present.index(s) for s in labs])
    abs_floor = float(floor * X.var(axis=0).mean())
    # the labelled start: eqs. 3-5 with Pr(i | x_t) = 1 for the frames labelled i
    w0 = np.array([counts[e] for e in present], float) / len(X)
    mu0 = np.stack([X[lab == i].mean(axis=0) for i in range(len(present))])
    var0 = np.stack([X[lab == i].var(axis=0) for i in range(len(present))]) + abs_floor
    fit = em_diagonal(X, w0, mu0, var0, n_iter=em_iter, tol=tol, floor=abs_floor)
    model = EmotionModel(present, fit["weights"], fit["means"], fit["variances"], reference, template=template)
    accuracy = float(np.mean(_responsibilities(X, model.weights, model.means, model.variances)[0].argmax(axis=1)
                             == lab))
    model.info = {"frames": counts, "em_iterations": fit["n_iter"], "train_accuracy": accuracy,
                  "variance_floor": abs_floor, "log_likelihood": fit["log_likelihood"][-1],
                  "paper": paper, "frontal": frontal}
    if progress is not None:
        progress(2, 2, message=f"EM: {fit['n_iter']} iterations")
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


def _check_recipes(recipes, name: str) -> dict:
    """{expression: {ARKit channel: amount}} with known expressions and finite amounts."""
    from ..names import ARKIT_NAMES

    if not isinstance(recipes, dict):
        raise BlendrigError(f"{name} must be a dict of expression -> {{ARKit channel: weight}}; "
                            f"got {type(recipes).__name__}")
    out = {}
    for e, rec in recipes.items():
        if e not in EXPRESSIONS:
            raise BlendrigError(f"{name}: {e!r} is not one of {', '.join(EXPRESSIONS)}")
        if not isinstance(rec, dict):
            raise BlendrigError(f"{name}[{e!r}] must be a dict of ARKit channel -> weight; got {type(rec).__name__}")
        bad = [c for c in rec if c not in ARKIT_NAMES]
        if bad:
            raise BlendrigError(f"{name}[{e!r}] names {bad[:3]}, not ARKit channels (such as 'jawOpen')")
        vals = {str(c): float(v) for c, v in rec.items()}
        if not all(np.isfinite(v) for v in vals.values()):
            raise BlendrigError(f"{name}[{e!r}] has a weight that is not finite")
        out[str(e)] = vals
    return out


INNER_LIPS = list(range(60, 68))


def _landmark_points(rig, landmarks):
    """(68, 3) neutral, (K, 68, 3) deltas of the rig's 68 iBUG points and (68,) which are on it."""
    from .surface_map import SurfaceMap

    if landmarks is None:
        landmarks = rig.metadata.get("landmarks_multipie68")
        if landmarks is None:
            raise BlendrigError("the rig has no metadata['landmarks_multipie68']; pass landmarks= (68 vertex "
                                "ids or the rig's SurfaceMap from `blendrig capture map`)")
    if isinstance(landmarks, SurfaceMap):
        m = landmarks.to_ibug68()
        if m.valid.sum() < 20:
            raise BlendrigError(f"the landmark map places {int(m.valid.sum())} of the 68 iBUG points on the rig; "
                                "the per-subject fit needs at least 20")
        lrig = m.landmark_rig(rig)   # the mapped points only, in order
        L0 = np.full((layout68.N_POINTS, 3), np.nan)
        dL = np.full((rig.K, layout68.N_POINTS, 3), np.nan)
        L0[m.valid], dL[:, m.valid] = lrig.neutral, lrig.deltas
        # a map found on the closed mouth of the neutral puts the upper and lower inner lip on one
        # line, often on the same lip (its lower points do not open with the jaw): leave them out
        on = np.asarray(m.valid, bool).copy()
        on[INNER_LIPS] = False
        return L0, dL, on
    from ..validate import vertex_ids

    ids = vertex_ids(landmarks, "landmarks", rig.V)
    if len(ids) != layout68.N_POINTS:
        raise ShapeError(f"landmarks must hold 68 vertex ids; got {len(ids)}")
    return (np.asarray(rig.neutral, np.float64)[ids], np.asarray(rig.deltas, np.float64)[:, ids],
            np.ones(layout68.N_POINTS, bool))


def _similarity_onto(P, Q):
    """(s, R, t) minimizing |s P R^T + t - Q|^2 for (N, 2) point sets."""
    pc, qc = P - P.mean(0), Q - Q.mean(0)
    dot = float((pc * qc).sum())
    cross = float((pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0]).sum())
    th = np.arctan2(cross, dot)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    s = float(np.hypot(dot, cross) / max((pc ** 2).sum(), 1e-300))
    return s, R, Q.mean(0) - s * P.mean(0) @ R.T


def fit_expression_recipes(model, rig, *, landmarks=None, l2: float = 1e-2, iters: int = 30) -> dict:
    """The subject's own expression shapes on ``rig`` (paper 004 sec. 3.1, per subject).

    For each expression of ``model`` but neutral, the ARKit channel weights ``w`` of ``rig``
    (0..1; a channel with halves, ICT's ``browInnerUp_L``/``_R``, sets both; gaze, ``eyeLook*``,
    left out) whose 68 points,
    seen from the front, move from the rig's neutral as the subject's points move from the
    subject's neutral: in the model's normalized frame the target is ``f0 + (mu_e - mu_neutral)``
    (``f0`` the rig's neutral points laid onto the subject's neutral by a similarity, ``mu`` the
    model's component means; only the points the rig has, when a landmark map places fewer than
    68), fitted up to a
    similarity by alternating Procrustes and bounded least squares with a ridge ``l2`` (a
    fraction of the mean squared length of a channel's motion: what 2D points cannot see stays
    near 0).

    Parameters
    ----------
    model : EmotionModel
        Trained with a ``neutral`` component.
    rig : Rig
        With ARKit-style targets (any naming :func:`blendrig.names.canonical` reads).
    landmarks : (68,) int or SurfaceMap, optional
        The rig's vertex of each iBUG point, or its landmark map; default
        ``rig.metadata["landmarks_multipie68"]`` (the embedded sample rig has them).

    Returns
    -------
    dict
        {expression: {ARKit channel: weight}} (channels with weight >= 1e-3), ``neutral`` empty:
        pass to :func:`expression_rig` as ``recipes`` (or keep in ``model.recipes``).
    """
    from scipy.optimize import lsq_linear

    from ..rig import Rig

    if not isinstance(model, EmotionModel):
        raise BlendrigError(f"model must be an EmotionModel; got {type(model).__name__}")
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a blendrig Rig; got {type(rig).__name__}")
    if "neutral" not in model.labels:
        raise BlendrigError(f"the per-subject fit needs the subject's neutral frames; the model has "
                            f"{', '.join(model.labels)}")
    if not (np.isfinite(l2) and l2 >= 0) or int(iters) < 1:
        raise BlendrigError(f"l2 must be >= 0 and iters >= 1; got l2={l2!r}, iters={iters!r}")
    L0, dL, on = _landmark_points(rig, landmarks)
    flip = np.array([1.0, -1.0])                      # the rig's y up -> the image's y down
    L0 = L0[on, :2] * flip
    # gaze (eyeLook*) is the eyes' channel, not an expression's
    cols = {c: [k for k in ks if "expression" not in rig.target_flags(rig.names[k])
                and rig.names[k] not in EXPRESSIONS]
            for c, ks in _channel_columns(rig).items() if not c.startswith("eyeLook")}
    channels = sorted(c for c, ks in cols.items() if ks)
    if not channels:
        raise BlendrigError(f"the rig has no ARKit-style targets to build expressions from "
                            f"({', '.join(rig.names[:4])}...)")
    B = np.stack([dL[cols[c]][:, on].sum(axis=0)[:, :2] * flip for c in channels], axis=2)  # (L, 2, C)
    hi = np.array([max(0.0, min(1.0, float(rig.limits[cols[c], 1].min()))) for c in channels])
    neutral = model.means[model.labels.index("neutral")].reshape(-1, 2)[on]
    s0, R0, t0 = _similarity_onto(L0, neutral)
    f0 = s0 * L0 @ R0.T + t0
    r0 = float(np.sqrt(((f0 - f0.mean(axis=0)) ** 2).sum(axis=1).mean()))
    ridge = float(l2) * float(np.mean((B ** 2).sum(axis=(0, 1)))) / (r0 ** 2)
    out: dict[str, dict[str, float]] = {}
    for e, mu in zip(model.labels, model.means):
        if e == "neutral":
            out[e] = {}
            continue
        goal = f0 + mu.reshape(-1, 2)[on] - neutral
        w = np.zeros(len(channels))
        for _ in range(int(iters)):
            s, R, t = _similarity_onto(L0 + B @ w, goal)
            A = s * np.einsum("ij,njc->nic", R, B).reshape(-1, len(channels))
            b = (goal - (s * L0 @ R.T + t)).reshape(-1)
            A = np.vstack([A, np.sqrt(ridge) * s * np.eye(len(channels))])
            b = np.concatenate([b, np.zeros(len(channels))])
            new = lsq_linear(A, b, bounds=(np.zeros(len(channels)), np.maximum(hi, 1e-12))).x
            done = np.abs(new - w).max() < 1e-6
            w = new
            if done:
                break
        out[e] = {c: round(float(v), 6) for c, v in zip(channels, w) if v >= 1e-3}
    return out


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


def expression_rig(rig, recipes: dict | None = None):
    """``rig`` with the six expression targets of :data:`EXPRESSIONS` (added where missing).

    ``recipes`` ({expression: {ARKit channel: weight}}, e.g. a subject's own from
    :func:`fit_expression_recipes` / ``EmotionModel.recipes``) replaces :data:`RECIPES` for the
    expressions it names; a target this function built before (flagged ``("expression",)``)
    is then rebuilt from it.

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
    own = {} if recipes is None else _check_recipes(recipes, "recipes")
    book = {**RECIPES, **own}
    cols = _channel_columns(rig)
    todo, used = [], {}
    for e in EXPRESSIONS:
        have = _existing(rig, e)
        if have is not None and not (e in own and have == e and "expression" in rig.target_flags(e)):
            continue
        w = np.zeros(rig.K)
        hit = {}
        for channel, amount in book[e].items():
            for k in cols.get(channel, ()):
                w[k] = np.clip(amount, rig.limits[k, 0], rig.limits[k, 1])
                hit[rig.names[k]] = float(w[k])
        if book[e] and not hit:
            raise BlendrigError(f"the rig has no {e!r} target and none of the targets its recipe uses "
                                f"({', '.join(book[e])}); add an {e!r} target or ARKit-style targets")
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
