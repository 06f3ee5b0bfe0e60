"""Evaluate a rig: ``f = b0 + sum_k w_k d_k`` plus in-betweens and combination shapes (and, for
a hybrid rig with a ``skin``, its driven joints by linear blend skinning after the blendshapes,
glTF's order: :mod:`blendrig.skinning`).

Every extra shape is a linear term once its *derived weight* is known, so evaluation is

1. ``expand_weights``: slider weights (T,K) -> derived weights (T,K_all) over the base targets,
   the in-betweens and the combinations (in that order, the glTF morph-target order);
2. one matrix product ``[1 | W_all] @ [b0 ; D_all]`` with the neutral folded in (the stacked
   basis is built once per rig and dtype and cached on the rig).

Combinations with in-betweens (001 §3.3) put the same hat functions on the combination's driving
value (product or min), and each pose-space corrective (001 §6.3, :mod:`blendrig.rbf`) adds its
sculpted deltas as terms whose derived weights are the RBF cardinal functions at the pose: all are
still linear terms of one basis, appended after the combinations (:func:`expanded_names`).

Piecewise-linear in-betweens (Maya style, paper 001 §3.2): for a target with in-betweens at
weights x_1 < ... (and the full shape at 1), the knots are {0, x_i, 1} and the shape at slider
value w is the linear interpolation between the two knots around w (extrapolated linearly
beyond the first and last knot). That is a hat-function weight per knot shape, which is what a
plain glTF player needs to play the extra morph targets correctly.

Speed. A batch is one BLAS matrix product writing straight into the output (see
benchmarks/bench_evaluate.py for its limits). A single frame is memory bound: the basis is read
once. When the targets are mostly exact zeros (localized targets) their CSR form is smaller than
the dense basis and is used for single frames and short batches, where reading fewer bytes wins
over BLAS efficiency (``SPARSE_BYTES_RATIO``, measured on the benchmark machine).
"""

from __future__ import annotations

import numpy as np

from .validate import as_array
from .errors import BlendrigError, ShapeError
from .rig import Rig

__all__ = ["evaluate", "expand_weights", "expanded_names", "basis", "linear_basis", "Evaluator", "inbetween_knots",
           "n_terms", "combination_knots", "corrective_table", "is_nonlinear"]

# With sparse="auto" the terms are used in sparse (CSR) form when the CSR arrays (a value and an
# int32 column index per kept entry) take at most this fraction of the dense basis' bytes. All
# or none: on the benchmark machine (2 cores, shared) a split into a dense part and a sparse
# part was slower than either, since it pays for two passes and for the dense product's thread
# hand-off. CSR runs on one thread, which also makes it robust when other jobs hold the cores;
# measured there (bench_evaluate.py, ICT and a 946-target rig), CSR beat the dense product
# below about 0.6 (float64) and 0.8 (float32) of the bytes; sgemv of this shape is slow in
# OpenBLAS 0.3.31, hence the higher float32 threshold.
SPARSE_BYTES_RATIO = {np.dtype(np.float64).str: 0.55, np.dtype(np.float32).str: 0.75}
# Batches of at most this many frames use the sparse part (the memory-bound regime); longer
# batches are arithmetic- or output-bound and take the one dense product.
SPARSE_MAX_FRAMES = 16
_DENSE = object()  # the evaluator decided against the sparse form


def expanded_names(rig: Rig) -> tuple[str, ...]:
    """Names of all linear terms: base targets, in-betweens (``t@0.50``), combinations (``a*b``),
    then the combinations' own in-betweens (``a*b@0.50``) and the pose correctives' coefficient
    shapes (``name#0``, ...; paper 001 §6.3), the last two only when the rig has them."""
    return (rig.names + tuple(b.name for b in rig.inbetweens) + tuple(c.name for c in rig.combinations)
            + tuple(c.inbetween_name(w) for c in rig.combinations for w, _ in c.inbetweens)
            + tuple(n for pc in rig.correctives for n in pc.term_names()))


def n_terms(rig: Rig) -> int:
    """The number of linear terms, ``len(expanded_names(rig))``."""
    return (rig.K + len(rig.inbetweens) + len(rig.combinations)
            + sum(len(c.inbetweens) for c in rig.combinations) + sum(pc.n_terms for pc in rig.correctives))


