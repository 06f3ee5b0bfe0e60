"""Capture sessions with planted glitches: the test matrix of broken-frame detection (issue 10).

A session is a real take's coefficients driving a planted person (:func:`make_person`: own
neutral, changed deltas, one shape the template lacks), with capture noise, and glitches of
one of three kinds planted at chosen frames:

* ``"noise"``: the frame's vertices jump by Gaussian noise (``glitch_size`` of the face size);
* ``"swap"``: the frame shows another moment of the take (a frame at least ``SWAP_GAP`` away,
  chosen to look most different; a burst swaps a run for a run);
* ``"flatten"``: the face is squashed along its depth axis (``FLATTEN`` of its depth kept).

and one of four placements:

* ``"random"``: single frames anywhere;
* ``"busy"``: single frames inside the busiest windows of the missing shape (where its
  activation is highest): the case where a fit that saw the glitch vouches for it;
* ``"grid"``: the paper's grid, every 300th frame;
* ``"bursts"``: runs of three consecutive frames, anywhere.

:func:`score` gives the bars the issue sets: glitches excluded, missing-shape frames lost, the
added target's ``|cos|`` with the planted shape, and the LR error against a run with the
glitches given by hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig
from .personalization import Person, make_person

__all__ = ["KINDS", "PLACEMENTS", "HELDOUT", "TEMPLATES", "Session", "make_session", "glitch_frames",
           "score", "TERMS", "matrix_template", "run_case", "covering_cases", "all_cases"]

KINDS = ("noise", "swap", "flatten")
PLACEMENTS = ("random", "busy", "grid", "bursts")
# What activates the planted shape: jawOpen·mouthFunnel + mouthPucker² (issue 10's person).
TERMS = (("jawOpen", "mouthFunnel"), ("mouthPucker", "mouthPucker"))
HELDOUT = (0.0, 0.2, 0.3)
TEMPLATES = ("arkit", "ict")
SWAP_GAP = 100
FLATTEN = 0.5
# A frame "shows" the missing shape when its activation is above this fraction of the peak.
ACTIVE = 0.1


@dataclass(frozen=True, eq=False)
class Session:
    """A planted capture session.

    frames : (T, V, 3) float32     the capture
    weights : (T, K)               the device's coefficients on the template's targets
    glitches : (G,) int            the broken frames planted
    activation : (T,)              the missing shape's weight per frame
    person : Person
    """

    frames: np.ndarray
    weights: np.ndarray
    glitches: np.ndarray
    activation: np.ndarray
    person: Person

    @property
    def active(self) -> np.ndarray:
        """Frames where the missing shape shows (activation above ``ACTIVE`` of its peak)."""
        return np.flatnonzero(self.activation > ACTIVE * max(float(self.activation.max()), 1e-300))


def glitch_frames(placement: str, activation: np.ndarray, *, count: int = 6, rng=None,
                  period: int = 300, run: int = 3, margin: int = 12) -> list[np.ndarray]:
    """The runs of frames to break (a list of index arrays), per :data:`PLACEMENTS`.

    Runs keep ``margin`` frames from each other and from the take's ends."""
    if placement not in PLACEMENTS:
        raise BlendrigError(f"placement must be one of {', '.join(PLACEMENTS)}; got {placement!r}")
    rng = np.random.default_rng(0) if rng is None else rng
    T = len(activation)
    length = run if placement == "bursts" else 1
    if placement == "grid":
        starts = list(range(period, T - margin, period))
    else:
        if placement == "busy":
            # the busiest frames first: a glitch where the missing shape is strongest
            order = np.argsort(-activation, kind="stable")
        else:
            order = rng.permutation(T)
        starts = []
        for s in order:
            s = int(s)
            if s < margin or s + length > T - margin:
                continue
            if all(abs(s - t) > margin + length for t in starts):
                starts.append(s)
            if len(starts) == count:
                break
    return [np.arange(s, s + length) for s in sorted(starts)]


