"""Pin-and-drag on a rig that is not linear in its sliders (in-betweens, combinations, drivers).

:class:`blendrig.solve.Manipulator` solves the linear case (its pins' rows precomputed once per
pin set). A rig with in-betweens or combinations is solved here through the library's
nonlinear fit instead: :func:`blendrig.solve.solve_weights` on the pinned vertices with
``l2`` toward the pose the drag started from (the same least-surprise objective,
``|f_pins(w) − y|² + l2 |w − w0|²`` within the slider limits, paper 001 §5.5), which for such
a rig is projected Gauss–Newton through ``expand_weights`` (:mod:`blendrig.solve.nonlinear`).
The face it evaluates is the one the page draws, in-betweens and combinations included; a
hybrid rig's driven joints too (paper 001 §3.4: the pinned subset keeps its skin, and the fit
runs through the skinning, :mod:`blendrig.solve.skinned`).

A rig with drivers (``rig.drivers``: a driven target's slider follows the others, ``w_j =
clip(bias + Σ c_k w_k + Σ c_ab w_a w_b)``) is solved by :class:`DrivenPins`: the unknowns are
the free sliders x, the face the pins see is ``evaluate(rig, rig.drive(w(x)))`` (what the page
draws), and the same least-surprise objective ``|f_pins(drive(x)) − y|² + l2 |x − x0|²`` within
the free sliders' limits is minimized by projected Gauss–Newton: each step the box QP of the
model linearized through the drivers, the in-betweens and the combinations (the chain rule of
``∂f/∂W · ∂W/∂w · ∂w/∂x``), then a backtracking line search on the true objective. A hybrid
rig's skin is in that chain too: the pins are posed by their joints, and the linearization
carries the skinning's derivative (:func:`blendrig.skinning.skin_jacobian`), so a driver that
reads the jaw's slider, or the jaw's slider driven by another, is solved as the page draws it.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import BlendrigError
from ..evaluate import evaluate
from ..rig import Rig
from ..solve.manipulate import DragSession

__all__ = ["NonlinearPins", "DrivenPins"]

#: Gauss–Newton iterations per drag update at most (a linear rig with linear drivers needs 1).
MAX_ITER = 30
#: Stop when no slider moves more than this (relative to 1 + |x|).
STEP_TOL = 1e-10
HALVINGS = 30



def _checked_weights(weights, K: int) -> np.ndarray:
    """A start pose (K,) of finite numbers, as float64 (a copy)."""
    w = np.array(weights, dtype=np.float64)
    if w.shape != (K,) or not np.isfinite(w).all():
        raise BlendrigError(f"weights must be {K} finite numbers; got shape {w.shape}")
    return w


def _pinned(rig, vertex_ids):
    """(ids (P,), the pinned vertices' rig or None, order): ``rig.subset`` sorts its vertices,
    ``order`` puts them back in pin order."""
    ids = np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
    if ids.size and (ids.min() < 0 or ids.max() >= rig.V):
        raise BlendrigError(f"vertex_ids must be vertex indices 0..{rig.V - 1}")
    return ids, (rig.subset(ids) if ids.size else None), np.searchsorted(np.unique(ids), ids)

class NonlinearPins(DragSession):
    """:class:`blendrig.solve.Manipulator`'s interface (set_weights, pin, drag, commit,
    current_positions, pin_error) over a rig with in-betweens or combinations.

    Parameters
    ----------
    rig : Rig
    l2 : float
        Weight of ``l2 |w − w0|²`` (rig units² per weight²), > 0.
    """

    def __init__(self, rig: Rig, *, l2: float):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        if not (np.isfinite(l2) and l2 > 0):
            raise BlendrigError(f"l2 must be a finite number > 0; got {l2!r}")
        self.rig, self.K, self.l2 = rig, rig.K, float(l2)
        lim = rig.limits if rig.limits is not None else np.tile([0.0, 1.0], (rig.K, 1))
        self.lo, self.hi = np.asarray(lim, float)[:, 0], np.asarray(lim, float)[:, 1]
        self.converged_ = True
        self.set_weights(np.zeros(rig.K))
        self.pin([])

    def set_weights(self, weights) -> "NonlinearPins":
        """The pose w0 the next drag starts from (clipped into the slider limits)."""
        self.weights0_ = np.clip(_checked_weights(weights, self.K), self.lo, self.hi)
        self.weights_ = self.weights0_.copy()
        return self

    def pin(self, vertex_ids) -> "NonlinearPins":
        """Pin vertices (P,) where the current face has them."""
        ids, self._pins, self._order = _pinned(self.rig, vertex_ids)
        self.vertex_ids_ = ids
        self.targets_ = self.current_positions()
        return self

    def current_positions(self) -> np.ndarray:
        """The pinned vertices on the current face (every term evaluated), (P, 3)."""
        if self._pins is None:
            return np.zeros((0, 3))
        return evaluate(self._pins, self.weights_)[self._order]

    def drag(self, positions) -> np.ndarray:
        """The weights whose face (in-betweens and combinations included) best meets the pins
        at ``positions`` (P, 3), near w0; kept in ``weights_``."""
        from ..solve.result import SolveWarning
        from ..solve import solve_weights

        y = np.asarray(positions, dtype=np.float64)
        if y.shape != (len(self.vertex_ids_), 3):
            raise BlendrigError(f"positions must have shape ({len(self.vertex_ids_)}, 3); got {y.shape}")
        self.targets_ = y
        ys = np.empty_like(y)
        ys[self._order] = y  # in the pinned rig's (sorted) vertex order
        with warnings.catch_warnings():
            # a few pins never determine every weight: l2 is the regularization meant
            warnings.simplefilter("ignore", SolveWarning)
            res = solve_weights(self._pins, ys[None], l2=self.l2, l2_target=self.weights0_,
                                bounds=np.stack([self.lo, self.hi], axis=1))
        self.weights_ = np.asarray(res.weights, dtype=np.float64).reshape(self.K)
        self.converged_ = bool(np.all(res.converged)) if res.converged is not None else True
        return self.weights_.copy()



class DrivenPins(DragSession):
    """:class:`blendrig.solve.Manipulator`'s interface over a rig with drivers: the driven
    targets follow their drivers inside the solve (``rig.drive``), so the weights a drag gives
    pose the face the pins were solved on. In-betweens and combinations are evaluated too.

    A driver that reads another driven target reads it as the pose the drag started from has
    it (rig.drive reads the given weights, never another driver's output).

    Parameters
    ----------
    rig : Rig
        A rig with at least one driver.
    l2 : float
        Weight of ``l2 |x − x0|²`` over the free sliders (rig units² per weight²), > 0.
    """

    def __init__(self, rig: Rig, *, l2: float):
        from ..solve.bounds import resolve_bounds

        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        if not rig.drivers:
            raise BlendrigError("DrivenPins needs a rig with drivers (rig.drivers is empty)")
        if not (np.isfinite(l2) and l2 > 0):
            raise BlendrigError(f"l2 must be a finite number > 0; got {l2!r}")
        self.rig, self.K, self.l2 = rig, rig.K, float(l2)
        self.lo, self.hi = resolve_bounds(rig, True)  # muted sliders: lo = hi = 0
        driven = np.zeros(rig.K, bool)
        driven[[rig.index(n) for n in rig.drivers]] = True
        self.free = np.flatnonzero(~driven)
        self._col = np.full(rig.K, -1)  # a target's column among the free sliders
        self._col[self.free] = np.arange(self.free.size)
        self._limits = np.asarray(rig.limits, float)
        self._drivers = [(rig.index(n), d.bias, [(rig.index(a), c) for a, c in d.linear],
                          [(rig.index(a), rig.index(b), c) for a, b, c in d.products])
                         for n, d in rig.drivers.items()]
        self._linear = not (rig.inbetweens or rig.combinations or rig.correctives)
        self._live = (~np.asarray(rig.muted, bool)).astype(np.float64)
        # the face linear in x, piece by piece (a driver clipped or not): one step is exact
        self._exact = self._linear and rig.skin is None and not any(d.products for d in rig.drivers.values())
        self._skin = None  # (the pinned subset's skin, the pins' rows in it) when the pins have joints
        self.converged_ = True
        self.set_weights(np.zeros(rig.K))
        self.pin([])

    # ------------------------------------------------------------------ the model
    def _given(self, x) -> np.ndarray:
        """The slider weights (K,) of free sliders ``x``, the others as w0 has them."""
        w = self.weights0_.copy()
        w[self.free] = x
        return w

    def _pose(self, x) -> np.ndarray:
        """:meth:`_given`, driven (rig.drive)."""
        return self.rig.drive(self._given(x))

    def _driver_rows(self, given):
        """(∂w_j/∂x for each driven target j as [(j, {free column: coefficient})], which
        drivers are clipped (bool array)) at ``given`` (the weights before driving): a clipped
        driver reads nothing (outside its limits its slider does not move)."""
        rows, clipped = [], np.zeros(len(self._drivers), bool)
        for i, (j, bias, linear, products) in enumerate(self._drivers):
            v = bias + sum(c * given[a] for a, c in linear) \
                + sum(c * given[a] * given[b] for a, b, c in products)
            if not self._limits[j, 0] <= v <= self._limits[j, 1]:
                clipped[i] = True
                continue
            row: dict[int, float] = {}
            for a, c in linear:
                if self._col[a] >= 0:
                    row[self._col[a]] = row.get(self._col[a], 0.0) + c
            for a, b, c in products:
                for u, other in ((a, b), (b, a)):
                    if self._col[u] >= 0:
                        row[self._col[u]] = row.get(self._col[u], 0.0) + c * given[other]
            rows.append((j, row))
        return rows, clipped

    def _jacobian(self, w, rows) -> np.ndarray:
        """∂f_pins/∂x (3P, F) at slider weights ``w``: the chain B_Pᵀ · ∂W/∂w · ∂w/∂x, with
        ∂w/∂x the identity on the free sliders and ``rows`` on the driven ones (a hybrid rig's
        pins: through their skinning too)."""
        from ..solve.nonlinear import weights_jacobian

        # ∂f/∂w (3P, K): a linear rig's deltas (muted: 0), else through expand_weights
        M = self._BT * self._live if self._linear else self._BT @ weights_jacobian(self._pins, w)
        if self._skin is not None:
            from ..skinning import skin_jacobian

            skin, rows_in_skin = self._skin
            q = self._bind_pins(w).reshape(1, -1, 3)
            _, Js = skin_jacobian(skin, self.rig.names, self.rig.muted, w[None], q,
                                  M.reshape(1, q.shape[1], 3, -1), vertex_ids=rows_in_skin)
            M = Js[0].reshape(M.shape)
        J = M[:, self.free]  # a copy (fancy indexing)
        for j, row in rows:
            for col, c in row.items():
                J[:, col] += c * M[:, j]
        return J

    def _objective(self, x, y) -> float:
        r = self._pins_at(self._pose(x)) - y
        return float(r @ r + self.l2 * np.sum((x - self.weights0_[self.free]) ** 2))

    def _bind_pins(self, w) -> np.ndarray:
        """The pinned vertices (3P,) at slider weights ``w``, every term evaluated, before any
        skinning."""
        from ..evaluate import expand_weights

        return self._B[0] + expand_weights(self._pins, w) @ self._B[1:]

    def _pins_at(self, w) -> np.ndarray:
        """The pinned vertices (3P,) at slider weights ``w`` as the page draws them (every term
        evaluated; a hybrid rig's pins posed by their joints)."""
        q = self._bind_pins(w)
        if self._skin is None:
            return q
        from ..skinning import apply_skin, joint_angles, joint_motions

        skin, rows_in_skin = self._skin
        R, t = joint_motions(skin, joint_angles(skin, self.rig.names, self.rig.muted, w[None]))
        return apply_skin(skin, q.reshape(1, -1, 3), R, t, vertex_ids=rows_in_skin).reshape(-1)

    # ------------------------------------------------------------------ the session
    def set_weights(self, weights) -> "DrivenPins":
        """The pose w0 the next drag starts from (free sliders clipped into their limits)."""
        w = _checked_weights(weights, self.K)
        w[self.free] = np.clip(w[self.free], self.lo[self.free], self.hi[self.free])
        self.weights0_ = w
        self.weights_ = self.rig.drive(w)
        return self

    def pin(self, vertex_ids) -> "DrivenPins":
        """Pin vertices (P,) where the current face has them."""
        from ..evaluate import basis

        ids, pins, order = _pinned(self.rig, vertex_ids)
        self.vertex_ids_ = ids
        if ids.size:
            self._pins = pins
            B = basis(self._pins, np.float64)
            self._B = B.reshape(B.shape[0], -1, 3)[:, order].reshape(B.shape[0], -1)
            self._BT = np.ascontiguousarray(self._B[1:].T)  # (3P, n_all)
            skin = self._pins.skin
            self._skin = (skin, order) if skin is not None and skin.weights[order].any() else None
            self._act = self._moving(np.any(self._BT != 0, axis=0))
        self.targets_ = self.current_positions()
        return self

    def _moving(self, term_moves) -> np.ndarray:
        """The free sliders (columns of x) that can move a pin, from which of the rig's linear
        terms move one (n_all,): through their own term, their in-betweens, a combination they
        are in, or a driver that reads them. The others' only term is l2 (x − x0)²: they stay
        at x0, so the solve leaves them out (a few dozen of 946 sliders move a few pins)."""
        from ..evaluate import inbetween_knots

        rig, K = self.rig, self.K
        moves = term_moves[:K] & (self._live > 0)
        if self._skin is not None:  # the joints' sliders turn the pins (a joint moves its chain)
            moves[[rig.index(j.target) for j in self._skin[0].joints]] |= self._live[
                [rig.index(j.target) for j in self._skin[0].joints]] > 0
        for k, _, terms in inbetween_knots(rig):
            moves[k] |= bool(self._live[k]) and bool(term_moves[terms[terms >= 0]].any())
        base = K + len(rig.inbetweens)
        for j, c in enumerate(rig.combinations):
            if term_moves[base + j]:
                moves[[rig.index(m) for m in c.members]] = True
        from ..evaluate import combination_knots, corrective_table

        for j, _, terms in combination_knots(rig):  # a combination's own in-betweens
            if term_moves[terms[terms >= 0]].any():
                moves[[rig.index(m) for m in rig.combinations[j].members]] = True
        for start, idx, *_, D in corrective_table(rig):  # pose correctives' sculpted deltas
            if term_moves[start:start + len(D)].any():
                moves[idx] = True
        for j, _, linear, products in self._drivers:
            if moves[j]:
                for t in [a for a, _ in linear] + [i for a, b, _ in products for i in (a, b)]:
                    moves[t] = True
        return np.flatnonzero(moves[self.free])

    def current_positions(self) -> np.ndarray:
        """The pinned vertices on the current face (driven, every term evaluated), (P, 3)."""
        if not self.vertex_ids_.size:
            return np.zeros((0, 3))
        return self._pins_at(self.weights_).reshape(-1, 3)

    def drag(self, positions) -> np.ndarray:
        """The weights (K,), driven targets set by their drivers, whose face best meets the
        pins at ``positions`` (P, 3), near w0; kept in ``weights_``."""
        from ..solve.bounded import solve_box_qp

        y = np.asarray(positions, dtype=np.float64)
        if y.shape != (len(self.vertex_ids_), 3) or not np.isfinite(y).all():
            raise BlendrigError(f"positions must be {len(self.vertex_ids_)} finite points, shape "
                                f"({len(self.vertex_ids_)}, 3); got {y.shape}")
        self.targets_ = y
        y = y.reshape(-1)
        x0 = self.weights0_[self.free]
        lo, hi = self.lo[self.free], self.hi[self.free]
        x = np.clip(self.weights_[self.free], lo, hi)  # from the last update: the face follows
        act = self._act  # the sliders that move a pin: the QP's variables
        if not act.size:
            self.weights_ = self._pose(x)
            return self.weights_.copy()
        phi = self._objective(x, y)
        self.converged_ = False
        for _ in range(MAX_ITER):
            given = self._given(x)
            w = self.rig.drive(given)
            rows, clipped = self._driver_rows(given)
            r = self._pins_at(w) - y
            J = self._jacobian(w, rows)[:, act]  # f(x') ≈ f(x) + J (x' − x)
            xa = x[act]
            G = J.T @ J + self.l2 * np.eye(act.size)
            g = J.T @ (J @ xa - r) + self.l2 * x0[act]
            step = np.zeros_like(x)
            step[act] = solve_box_qp(G, g[None], lo[act], hi[act], w0=xa[None])[0][0] - xa
            if np.max(np.abs(step) / (1.0 + np.abs(x)), initial=0.0) <= STEP_TOL:
                self.converged_ = True
                break
            t = 1.0
            for _ in range(HALVINGS):  # a descent on the true objective (kinks, products)
                trial = self._objective(x + t * step, y)
                if trial <= phi * (1 + 1e-15):
                    break
                t *= 0.5
            else:
                self.converged_ = True  # no descent along the model's step: a kink's minimum
                break
            x, phi = x + t * step, trial
            if t == 1.0 and self._exact and np.array_equal(clipped, self._driver_rows(self._given(x))[1]):
                # a linear rig, linear drivers clipped alike at both ends: the model is the
                # objective there, and the QP's step went to its minimum
                self.converged_ = True
                break
        self.weights_ = self._pose(x)
        return self.weights_.copy()
