"""Hybrid rigs (paper 001 §3.4): joints whose rotation a target's weight drives, posed by linear
blend skinning beside the blendshapes.

The jaw is the usual case: ``jawOpen`` turns a jaw joint about its hinge and the vertices skinned
to it follow, while the jawOpen blendshape adds what a rotation cannot (lips, cheeks). The order
is glTF's (glTF 2.0 §3.7.3, "morph targets are applied before skinning"): the blendshapes are
summed in the bind pose, then the skin moves the result::

    q_v = b0_v + Σ_k W_k(w) d_kv                               (blendshapes, bind pose)
    f_v = (1 − Σ_j s_vj) q_v + Σ_j s_vj A_j(w) q_v              (linear blend skinning)

with ``s_vj`` vertex v's skin weight on driven joint j (whatever weight is left belongs to joints
that stay in their bind pose: the identity) and ``A_j`` the joint's rigid motion relative to the
bind pose: a turn by ``θ_j`` about its axis through its pivot, after its parent's motion
(``A_j = A_parent ∘ R_j``; pivot and axis are given in the bind pose, in the rig's space).
``θ_j`` is piecewise linear in its driving target's slider weight over ``knots`` (``degrees`` at
each), extended linearly beyond the first and last knot (as in-betweens are, paper 001 §3.2):
``Joint("Jaw", "jawOpen", pivot, (1, 0, 0), knots=(0, 1), degrees=(0, 25))`` is 25° per unit
weight. A muted driving target drives nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import BlendrigError, ShapeError
from .validate import as_array

__all__ = ["Joint", "Skin", "joint_angles", "joint_motions", "apply_skin", "skin_jacobian",
           "rotation_matrices", "unskin"]


def _vector(value, what: str) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise BlendrigError(f"{what} must be 3 numbers; got {value!r:.60}") from None
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ShapeError(f"{what} must be 3 finite numbers; got {np.shape(value)} {str(value)[:60]}")
    return a


@dataclass(frozen=True, eq=False)
class Joint:
    """One driven joint.

    Attributes
    ----------
    name : str
        The joint's name (a glTF joint node's name).
    target : str
        The target whose slider weight drives the rotation (e.g. "jawOpen").
    pivot : (3,) array
        The centre of rotation in the bind pose, in the rig's space and units.
    axis : (3,) array
        The rotation axis in the bind pose (normalized on construction); positive angles turn
        counter-clockwise looking down the axis (right-handed).
    knots : tuple of float
        Increasing slider values of the driving target.
    degrees : tuple of float
        The angle at each knot (degrees).
    parent : str or None
        Another joint of the same skin whose motion this one follows (listed before it).
    """

    name: str
    target: str
    pivot: np.ndarray
    axis: np.ndarray
    knots: tuple[float, ...] = (0.0, 1.0)
    degrees: tuple[float, ...] = (0.0, 20.0)
    parent: str | None = None

    def __post_init__(self) -> None:
        s = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass setter
        for key in ("name", "target"):
            if not isinstance(getattr(self, key), str) or not getattr(self, key):
                raise BlendrigError(f"a Joint's {key} must be a non-empty str; got {getattr(self, key)!r}")
        if self.parent is not None and not isinstance(self.parent, str):
            raise BlendrigError(f"joint {self.name!r}: parent must be a joint name or None; got {self.parent!r}")
        pivot = _vector(self.pivot, f"joint {self.name!r} pivot")
        axis = _vector(self.axis, f"joint {self.name!r} axis")
        n = np.linalg.norm(axis)
        if not n > 1e-12:
            raise BlendrigError(f"joint {self.name!r} axis must not be zero; got {axis.tolist()}")
        try:
            knots = tuple(float(x) for x in self.knots)
            degrees = tuple(float(x) for x in self.degrees)
        except (TypeError, ValueError):
            raise BlendrigError(f"joint {self.name!r}: knots and degrees must be numbers; got "
                                f"{self.knots!r:.60}, {self.degrees!r:.60}") from None
        if len(knots) < 2 or len(degrees) != len(knots):
            raise BlendrigError(f"joint {self.name!r}: knots and degrees must be two or more numbers, as many "
                                f"of each; got {len(knots)} knots and {len(degrees)} degrees")
        if not (np.isfinite(knots).all() and np.isfinite(degrees).all()) or np.any(np.diff(knots) <= 0):
            raise BlendrigError(f"joint {self.name!r}: knots must be finite and increasing and degrees finite; "
                                f"got knots {list(knots)}, degrees {list(degrees)}")
        if np.max(np.abs(degrees)) > 360.0:  # degrees in radians' place, or a slip of the keyboard
            raise BlendrigError(f"joint {self.name!r}: degrees must be within ±360 (a turn); got "
                                f"{max(degrees, key=abs):g}")
        if abs(n - 1.0) > 1e-12:  # a unit axis stays bit for bit (files round-trip exactly)
            axis = axis / n
        for key, value in (("pivot", pivot), ("axis", axis)):
            value.flags.writeable = False
            s(key, value)
        s("knots", knots)
        s("degrees", degrees)

    @property
    def degrees_per_unit(self) -> float | None:
        """The slope when the schedule is one straight line through 0 at weight 0, else None."""
        k, d = np.array(self.knots), np.array(self.degrees)
        slope = (d[-1] - d[0]) / (k[-1] - k[0])
        return float(slope) if np.allclose(d, slope * k, atol=1e-9) else None

    def angle(self, x) -> np.ndarray:
        """The angle (radians) at slider values ``x`` (any shape)."""
        return np.radians(_piecewise(np.asarray(x, np.float64), np.array(self.knots), np.array(self.degrees))[0])

    def slope(self, x) -> np.ndarray:
        """dθ/dx (radians per unit weight) at ``x``: the slope of the segment the value lies in."""
        return np.radians(_piecewise(np.asarray(x, np.float64), np.array(self.knots), np.array(self.degrees))[1])

    def as_dict(self) -> dict:
        """The JSON form rig files store (pivot and axis in the rig's space)."""
        out = {"name": self.name, "target": self.target, "pivot": self.pivot.tolist(),
               "axis": self.axis.tolist(), "knots": list(self.knots), "degrees": list(self.degrees)}
        if self.parent is not None:
            out["parent"] = self.parent
        return out

    @classmethod
    def from_dict(cls, d) -> "Joint":
        if isinstance(d, Joint):
            return d
        if not isinstance(d, dict):
            raise BlendrigError(f"a joint must be a mapping; got {type(d).__name__}")
        keys = {"name", "target", "pivot", "axis", "knots", "degrees", "parent"}
        unknown = sorted(map(str, set(d) - keys))
        missing = sorted({"name", "target", "pivot", "axis"} - set(d))
        if unknown or missing:
            raise BlendrigError(f"a joint's keys are {', '.join(sorted(keys))}; "
                                f"unknown {unknown or 'none'}, missing {missing or 'none'}")
        return cls(d["name"], d["target"], d["pivot"], d["axis"], tuple(d.get("knots", (0.0, 1.0))),
                   tuple(d.get("degrees", (0.0, 20.0))), d.get("parent"))

    def replaced(self, **changes) -> "Joint":
        kw = {k: getattr(self, k) for k in ("name", "target", "pivot", "axis", "knots", "degrees", "parent")}
        kw.update(changes)
        return Joint(**kw)


def _piecewise(x: np.ndarray, knots: np.ndarray, values: np.ndarray):
    """Value and slope of the piecewise-linear schedule at x (the end segments extended)."""
    seg = np.clip(np.searchsorted(knots, x, side="right"), 1, len(knots) - 1)
    lo, hi = knots[seg - 1], knots[seg]
    slope = (values[seg] - values[seg - 1]) / (hi - lo)
    return values[seg - 1] + slope * (x - lo), slope


@dataclass(frozen=True, eq=False)
class Skin:
    """The driven joints of a hybrid rig and each vertex's weight on them.

    Attributes
    ----------
    joints : tuple of Joint
        Parents before children; names unique.
    weights : (V, J) array
        Vertex v's linear-blend-skinning weight on joint j, in [0, 1], summing to at most 1 per
        vertex (the rest stays with the bind pose).
    """

    joints: tuple[Joint, ...]
    weights: np.ndarray

    def __post_init__(self) -> None:
        joints = tuple(Joint.from_dict(j) for j in self.joints)
        if not joints:
            raise BlendrigError("a Skin needs at least one joint")
        names = [j.name for j in joints]
        if len(set(names)) != len(names):
            raise BlendrigError(f"skin joint names must be unique; got {names}")
        for i, j in enumerate(joints):
            if j.parent is not None and j.parent not in names[:i]:
                raise BlendrigError(f"joint {j.name!r}: parent {j.parent!r} must be a joint listed before it "
                                    f"(joints: {', '.join(names)})")
        w = as_array(self.weights, "skin weights", (None, len(joints)), copy=True)
        if w.size and (w.min() < 0 or w.max() > 1 or w.sum(axis=1).max() > 1 + 1e-6):
            raise BlendrigError(f"skin weights must be in [0, 1] and sum to at most 1 per vertex; got values "
                                f"{w.min():.3g}..{w.max():.3g}, largest sum {w.sum(axis=1).max():.6g}")
        w.flags.writeable = False
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "weights", w)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def checked(self, targets, V: int) -> "Skin":
        """The skin, checked against a rig of ``V`` vertices and these target names."""
        if self.weights.shape[0] != V:
            raise ShapeError(f"skin weights must have shape (V, J) = ({V}, {len(self.joints)}); got {self.weights.shape}")
        unknown = [f"{j.name}: {j.target}" for j in self.joints if j.target not in targets]
        if unknown:
            raise BlendrigError(f"skin joints are driven by unknown targets ({', '.join(unknown)})")
        return self

    def as_dict(self) -> dict:
        return {"joints": [j.as_dict() for j in self.joints]}

    def replaced(self, *, joints=None, weights=None) -> "Skin":
        return Skin(self.joints if joints is None else joints, self.weights if weights is None else weights)


