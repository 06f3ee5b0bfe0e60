"""Pose-space correctives from sculpts, and their bake into combination shapes (paper 001 §6.3,
§3.3).

* :func:`add_corrective` keys a corrective at a pose from a sculpted mesh: the delta stored is
  what the sculpt adds to the rig's face there (the rig without this corrective), so the rig
  reproduces the sculpt exactly at that pose.
* :func:`bake_correctives` replaces each pose-space (RBF) corrective by the combination shapes a
  plain blendshape rig (and its file formats) can hold: one product combination per subset of
  its drivers with two or more members (the multilinear terms of 001 §3.3) and, on the full
  set, in-betweens along the diagonal at the driving values s = Π x_i of the sculpted poses
  (the §3.3 remedy for the late ramp-up). Their deltas are the weighted least-squares fit of the
  RBF correction over sampled poses in the box the keys span (the keys weighted up), and the
  result is measured against the RBF on another sample: the bake is an approximation, and
  :class:`BakeReport` says by how much. Over two drivers every combination term is a function of
  the product ``x_a x_b`` alone, so two keys with the same product ((1, 0.5) and (0.5, 1)) cannot
  both be reproduced, and a correction that bleeds along an axis (a Gaussian's tail at (1, 0))
  cannot be followed at all: that is the limit of combination shapes that 001 §6.3 points at.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations as subsets
from typing import Mapping

import numpy as np

from .errors import BlendrigError, ShapeError
from .evaluate import corrective_table, evaluate, expand_weights
from .rig import Combination, Rig

__all__ = ["add_corrective", "bake_correctives", "BakeReport", "MAX_BAKE_DRIVERS"]

#: A corrective over more drivers than this has too many subsets (2^d) to bake.
MAX_BAKE_DRIVERS = 6
#: Weight of the keyed poses in the bake's least-squares fit, against 1 for a sampled pose.
KEY_WEIGHT = 1e3


def add_corrective(rig: Rig, pose: Mapping[str, float], sculpt, *, name: str | None = None,
                   kernel: str | None = None, width: float | None = None,
                   polynomial: bool | None = None, anchors: bool = True) -> Rig:
    """The rig with a pose-space corrective keyed at ``pose`` so that it gives ``sculpt``
    (V, 3) there.

    Parameters
    ----------
    rig : Rig
    pose : mapping of target name to weight
        The pose the sculpt was made at; the other sliders are 0.
    sculpt : (V, 3) array
        The whole sculpted face at that pose (same vertices as the rig).
    name : str, optional
        The corrective to key (a new one, or another pose of an existing one); default the
        pose's target names joined by "+".
    kernel, width, polynomial, anchors
        See :meth:`blendrig.Rig.with_corrective`.

    Returns
    -------
    Rig
        ``evaluate(new, w_pose)`` equals ``sculpt`` (to rounding).
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if not isinstance(pose, Mapping) or not pose:
        raise BlendrigError(f"pose must be a non-empty mapping of target name to weight; got {pose!r}")
    sculpt = np.asarray(sculpt, dtype=np.float64)
    if sculpt.shape != (rig.V, 3):
        raise ShapeError(f"sculpt must have shape ({rig.V}, 3) like the rig's neutral; got {sculpt.shape}")
    if not np.isfinite(sculpt).all():
        raise ShapeError("sculpt must hold finite positions")
    name = "+".join(pose) if name is None else str(name)
    w = np.zeros(rig.K)
    for n, v in pose.items():
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise BlendrigError(f"pose[{n!r}] must be a number; got {v!r}") from None
        i = rig.index(n)
        lo, hi = (float(b) for b in rig.limits[i])
        if not np.isfinite(x):
            raise BlendrigError(f"pose[{n!r}] must be a finite weight; got {x}")
        if not lo - 1e-9 <= x <= hi + 1e-9:
            raise BlendrigError(f"pose[{n!r}] = {x:g} is outside the target's limits [{lo:g}, {hi:g}]: "
                                "a corrective keyed where its slider cannot go is never reached")
        w[i] = x
    if not w.any():
        raise BlendrigError(f"pose {dict(pose)!r} is the neutral (every weight 0): a corrective there would "
                            "change the rest face; edit the rig's neutral instead")
    others = rig.replace(correctives=tuple(c for c in rig.correctives if c.name != name))
    delta = sculpt - evaluate(others, w)
    return rig.with_corrective(name, pose, delta, kernel=kernel, width=width, polynomial=polynomial,
                               anchors=anchors)


