"""The personalization experiment with planted truth, built from real parts (issue 4).

No public capture session has both meshes and coefficients, so one is made whose truth is known:

* W: a real Live Link take (ARKit coefficients), mapped onto the template's targets; the first
  ``train_fraction`` of the frames train, the rest are held out;
* the "person": an ICT-FaceKit identity as the neutral, the template's deltas changed region by
  region (a smooth partition of the face into ``regions`` soft regions, each with its own
  per-axis scale per target), plus one mouth shape the template lacks — peak displacement equal
  to jawOpen's, active with ``w_jawOpen · w_mouthFunnel`` — and Gaussian capture noise with σ at
  ``noise`` (1%) of that peak; broken frames (noise at ``broken_sigma`` of the peak) in runs of
  ``broken_run`` at every multiple of ``broken_every`` frames;
* the template: the generic rig, compared twice — as it is (the paper's comparison) and with its
  deltas on the person's own neutral (fairer: only the expressions differ).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig
from .ict import ASYMMETRIC_POSES, ICT_FACE_VERTICES, face_region
from ..personalize import lsq
from ..analysis.metrics import top_frames
from ..personalize.regression import capture_weights
from ..personalize.retarget import retarget_weights

__all__ = ["Person", "make_person", "make_capture", "face_region", "run_experiment",
           "ExperimentResult", "ASYMMETRIC_POSES", "ICT_FACE_VERTICES", "retargeting_examples",
           "pose_weights"]

@dataclass(frozen=True, eq=False)
class Person:
    """The planted truth: neutral (V,3), deltas (K,V,3) on the template's names, the planted
    shape (V,3) and what activates it: the sum of the weight products ``terms`` (pairs of
    target names; ``(a, a)`` is a square)."""

    neutral: np.ndarray
    deltas: np.ndarray
    planted: np.ndarray
    drivers: tuple[str, str]
    peak: float
    terms: tuple = ()

    def activation(self, weights: np.ndarray, names) -> np.ndarray:
        """The planted shape's weight per frame, (T,)."""
        W = np.asarray(weights, np.float64)
        names = list(names)
        out = np.zeros(len(W))
        for a, b in self.terms or (self.drivers,):
            out += W[:, names.index(a)] * W[:, names.index(b)]
        return out

    def faces(self, weights: np.ndarray, names, dtype=np.float32) -> np.ndarray:
        """Noise-free faces (T, V, 3) for weights on ``names`` (the template's targets)."""
        W = np.asarray(weights, np.float64)
        act = self.activation(W, names)
        T, V = W.shape[0], self.neutral.shape[0]
        out = np.empty((T, V, 3), dtype)
        basis = np.vstack([self.neutral.reshape(1, -1), self.deltas.reshape(len(self.deltas), -1),
                           self.planted.reshape(1, -1)])
        for sl in lsq.chunks(T, V):
            A = np.hstack([np.ones((sl.stop - sl.start, 1)), W[sl], act[sl, None]])
            out[sl] = (A @ basis).reshape(-1, V, 3)
        return out


def _centers(points: np.ndarray, n: int, rng) -> np.ndarray:
    """``n`` well-spread points (farthest-point sampling from a random start)."""
    idx = [int(rng.integers(len(points)))]
    d = np.linalg.norm(points - points[idx[0]], axis=1)
    for _ in range(n - 1):
        idx.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(points - points[idx[-1]], axis=1))
    return points[idx]


