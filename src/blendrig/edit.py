"""Rig edits that need evaluation or geometry: a target from the current mix, extracting a
corrective from a sculpt, left/right mirroring through a symmetry map, and splitting a
symmetric target into _L/_R halves.

Left / ``_L`` is the subject's own left (ARKit's convention): for a face looking down +z with
y up, that is the +x side.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .validate import as_array, check_choice
from .errors import BlendrigError
from .evaluate import evaluate
from .names import mirror_name
from .rig import COMBINATION_METHODS, Rig

__all__ = ["SymmetryMap", "symmetry_map", "mirror_name", "target_from_mix", "extract_corrective",
           "mirror_target", "split_target"]


def target_from_mix(rig: Rig, name: str, weights) -> Rig:
    """A new target ``name`` whose delta is the face at ``weights`` minus the neutral."""
    face = evaluate(rig, as_array(weights, "weights", (rig.K,)))
    return rig.with_target(name, face - rig.neutral)


def extract_corrective(rig: Rig, members, weights, sculpt, method: str = "product") -> Rig:
    """Add the combination shape of ``members`` that makes the rig reproduce ``sculpt`` at ``weights``.

    The corrective is (sculpt − the rig's mix at that pose) / activation, where the activation is
    prod(w_members) or min(w_members) (paper 001 §3.3), so the pose then evaluates to the sculpt.
    Any existing corrective for the same members is replaced (its contribution is removed first).
    """
    check_choice(method, "method", COMBINATION_METHODS)
    w = as_array(weights, "weights", (rig.K,))
    sculpt = as_array(sculpt, "sculpt", (rig.V, 3))
    members = tuple(members)
    base = rig.replace(combinations=tuple(c for c in rig.combinations if set(c.members) != set(members)))
    idx = [base.index(m) for m in members]
    act = float(np.prod(w[idx]) if method == "product" else np.min(w[idx]))
    if abs(act) < 1e-8:
        raise BlendrigError(f"the pose does not activate combination {'*'.join(members)} (activation {act:g})")
    delta = (sculpt - evaluate(base, w)) / act
    return base.with_combination(members, delta, method)


@dataclass(frozen=True, eq=False)
class SymmetryMap:
    """``mirror[v]`` is the vertex on the other side of v (v itself on the plane); -1 if none."""

    mirror: np.ndarray
    unmatched: np.ndarray
    axis: int
    tolerance: float


def symmetry_map(neutral, *, axis: int = 0, tolerance: float | None = None) -> SymmetryMap:
    """Match every vertex with its reflection through the plane ``x[axis] = 0`` of the neutral.

    ``tolerance`` (rig units) defaults to 1e-3 of the bounding-box diagonal.
    """
    from scipy.spatial import cKDTree

    p = as_array(neutral, "neutral", (None, 3))
    check_choice(axis, "axis", (0, 1, 2))
    if tolerance is None:
        tolerance = 1e-3 * float(np.linalg.norm(np.ptp(p, axis=0)))
    if not tolerance > 0:
        raise BlendrigError(f"tolerance must be > 0; got {tolerance}")
    q = p.copy()
    q[:, axis] *= -1
    dist, idx = cKDTree(p).query(q, distance_upper_bound=tolerance)
    mirror = np.where(np.isfinite(dist), idx, -1).astype(np.int64)
    return SymmetryMap(mirror, np.flatnonzero(mirror < 0), axis, float(tolerance))


def _sym(rig: Rig, symmetry: SymmetryMap | None) -> SymmetryMap:
    if symmetry is None:
        key = "symmetry"
        if key not in rig.cache:
            rig.cache[key] = symmetry_map(rig.neutral)
        symmetry = rig.cache[key]
    if symmetry.mirror.shape != (rig.V,):
        raise BlendrigError(f"symmetry map is for {symmetry.mirror.shape[0]} vertices; the rig has {rig.V}")
    return symmetry


def mirror_target(rig: Rig, source: str, new_name: str | None = None, *, symmetry: SymmetryMap | None = None) -> Rig:
    """Add (or replace) the left↔right mirror image of ``source``.

    The delta at vertex v is the reflected delta of its mirror vertex. Unmatched vertices get a
    zero delta and a warning says how many there were.
    """
    sym = _sym(rig, symmetry)
    name = new_name or mirror_name(source)
    if name is None:
        raise BlendrigError(f"cannot derive a mirrored name from {source!r}; pass new_name")
    i = rig.index(source)
    ok = sym.mirror >= 0

    def flip(d):
        out = np.zeros_like(d)
        out[ok] = d[sym.mirror[ok]]
        out[:, sym.axis] *= -1
        return out

    d = rig.deltas[i]
    lost = np.count_nonzero(np.abs(d[~ok]).max(axis=1) > 0) if (~ok).any() else 0
    if sym.unmatched.size:
        warnings.warn(f"mirror of {source!r}: {sym.unmatched.size} vertices have no mirror partner "
                      f"within {sym.tolerance:g} ({lost} of them move in the source); their delta is zero",
                      stacklevel=2)
    mask = rig.masks[i]
    if mask is not None:
        mask = np.where(ok, mask[np.maximum(sym.mirror, 0)], 0.0)
    out = rig.with_target(name, flip(d), limits=rig.limits[i], mask=mask)
    # the source's in-betweens are mirrored onto the new target too
    for b in rig.inbetweens:
        if b.target == source:
            out = out.with_inbetween(name, b.weight, flip(b.delta))
    return out


def split_target(rig: Rig, name: str, *, falloff: float | None = None, axis: int = 0,
                 left: str | None = None, right: str | None = None) -> Rig:
    """Split a symmetric target into ``<name>_L`` and ``<name>_R`` with a smooth blend across
    the middle; the halves sum exactly to the original. The original is replaced by the halves.

    ``falloff`` is the width (rig units) of the blend zone centred on the plane, default 10% of
    the moving region's extent along ``axis``.
    """
    i = rig.index(name)
    d = rig.deltas[i]
    x = rig.neutral[:, axis]
    moving = np.linalg.norm(d, axis=1) > 0
    if falloff is None:
        span = np.ptp(x[moving]) if moving.any() else np.ptp(x)
        falloff = 0.1 * float(span) or 1.0
    if not falloff > 0:
        raise BlendrigError(f"falloff must be > 0; got {falloff}")
    t = np.clip(x / falloff + 0.5, 0.0, 1.0)
    wl = t * t * (3 - 2 * t)  # smoothstep: 1 on the subject's left (+x), 0 on the right
    lname, rname = left or f"{name}_L", right or f"{name}_R"
    lo, hi = rig.limits[i]
    mask = rig.masks[i]
    out = rig.with_target(lname, d * wl[:, None], limits=(lo, hi), mask=mask, index=i)
    out = out.with_target(rname, d * (1 - wl)[:, None], limits=(lo, hi), mask=mask, index=i + 1)
    # in-betweens are split with the same falloff, so each half keeps the target's profile
    for b in rig.inbetweens:
        if b.target == name:
            out = out.with_inbetween(lname, b.weight, b.delta * wl[:, None])
            out = out.with_inbetween(rname, b.weight, b.delta * (1 - wl)[:, None])
    lost = [c.name for c in rig.combinations if name in c.members]
    if lost:
        warnings.warn(f"split of {name!r} drops the combinations that use it: {', '.join(lost)}",
                      stacklevel=2)
    return out.without_targets([name])