def is_nonlinear(rig: Rig) -> bool:
    """Whether the face is not linear in the sliders (in-betweens, combinations, correctives)."""
    return bool(rig.inbetweens or rig.combinations or rig.correctives)


def combination_knots(rig: Rig) -> tuple:
    """The in-between schedule of every combination that has in-betweens (paper 001 §3.3): one
    ``(j, knots, terms)`` per such combination ``j``, as :func:`inbetween_knots` but over the
    combination's driving value s (product or min): ``knots`` sorted {0, s_i, 1}, ``terms`` -1
    for the neutral, the combination's own term, or its in-between's term. Cached on the rig."""
    key = "combination_knots"
    if key not in rig.cache:
        table = []
        base = rig.K + len(rig.inbetweens)
        at = base + len(rig.combinations)
        for j, c in enumerate(rig.combinations):
            if not c.inbetweens:
                continue
            knots = np.array([0.0, 1.0] + [w for w, _ in c.inbetweens])
            terms = np.array([-1, base + j] + list(range(at, at + len(c.inbetweens))))
            at += len(c.inbetweens)
            order = np.argsort(knots, kind="stable")
            table.append((j, knots[order], terms[order]))
        rig.cache[key] = tuple(table)
    return rig.cache[key]


def corrective_table(rig: Rig) -> tuple:
    """Per pose corrective: ``(start, driver indices, poses, kernel, width, affine, cardinal,
    deltas)`` with ``start`` its first term in :func:`expanded_names` order, ``cardinal``
    (n_sys, n_terms) the columns of :func:`blendrig.rbf.rbf_cardinal` of its sculpted poses
    (derived weights ``rbf_terms(x) @ cardinal``) and ``deltas`` (n_terms, V, 3) their deltas.
    Cached on the rig."""
    key = "correctives"
    if key not in rig.cache:
        from .rbf import rbf_cardinal

        at = rig.K + len(rig.inbetweens) + len(rig.combinations) + sum(len(c.inbetweens) for c in rig.combinations)
        table = []
        for pc in rig.correctives:
            try:
                card = rbf_cardinal(pc.poses, pc.kernel, pc.width, pc.affine)[:, pc.sculpted]
            except BlendrigError as exc:
                raise BlendrigError(f"corrective {pc.name!r}: {exc}") from None
            idx = np.array([rig.index(m) for m in pc.drivers])
            table.append((at, idx, np.asarray(pc.poses), pc.kernel, pc.width, pc.affine, card,
                          pc.deltas[pc.sculpted]))
            at += pc.n_terms
        rig.cache[key] = tuple(table)
    return rig.cache[key]


def inbetween_knots(rig: Rig) -> tuple:
    """The piecewise-linear in-between schedule of every target that has in-betweens.

    One entry per such target: ``(k, knots, terms)`` with ``k`` the target's index, ``knots``
    the sorted slider values (0 for the neutral, each in-between's weight, 1 for the full
    target) and ``terms`` the linear term shown at each knot (-1: the neutral, a zero shape;
    ``k``: the full target; ``K + j``: in-between j in :func:`expanded_names` order). The one
    table behind :func:`expand_weights`, the solvers' derivatives and the glTF writer's keys.
    Cached on the rig.
    """
    key = "knots"
    if key not in rig.cache:
        by_target: dict[str, list[tuple[float, int]]] = {}
        for j, b in enumerate(rig.inbetweens):
            by_target.setdefault(b.target, []).append((b.weight, rig.K + j))
        table = []
        for target, items in by_target.items():
            k = rig.index(target)
            knots = np.array([0.0, 1.0] + [w for w, _ in items])
            terms = np.array([-1, k] + [t for _, t in items])
            order = np.argsort(knots, kind="stable")
            table.append((k, knots[order], terms[order]))
        rig.cache[key] = tuple(table)
    return rig.cache[key]


def _combination_table(rig: Rig):
    key = "combination_members"
    if key not in rig.cache:
        rig.cache[key] = [(np.array([rig.index(m) for m in c.members]), c.method == "product")
                          for c in rig.combinations]
    return rig.cache[key]