def make_session(template: Rig, identity, weights, *, kind: str = "noise", placement: str = "random",
                 count: int = 6, noise: float = 1e-4, glitch_size: float = 0.02, seed: int = 0,
                 terms=TERMS) -> Session:
    """A capture session of ``weights`` (T, K on the template's targets) with planted glitches.

    ``noise`` and ``glitch_size`` are fractions of the face size (the neutral's bounding-box
    diagonal): the capture's noise σ and a noise glitch's σ.
    """
    if kind not in KINDS:
        raise BlendrigError(f"kind must be one of {', '.join(KINDS)}; got {kind!r}")
    rng = np.random.default_rng(seed)
    W = np.asarray(weights, np.float64)
    person = make_person(template, identity, seed=seed, terms=terms,
                         drivers=("jawOpen", "mouthFunnel"))
    act = person.activation(W, template.names)
    F = person.faces(W, template.names)
    size = float(np.linalg.norm(np.ptp(template.neutral, axis=0)))
    F += rng.normal(scale=noise * size, size=F.shape).astype(np.float32)
    runs = glitch_frames(placement, act, count=count, rng=rng)
    depth = int(np.argmin(np.ptp(template.neutral, axis=0)))  # the face's thinnest axis
    clean = F.copy() if kind == "swap" else None
    used = np.zeros(len(F), bool)
    for r in runs:
        used[max(r[0] - SWAP_GAP, 0):r[-1] + SWAP_GAP] = True
    for r in runs:
        if kind == "noise":
            F[r] += rng.normal(scale=glitch_size * size, size=F[r].shape).astype(np.float32)
        elif kind == "flatten":
            mid = F[r][:, :, depth].mean(axis=1, keepdims=True)
            F[r, :, depth] = mid + FLATTEN * (F[r][:, :, depth] - mid)
        else:
            # another moment of the take, as far from this one as the take allows
            starts = np.flatnonzero(~used[:len(F) - len(r) + 1])
            pick = rng.choice(starts, size=min(64, len(starts)), replace=False)
            diff = [float(np.abs(clean[p:p + len(r)] - clean[r]).mean()) for p in pick]
            src = int(pick[int(np.argmax(diff))])
            F[r] = clean[src:src + len(r)]
    glitches = np.concatenate(runs).astype(np.int64) if runs else np.zeros(0, np.int64)
    return Session(F, W, glitches, act, person)


def score(session: Session, result, reference_lr_mse: np.ndarray) -> dict:
    """The bars of issue 10 for one personalization ``result`` (a SessionResult) of ``session``.

    ``reference_lr_mse`` (T,) is the LR error per frame of a run with the glitches given by hand.
    Returns: ``glitches_excluded`` and ``glitches_kept`` (lists), ``active_lost_fraction`` (of
    the real frames showing the missing shape, the share excluded), ``cos`` (|cos| of the first added
    target with the planted shape; nan when none was added) and ``lr_rmse_ratio`` (LR RMSE over
    the clean training frames, against the reference's).
    """
    pers, aug = result.personalization, result.augmentation
    excluded = set(int(i) for i in pers.excluded)
    g = [int(i) for i in session.glitches]
    # the real frames showing the missing shape (a glitch planted on one is broken anyway)
    active = np.setdiff1d(session.active, session.glitches)
    lost = sum(1 for j in active if int(j) in excluded) / max(len(active), 1)
    cos = float("nan")
    if aug.added:
        d = aug.rig.deltas[aug.rig.index(aug.added[0])].ravel()
        p = session.person.planted.ravel()
        cos = float(abs(d @ p) / max(np.linalg.norm(d) * np.linalg.norm(p), 1e-300))
    train = np.setdiff1d(np.arange(len(result.usable))[:len(result.usable) - len(result.heldout)],
                         session.glitches)
    ratio = float(np.sqrt(np.mean(pers.mse_lr[train])) / np.sqrt(np.mean(reference_lr_mse[train])))
    return {"glitches_excluded": [j for j in g if j in excluded],
            "glitches_kept": [j for j in g if j not in excluded],
            "active_lost_fraction": lost, "active_frames": int(len(active)), "cos": cos,
            "lr_rmse_ratio": ratio, "excluded": sorted(excluded)}


