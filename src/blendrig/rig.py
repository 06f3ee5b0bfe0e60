"""The blendshape rig: a neutral mesh plus K named targets in delta form.

A face is ``f = b0 + sum_k w_k d_k`` (paper 001 eq. 2, the delta form), extended by

* in-betweens: extra shapes at intermediate weights of one target, interpolated piecewise
  linearly between the neutral, the in-betweens and the full target (paper 001 §3.2);
* combination (corrective) shapes, added with weight ``w_i * w_j * ...`` or ``min(w_i, w_j, ...)``
  (paper 001 §3.3), optionally with their own in-betweens along that driving value;
* pose-space correctives: deltas keyed at poses in weight space, interpolated by radial basis
  functions (paper 001 §6.2–6.3; :class:`PoseCorrective`, math in :mod:`blendrig.rbf`);
* per-target slider limits, mute flags and optional per-vertex masks;
* optionally a skin: joints whose rotation a target's weight drives, posed by linear blend
  skinning after the blendshapes (a hybrid rig, paper 001 §3.4; :mod:`blendrig.skinning`).

The rig is immutable: arrays are read-only and every edit returns a new rig. Derived matrices
(the stacked basis used by :func:`blendrig.evaluate`, solver factorizations) are cached on the
instance on first use.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .validate import as_array, check_choice
from .errors import BlendrigError, ShapeError
from .skinning import Skin

__all__ = ["Rig", "Part", "Inbetween", "Combination", "Driver", "PoseCorrective", "COMBINATION_METHODS",
           "UNITS"]

COMBINATION_METHODS = ("product", "min")
#: Length of one unit in metres, for the units a rig may declare.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
# Derived matrices of one kind (the first item of a cache key) kept per rig at most: a solver
# called with many distinct confidence vectors or vertex sets keeps only the latest ones.
CACHE_PER_KIND = 8


def _freeze(arr: np.ndarray) -> np.ndarray:
    """A read-only view of the rig's own copy ``arr``, frozen too: numpy lets ``flags`` make an
    array writeable again when it owns its data or its base is writeable, not otherwise."""
    if arr.base is not None:  # e.g. np.tile's result is a view of a writeable array
        arr = arr.copy()
    arr.flags.writeable = False
    view = arr.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True)
class Part:
    """One mesh of a multi-mesh rig: its vertex range and face range in the shared arrays."""

    name: str
    vertex_start: int
    vertex_stop: int
    face_start: int
    face_stop: int

    @property
    def vertices(self) -> slice:
        return slice(self.vertex_start, self.vertex_stop)

    @property
    def faces(self) -> slice:
        return slice(self.face_start, self.face_stop)


@dataclass(frozen=True, eq=False)
class Inbetween:
    """The shape of ``target`` at slider value ``weight``, as a delta from the neutral (V,3)."""

    target: str
    weight: float
    delta: np.ndarray

    @property
    def name(self) -> str:
        return f"{self.target}@{self.weight:.2f}"


@dataclass(frozen=True, eq=False)
class Combination:
    """A corrective delta (V,3) added with weight prod(w_members) or min(w_members).

    ``inbetweens``: the combination's own in-betweens along its driving value s (the product or
    the minimum), ``((s_1, delta_1), ...)`` with 0 < s_i, s_i != 1: piecewise-linear in s through
    the knots {0, s_i, 1} exactly like a target's in-betweens (paper 001 §3.3, the remedy for
    the correction's late ramp-up along the diagonal).
    """

    members: tuple[str, ...]
    delta: np.ndarray
    method: str = "product"
    inbetweens: tuple[tuple[float, np.ndarray], ...] = ()

    @property
    def name(self) -> str:
        return "*".join(self.members)

    def inbetween_name(self, weight: float) -> str:
        return f"{self.name}@{weight:.2f}"


@dataclass(frozen=True, eq=False)
class PoseCorrective:
    """A pose-space corrective (paper 001 §6.2–6.3): deltas keyed at poses of some driver
    weights, interpolated by a radial basis function (exact at the keys).

    Parameters
    ----------
    name : str
        Unique among the rig's correctives (its terms are named ``name#0``, ``name#1``, ...).
    drivers : tuple of str
        The targets whose weights span this corrective's pose space (d of them).
    poses : (P, d) array
        The keyed poses (driver weights); distinct. Key the neutral (all zeros) with a zero delta
        so the rest face stays the rest face (:meth:`Rig.with_corrective` does).
    deltas : (P, V, 3) array
        The corrective delta at each pose (added on top of the blendshape face there).
    kernel : str
        One of :data:`blendrig.rbf.KERNELS` (default gaussian).
    width : float
        The kernel's width ε in weight units (> 0).
    polynomial : bool or None
        With the affine term a_0 + Σ a_i x_i; None: the kernel's default (see :mod:`blendrig.rbf`).
    terms : tuple of int or None
        The poses that are linear terms of the rig (their delta weighted by their cardinal
        function); None: those with a nonzero delta. Explicit when a part of a rig is cut out
        (:meth:`Rig.subset`), so every part has the same terms.
    """

    name: str
    drivers: tuple[str, ...]
    poses: np.ndarray
    deltas: np.ndarray
    kernel: str = "gaussian"
    width: float = 1.0
    polynomial: bool | None = None
    terms: tuple[int, ...] | None = None

    @property
    def affine(self) -> bool:
        from .rbf import uses_affine

        return uses_affine(self.kernel, self.polynomial)

    @property
    def sculpted(self) -> np.ndarray:
        """Indices of the poses with a nonzero delta: its linear terms (the neutral's and the
        anchors' zero deltas add none)."""
        if self.terms is not None:
            return np.asarray(self.terms, dtype=np.int64)
        keep = getattr(self, "_sculpted", None)
        if keep is None:
            keep = np.flatnonzero(np.any(np.asarray(self.deltas).reshape(len(self.deltas), -1) != 0, axis=1))
            object.__setattr__(self, "_sculpted", keep)
        return keep

    @property
    def n_terms(self) -> int:
        """Its linear terms: one per sculpted pose (the pose's delta, weighted by its cardinal
        function, :mod:`blendrig.rbf`)."""
        return len(self.sculpted)

    def term_names(self) -> tuple[str, ...]:
        """``name#p`` for each sculpted pose p (its index in ``poses``)."""
        return tuple(f"{self.name}#{i}" for i in self.sculpted)


@dataclass(frozen=True)
class Driver:
    """How an added target's slider follows the others (targets that no device channel drives,
    e.g. those added by personalization's augmentation)::

        w = bias + Σ_k linear_k w_k + Σ_(a, b) c_ab w_a w_b

    clipped to the driven target's slider limits.

    Attributes
    ----------
    bias : float
    linear : tuple of (target name, coefficient)
    products : tuple of (target a, target b, coefficient)
    score : float or None
        How well it predicts where that was measured (R² of the driven weight against the
        solved one on frames it was not fitted on); None when unknown.
    """

    bias: float = 0.0
    linear: tuple[tuple[str, float], ...] = ()
    products: tuple[tuple[str, str, float], ...] = ()
    score: float | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "bias", float(self.bias))
            object.__setattr__(self, "linear", tuple((str(n), float(c)) for n, c in self.linear))
            object.__setattr__(self, "products",
                               tuple((str(a), str(b), float(c)) for a, b, c in self.products))
            if self.score is not None:
                object.__setattr__(self, "score", float(self.score))
        except (TypeError, ValueError) as exc:
            raise BlendrigError(f"a Driver needs a number bias, (name, coefficient) linear terms and "
                                f"(name, name, coefficient) products; got {exc}") from None
        values = [self.bias] + [c for _, c in self.linear] + [c for *_, c in self.products]
        if not np.isfinite(values).all():
            raise BlendrigError("driver coefficients must be finite")

    @property
    def inputs(self) -> tuple[str, ...]:
        """The targets this driver reads, in first-use order."""
        seen: dict[str, None] = {}
        for n, _ in self.linear:
            seen.setdefault(n)
        for a, b, _ in self.products:
            seen.setdefault(a)
            seen.setdefault(b)
        return tuple(seen)

    def renamed(self, new) -> "Driver":
        return Driver(self.bias, tuple((new(n), c) for n, c in self.linear),
                      tuple((new(a), new(b), c) for a, b, c in self.products), self.score)

    def without(self, names) -> "Driver":
        """The driver with the terms reading ``names`` removed (those targets read as 0; its
        score no longer applies)."""
        gone = set(names)
        if not gone.intersection(self.inputs):
            return self
        return Driver(self.bias, tuple((n, c) for n, c in self.linear if n not in gone),
                      tuple(t for t in self.products if not gone.intersection(t[:2])))

    def as_dict(self) -> dict:
        """The JSON form written into rig files: {bias, linear: {name: c}, pairs: [[a, b, c]]}
        (and r2: the score, when known)."""
        out = {"bias": self.bias, "linear": dict(self.linear),
               "pairs": [[a, b, c] for a, b, c in self.products]}
        if self.score is not None:
            out["r2"] = self.score
        return out

    @classmethod
    def from_dict(cls, d) -> "Driver":
        if isinstance(d, Driver):
            return d
        if not isinstance(d, Mapping):
            raise BlendrigError(f"a driver must be a mapping with bias, linear and pairs; got {type(d).__name__}")
        unknown = sorted(map(str, set(d) - {"bias", "linear", "pairs", "r2"}))
        if unknown:  # a misspelt key ("products") would silently drop the driver's terms
            raise BlendrigError(f"a driver's keys are bias, linear, pairs and r2; got {', '.join(unknown)}")
        linear = d.get("linear") or {}
        items = linear.items() if isinstance(linear, Mapping) else linear
        return cls(d.get("bias", 0.0), tuple(items), tuple(tuple(t) for t in d.get("pairs") or ()),
                   d.get("r2"))