def _prepare_weights(rig: Rig, weights) -> tuple[np.ndarray, bool]:
    if np.iscomplexobj(weights):
        raise ShapeError("weights must be real numbers; got a complex array")
    w = as_array(weights, "weights", (None,) * np.ndim(weights))
    if w.ndim not in (1, 2) or w.shape[-1] != rig.K:
        raise ShapeError(f"weights must have shape (K,) or (T, K) with K={rig.K}; got {w.shape}")
    single = w.ndim == 1
    return (w[None] if single else w), single


def expand_weights(rig: Rig, weights) -> np.ndarray:
    """Derived weights (T, K_all) (or (K_all,)) for every linear term of the rig.

    Parameters
    ----------
    rig : Rig
    weights : (K,) or (T, K) array
        Slider values.

    Returns
    -------
    (K_all,) or (T, K_all) float64 array
        Base targets, then in-betweens, then combinations (the order of :func:`expanded_names`).
        Mute flags zero a target (and its in-betweens and combinations).
    """
    w, single = _prepare_weights(rig, weights)
    n_all = n_terms(rig)
    out = np.empty((w.shape[0], n_all))
    _expand_into(rig, w, out)
    return out[0] if single else out


def _expand_into(rig: Rig, w: np.ndarray, out: np.ndarray) -> None:
    """Write the derived weights of ``w`` (T,K) into ``out`` (T,K_all), any float dtype."""
    K = rig.K
    if rig.muted.any():
        w = w * ~rig.muted
    out[:, :K] = w
    if out.shape[1] == K:
        return
    if out.shape[1] != n_terms(rig):
        raise ShapeError(f"derived weights need {n_terms(rig)} columns; got {out.shape[1]}")
    out[:, K:] = 0.0
    table, combos = inbetween_knots(rig), _combination_table(rig)
    rows = np.arange(w.shape[0])
    for k, knots, terms in table:
        x = w[:, k]
        # the segment [knots[seg-1], knots[seg]] around x; outside the knots the first or last
        # segment is extended, which extrapolates linearly (paper 001 §3.2)
        seg = np.clip(np.searchsorted(knots, x, side="right"), 1, len(knots) - 1)
        lo, hi = knots[seg - 1], knots[seg]
        t = (x - lo) / (hi - lo)
        out[:, k] = 0.0
        for side, coef in ((seg - 1, 1.0 - t), (seg, t)):
            term = terms[side]
            ok = term >= 0
            out[rows[ok], term[ok]] += coef[ok]  # one knot per row and side: no repeated index
    base = K + len(rig.inbetweens)
    driving = {}
    for j, (idx, product) in enumerate(combos):
        # paper 001 §3.3: a corrective's weight is the product (or the minimum) of its members'
        driving[j] = np.prod(w[:, idx], axis=1) if product else np.min(w[:, idx], axis=1)
        out[:, base + j] = driving[j]
    for j, knots, terms in combination_knots(rig):
        # the combination's own in-betweens: its driving value s through the knots {0, s_i, 1}
        x = driving[j]
        seg = np.clip(np.searchsorted(knots, x, side="right"), 1, len(knots) - 1)
        t = (x - knots[seg - 1]) / (knots[seg] - knots[seg - 1])
        out[:, base + j] = 0.0
        for side, coef in ((seg - 1, 1.0 - t), (seg, t)):
            term = terms[side]
            ok = term >= 0
            out[rows[ok], term[ok]] += coef[ok]
    if rig.correctives:
        from .rbf import rbf_terms

        for start, idx, poses, kern, width, affine, card, _ in corrective_table(rig):
            out[:, start:start + card.shape[1]] = rbf_terms(w[:, idx], poses, kern, width, affine) @ card