def make_person(template: Rig, neutral, *, regions: int = 6, strength: float = 0.3, seed: int = 0,
                drivers=("jawOpen", "mouthFunnel"), planted: float = 1.0, terms=None) -> Person:
    """A planted person on ``template``'s topology (see the module text).

    Parameters
    ----------
    template : Rig
    neutral : (V, 3) the person's neutral (an ICT identity)
    regions : number of soft regions the face is split into
    strength : each region scales each target's delta per axis by 1 ± up to ``strength``
    drivers : the two targets whose weight product drives the planted mouth shape (the
              shape sits where the second moves most)
    terms : pairs of targets whose weight products, summed, drive it instead (default
            ``(drivers,)``; e.g. ``(("jawOpen", "mouthFunnel"), ("mouthPucker", "mouthPucker"))``)
    planted : scale of the planted shape's peak (1: jawOpen's peak; 0: the person has no
              expression the template lacks — a control for what the planted shape costs)
    """
    rng = np.random.default_rng(seed)
    neutral = np.asarray(neutral, np.float64)
    if neutral.shape != template.neutral.shape:
        raise BlendrigError(f"neutral must have shape {template.neutral.shape}; got {neutral.shape}")
    terms = (tuple(drivers),) if terms is None else tuple(tuple(t) for t in terms)
    for d in tuple(drivers) + tuple(n for t in terms for n in t):
        template.index(d)
    pts = template.neutral
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    c = _centers(pts, regions, rng)
    rho = 0.25 * diag
    s = np.exp(-np.sum((pts[:, None] - c[None]) ** 2, axis=2) / (2 * rho**2))
    s /= s.sum(axis=1, keepdims=True)  # a partition of unity: (V, R)
    scale = 1 + strength * rng.uniform(-1, 1, size=(template.K, regions, 3))
    field_ = np.einsum("vr,krc->kvc", s, scale)
    deltas = template.deltas * field_
    # the planted mouth shape: a smooth bump around the mouth (where mouthFunnel moves most)
    fun = np.linalg.norm(template.deltas[template.index(drivers[1])], axis=1)
    top = fun >= np.quantile(fun, 0.98)
    center = np.average(pts[top], axis=0, weights=fun[top])
    width = max(float(np.sqrt(np.mean(np.sum((pts[top] - center) ** 2, axis=1)))), 1e-6)
    g = np.exp(-np.sum((pts - center) ** 2, axis=1) / (2 * (3.0 * width) ** 2))
    u = (pts[:, 0] - center[0]) / width
    shape = g[:, None] * np.stack([0.8 * np.tanh(u), -0.4 + 0.3 * u**2, 0.7 * np.ones_like(u)], axis=1)
    jaw = float(np.linalg.norm(template.deltas[template.index(drivers[0])], axis=1).max())
    if not np.isfinite(planted) or planted < 0:
        raise BlendrigError(f"planted must be a finite number >= 0; got {planted}")
    shape *= planted * jaw / max(float(np.linalg.norm(shape, axis=1).max()), 1e-30)
    return Person(neutral, deltas, shape, tuple(drivers), jaw, terms)


def make_capture(person: Person, weights, names, *, noise: float = 0.01, broken_every: int = 300,
                 broken_run: int = 3, broken_sigma: float = 0.1, seed: int = 1):
    """Captured frames (T, V, 3) float32, the broken frame indices and the planted weights."""
    rng = np.random.default_rng(seed)
    W = np.asarray(weights, np.float64)
    F = person.faces(W, names)
    T = len(F)
    sigma = noise * person.peak
    for sl in lsq.chunks(T, F.shape[1]):
        F[sl] += rng.normal(scale=sigma, size=F[sl].shape).astype(np.float32)
    starts = np.arange(broken_every, T, broken_every) if broken_every else np.zeros(0, int)
    broken = np.unique(np.concatenate([starts + i for i in range(broken_run)] or [np.zeros(0, int)]))
    broken = broken[broken < T].astype(np.int64)
    for j in broken:
        F[j] += rng.normal(scale=broken_sigma * person.peak, size=F[j].shape).astype(np.float32)
    return F, broken, person.activation(W, names)


@dataclass(eq=False)
class ExperimentResult:
    """Everything the tests, the report and the demo need (per-frame arrays are (T,))."""

    template: Rig
    person: Person
    weights: np.ndarray
    train: np.ndarray
    heldout: np.ndarray
    broken_true: np.ndarray
    planted_weight: np.ndarray
    personalization: object
    augmentation: object
    mse: dict = field(default_factory=dict)
    table2: list = field(default_factory=list)
    retarget: dict = field(default_factory=dict)
    correlation: float = float("nan")
    seconds: dict = field(default_factory=dict)
    autoencoder: object = None
    frames: np.ndarray | None = None
    clean: dict = field(default_factory=dict)
    own_neutral: np.ndarray | None = None

    @property
    def excluded(self) -> np.ndarray:
        return self.personalization.excluded

    def rmse(self, key: str, rows, clean: bool = False) -> float:
        e = (self.clean if clean else self.mse)[key][rows]
        return float(np.sqrt(np.nanmean(e)))


def fitted_neutral(template: Rig, frames, weights, rows) -> np.ndarray:
    """The neutral a user gets for the template's deltas from the session itself: the
    least-squares neutral with the deltas held at the template's, ``mean_j (F_j − W_j·D_t)``
    over ``rows`` (no neutral scan needed; the session need not contain a neutral frame)."""
    rows = np.asarray(rows, np.int64)
    V = template.V
    acc = np.zeros(3 * V)
    flat = frames.reshape(len(frames), -1)
    for s in range(0, len(rows), 512):
        r = rows[s:s + 512]
        acc += np.asarray(flat[r], np.float64).sum(axis=0)
    acc -= np.asarray(weights, np.float64)[rows].sum(axis=0) @ template.deltas.reshape(template.K, -1)
    return (acc / max(len(rows), 1)).reshape(V, 3)