class _Cache(dict):
    """The rig's cache of derived matrices: a dict that keeps at most ``CACHE_PER_KIND`` entries
    per kind (the first item of a tuple key), dropping the least recently stored or read."""

    def __getitem__(self, key):
        value = super().__getitem__(key)
        if isinstance(key, tuple):  # most recently used goes last
            super().__delitem__(key)
            super().__setitem__(key, value)
        return value

    def __setitem__(self, key, value) -> None:
        if key in self:
            super().__delitem__(key)
        super().__setitem__(key, value)
        if isinstance(key, tuple):
            same = [k for k in self if isinstance(k, tuple) and k[0] == key[0]]
            for old in same[:-CACHE_PER_KIND]:
                super().__delitem__(old)


@dataclass(frozen=True, eq=False)
class Rig:
    """A blendshape rig.

    Parameters
    ----------
    neutral : (V, 3) array
        The rest face b0.
    deltas : (K, V, 3) array
        Target deltas d_k = b_k - b0.
    names : tuple of K str
        Unique target names.
    faces : (M, 3) int array
        Triangles, indices into the one vertex array over all parts.
    uvs : (M, 3, 2) array, optional
        Texture coordinates per face corner.
    parts : tuple of Part, optional
        The meshes that share the weights; default one part covering everything.
    limits : (K, 2) array, optional
        Slider minimum and maximum per target; default [0, 1].
    muted : (K,) bool array, optional
        A muted target contributes nothing.
    masks : tuple of K (V,) arrays or None, optional
        Per-vertex multipliers of each target's delta (like a Blender vertex group).
    inbetweens, combinations : tuples of Inbetween / Combination
    correctives : tuple of PoseCorrective, optional
        Pose-space (RBF) correctives, evaluated after every other term.
    default_weights : (K,) array, optional
        The weights a viewer shows by default (glTF mesh weights).
    units : str, optional
        "cm", "m", ... when known.
    polygon_ids : (M,) int array, optional
        The source polygon of each triangle, so writers can restore quads.
    drivers : mapping of target name to Driver, optional
        Targets whose slider follows the others (added targets; see :class:`Driver` and
        :meth:`drive`). Kept consistent by every edit (renaming, removing, reordering).
    flags : mapping of target name to tuple of str, optional
        Facts about targets, e.g. {"aug_1": ("augmented",)}.
    metadata : mapping, optional
        Other JSON-serializable facts about the rig (e.g. ``rigid_vertices``).
    skin : Skin, optional
        Joints whose rotation a target drives, with per-vertex skin weights: a hybrid rig (paper
        001 §3.4, e.g. a jaw turned by jawOpen), posed by linear blend skinning after the
        blendshapes (:mod:`blendrig.skinning`).
    """

    neutral: np.ndarray
    deltas: np.ndarray
    names: tuple[str, ...]
    faces: np.ndarray
    uvs: np.ndarray | None = None
    parts: tuple[Part, ...] = ()
    limits: np.ndarray | None = None
    muted: np.ndarray | None = None
    masks: tuple[np.ndarray | None, ...] | None = None
    inbetweens: tuple[Inbetween, ...] = ()
    combinations: tuple[Combination, ...] = ()
    default_weights: np.ndarray | None = None
    units: str | None = None
    polygon_ids: np.ndarray | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)
    drivers: Mapping[str, Driver] = field(default_factory=dict)
    flags: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    correctives: tuple[PoseCorrective, ...] = ()
    skin: "Skin | None" = None

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        s = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass setter
        neutral = as_array(self.neutral, "neutral", (None, 3), copy=True)
        V = neutral.shape[0]
        if V == 0:
            raise ShapeError("neutral must have at least one vertex; got shape (0, 3)")
        if isinstance(self.names, str):
            raise BlendrigError(f"names must be a sequence of target names, not one str ({self.names!r}); "
                                "wrap it in a list")
        names = tuple(str(n) for n in self.names)
        K = len(names)
        deltas = np.asarray(self.deltas, dtype=np.float64) if K else np.zeros((0, V, 3))
        if deltas.ndim != 3 or deltas.shape[1:] != (V, 3) or deltas.shape[0] != K:
            raise ShapeError(
                f"deltas must have shape (K, V, 3) with K={K} from names and V={V} from neutral; "
                f"got {deltas.shape}"
            )
        deltas = as_array(deltas, "deltas", (K, V, 3), copy=True)
        if len(set(names)) != K:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise BlendrigError(f"names must be unique; repeated: {', '.join(dup)}")
        faces = np.array(self.faces, dtype=np.int64, copy=True)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ShapeError(f"faces must have shape (M, 3); got {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= V):
            raise ShapeError(
                f"faces must index vertices 0..{V - 1}; got values {faces.min()}..{faces.max()}"
            )
        M = faces.shape[0]
        uvs = None if self.uvs is None else as_array(self.uvs, "uvs", (M, 3, 2), copy=True)
        parts = tuple(self.parts) or (Part("mesh", 0, V, 0, M),)
        self._check_parts(parts, V, M)
        limits = (
            np.tile([0.0, 1.0], (K, 1))
            if self.limits is None
            else as_array(self.limits, "limits", (K, 2), copy=True)
        )
        if K and np.any(limits[:, 0] > limits[:, 1]):
            bad = [names[i] for i in np.flatnonzero(limits[:, 0] > limits[:, 1])]
            raise BlendrigError(f"limits must have min <= max; not so for {', '.join(bad[:5])}")
        muted = np.zeros(K, bool) if self.muted is None else np.array(self.muted, dtype=bool)
        if muted.shape != (K,):
            raise ShapeError(f"muted must have shape ({K},); got {muted.shape}")
        masks = self._check_masks(self.masks, K, V)
        dw = (
            np.zeros(K)
            if self.default_weights is None
            else as_array(self.default_weights, "default_weights", (K,), copy=True)
        )
        known = set(names)
        inb = tuple(self._check_inbetween(b, known, V) for b in self.inbetweens)
        keys = [(b.target, round(b.weight, 6)) for b in inb]
        if len(set(keys)) != len(keys):
            raise BlendrigError("inbetweens must not repeat a (target, weight) pair")
        comb = tuple(self._check_combination(c, known, V) for c in self.combinations)
        if len({c.members for c in comb}) != len(comb):
            raise BlendrigError("combinations must not repeat a member set")
        pcs = tuple(self._check_corrective(c, known, V) for c in self.correctives)
        if len({c.name for c in pcs}) != len(pcs):
            raise BlendrigError("correctives must have unique names")
        poly = None
        if self.polygon_ids is not None:
            poly = np.array(self.polygon_ids, dtype=np.int64)
            if poly.shape != (M,):
                raise ShapeError(f"polygon_ids must have shape ({M},); got {poly.shape}")
        for key, value in [
            ("neutral", neutral), ("deltas", deltas), ("faces", faces), ("uvs", uvs),
            ("limits", limits), ("muted", muted), ("default_weights", dw), ("polygon_ids", poly),
        ]:
            s(key, None if value is None else _freeze(value))
        s("names", names)
        s("parts", parts)
        s("masks", masks)
        s("inbetweens", inb)
        s("combinations", comb)
        s("correctives", pcs)
        meta = dict(self.metadata)
        # files written before drivers and flags were fields kept them in the metadata
        drivers = {**dict(meta.pop("drivers", None) or {}), **dict(self.drivers)}
        flags = {**dict(meta.pop("flags", None) or {}), **dict(self.flags)}
        s("metadata", MappingProxyType(meta))
        s("drivers", MappingProxyType(self._check_drivers(drivers, known)))
        s("flags", MappingProxyType(self._check_flags(flags, known)))
        if self.skin is not None:
            if not isinstance(self.skin, Skin):
                raise BlendrigError(f"skin must be a blendrig.skinning.Skin or None; got {type(self.skin).__name__}")
            self.skin.checked(known, V)
        s("_cache", _Cache())

    @staticmethod
    def _check_parts(parts, V, M) -> None:
        vstop = fstop = 0
        for p in parts:
            if not isinstance(p, Part):
                raise BlendrigError(f"parts must be Part objects; got {type(p).__name__}")
            if p.vertex_start != vstop or p.face_start != fstop or p.vertex_stop < p.vertex_start:
                raise BlendrigError(
                    f"parts must tile the vertex and face arrays in order; part {p.name!r} has "
                    f"vertices {p.vertex_start}:{p.vertex_stop}, faces {p.face_start}:{p.face_stop}"
                )
            vstop, fstop = p.vertex_stop, p.face_stop
        if vstop != V or fstop != M:
            raise BlendrigError(f"parts cover {vstop} vertices and {fstop} faces; the rig has {V} and {M}")

    @staticmethod
    def _check_drivers(drivers: dict, known: set) -> dict:
        out = {}
        for name, d in drivers.items():
            name = str(name)
            if name not in known:
                raise BlendrigError(f"drivers: {name!r} is not a target of the rig")
            try:
                d = Driver.from_dict(d)
            except BlendrigError as exc:
                raise BlendrigError(f"the driver of {name!r}: {exc}") from None
            unknown = [n for n in d.inputs if n not in known]
            if unknown:
                raise BlendrigError(f"the driver of {name!r} reads unknown targets {unknown[:5]}")
            if name in d.inputs:
                raise BlendrigError(f"the driver of {name!r} must not read {name!r} itself")
            out[name] = d
        return out

    @staticmethod
    def _check_flags(flags: dict, known: set) -> dict:
        out = {}
        for name, f in flags.items():
            name = str(name)
            if name not in known:
                raise BlendrigError(f"flags: {name!r} is not a target of the rig")
            if isinstance(f, str):
                raise BlendrigError(f"flags of {name!r} must be a sequence of str, not one str")
            tags = tuple(sorted({str(x) for x in f}))
            if tags:
                out[name] = tags
        return out

    @staticmethod
    def _check_masks(masks, K, V):
        if masks is None:
            return (None,) * K
        masks = tuple(masks)
        if len(masks) != K:
            raise ShapeError(f"masks must have one entry per target ({K}); got {len(masks)}")
        return tuple(
            None if m is None else _freeze(as_array(m, f"masks[{i}]", (V,), copy=True))
            for i, m in enumerate(masks)
        )

    @staticmethod
    def _check_inbetween(b, known, V) -> Inbetween:
        if b.target not in known:
            raise BlendrigError(f"in-between refers to unknown target {b.target!r}")
        w = float(b.weight)
        if not np.isfinite(w) or w in (0.0, 1.0):
            raise BlendrigError(f"in-between weight of {b.target!r} must be finite, not 0 or 1; got {w}")
        delta = _freeze(as_array(b.delta, f"in-between {b.target}@{w:g} delta", (V, 3), copy=True))
        return Inbetween(b.target, w, delta)

    @staticmethod
    def _check_combination(c, known, V) -> Combination:
        members = tuple(str(m) for m in c.members)
        if len(members) < 2 or len(set(members)) != len(members):
            raise BlendrigError(f"a combination needs two or more distinct members; got {members}")
        unknown = [m for m in members if m not in known]
        if unknown:
            raise BlendrigError(f"combination {'*'.join(members)} refers to unknown targets {unknown}")
        check_choice(c.method, "combination method", COMBINATION_METHODS)
        delta = _freeze(as_array(c.delta, f"combination {'*'.join(members)} delta", (V, 3), copy=True))
        inb, seen = [], set()
        for item in tuple(getattr(c, "inbetweens", ()) or ()):
            try:
                w, d = item
                w = float(w)
            except (TypeError, ValueError):
                raise BlendrigError(f"combination {'*'.join(members)} in-betweens must be (weight, delta) "
                                    f"pairs; got {type(item).__name__}") from None
            if not np.isfinite(w) or w <= 0.0 or w == 1.0:
                raise BlendrigError(f"in-between weight of combination {'*'.join(members)} must be finite, "
                                    f"> 0 and not 1; got {w}")
            if round(w, 6) in seen:
                raise BlendrigError(f"combination {'*'.join(members)} repeats an in-between at {w:g}")
            seen.add(round(w, 6))
            inb.append((w, _freeze(as_array(d, f"combination {'*'.join(members)}@{w:g} delta", (V, 3),
                                            copy=True))))
        return Combination(members, delta, c.method, tuple(inb))

    @staticmethod
    def _check_corrective(c, known, V) -> PoseCorrective:
        from .rbf import KERNELS

        if not isinstance(c, PoseCorrective):
            raise BlendrigError(f"correctives must be PoseCorrective objects; got {type(c).__name__}")
        name = str(c.name)
        if not name:
            raise BlendrigError("a pose corrective needs a non-empty name")
        if isinstance(c.drivers, str):
            raise BlendrigError(f"corrective {name!r}: drivers must be a sequence of target names, not one str")
        drivers = tuple(str(m) for m in c.drivers)
        if not drivers or len(set(drivers)) != len(drivers):
            raise BlendrigError(f"corrective {name!r} needs one or more distinct drivers; got {drivers}")
        unknown = [m for m in drivers if m not in known]
        if unknown:
            raise BlendrigError(f"corrective {name!r} refers to unknown targets {unknown}")
        poses = as_array(c.poses, f"corrective {name!r} poses", (None, len(drivers)), copy=True)
        P = poses.shape[0]
        if P == 0:
            raise BlendrigError(f"corrective {name!r} needs at least one keyed pose")
        if len({tuple(np.round(p, 9)) for p in poses}) != P:
            raise BlendrigError(f"corrective {name!r} keys the same pose twice")
        deltas = as_array(c.deltas, f"corrective {name!r} deltas", (P, V, 3), copy=True)
        check_choice(c.kernel, f"corrective {name!r} kernel", KERNELS)
        try:
            width = float(c.width)
        except (TypeError, ValueError):
            raise BlendrigError(f"corrective {name!r} width must be a number > 0; got {c.width!r}") from None
        if not np.isfinite(width) or width <= 0:
            raise BlendrigError(f"corrective {name!r} width must be a finite number > 0; got {width}")
        poly = None if c.polynomial is None else bool(c.polynomial)
        terms = None
        if c.terms is not None:
            try:
                terms = tuple(int(t) for t in c.terms)
            except (TypeError, ValueError):
                raise BlendrigError(f"corrective {name!r} terms must be pose indices; got {c.terms!r}") from None
            if list(terms) != sorted(set(terms)) or (terms and not 0 <= terms[0] <= terms[-1] < P):
                raise BlendrigError(f"corrective {name!r} terms must be increasing pose indices in 0..{P - 1}; "
                                    f"got {list(terms)[:8]}")
        out = PoseCorrective(name, drivers, _freeze(poses), _freeze(deltas), c.kernel, width, poly, terms)
        from .rbf import rbf_matrix

        A = rbf_matrix(poses, c.kernel, width, out.affine)  # P is small: refuse a singular one now
        cond = np.linalg.cond(A)
        if not np.isfinite(cond) or cond > 1e12:
            hint = (" (the affine term needs poses that do not lie on one hyperplane: key the neutral and "
                    "each driver alone)" if out.affine else " (poses too close for the width)")
            raise BlendrigError(f"corrective {name!r}: the RBF system of its poses is singular (condition "
                                f"{cond:.3g}) with kernel {c.kernel}, width {width:g}{hint}")
        return out

    # ------------------------------------------------------------------ sizes and views
    @property
    def K(self) -> int:
        return len(self.names)

    @property
    def V(self) -> int:
        return self.neutral.shape[0]

    @property
    def M(self) -> int:
        return self.faces.shape[0]

    @property
    def cache(self) -> dict:
        """Per-instance cache of derived matrices (shared by evaluate and the solvers)."""
        return self._cache  # type: ignore[attr-defined]

    def index(self, name: str) -> int:
        """Position of target ``name``; a BlendrigError lists close names when it is unknown."""
        try:
            return self.names.index(name)
        except ValueError:
            import difflib

            close = difflib.get_close_matches(name, self.names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise BlendrigError(f"unknown target {name!r} (the rig has {self.K} targets){hint}") from None

    def part(self, name: str) -> "Rig":
        """The part ``name`` as a rig of its own (its vertices, faces and everything per target)."""
        for p in self.parts:
            if p.name == name:
                return self.subset(np.arange(p.vertex_start, p.vertex_stop))
        raise BlendrigError(f"unknown part {name!r}; parts are {', '.join(p.name for p in self.parts)}")

    def subset(self, vertex_ids) -> "Rig":
        """The rig restricted to some vertices: the faces among them, and every per-vertex array
        (deltas, masks, in-betweens, combinations and their in-betweens, pose correctives' deltas,
        UVs of kept faces) cut to match.

        ``vertex_ids`` are sorted and deduplicated (the new vertex order is the old one). Parts
        keep the vertices they had (parts left empty are dropped); ``metadata["rigid_vertices"]``
        is renumbered (ids outside the subset dropped). Names, limits, mutes, drivers and flags
        stay as they are.
        """
        from .validate import vertex_ids as check_ids

        ids = np.unique(check_ids(vertex_ids, "vertex_ids", self.V))
        new = np.full(self.V, -1, np.int64)
        new[ids] = np.arange(len(ids))
        keep = np.all(new[self.faces] >= 0, axis=1)
        faces = new[self.faces[keep]]
        parts, v0, f0 = [], 0, 0
        for p in self.parts:
            nv = int(np.count_nonzero(new[p.vertices] >= 0))
            nf = int(np.count_nonzero(keep[p.faces]))
            if nv:
                parts.append(Part(p.name, v0, v0 + nv, f0, f0 + nf))
            v0, f0 = v0 + nv, f0 + nf
        meta = dict(self.metadata)
        if "rigid_vertices" in meta:
            rv = new[np.asarray(meta["rigid_vertices"], np.int64)]
            meta["rigid_vertices"] = [int(v) for v in rv[rv >= 0]]
        return self.replace(
            neutral=self.neutral[ids], deltas=self.deltas[:, ids], faces=faces,
            uvs=None if self.uvs is None else self.uvs[keep], parts=tuple(parts),
            masks=tuple(None if m is None else m[ids] for m in self.masks),
            inbetweens=tuple(Inbetween(b.target, b.weight, b.delta[ids]) for b in self.inbetweens),
            combinations=tuple(Combination(c.members, c.delta[ids], c.method,
                                           tuple((w, d[ids]) for w, d in c.inbetweens))
                               for c in self.combinations),
            correctives=tuple(dataclasses.replace(c, deltas=c.deltas[:, ids], terms=tuple(map(int, c.sculpted)))
                              for c in self.correctives),
            polygon_ids=None if self.polygon_ids is None else self.polygon_ids[keep], metadata=meta,
            skin=None if self.skin is None else self.skin.replaced(weights=self.skin.weights[ids]),
        )

    def scaled(self, factor: float, *, units: str | None = None) -> "Rig":
        """Every position and delta multiplied by ``factor`` (``units`` records the new units)."""
        f = float(factor)
        if not np.isfinite(f) or f <= 0:
            raise BlendrigError(f"factor must be a finite number > 0; got {factor!r}")
        return self.replace(
            neutral=self.neutral * f, deltas=self.deltas * f,
            inbetweens=tuple(Inbetween(b.target, b.weight, b.delta * f) for b in self.inbetweens),
            combinations=tuple(Combination(c.members, c.delta * f, c.method,
                                           tuple((w, d * f) for w, d in c.inbetweens))
                               for c in self.combinations),
            correctives=tuple(dataclasses.replace(c, deltas=c.deltas * f) for c in self.correctives),
            units=self.units if units is None else units,
            skin=None if self.skin is None else self.skin.replaced(
                joints=tuple(j.replaced(pivot=j.pivot * f) for j in self.skin.joints)),
        )

    def in_units(self, units: str) -> "Rig":
        """The rig converted to ``units`` ("m", "cm" or "mm"); its own units must be known."""
        check_choice(units, "units", tuple(UNITS))
        if self.units == units:
            return self
        if self.units not in UNITS:
            raise BlendrigError(f"the rig's units are {self.units or 'unknown'}; set them first "
                                f"(rig.replace(units=...)) to convert to {units}")
        return self.scaled(UNITS[self.units] / UNITS[units], units=units)

    # ------------------------------------------------------------------ whole-face form
    @classmethod
    def from_shapes(cls, neutral, shapes, names: Sequence[str], faces, **kwargs) -> "Rig":
        """Build a rig from whole-face targets b_k (K,V,3): d_k = b_k - b0 (paper 001 eq. 6)."""
        neutral = as_array(neutral, "neutral", (None, 3))
        shapes = as_array(shapes, "shapes", (len(names), neutral.shape[0], 3))
        return cls(neutral, shapes - neutral[None], tuple(names), faces, **kwargs)

    @property
    def shapes(self) -> np.ndarray:
        """The whole-face targets b_k = b0 + d_k, (K,V,3)."""
        return self.deltas + self.neutral[None]

    # ------------------------------------------------------------------ edits (new rigs)
    def replace(self, **changes) -> "Rig":
        """A copy with fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def with_target(self, name: str, delta, *, limits=None, mask=None, index: int | None = None) -> "Rig":
        """Add target ``name`` (or replace its delta when it exists) and return the new rig.

        ``limits`` default to [0, 1] for a new target and stay as they were for a replaced one;
        likewise ``mask`` (None keeps an existing target's mask).
        """
        delta = as_array(delta, f"delta of {name!r}", (self.V, 3))
        if name in self.names:
            i = self.index(name)
            deltas = np.array(self.deltas)
            deltas[i] = delta
            masks = list(self.masks)
            if mask is not None:
                masks[i] = mask
            lims = np.array(self.limits)
            if limits is not None:
                lims[i] = as_array(limits, "limits", (2,))
            return self.replace(deltas=deltas, masks=tuple(masks), limits=lims)
        limits = (0.0, 1.0) if limits is None else as_array(limits, "limits", (2,))
        at = self.K if index is None else int(index)
        if not 0 <= at <= self.K:
            raise BlendrigError(f"index must be in 0..{self.K}; got {index}")
        ins = lambda arr, v: np.insert(np.asarray(arr), at, v, axis=0)  # noqa: E731
        masks = list(self.masks)
        masks.insert(at, mask)
        return self.replace(
            deltas=ins(self.deltas, delta), names=self.names[:at] + (name,) + self.names[at:],
            limits=ins(self.limits, limits), muted=ins(self.muted, False),
            default_weights=ins(self.default_weights, 0.0), masks=tuple(masks),
        )

    def without_targets(self, names: Iterable[str]) -> "Rig":
        """Remove targets (with their in-betweens and the combinations and pose correctives that
        use them)."""
        drop = {self.names[self.index(n)] for n in names}
        keep = [i for i, n in enumerate(self.names) if n not in drop]
        if keep == list(range(self.K)):
            return self
        # one replace(): the in-betweens and combinations of dropped targets must go together
        # with the targets, or validation sees references to unknown names
        return self._take(
            keep,
            inbetweens=tuple(b for b in self.inbetweens if b.target not in drop),
            combinations=tuple(c for c in self.combinations if not drop.intersection(c.members)),
            correctives=tuple(c for c in self.correctives if not drop.intersection(c.drivers)),
            drivers={n: d.without(drop) for n, d in self.drivers.items() if n not in drop},
            flags={n: f for n, f in self.flags.items() if n not in drop},
            skin=self._skin_without(drop),
        )

    def _skin_without(self, drop) -> "Skin | None":
        """The skin less the joints driven by ``drop`` (and their children), or None when none
        is left; their vertices stay in the bind pose."""
        if self.skin is None:
            return None
        gone: set[str] = set()
        for j in self.skin.joints:  # parents come first
            if j.target in drop or j.parent in gone:
                gone.add(j.name)
        keep = [i for i, j in enumerate(self.skin.joints) if j.name not in gone]
        if not keep:
            return None
        return Skin(tuple(self.skin.joints[i] for i in keep), self.skin.weights[:, keep])

    def with_skin(self, skin: "Skin | None") -> "Rig":
        """The rig with ``skin`` (None removes it)."""
        return self.replace(skin=skin)

    def reordered(self, names: Sequence[str]) -> "Rig":
        """The same targets in a new order; ``names`` must be a permutation of the rig's names."""
        if sorted(names) != sorted(self.names):
            raise BlendrigError("reordered() needs a permutation of the rig's target names")
        return self._take([self.index(n) for n in names])

    def _take(self, idx: list[int], **changes) -> "Rig":
        idx_arr = np.asarray(idx, dtype=np.int64)
        return self.replace(
            deltas=self.deltas[idx_arr] if idx else np.zeros((0, self.V, 3)),
            names=tuple(self.names[i] for i in idx), limits=self.limits[idx_arr].reshape(-1, 2),
            muted=self.muted[idx_arr], default_weights=self.default_weights[idx_arr],
            masks=tuple(self.masks[i] for i in idx), **changes,
        )

    def renamed(self, mapping: Mapping[str, str]) -> "Rig":
        """Rename targets (and the in-betweens and combinations that refer to them)."""
        for old in mapping:
            self.index(old)
        new = lambda n: mapping.get(n, n)  # noqa: E731
        return self.replace(
            names=tuple(new(n) for n in self.names),
            inbetweens=tuple(Inbetween(new(b.target), b.weight, b.delta) for b in self.inbetweens),
            combinations=tuple(Combination(tuple(map(new, c.members)), c.delta, c.method, c.inbetweens)
                               for c in self.combinations),
            correctives=tuple(dataclasses.replace(c, drivers=tuple(map(new, c.drivers)))
                              for c in self.correctives),
            drivers={new(n): d.renamed(new) for n, d in self.drivers.items()},
            flags={new(n): f for n, f in self.flags.items()},
            skin=None if self.skin is None else self.skin.replaced(
                joints=tuple(j.replaced(target=new(j.target)) for j in self.skin.joints)),
        )

    def with_limits(self, name: str, low: float, high: float) -> "Rig":
        limits = np.array(self.limits)
        limits[self.index(name)] = (low, high)
        return self.replace(limits=limits)

    def with_muted(self, name: str, muted: bool = True) -> "Rig":
        flags = np.array(self.muted)
        flags[self.index(name)] = muted
        return self.replace(muted=flags)

    def with_mask(self, name: str, mask) -> "Rig":
        masks = list(self.masks)
        masks[self.index(name)] = None if mask is None else as_array(mask, "mask", (self.V,))
        return self.replace(masks=tuple(masks))

    def with_inbetween(self, target: str, weight: float, delta) -> "Rig":
        """Add (or replace) the in-between of ``target`` at ``weight``; ``delta`` is shape − neutral."""
        self.index(target)
        kept = tuple(b for b in self.inbetweens if not (b.target == target and np.isclose(b.weight, weight)))
        return self.replace(inbetweens=kept + (Inbetween(target, float(weight), delta),))

    def with_combination(self, members: Sequence[str], delta, method: str = "product") -> "Rig":
        """Add (or replace) the corrective shape of ``members``."""
        members = tuple(members)
        kept = tuple(c for c in self.combinations if set(c.members) != set(members))
        return self.replace(combinations=kept + (Combination(members, delta, method),))

    def with_combination_inbetween(self, members: Sequence[str], weight: float, delta) -> "Rig":
        """Add (or replace) the in-between of the combination of ``members`` at driving value
        ``weight`` (the product or min of the members); ``delta`` is the corrective there."""
        members = tuple(members)
        for c in self.combinations:
            if set(c.members) == set(members):
                kept = tuple((w, d) for w, d in c.inbetweens if not np.isclose(w, weight))
                new = Combination(c.members, c.delta, c.method, kept + ((float(weight), delta),))
                return self.replace(combinations=tuple(new if x is c else x for x in self.combinations))
        raise BlendrigError(f"the rig has no combination of {'*'.join(members)}; add it first "
                            "(with_combination)")

    def with_corrective(self, name: str, pose: Mapping[str, float], delta, *, kernel: str | None = None,
                        width: float | None = None, polynomial: bool | None = None,
                        anchors: bool = True) -> "Rig":
        """Key the pose-space corrective ``name`` at ``pose`` ({target: weight}) with ``delta``
        (V,3): the correction wanted there on top of the rig's face.

        A new corrective is driven by the pose's targets and keyed at the neutral with a zero
        delta, and (``anchors``) at each driver alone at its pose value with a zero delta, so
        the rest face and each primary target stay as sculpted. Keying an existing corrective
        again adds (or replaces) a pose; its drivers must include the pose's targets (a driver
        left out of ``pose`` is 0). ``kernel``/``width``/``polynomial`` set or change its RBF
        (defaults for a new one: gaussian, width 1, the kernel's polynomial default).
        """
        if not isinstance(pose, Mapping) or not pose:
            raise BlendrigError(f"pose must be a non-empty mapping of target name to weight; got {pose!r}")
        for n in pose:
            self.index(n)
        vals = {str(n): float(v) for n, v in pose.items()}
        if not all(np.isfinite(list(vals.values()))):
            raise BlendrigError(f"pose weights must be finite; got {vals}")
        delta = as_array(delta, f"delta of corrective {name!r}", (self.V, 3))
        old = next((c for c in self.correctives if c.name == name), None)
        if old is None:
            drivers = tuple(vals)
            poses = [np.zeros(len(drivers))]
            deltas = [np.zeros((self.V, 3))]
            if anchors and len(drivers) > 1:
                for i, n in enumerate(drivers):
                    if vals[n] != 0.0:
                        p = np.zeros(len(drivers))
                        p[i] = vals[n]
                        poses.append(p)
                        deltas.append(np.zeros((self.V, 3)))
            kernel, width = kernel or "gaussian", 1.0 if width is None else width
        else:
            drivers = old.drivers
            missing = [n for n in vals if n not in drivers]
            if missing:
                raise BlendrigError(f"corrective {name!r} is driven by {', '.join(drivers)}; the pose names "
                                    f"{', '.join(missing)}")
            poses, deltas = list(old.poses), list(old.deltas)
            kernel = kernel or old.kernel
            width = old.width if width is None else width
            polynomial = old.polynomial if polynomial is None else polynomial
        p = np.array([vals.get(n, 0.0) for n in drivers])
        hit = [i for i, q in enumerate(poses) if np.allclose(q, p, atol=1e-9)]
        if hit:
            deltas[hit[0]] = delta
        else:
            poses.append(p)
            deltas.append(delta)
        new = PoseCorrective(name, drivers, np.array(poses), np.array(deltas), kernel, width, polynomial)
        if old is None:
            return self.replace(correctives=self.correctives + (new,))
        return self.replace(correctives=tuple(new if c is old else c for c in self.correctives))

    def with_metadata(self, **items) -> "Rig":
        return self.replace(metadata={**self.metadata, **items})

    def target_flags(self, name: str) -> tuple[str, ...]:
        """Flags recorded for target ``name`` (e.g. ("augmented",))."""
        self.index(name)
        return tuple(self.flags.get(name, ()))

    def with_flags(self, name: str, *flags: str) -> "Rig":
        self.index(name)
        return self.replace(flags={**self.flags, name: tuple(self.flags.get(name, ())) + flags})

    def with_driver(self, name: str, driver: "Driver | Mapping | None") -> "Rig":
        """Set (or with None remove) the driver of target ``name``."""
        self.index(name)
        drivers = dict(self.drivers)
        if driver is None:
            drivers.pop(name, None)
        else:
            drivers[name] = Driver.from_dict(driver)
        return self.replace(drivers=drivers)

    def drive(self, weights, *, only=None) -> np.ndarray:
        """``weights`` (T, K) or (K,) with the driven targets' columns set by their drivers
        (clipped to their limits); ``only`` limits that to some driven targets (names)."""
        w = np.array(as_array(weights, "weights", (None,) * np.ndim(weights)), dtype=np.float64)
        if w.ndim not in (1, 2) or w.shape[-1] != self.K:
            raise ShapeError(f"weights must have shape (K,) or (T, K) with K={self.K}; got {w.shape}")
        single = w.ndim == 1
        W = w[None] if single else w
        todo = self.drivers if only is None else {n: self.drivers[n] for n in only if n in self.drivers}
        inputs = W.copy()  # drivers read the given weights, never each other's output
        for name, d in todo.items():
            col = np.full(len(W), d.bias)
            for n, c in d.linear:
                col += c * inputs[:, self.index(n)]
            for a, b, c in d.products:
                col += c * inputs[:, self.index(a)] * inputs[:, self.index(b)]
            i = self.index(name)
            W[:, i] = np.clip(col, self.limits[i, 0], self.limits[i, 1])
        return W[0] if single else W

    def metadata_document(self) -> dict:
        """The rig's metadata with its drivers and flags, as the JSON object rig files store
        (readers hand it back to ``Rig(metadata=...)``, which restores the typed fields)."""
        out = dict(self.metadata)
        if self.drivers:
            out["drivers"] = {n: d.as_dict() for n, d in self.drivers.items()}
        if self.flags:
            out["flags"] = {n: list(f) for n, f in self.flags.items()}
        return out
