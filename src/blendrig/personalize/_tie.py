"""Left/right ties: learn each _L/_R pair of deltas in a mirror-symmetric/antisymmetric basis
(private).

Real capture coefficients drive a pair's two halves almost alike (Live Link's left/right
channels correlate above 0.99; ``n·var(w_L − w_R)/2`` is below 5 frames' worth for most ARKit
pairs in a 3,000-frame take), so a session pins down what the pair does *together* — the
mirror-symmetric part ``p = (d_L + M d_R)/2`` — but not the antisymmetric part
``q = (d_L − M d_R)/2`` (``M`` the mirror through the template's symmetry plane: vertex v's
partner, x negated). A plain ridge toward the template splits that unknown part evenly between
the two targets *at every vertex*: half of a left-side correction goes into ``d_R`` (which does
not move the left side), so a one-sided pose gets half the correction where it belongs and
half where it does not. The tie adds ``strength · Σ_pairs |(d_L − t_L) − M (d_R − t_R)|²``: the
pair's asymmetry is pulled toward the template's (``strength`` counts virtual frames, like the
ridge), while the symmetric part is learned from the data as before.

The penalty couples column (v, c) of Θ with its mirror column (m(v), c), but the problem still
decouples exactly: with ``b̃_j = s_c b_{j'}`` (the mirror column's right side, x negated), every
column is ``½[S₊(b + b̃) + S₋(b − b̃)]`` with two (n, n) inverses shared by all columns,
``S± = (H + strength (Q ∓ Π))⁻¹`` (H the ridge-regularized AᵀA, Π the L↔R row swap of the
pairs, Q the identity on their rows). Columns whose vertex has no mirror get ``H⁻¹``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError

__all__ = ["Tie", "make_tie"]


@dataclass(frozen=True, eq=False)
class Tie:
    """The pairs (rows of Θ, 1-based target rows: row 0 is the neutral) and the column map.

    Attributes
    ----------
    pairs : (P, 2) int        rows (L, R) of Θ
    partner : (C,) int        the mirror column of each column (-1: vertex without a mirror)
    sign : (C,) float         -1 on the mirrored axis, +1 elsewhere
    strength : float          virtual frames (0: no tie)
    """

    pairs: np.ndarray
    partner: np.ndarray
    sign: np.ndarray
    strength: float = 0.0

    def with_strength(self, strength: float) -> "Tie":
        return Tie(self.pairs, self.partner, self.sign, float(strength))

    def columns(self, cols: np.ndarray) -> "Tie":
        """The tie on a subset of the columns; ``cols`` must hold every partner of its members
        (see :func:`closed_columns`)."""
        cols = np.asarray(cols, np.int64)
        where = np.full(len(self.partner), -1, np.int64)
        where[cols] = np.arange(len(cols))
        p = self.partner[cols]
        sub = np.where(p >= 0, where[np.maximum(p, 0)], -1)
        if np.any((p >= 0) & (sub < 0)):
            raise BlendrigError("tie columns: the subset must contain the mirror of each column")
        return Tie(self.pairs, sub, self.sign[cols], self.strength)

    def closed_columns(self, cols: np.ndarray) -> np.ndarray:
        """``cols`` with the mirror columns of its members added (sorted, unique)."""
        cols = np.asarray(cols, np.int64)
        p = self.partner[cols]
        return np.unique(np.concatenate([cols, p[p >= 0]]))


def make_tie(names, neutral, *, strength: float = 0.0, free=None, axis: int = 0) -> Tie | None:
    """The tie of a rig's _L/_R target pairs (:func:`blendrig.names.mirror_name`), mirrored
    through the plane ``x[axis] = 0`` of ``neutral`` (:func:`blendrig.edit.symmetry_map`).

    ``free`` (bool per target) leaves out pairs with a target held fixed. None when the rig
    has no pair."""
    from ..edit import symmetry_map
    from ..names import mirror_name

    names = list(names)
    index = {n: i for i, n in enumerate(names)}
    free = np.ones(len(names), bool) if free is None else np.asarray(free, bool)
    pairs = []
    for i, n in enumerate(names):
        m = mirror_name(n)
        j = index.get(m) if m is not None else None
        if j is not None and i < j and free[i] and free[j]:
            # order (L, R) does not matter for the penalty (it is symmetric in the pair)
            pairs.append((i + 1, j + 1))
    if not pairs:
        return None
    sym = symmetry_map(neutral, axis=axis)
    V = len(sym.mirror)
    vert = np.repeat(sym.mirror, 3)
    coord = np.tile(np.arange(3), V)
    # only true pairs (v's mirror has v as its mirror): the decoupling needs an involution
    back = np.where(sym.mirror >= 0, sym.mirror[np.maximum(sym.mirror, 0)], -1)
    vert = np.where(np.repeat(back, 3) == np.repeat(np.arange(V), 3), vert, -1)
    partner = np.where(vert >= 0, 3 * vert + coord, -1)
    sign = np.where(coord == axis, -1.0, 1.0)
    return Tie(np.array(pairs, np.int64), partner.astype(np.int64), sign, float(strength))


def tied_inverses(H: np.ndarray, tie: Tie, rows: np.ndarray):
    """The matrices ``H + strength (Q ∓ Π)`` (to invert) for H over the free ``rows`` of Θ."""
    where = np.full(int(rows.max()) + 1 if len(rows) else 1, -1)
    where[rows] = np.arange(len(rows))
    n = len(rows)
    Q = np.zeros((n, n))
    P = np.zeros((n, n))
    for a, b in tie.pairs:
        if a < len(where) and b < len(where) and where[a] >= 0 and where[b] >= 0:
            ia, ib = where[a], where[b]
            Q[ia, ia] = Q[ib, ib] = 1.0
            P[ia, ib] = P[ib, ia] = 1.0
    s = tie.strength
    return H + s * (Q - P), H + s * (Q + P)


def apply_tied(plus: np.ndarray, minus: np.ndarray, plain: np.ndarray, rhs: np.ndarray, tie: Tie) -> np.ndarray:
    """``½[S₊(b + b̃) + S₋(b − b̃)]`` per column (``plain @ b`` where there is no mirror)."""
    matched = tie.partner >= 0
    if matched.all():
        mirrored = rhs[:, tie.partner] * tie.sign
        return 0.5 * (plus @ (rhs + mirrored) + minus @ (rhs - mirrored))
    out = plain @ rhs
    m = np.flatnonzero(matched)
    mirrored = rhs[:, tie.partner[m]] * tie.sign[m]
    out[:, m] = 0.5 * (plus @ (rhs[:, m] + mirrored) + minus @ (rhs[:, m] - mirrored))
    return out