_TEMPLATES: dict = {}


def matrix_template(name: str):
    """(template, the person's neutral, the embedded session's weights on the template's targets)
    for the matrix's two templates: ``"ict"`` (the embedded sample's face) and ``"arkit"`` (an
    ARKit-sized synthetic face whose person is a smooth few-millimetre change of its shape)."""
    if name not in TEMPLATES:
        raise BlendrigError(f"name must be one of {', '.join(TEMPLATES)}; got {name!r}")
    if name not in _TEMPLATES:
        from ..data import sample_identity, sample_rig, sample_session
        from ..personalize import capture_weights
        from .ict import face_region
        from .synthetic import arkit_face

        anim = sample_session()
        if name == "ict":
            rig = sample_rig()
            tpl = face_region(rig.part("face"))
            ident = np.asarray(sample_identity())[rig.parts[0].vertices][:tpl.V]
        else:
            tpl = arkit_face()
            x = tpl.neutral
            ident = x + 0.004 * np.stack([np.sin(20 * x[:, 1]), np.cos(15 * x[:, 0]),
                                          np.sin(10 * x[:, 0] + 5 * x[:, 1])], axis=1)
        _TEMPLATES[name] = (tpl, ident, capture_weights(tpl, anim.weights, anim.names))
    return _TEMPLATES[name]


def run_case(template: str, kind: str, placement: str, heldout: float, *, seed: int = 1,
             session: Session | None = None) -> dict:
    """One case of the matrix: plant, personalize (one added target) and :func:`score` against
    the run with the glitches given by hand (the same LR generation, told which frames are broken).
    Adds ``template``, ``kind``, ``placement``, ``heldout`` and ``glitches`` to the score."""
    from ..personalize import personalize, personalize_session

    tpl, ident, W = matrix_template(template)
    sess = session if session is not None else make_session(tpl, ident, W, kind=kind,
                                                             placement=placement, seed=seed)
    res = personalize_session(tpl, sess.frames, sess.weights, heldout=heldout, max_targets=1)
    # the same generation (same training frames, folds, ridge grid) with the glitches given
    n_train = len(sess.weights) - len(res.heldout)
    hand = personalize(tpl, sess.frames, sess.weights, exclude=sess.glitches,
                       train=np.arange(n_train))
    hand_mse = hand.mse_lr
    out = score(sess, res, hand_mse)
    out.update(template=template, kind=kind, placement=placement, heldout=float(heldout),
               glitches=int(len(sess.glitches)))
    return out


def all_cases() -> list[tuple[str, str, str, float]]:
    """The full matrix: templates × kinds × placements × held-out fractions (72 cases)."""
    return [(t, k, p, h) for t in TEMPLATES for k in KINDS for p in PLACEMENTS for h in HELDOUT]


def covering_cases() -> list[tuple[str, str, str, float]]:
    """15 of the 72 cases, what CI runs. On the ARKit-sized face (seconds a case) every pair of
    kind, placement and held-out fraction meets: every (kind, placement) once, the held-out
    fraction turning so that each kind and each placement sees all three (12 cases). On the
    ICT face (the costly template, ~20 s a case) every kind and every held-out fraction once,
    on three placements (3 cases); the logic under test does not depend on the template, its
    size and shape do. The rest runs in ``benchmarks/glitch_matrix.py``."""
    out = []
    for i, k in enumerate(KINDS):
        for j, pl in enumerate(PLACEMENTS):
            out.append(("arkit", k, pl, HELDOUT[(i + j) % len(HELDOUT)]))
    for n in range(3):
        out.append(("ict", KINDS[n], PLACEMENTS[n], HELDOUT[n]))
    return out