def basis(rig: Rig, dtype=np.float64) -> np.ndarray:
    """The stacked basis (1 + K_all, 3V): row 0 the neutral, then every term's masked delta.

    Cached on the rig per dtype; read-only.
    """
    dtype = np.dtype(dtype)
    key = ("basis", dtype.str)
    if key not in rig.cache:
        V3 = 3 * rig.V
        n_all = n_terms(rig)
        B = np.empty((1 + n_all, V3), dtype)
        B[0] = rig.neutral.reshape(-1)
        B[1 : 1 + rig.K] = rig.deltas.reshape(rig.K, V3)
        for i, m in enumerate(rig.masks):
            if m is not None:
                B[1 + i].reshape(rig.V, 3)[:] = rig.deltas[i] * m[:, None]
        row = 1 + rig.K
        for b in rig.inbetweens:
            m = rig.masks[rig.index(b.target)]
            B[row] = (b.delta if m is None else b.delta * m[:, None]).reshape(-1)
            row += 1
        for c in rig.combinations:
            B[row] = c.delta.reshape(-1)
            row += 1
        for c in rig.combinations:
            for _, d in c.inbetweens:
                B[row] = d.reshape(-1)
                row += 1
        for entry in corrective_table(rig):
            D = entry[-1]
            B[row:row + D.shape[0]] = D.reshape(D.shape[0], -1)
            row += D.shape[0]
        B.flags.writeable = False
        rig.cache[key] = B
    return rig.cache[key]