@dataclass(frozen=True)
class BakeReport:
    """How closely the baked combination shapes follow each RBF corrective.

    Attributes
    ----------
    names : tuple of str
        The correctives baked, in order.
    combinations : tuple of tuple of str
        Per corrective, the combinations it became (their names).
    max_error : tuple of float
        Per corrective, the largest vertex distance (rig units) between the baked and the RBF
        correction over ``samples`` sampled poses and the keys.
    relative_error : tuple of float
        ``max_error`` over the largest vertex displacement of its sculpted deltas.
    key_error : tuple of float
        The largest vertex distance at the keyed poses alone.
    samples : int
        Poses sampled per corrective for the measurement (others than those fitted on).
    """

    names: tuple[str, ...]
    combinations: tuple[tuple[str, ...], ...]
    max_error: tuple[float, ...]
    relative_error: tuple[float, ...]
    key_error: tuple[float, ...]
    samples: int

    def as_dict(self) -> dict:
        return {"samples": self.samples, "correctives": [
            {"name": n, "combinations": list(c), "max_error": e, "relative_error": r, "key_error": k}
            for n, c, e, r, k in zip(self.names, self.combinations, self.max_error,
                                     self.relative_error, self.key_error)]}


def _box_samples(poses: np.ndarray, n: int, rng) -> np.ndarray:
    lo = np.minimum(poses.min(axis=0), 0.0)
    hi = poses.max(axis=0)
    hi = np.where(hi > lo, hi, lo + 1.0)
    return lo + (hi - lo) * rng.random((n, poses.shape[1]))