def rotation_matrices(axis: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rodrigues: (..., 3, 3) rotations by ``theta`` (...,) radians about unit ``axis`` (3,)."""
    a = np.asarray(axis, np.float64)
    c, s = np.cos(theta)[..., None, None], np.sin(theta)[..., None, None]
    cross = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return c * np.eye(3) + s * cross + (1.0 - c) * np.outer(a, a)


def joint_angles(skin: Skin, names, muted, weights: np.ndarray) -> np.ndarray:
    """(T, J) angles in radians of the joints at slider weights (T, K)."""
    idx = [list(names).index(j.target) for j in skin.joints]
    live = ~np.asarray(muted, bool)[idx]
    x = weights[:, idx] * live
    return np.stack([j.angle(x[:, i]) for i, j in enumerate(skin.joints)], axis=1)


def joint_motions(skin: Skin, theta: np.ndarray):
    """Each joint's motion from the bind pose at angles (T, J): rotation R (T, J, 3, 3) and
    translation t (T, J, 3), ``A_j(x) = R_j x + t_j``, the parents' motion included."""
    T, J = theta.shape
    R = np.empty((T, J, 3, 3))
    t = np.empty((T, J, 3))
    pos = {j.name: i for i, j in enumerate(skin.joints)}
    for i, j in enumerate(skin.joints):
        Ri = rotation_matrices(j.axis, theta[:, i])
        ti = j.pivot - Ri @ j.pivot                       # a turn about the pivot
        if j.parent is None:
            R[:, i], t[:, i] = Ri, ti
        else:
            p = pos[j.parent]
            R[:, i] = R[:, p] @ Ri
            t[:, i] = np.einsum("tab,tb->ta", R[:, p], ti) + t[:, p]
    return R, t


def apply_skin(skin: Skin, q: np.ndarray, R: np.ndarray, t: np.ndarray, vertex_ids=None) -> np.ndarray:
    """Linear blend skinning of bind-pose points ``q`` (T, n, 3) (in place; returned):
    ``f = q + Σ_j s_j (A_j q − q)``. ``vertex_ids`` (n,) picks the skin weights' rows when the
    points are some of the rig's vertices."""
    s = skin.weights if vertex_ids is None else skin.weights[vertex_ids]
    moved = np.flatnonzero(s.any(axis=1))
    if moved.size == 0:
        return q
    qm = q[:, moved]                                        # (T, m, 3)
    sm = s[moved]                                           # (m, J)
    posed = np.einsum("tjab,tmb->tjma", R, qm) + t[:, :, None, :]   # (T, J, m, 3)
    q[:, moved] = qm + np.einsum("mj,tjma->tma", sm, posed - qm[:, None])
    return q


def unskin(skin: Skin, names, muted, weights, frames) -> np.ndarray:
    """The bind-pose faces (T, V, 3) of posed faces ``frames`` (T, V, 3) at slider ``weights``
    (T, K) over target ``names``: skinning moves each vertex by an affine map of its bind-pose
    position, ``f = M_v q + c_v`` with ``M_v = I + Σ_j s_vj (R_j − I)`` and ``c_v = Σ_j s_vj t_j``,
    undone here (what a fit of the blendshapes to captured faces of a hybrid rig sees). NaN frames
    stay NaN; a map that cannot be inverted (a vertex's blended rotations cancel) is an error."""
    if not isinstance(skin, Skin):
        raise BlendrigError(f"skin must be a Skin; got {type(skin).__name__}")
    names = tuple(names)
    W = as_array(weights, "weights", (None, len(names)), finite=False)
    F = as_array(frames, "frames", (W.shape[0], skin.weights.shape[0], 3), finite=False, copy=True)
    R, t = joint_motions(skin, joint_angles(skin, names, muted, W))
    moved = np.flatnonzero(skin.weights.any(axis=1))
    if moved.size == 0:
        return F
    s = skin.weights[moved]                                             # (m, J)
    eye = np.eye(3)
    for k in range(F.shape[0]):
        M = eye + np.einsum("mj,jab->mab", s, R[k] - eye)               # (m, 3, 3)
        c = s @ t[k]                                                    # (m, 3)
        det = np.linalg.det(M)
        if np.any(np.abs(det) < 1e-12):
            v = int(moved[np.argmin(np.abs(det))])
            raise BlendrigError(f"frame {k}: the skinning of vertex {v} cannot be undone (its joints' "
                                "blended rotations cancel)")
        F[k, moved] = np.linalg.solve(M, (F[k, moved] - c)[..., None])[..., 0]
    return F


def skin_jacobian(skin: Skin, names, muted, weights: np.ndarray, q: np.ndarray, dq: np.ndarray,
                  vertex_ids=None) -> tuple[np.ndarray, np.ndarray]:
    """The skinned points and their derivative with respect to the slider weights.

    Parameters
    ----------
    weights : (T, K) slider weights
    q : (T, n, 3) bind-pose (blendshape) points
    dq : (T, n, 3, K) their derivative ∂q/∂w
    vertex_ids : (n,) int, optional
        Which of the rig's vertices the points are (default all).

    Returns
    -------
    f : (T, n, 3) posed points
    J : (T, n, 3, K) ∂f/∂w: the skin's linear part carries ∂q/∂w, and each joint's angle adds
        ``s_vj · a'_i × (A_j q_v − c'_i)`` through every joint i on j's chain (a'_i, c'_i: joint
        i's axis and pivot moved by its parent) times dθ_i/dw of i's driving target.
    """
    names = list(names)
    T = weights.shape[0]
    theta = joint_angles(skin, names, muted, weights)
    R, t = joint_motions(skin, theta)
    s = skin.weights if vertex_ids is None else skin.weights[vertex_ids]
    pos = {j.name: i for i, j in enumerate(skin.joints)}
    f = q.copy()
    Jac = dq.copy()
    moved = np.flatnonzero(s.any(axis=1))
    if moved.size == 0:
        return f, Jac
    qm, sm, dqm = q[:, moved], s[moved], dq[:, moved]
    posed = np.einsum("tjab,tmb->tjma", R, qm) + t[:, :, None, :]          # A_j q, (T, J, m, 3)
    f[:, moved] = qm + np.einsum("mj,tjma->tma", sm, posed - qm[:, None])
    # linear part: (1 − Σ s) I + Σ s_j R_j applied to ∂q/∂w
    lin = (1.0 - sm.sum(axis=1))[None, :, None, None] * dqm + np.einsum(
        "mj,tjab,tmbk->tmak", sm, R, dqm)
    # the angles: joint i moves every joint j on whose chain it lies
    for i, ji in enumerate(skin.joints):
        k = names.index(ji.target)
        if np.asarray(muted, bool)[k]:
            continue
        dtheta = ji.slope(weights[:, k])                                 # (T,)
        if ji.parent is None:
            a, c = np.broadcast_to(ji.axis, (T, 3)), np.broadcast_to(ji.pivot, (T, 3))
        else:
            p = pos[ji.parent]
            a = np.einsum("tab,b->ta", R[:, p], ji.axis)
            c = np.einsum("tab,b->ta", R[:, p], ji.pivot) + t[:, p]
        chain = [jj for jj, other in enumerate(skin.joints) if _on_chain(skin, pos, other, ji.name)]
        acc = np.zeros_like(qm)
        for jj in chain:
            arm = posed[:, jj] - c[:, None, :]
            acc += sm[None, :, jj, None] * np.cross(a[:, None, :], arm)
        lin[..., k] += acc * dtheta[:, None, None]
    Jac[:, moved] = lin
    return f, Jac


def _on_chain(skin: Skin, pos: dict, joint: Joint, ancestor: str) -> bool:
    """Whether ``ancestor`` is ``joint`` or one of its parents."""
    while joint is not None:
        if joint.name == ancestor:
            return True
        joint = skin.joints[pos[joint.parent]] if joint.parent is not None else None
    return False