def linear_basis(rig: Rig) -> np.ndarray:
    """(3V, K) the rig's B: masked target deltas as columns (muted targets are zero columns);
    the linear part of :func:`evaluate` (no in-betweens, no combinations), a new array.

    Used downward by the analyses (PCA, coherence) and the key reducers of :mod:`.animation`.
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    B = np.array(basis(rig)[1 : 1 + rig.K]).T
    if rig.muted is not None and rig.muted.any():
        B[:, rig.muted] = 0.0
    return B


class Evaluator:
    """Reusable evaluator of one rig in one dtype, with an optional sparse part.

    Parameters
    ----------
    rig : Rig
    dtype : float32 or float64
    sparse : "auto", True or False
        "auto" uses the terms in sparse form when their CSR form (the entries above ``tol`` in
        magnitude) takes at most ``SPARSE_BYTES_RATIO[dtype]`` of the dense bytes; True always;
        False never. The sparse form is used for single frames and batches of up to
        ``SPARSE_MAX_FRAMES`` frames; longer batches take the dense product.
    tol : float
        Entries with ``|value| <= tol`` are dropped from the sparse terms. 0 (the default) drops
        only exact zeros and is lossless; a positive value trades accuracy for speed explicitly
        (it only affects terms kept sparse, so it needs ``sparse`` True or "auto").

    Examples
    --------
    >>> ev = Evaluator(rig, np.float32)            # doctest: +SKIP
    >>> frame = ev(weights[0], out=buffer)         # doctest: +SKIP
    """

    def __init__(self, rig: Rig, dtype=np.float64, *, sparse="auto", tol: float = 0.0):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        self.rig = rig
        try:
            self.dtype = np.dtype(dtype)
        except TypeError:
            raise BlendrigError(f"dtype must be float32 or float64; got {dtype!r}") from None
        if self.dtype not in (np.float32, np.float64):
            raise BlendrigError(f"dtype must be float32 or float64; got {self.dtype}")
        if not (sparse == "auto" or sparse is True or sparse is False):
            raise BlendrigError(f"sparse must be 'auto', True or False; got {sparse!r}")
        try:
            tol = float(tol)
        except (TypeError, ValueError):
            raise BlendrigError(f"tol must be a number >= 0; got {tol!r}") from None
        if not tol >= 0 or not np.isfinite(tol):
            raise BlendrigError(f"tol must be a finite number >= 0; got {tol}")
        self.sparse = sparse
        self.tol = tol
        self.B = basis(rig, self.dtype)
        self.n_terms = self.B.shape[0] - 1
        self._split = None  # the CSR form, built on the first short call (a pass over the basis)

    @property
    def sparse_terms(self) -> np.ndarray:
        """Indices (into :func:`expanded_names`) of the terms used in sparse form."""
        return np.arange(self.n_terms) if self._get_split() is not None else np.zeros(0, np.int64)

    def _get_split(self):
        if self.sparse is False:
            return None
        if self._split is None:
            built = self._build_sparse()
            self._split = _DENSE if built is None else built
        return None if self._split is _DENSE else self._split

    def _build_sparse(self):
        import scipy.sparse as sp

        terms = self.B[1:]
        if terms.size == 0:
            return None
        keep = np.abs(terms) > self.tol
        if self.sparse == "auto":
            csr_bytes = np.count_nonzero(keep) * (self.dtype.itemsize + 4) + 4 * (terms.shape[1] + 1)
            if csr_bytes > SPARSE_BYTES_RATIO[self.dtype.str] * terms.nbytes:
                return None
        # transposed (3V, n_terms) CSR: y = S^T w walks the output once, in order
        ST = sp.csr_matrix(np.ascontiguousarray(np.where(keep, terms, 0).T))
        return ST

    def _check_out(self, out, shape, single):
        want = shape[1:] if single else shape
        if not isinstance(out, np.ndarray):
            raise ShapeError(f"out must be a numpy array of shape {want}; got {type(out).__name__}")
        if out.shape != want or out.dtype != self.dtype or not out.flags.c_contiguous:
            layout = "" if out.flags.c_contiguous else " non-contiguous"
            raise ShapeError(
                f"out must be a C-contiguous {self.dtype} array of shape {want}; "
                f"got {out.dtype} {out.shape}{layout}"
            )
        if not out.flags.writeable:
            raise ShapeError("out must be writeable")

    def __call__(self, weights, out: np.ndarray | None = None) -> np.ndarray:
        """Frames (T,V,3) for weights (T,K), or (V,3) for (K,); written into ``out`` if given."""
        rig = self.rig
        w, single = _prepare_weights(rig, weights)
        T = w.shape[0]
        shape = (T, rig.V, 3)
        if out is None:
            from .validate import check_memory

            check_memory(T * rig.V * 3 * self.dtype.itemsize, f"evaluating {T} frames of {rig.V} vertices")
            out = np.empty(shape[1:] if single else shape, self.dtype)
        else:
            self._check_out(out, shape, single)
        flat = out.reshape(T, 3 * rig.V)
        # [1 | W_all] built directly in the output dtype: the neutral is folded into the product
        W1 = np.empty((T, 1 + self.n_terms), self.dtype)
        W1[:, 0] = 1.0
        _expand_into(rig, w, W1[:, 1:])
        ST = self._get_split() if T <= SPARSE_MAX_FRAMES else None
        if ST is None:
            np.matmul(W1, self.B, out=flat)
        else:
            flat[:] = self.B[0]
            flat += (ST @ W1[:, 1:].T).T
        if rig.skin is not None:
            _skin_frames(rig, w, out.reshape(T, rig.V, 3))
        return out


def _skin_frames(rig: Rig, w: np.ndarray, frames: np.ndarray) -> None:
    """Pose the blendshape frames (T, V, 3) (in place) by the rig's skin: linear blend skinning
    after the morph targets, glTF's order (:mod:`blendrig.skinning`)."""
    from .skinning import apply_skin, joint_angles, joint_motions

    R, t = joint_motions(rig.skin, joint_angles(rig.skin, rig.names, rig.muted, w))
    moved = np.flatnonzero(rig.skin.weights.any(axis=1))
    sub = frames[:, moved].astype(np.float64)
    frames[:, moved] = apply_skin(rig.skin, sub, R, t, vertex_ids=moved)


def evaluate(rig: Rig, weights, out: np.ndarray | None = None, *, dtype=None) -> np.ndarray:
    """Evaluate ``rig`` at ``weights``.

    Parameters
    ----------
    rig : Rig
    weights : (K,) or (T, K) array
        Slider values in the rig's target order (not clamped to the limits).
    out : (V, 3) or (T, V, 3) array, optional
        Reused output (C-contiguous, float32 or float64, writeable); its dtype sets the precision.
        Reusing it across calls saves the page faults of a fresh allocation.
    dtype : float32 or float64, optional
        Output precision when ``out`` is not given (default float64).

    Returns
    -------
    (V, 3) or (T, V, 3) array
        ``out`` itself when given.

    Examples
    --------
    >>> frames = evaluate(rig, np.zeros((10, rig.K)))   # doctest: +SKIP
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if dtype is None:
        dtype = out.dtype if isinstance(out, np.ndarray) else np.float64
    try:
        key = ("evaluator", np.dtype(dtype).str)
    except TypeError:
        raise BlendrigError(f"dtype must be float32 or float64; got {dtype!r}") from None
    if key not in rig.cache:
        rig.cache[key] = Evaluator(rig, dtype)
    return rig.cache[key](weights, out=out)