def bake_correctives(rig: Rig, *, samples: int = 256, seed: int = 0,
                     inbetweens: bool = True) -> tuple[Rig, BakeReport]:
    """The rig with every pose-space corrective replaced by fitted combination shapes.

    Parameters
    ----------
    rig : Rig
        Its correctives need two to :data:`MAX_BAKE_DRIVERS` drivers each, and none of their
        driver subsets may already be a combination of the rig.
    samples : int
        Poses sampled in the keys' box for the fit, and as many others for the measurement.
    seed : int
    inbetweens : bool
        Give the full combination in-betweens at the sculpted poses' products (default); False
        fits plain product combinations only (the bake without 001 §3.3's diagonal remedy).

    Returns
    -------
    (Rig, BakeReport)
        The rig without correctives, with the new combinations; the errors of the bake.
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 8:
        raise BlendrigError(f"samples must be an integer >= 8; got {samples!r}")
    rng = np.random.default_rng(seed)
    base = rig.replace(correctives=())
    taken = {frozenset(c.members) for c in base.combinations}
    new: list[Combination] = []
    names, made, errs, rels, keys = [], [], [], [], []
    for pc, entry in zip(rig.correctives, corrective_table(rig)):
        _, idx, poses, kern, width, affine, card, D = entry
        d = len(pc.drivers)
        if d < 2:
            raise BlendrigError(f"corrective {pc.name!r} has one driver ({pc.drivers[0]}); a combination needs "
                                "two or more: key it as an in-between of that target instead (rig.with_inbetween)")
        if d > MAX_BAKE_DRIVERS:
            raise BlendrigError(f"corrective {pc.name!r} has {d} drivers; the bake handles at most {MAX_BAKE_DRIVERS}")
        sets = [s for r in range(2, d + 1) for s in subsets(range(d), r)]
        clash = [s for s in sets if frozenset(pc.drivers[i] for i in s) in taken]
        if clash:
            raise BlendrigError(f"corrective {pc.name!r}: the rig already has the combination "
                                f"{'*'.join(pc.drivers[i] for i in clash[0])}; remove it before baking")
        taken |= {frozenset(pc.drivers[i] for i in s) for s in sets}
        support = np.flatnonzero(np.any(D.reshape(len(D), -1) != 0, axis=0).reshape(rig.V, 3).any(axis=1)) \
            if len(D) else np.zeros(0, np.int64)
        # the basis: one product combination per subset; the full one with in-betweens at the
        # driving values of the sculpted poses
        full_s = np.prod(poses[pc.sculpted], axis=1) if len(pc.sculpted) else np.zeros(0)
        knots = sorted({round(float(s), 6) for s in full_s if s > 0 and abs(s - 1.0) > 1e-6}) if inbetweens else []
        combos = []
        for s in sets:
            members = tuple(pc.drivers[i] for i in s)
            inb = tuple((k, np.zeros((rig.V, 3))) for k in knots) if len(s) == d else ()
            combos.append(Combination(members, np.zeros((rig.V, 3)), "product", inb))
        probe = base.replace(combinations=tuple(combos), inbetweens=(), drivers={})
        first = probe.K  # the combinations' terms (no in-betweens of targets in the probe)

        def design(X):
            W = np.zeros((len(X), rig.K))
            W[:, idx] = X
            return expand_weights(probe, W)[:, first:]

        def truth(X):
            from .rbf import rbf_terms

            L = rbf_terms(X, poses, kern, width, affine) @ card  # (n, terms)
            return (L @ D[:, support].reshape(len(D), -1)) if len(D) else np.zeros((len(X), 0))

        fit_x = np.vstack([poses, _box_samples(poses, int(samples), rng)])
        wt = np.concatenate([np.full(len(poses), KEY_WEIGHT), np.ones(int(samples))])
        A = design(fit_x)
        Y = truth(fit_x)
        sw = np.sqrt(wt)[:, None]
        coef = np.linalg.lstsq(A * sw, Y * sw, rcond=None)[0] if Y.size else np.zeros((A.shape[1], 0))
        full = np.zeros((A.shape[1], rig.V, 3))
        full[:, support] = coef.reshape(A.shape[1], len(support), 3)
        # the fitted deltas back into the combinations (their terms: the combinations in order,
        # then the full one's in-betweens)
        out_combos = []
        col_inb = len(combos)
        for j, c in enumerate(combos):
            inb = tuple((k, full[col_inb + i]) for i, (k, _) in enumerate(c.inbetweens))
            out_combos.append(Combination(c.members, full[j], "product", inb))
        new += out_combos
        test_x = _box_samples(poses, int(samples), rng)
        probe_fit = probe.replace(combinations=tuple(out_combos))

        def baked(X):
            W = np.zeros((len(X), rig.K))
            W[:, idx] = X
            return (expand_weights(probe_fit, W)[:, first:] @ np.stack(
                [c.delta for c in out_combos] + [d_ for c in out_combos for _, d_ in c.inbetweens]
            ).reshape(A.shape[1], -1)).reshape(len(X), rig.V, 3)[:, support]

        def err(X):
            if not len(support):
                return 0.0
            diff = baked(X) - truth(X).reshape(len(X), len(support), 3)
            return float(np.sqrt((diff ** 2).sum(axis=2)).max())

        scale = float(np.sqrt((D ** 2).sum(axis=2)).max()) if D.size else 0.0
        e_test, e_key = err(test_x), err(poses)
        names.append(pc.name)
        made.append(tuple(c.name for c in out_combos))
        errs.append(max(e_test, e_key))
        keys.append(e_key)
        rels.append(max(e_test, e_key) / scale if scale > 0 else 0.0)
    out = base.replace(combinations=base.combinations + tuple(new))
    return out, BakeReport(tuple(names), tuple(made), tuple(errs), tuple(rels), tuple(keys), int(samples))