def clean_mse(person: Person, W_true, names, neutral, deltas, W_model) -> np.ndarray:
    """Per-frame MSE of the model face ``neutral + W_model·deltas`` against the person's
    noise-free face for ``W_true`` (the planted truth the experiment knows), chunk by chunk."""
    W_true = np.asarray(W_true, np.float64)
    W_model = np.asarray(W_model, np.float64)
    D = np.asarray(deltas, np.float64).reshape(len(deltas), -1)
    n0 = np.asarray(neutral, np.float64).reshape(-1)
    out = np.empty(len(W_true))
    V = person.neutral.shape[0]
    for s in range(0, len(W_true), 256):
        sl = slice(s, min(len(W_true), s + 256))
        truth = person.faces(W_true[sl], names, np.float64).reshape(sl.stop - sl.start, -1)
        R = truth - n0 - W_model[sl] @ D
        out[sl] = np.einsum("ij,ij->i", R, R) / V
    return out


def _mse_of(frames, rig_neutral, deltas, W) -> np.ndarray:
    th = np.vstack([np.zeros((1, deltas[0].size)), np.asarray(deltas).reshape(len(deltas), -1)])
    return lsq.frame_mse(frames, lsq.design(W), th, rig_neutral)


def run_experiment(
    template: Rig,
    identity,
    weights,
    names,
    *,
    train_fraction: float = 0.8,
    ridge="auto",
    exclude="auto",
    max_targets: int = 3,
    target_fraction: float = 0.8,
    ae_epochs: int = 0,
    broken_every: int = 300,
    seed: int = 0,
    keep_frames: bool = False,
    tie="auto",
    planted: float = 1.0,
) -> ExperimentResult:
    """Run the whole experiment: build the capture, personalize, augment, retarget, compare.

    Parameters
    ----------
    template : Rig (linear; e.g. :func:`face_region` of the ICT rig)
    identity : (V, 3) the person's neutral
    weights, names : the real take's coefficients (T, K_c) and channel names
    ae_epochs : also train the autoencoder, for at most this many epochs (0: skip; needs
        torch): it stops once converged (early stopping on validation blocks of the training
        frames), and its Table 2 row gives the epochs it trained and its time
    planted : scale of the planted shape (see :func:`make_person`; 0: a control without it)
    """
    from ..personalize import personalize_session

    t0 = time.perf_counter()
    W = capture_weights(template, weights, names)
    T = len(W)
    n_train = int(round(train_fraction * T))
    if not 0 < n_train < T:
        raise BlendrigError(f"train_fraction must leave frames on both sides; got {train_fraction}")
    person = make_person(template, identity, seed=seed, planted=planted)
    F, broken, wp = make_capture(person, W, template.names, broken_every=broken_every, seed=seed + 1)
    secs = {"build": time.perf_counter() - t0}
    t = time.perf_counter()
    # the pipeline a user runs (blendrig personalize): generation, broken frames, augmentation
    session = personalize_session(template, F, W, ridge=ridge, exclude=exclude,
                                  heldout=(T - n_train) / T, max_targets=max_targets,
                                  target_fraction=target_fraction, autoencoder_epochs=ae_epochs,
                                  seed=seed, tie=tie)
    secs.update(session.seconds)
    secs["session"] = time.perf_counter() - t
    pers, aug = session.personalization, session.augmentation
    held = session.heldout
    train = np.arange(held[0] if len(held) else T)
    secs["generation"] = pers.fit.seconds
    own = fitted_neutral(template, F, W, pers.train)
    mse = {"template": pers.mse_template, "lr": pers.mse_lr,
           "template_own_neutral": _mse_of(F, own, template.deltas, W),
           "template_true_neutral": _mse_of(F, person.neutral, template.deltas, W),
           # step 5 (weights of new captures by the bounded solver) is augment's last weight
           # solve, which covers the held-out frames too; they took no part in any fit
           "augmented": aug.mse_after}
    if session.autoencoder is not None:
        mse["ae"] = session.autoencoder.frame_mse(F, W)
    corr = float("nan")
    if aug.steps:
        d = aug.rig.deltas[aug.rig.index(aug.steps[0].name)].ravel()
        corr = float(np.corrcoef(d, person.planted.ravel())[0, 1])
    tn = template.names
    lr = pers.fit
    clean = {"template": clean_mse(person, W, tn, template.neutral, template.deltas, W),
             "lr": clean_mse(person, W, tn, lr.neutral, lr.deltas, W),
             "augmented": clean_mse(person, W, tn, aug.rig.neutral, aug.rig.deltas, aug.weights),
             "template_own_neutral": clean_mse(person, W, tn, own, template.deltas, W),
             "template_true_neutral": clean_mse(person, W, tn, person.neutral, template.deltas, W)}
    result = ExperimentResult(template, person, W, train, held, broken, wp, pers, aug, mse,
                              clean=clean, own_neutral=own, autoencoder=session.autoencoder,
                              correlation=corr, seconds=secs, frames=F if keep_frames else None)
    clean_held = np.setdiff1d(held, broken)
    # the session's Table 2 holds out its excluded frames; the experiment knows the truth, so it
    # scores the held-out frames that are not planted glitches
    keys = {"template": "template", "linear regression": "lr", "autoencoder": "ae"}
    result.table2 = [{**row, "rmse_heldout": result.rmse(keys[row["method"]], clean_held)}
                     for row in session.table2]
    result.retarget = _retarget_checks(result, W[held])
    secs["total"] = time.perf_counter() - t0
    return result


def pose_weights(names) -> list[tuple[str, np.ndarray]]:
    """(caption, weights on ``names``) of each ASYMMETRIC_POSES entry whose targets all exist."""
    names = list(names)
    out = []
    for pose in ASYMMETRIC_POSES:
        if all(n in names for n in pose):
            w = np.zeros(len(names))
            for n, v in pose.items():
                w[names.index(n)] = v
            out.append((" + ".join(f"{n} {v:g}" for n, v in pose.items()), w))
    return out


def _retarget_checks(res: ExperimentResult, W_held: np.ndarray) -> dict:
    """Parallel parameterization through the personalized rig vs the template, scored against
    the person's noise-free faces: the held-out coefficients and one-sided poses."""
    tpl, person = res.template, res.person
    rig = res.augmentation.rig  # with a driver per added target
    names = tpl.names
    poses = pose_weights(names)
    out = {}
    for label, W in (("heldout", W_held), ("poses", np.array([w for _, w in poses]).reshape(-1, len(names)))):
        truth = person.faces(W, names, np.float64)
        wr = retarget_weights(rig, W)
        err = {
            "personalized": _mse_of(truth, rig.neutral, rig.deltas, wr),
            "template": _mse_of(truth, tpl.neutral, tpl.deltas, W),
            "template_own_neutral": _mse_of(truth, res.own_neutral, tpl.deltas, W),
            "template_true_neutral": _mse_of(truth, person.neutral, tpl.deltas, W),
        }
        out[label] = err
    out["pose_names"] = [p for p, _ in poses]
    return out


def summary(res: ExperimentResult) -> dict:
    """The headline numbers (JSON-ready)."""
    from ..analysis.metrics import table3_noise_bound

    usable = np.setdiff1d(res.train, res.excluded)
    held = np.setdiff1d(res.heldout, res.broken_true)
    aug = res.augmentation
    out = {
        "rmse_template": res.rmse("template", usable),
        "rmse_template_own_neutral": res.rmse("template_own_neutral", usable),
        "rmse_lr": res.rmse("lr", usable),
        "rmse_ae": res.rmse("ae", usable) if "ae" in res.mse else None,
        "rmse_final": res.rmse("augmented", usable),
        "rmse_heldout": {k: res.rmse(k, held) for k in res.mse},
        "ridge": res.personalization.fit.ridge,
        "excluded_frames": [int(i) for i in res.excluded],
        "broken_true": [int(i) for i in res.broken_true],
        "added_targets": list(aug.added),
        "table3_reduction": aug.reduction,
        "table3_noise_bound": table3_noise_bound(aug, res.excluded),
        "correlation_first_added_vs_planted": res.correlation,
        "top10_before": top_frames(aug.mse_before, np.isin(np.arange(len(aug.mse_before)), usable)),
        "top10_after": top_frames(aug.mse_after, np.isin(np.arange(len(aug.mse_after)), usable)),
        "table2": res.table2,
        "retarget_rmse": {k: {m: float(np.sqrt(np.mean(v))) for m, v in d.items()}
                          for k, d in res.retarget.items() if isinstance(d, dict)},
        "seconds": res.seconds,
    }
    return out


def retargeting_examples(res: ExperimentResult, frames: int = 3, poses=(0, 3, 4)):
    """Figs. 18–20 of the experiment: ``frames`` held-out frames (evenly spread, broken ones
    skipped) and the one-sided poses ``poses`` (indices into the usable ASYMMETRIC_POSES), each
    with the person's own noise-free face as the source (a ``report.Retargeting``)."""
    from ..report.personalize import Retargeting

    names = res.template.names
    held = np.setdiff1d(res.heldout, res.broken_true)
    pick = held[np.linspace(0, len(held) - 1, min(frames, len(held))).round().astype(int)] if len(held) else held
    rows = [res.weights[j] for j in pick]
    labels = [f"held-out frame {int(j)}" for j in pick]
    usable = pose_weights(names)
    for i in poses:
        if i < len(usable):
            labels.append(usable[i][0])
            rows.append(usable[i][1])
    W = np.array(rows).reshape(-1, len(names))
    return Retargeting(W, tuple(labels), res.person.faces(W, names, np.float64))
