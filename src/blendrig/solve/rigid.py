"""Similarity alignment (Procrustes): the one home of rigid / similarity fits in blendrig.

Head motion is removed before solving for expression weights by aligning each captured frame to
the rig's neutral on vertices that move only with the skull (paper 001 §5.3, "the rigid
coordinate frame of the skull"; ICT-FaceKit lists 1,487 such vertices). The base-expression
selection of paper 003 measures shape differences with the same machinery (the Procrustes
disparity and the aligned RMS distance below).

Convention: a :class:`Similarity` maps points ``x`` to ``s R x + t``. ``procrustes(source,
target)`` returns the similarity that carries ``source`` onto ``target`` in the least-squares
sense (Umeyama 1991: weighted centroids, SVD of the cross-covariance, the sign of the smallest
singular direction flipped when that is needed for det R = +1, then the scale in closed form).
Everything is batched: a leading (T,) axis on the inputs gives T independent fits computed at
once (one batched 3×3 SVD).
"""

from __future__ import annotations

import numpy as np

from ..validate import as_array, check_choice, vertex_ids as check_ids
from ..errors import BlendrigError, ShapeError
from ..transform import Similarity, rotation_angle

__all__ = ["Similarity", "procrustes", "align_frames", "procrustes_disparity", "aligned_rms",
           "rotation_angle", "rigid_vertices", "rigid_set", "ROBUST"]

ROBUST = ("trimmed", "irls", None)
LOSSES = ("huber", "tukey")
# Tuning constants at 95% efficiency under Gaussian noise, in units of the robust scale.
_HUBER_C = 1.345
_TUKEY_C = 4.685


# ---------------------------------------------------------------------------- the closed form
def _points(value, name: str) -> np.ndarray:
    arr = as_array(value, name, (None,) * np.ndim(value))
    if arr.ndim not in (2, 3) or arr.shape[-1] != 3:
        raise ShapeError(f"{name} must have shape (N, 3) or (T, N, 3); got {arr.shape}")
    return arr


def procrustes(source, target, *, scale: bool = True, weights=None) -> Similarity:
    """The similarity ``x -> s R x + t`` that best carries ``source`` onto ``target``.

    Minimizes ``Σ_i w_i |s R source_i + t − target_i|²`` over proper rotations R (det +1; a
    reflection is never returned), translations t and, when ``scale`` is True, scales s > 0
    (Umeyama's closed form).

    Parameters
    ----------
    source, target : (N, 3) or (T, N, 3) arrays
        Corresponding points; either may carry the batch axis (the other is shared).
    scale : bool
        Fit the scale (similarity) or hold it at 1 (rigid).
    weights : (N,) or (T, N) array, optional
        Non-negative point weights (default all 1); each fit needs a positive total.

    Returns
    -------
    Similarity
        One transform, or a batch of T when either input has a leading T.
    """
    X = _points(source, "source")
    Y = _points(target, "target")
    if X.shape[-2] != Y.shape[-2]:
        raise ShapeError(f"source and target must have the same number of points; got "
                         f"{X.shape} and {Y.shape}")
    if X.ndim == 3 and Y.ndim == 3 and X.shape[0] != Y.shape[0]:
        raise ShapeError(f"source and target must have the same number of frames; got "
                         f"{X.shape[0]} and {Y.shape[0]}")
    single = X.ndim == 2 and Y.ndim == 2
    N = X.shape[-2]
    if N == 0:
        raise ShapeError("procrustes needs at least one point; got 0")
    if weights is None:
        w = np.ones(N)
    else:
        w = as_array(weights, "weights", (None,) * np.ndim(weights))
        if w.shape[-1:] != (N,) or w.ndim not in (1, 2):
            raise ShapeError(f"weights must have shape ({N},) or (T, {N}); got {w.shape}")
        if np.any(w < 0):
            raise BlendrigError("weights must be >= 0")
        single = single and w.ndim == 1
    X3 = X if X.ndim == 3 else X[None]
    Y3 = Y if Y.ndim == 3 else Y[None]
    W = w if w.ndim == 2 else w[None]
    total = W.sum(axis=-1)
    if np.any(total <= 0):
        raise BlendrigError("weights must have a positive sum in every frame")
    Wn = (W / total[:, None])[:, None, :]  # (T or 1, 1, N): weighted sums as batched products
    mx = np.matmul(Wn, X3)[:, 0]
    my = np.matmul(Wn, Y3)[:, 0]
    Xc = X3 - mx[:, None]
    Yc = Y3 - my[:, None]
    # cross-covariance Σ = Σ_i w_i (y_i − ȳ)(x_i − x̄)ᵀ (Umeyama eq. 38)
    S = np.matmul(np.swapaxes(Yc * np.swapaxes(Wn, 1, 2), 1, 2), Xc)
    U, D, Vt = np.linalg.svd(S)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d[d == 0] = 1.0
    E = np.ones(U.shape[:-1])
    E[:, 2] = d  # flip the weakest direction when U Vᵀ would be a reflection (eq. 39)
    R = np.matmul(U * E[:, None, :], Vt)
    if scale:
        var_x = np.matmul(Wn, np.sum(Xc * Xc, axis=-1)[..., None])[:, 0, 0]
        if np.any(var_x <= 0):
            raise BlendrigError("source points must not all coincide when fitting a scale")
        s = np.sum(D * E, axis=-1) / var_x  # eq. 42
    else:
        s = np.ones(R.shape[0])
    t = my - s[:, None] * np.einsum("tij,tj->ti", R, mx)
    if single:
        return Similarity(R[0], t[0], s[0])
    return Similarity(R, t, s)


# ---------------------------------------------------------------------------- disparities
def procrustes_disparity(a, b, *, scale: bool = True) -> np.ndarray:
    """Normalized Procrustes disparity between shapes ``a`` and ``b``, in [0, 1].

    Both shapes are centred and scaled to unit Frobenius norm, ``b`` is rotated (proper
    rotations only; and scaled when ``scale``) onto ``a``, and the sum of squared differences is
    returned — the standard Procrustes distance between shapes, independent of pose and size.

    Parameters
    ----------
    a, b : (N, 3) or (T, N, 3) arrays

    Returns
    -------
    float array, () or (T,)
    """
    A = _points(a, "a")
    B = _points(b, "b")
    if A.shape[-2] != B.shape[-2]:
        raise ShapeError(f"a and b must have the same number of points; got {A.shape} and {B.shape}")
    single = A.ndim == 2 and B.ndim == 2
    A3 = A if A.ndim == 3 else A[None]
    B3 = B if B.ndim == 3 else B[None]
    A3 = A3 - A3.mean(axis=-2, keepdims=True)
    B3 = B3 - B3.mean(axis=-2, keepdims=True)
    na = np.sqrt(np.einsum("tni,tni->t", A3, A3))
    nb = np.sqrt(np.einsum("tni,tni->t", B3, B3))
    if np.any(na == 0) or np.any(nb == 0):
        raise BlendrigError("a shape whose points all coincide has no Procrustes disparity")
    shape = np.broadcast_shapes(A3.shape, B3.shape)
    A3 = np.broadcast_to(A3 / na[:, None, None], shape)
    B3 = np.broadcast_to(B3 / nb[:, None, None], shape)
    diff = procrustes(B3, A3, scale=scale).apply(B3) - A3
    out = np.einsum("tni,tni->t", diff, diff)
    return out[0] if single else out


def aligned_rms(source, target, *, scale: bool = True, weights=None) -> np.ndarray:
    """RMS vertex distance, in ``target``'s units, after the best similarity (or rigid
    motion, ``scale=False``) carries ``source`` onto ``target``.

    ``sqrt(mean_i |T(source_i) − target_i|²)`` with T from :func:`procrustes` (weighted mean
    when ``weights`` are given). Shapes as in :func:`procrustes`; returns () or (T,).
    """
    sim = procrustes(source, target, scale=scale, weights=weights)
    diff = sim.apply(_points(source, "source")) - _points(target, "target")
    d2 = np.sum(diff * diff, axis=-1)
    if weights is None:
        return np.sqrt(d2.mean(axis=-1))
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), d2.shape)
    return np.sqrt(np.sum(w * d2, axis=-1) / np.sum(w, axis=-1))


# ---------------------------------------------------------------------------- the rigid set
# A vertex counts as still when no term moves it by more than this fraction of the rig's largest
# vertex motion; a rig with fewer than MIN_STILL such vertices (a face mask without a skull)
# falls back on its LEAST_FRACTION least-moving vertices (at least MIN_STILL).
STILL_FRACTION = 0.01
MIN_STILL = 8
LEAST_FRACTION = 0.08
# More than this many rigid vertices add time, not accuracy: a spread subset is kept.
MAX_RIGID = 1000


def rigid_vertices(rig, *, still: float = STILL_FRACTION, max_count: int = MAX_RIGID,
                   among=None) -> np.ndarray:
    """The vertices a rig's targets move least: the set head motion is fitted on.

    A vertex's motion is the largest displacement any term gives it (targets, in-betweens,
    combination shapes). Vertices moving at most ``still`` times the rig's largest motion are
    taken; when fewer than 8 are that still (a face mask has no skull), the least-moving 8%
    (at least 8); the robust alignment then discounts what they still move.
    More than ``max_count`` are thinned to a spatially spread subset (farthest-point order on
    the neutral), which keeps the rotation well determined at a fraction of the cost.

    Parameters
    ----------
    rig : Rig
    still : float in [0, 1]
    max_count : int >= 3
    among : (L,) int array, optional
        Choose only among these vertex ids (the markers of a marker solve).

    Returns
    -------
    (N,) int64 array, sorted, N >= 3
        Vertex ids (read-only; cached on the rig).
    """
    from ..evaluate import basis
    from ..rig import Rig

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if not (0.0 <= float(still) <= 1.0):
        raise BlendrigError(f"still must be a fraction in [0, 1]; got {still!r}")
    if int(max_count) != max_count or max_count < 3:
        raise BlendrigError(f"max_count must be an integer >= 3; got {max_count!r}")
    pool = np.arange(rig.V) if among is None else check_ids(among, "among", rig.V, min_count=3)
    key = ("solve.rigid_vertices", float(still), int(max_count), pool.tobytes())
    if key in rig.cache:
        return rig.cache[key]
    B = basis(rig, np.float64)[1:].reshape(-1, rig.V, 3)
    motion = np.sqrt(np.max(np.sum(B * B, axis=2), axis=0, initial=0.0))[pool]
    top = float(motion.max(initial=0.0))
    picked = pool[motion <= still * top]
    if len(picked) < min(MIN_STILL, len(pool)):
        n = min(len(pool), max(MIN_STILL, int(np.ceil(LEAST_FRACTION * len(pool)))))
        picked = pool[np.argsort(motion, kind="stable")[:n]]
    if len(picked) > max_count:
        picked = _spread(np.asarray(rig.neutral, np.float64), picked, int(max_count))
    ids = np.sort(picked).astype(np.int64)
    if len(ids) < 3:
        raise BlendrigError(f"need at least 3 vertices to fit head motion; found {len(ids)}")
    ids.flags.writeable = False
    rig.cache[key] = ids
    return ids


def rigid_set(rig, *, given=None, beside=None, markers=None, rig_name: str = "rig") -> tuple[np.ndarray, str]:
    """The vertex ids head motion is fitted on, and where they came from.

    In order: ``given`` (an ``(ids, label)`` pair the user named), the rig's
    ``metadata["rigid_vertices"]``, ``beside`` (an ``(ids, label)`` pair found beside the rig's
    file, e.g. ICT's vertex_indices.json, or a function giving one or None, called only when
    needed), else :func:`rigid_vertices`. With ``markers`` (a
    marker solve), a set with fewer than 3 of its vertices among the markers is passed over.
    ``rig_name`` names the rig in messages (its file).

    Returns
    -------
    ids : (N,) int64 array
    source : str    a label for the user ("the rig's metadata", the file, ...)
    """
    from ..rig import Rig

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if given is not None:
        ids, label = given  # checked against the rig by the solve that uses them
        return np.asarray(ids, np.int64), str(label)
    pool = None if markers is None else np.asarray(markers, np.int64)

    def usable(ids):
        return pool is None or np.isin(ids, pool).sum() >= 3

    if "rigid_vertices" in rig.metadata:
        ids = check_ids(rig.metadata["rigid_vertices"], f"{rig_name}: metadata rigid_vertices", rig.V,
                        min_count=3)
        if usable(ids):
            return ids, "the rig's metadata"
    if callable(beside):
        beside = beside()  # read only when needed
    if beside is not None:
        ids, label = beside
        ids = np.asarray(ids, np.int64)
        if ids.size and ids.max() < rig.V and usable(ids):
            return ids, str(label)
    ids = rigid_vertices(rig, among=pool)
    return ids, "the vertices the rig's targets move least" + (" (among the markers)" if pool is not None else "")


def _spread(points: np.ndarray, ids: np.ndarray, n: int) -> np.ndarray:
    """``n`` of ``ids`` in farthest-point order (each next one farthest from those taken)."""
    P = points[ids]
    d = np.sum((P - P.mean(axis=0)) ** 2, axis=1)
    take = [int(np.argmax(d))]
    d = np.sum((P - P[take[0]]) ** 2, axis=1)
    for _ in range(n - 1):
        j = int(np.argmax(d))
        take.append(j)
        np.minimum(d, np.sum((P - P[j]) ** 2, axis=1), out=d)
    return ids[np.array(take)]


# ---------------------------------------------------------------------------- robust alignment
def _robust_weights(r: np.ndarray, loss: str, c: float) -> np.ndarray:
    """IRLS weights from residual norms r (T, N): scale by the per-frame MAD (1.4826 MAD is the
    Gaussian sigma), then Huber's min(1, c/u) or Tukey's biweight (1 − (u/c)²)²."""
    med = np.median(r, axis=1, keepdims=True)
    sigma = 1.4826 * np.median(np.abs(r - med), axis=1, keepdims=True)
    # residual norms are ≥ 0 and skewed: fall back on the median itself when the MAD vanishes
    sigma = np.maximum(sigma, 1e-3 * np.maximum(med, 1e-300)) + 1e-300
    u = r / sigma
    if loss == "huber":
        return np.minimum(1.0, c / np.maximum(u, 1e-300))
    return np.where(u < c, (1.0 - (u / c) ** 2) ** 2, 0.0)


def align_frames(frames, reference, *, vertex_ids=None, robust: str | None = "trimmed",
                 scale: bool = True, trim: float = 0.25, loss: str = "tukey",
                 tuning: float | None = None, max_iter: int = 20, tol: float = 1e-10):
    """Remove per-frame head motion: align every frame to ``reference`` on rigid vertices.

    Each frame t is modelled as ``frames[t] ≈ H_t(reference + expression_t)`` with H_t a
    similarity (the head pose and, when ``scale``, a size change). H_t is fitted on the rigid
    vertices (paper 001 §5.3: expressions are solved in "the rigid coordinate frame of the
    skull"), then ``aligned[t] = H_t⁻¹(frames[t])`` is returned with the transforms.

    Expression motion that leaks into the rigid set (a vertex list that reaches the jaw, a
    forehead vertex moving with the brows) would bias a plain least-squares fit; two robust
    variants suppress it:

    * ``"trimmed"`` — trimmed Procrustes: fit, drop the ``trim`` fraction of vertices with the
      largest residuals, refit on the rest; repeat until the kept set stops changing.
    * ``"irls"`` — iteratively reweighted Procrustes with Huber or Tukey weights on residuals
      scaled by the per-frame median absolute deviation.
    * ``None`` — one weighted least-squares fit.

    Parameters
    ----------
    frames : (T, V, 3) or (V, 3) array, or (T, L, 3) / (L, 3) with ``vertex_ids`` of length L
        Captured meshes, or just the rigid vertices' positions.
    reference : (V, 3) array or Rig
        The pose-free shape (a Rig means its neutral).
    vertex_ids : (L,) int array, optional
        Rigid vertex ids into ``reference`` (ICT: ``idx_to_rigid_verts`` of
        ``vertex_indices.json``; or :func:`rigid_vertices`); default every vertex, or the rig's
        ``metadata["rigid_vertices"]`` when ``reference`` is a Rig that has one.
    robust : "trimmed", "irls" or None
    scale : bool
        Fit a scale per frame (similarity) or not (rigid motion).
    trim : float in [0, 0.9]
        Fraction of rigid vertices dropped by ``"trimmed"``.
    loss : "huber" or "tukey"
        Weight function of ``"irls"``.
    tuning : float, optional
        Its constant in robust-sigma units (default 1.345 Huber, 4.685 Tukey).
    max_iter : int
        Robust iterations at most.
    tol : float
        ``"irls"`` stops when no transform parameter moves by more than this (relative).

    Returns
    -------
    aligned : (T, V, 3) array (or the input's shape)
        Frames with the head motion removed: ``H_t⁻¹(frames[t])``.
    transforms : Similarity
        The batch of H_t (reference space → frame space); a single one for (V, 3) input.
        ``np.asarray(transforms)`` gives (T, 4, 4) matrices.

    Examples
    --------
    >>> aligned, H = align_frames(frames, rig.neutral, vertex_ids=rigid_ids)  # doctest: +SKIP
    >>> rotation_angle(H.rotation)          # head rotation per frame, degrees  # doctest: +SKIP
    """
    from ..rig import Rig

    vertices = vertex_ids
    if isinstance(frames, Rig) and not isinstance(reference, Rig):
        frames, reference = reference, frames  # accept (rig, frames) too
    check_choice(robust, "robust", ROBUST)
    check_choice(loss, "loss", LOSSES)
    if not (0.0 <= float(trim) <= 0.9):
        raise BlendrigError(f"trim must be a fraction in [0, 0.9]; got {trim!r}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise BlendrigError(f"max_iter must be a positive integer; got {max_iter!r}")
    if isinstance(reference, Rig):
        if vertices is None and "rigid_vertices" in reference.metadata:
            vertices = reference.metadata["rigid_vertices"]
        ref = np.asarray(reference.neutral, dtype=np.float64)
    else:
        ref = as_array(reference, "reference", (None, 3))
    V = ref.shape[0]
    ids = _rigid_ids(vertices, V)
    F = np.asarray(frames)
    if F.dtype.kind not in "fiu":
        raise ShapeError(f"frames must be a numeric array; got {F.dtype}")
    single = F.ndim == 2
    F = np.asarray(F[None] if single else F, dtype=np.float64)
    L = V if ids is None else len(ids)
    if F.ndim != 3 or F.shape[2] != 3 or F.shape[1] not in (V, L):
        raise ShapeError(f"frames must have shape (T, {V}, 3)" + (f" or (T, {L}, 3)" if L != V else "")
                         + f" to match the reference; got {np.shape(frames)}")
    if not np.isfinite(F).all():
        bad = np.flatnonzero(~np.isfinite(F).all(axis=(1, 2)))
        raise BlendrigError(f"frames contain NaN or inf in {bad.size} frame(s) (first: "
                            f"{', '.join(map(str, bad[:8]))}); drop or fill them before aligning")
    src = ref if ids is None else ref[ids]            # (L, 3) in reference space
    obs = F if (ids is None or F.shape[1] == L) else F[:, ids]  # (T, L, 3) in frame space
    H = _fit(src, obs, robust=robust, scale=scale, trim=float(trim), loss=loss,
             tuning=tuning, max_iter=int(max_iter), tol=tol)
    aligned = H.inverse().apply(F)
    if single:
        return aligned[0], H[0]
    return aligned, H


def _rigid_ids(vertices, V: int) -> np.ndarray | None:
    if vertices is None:
        return None
    return check_ids(vertices, "vertex_ids", V, min_count=3, what="the reference")


def _predict(H: Similarity, src: np.ndarray) -> np.ndarray:
    """``H_t(src)`` for every t, (T, L, 3): one (3T × 3)·(3 × L) product rather than T small
    ones."""
    T = H.rotation.shape[0]
    sR = (H.scale[:, None, None] * H.rotation).reshape(3 * T, 3)
    return (sR @ src.T).reshape(T, 3, -1).transpose(0, 2, 1) + H.translation[:, None, :]


def _fit(src, obs, *, robust, scale, trim, loss, tuning, max_iter, tol) -> Similarity:
    """Batched robust fit of H_t with H_t(src) ≈ obs[t]; src (L, 3), obs (T, L, 3)."""
    T, L = obs.shape[:2]
    H = procrustes(src, obs, scale=scale)
    if robust is None or T == 0:
        return H
    if robust == "trimmed":
        keep = L - int(np.floor(trim * L))
        if keep < 3:
            raise BlendrigError(f"trim={trim} leaves {keep} of {L} rigid vertices; at least 3 are needed")
        if keep == L:
            return H
        R, t, s = np.array(H.rotation), np.array(H.translation), np.array(H.scale)
        kept = np.zeros((T, L), bool)
        act = np.arange(T)
        for _ in range(max_iter):
            # refit only the frames whose kept set changed: the others are settled
            Ha = Similarity(R[act], t[act], s[act])
            r = np.sum((_predict(Ha, src) - obs[act]) ** 2, axis=-1)  # (n, L)
            idx = np.argpartition(r, keep - 1, axis=1)[:, :keep]
            W = np.zeros((act.size, L), bool)
            np.put_along_axis(W, idx, True, axis=1)
            moved = np.any(W != kept[act], axis=1)
            kept[act] = W
            act = act[moved]
            if act.size == 0:
                break
            Hn = procrustes(src, obs[act], scale=scale, weights=kept[act].astype(np.float64))
            R[act], t[act], s[act] = Hn.rotation, Hn.translation, Hn.scale
        return Similarity(R, t, s)
    c = tuning if tuning is not None else (_HUBER_C if loss == "huber" else _TUKEY_C)
    if c <= 0:
        raise BlendrigError(f"tuning must be > 0; got {tuning!r}")
    for _ in range(max_iter):
        r = np.sqrt(np.sum((_predict(H, src) - obs) ** 2, axis=-1))
        W = _robust_weights(r, loss, c)
        # a frame whose weights all vanished (Tukey on a wild frame) keeps plain weights
        dead = W.sum(axis=1) <= 0
        W[dead] = 1.0
        new = procrustes(src, obs, scale=scale, weights=W)
        step = max(np.max(np.abs(new.rotation - H.rotation)),
                   np.max(np.abs(new.scale - H.scale) / H.scale),
                   np.max(np.abs(new.translation - H.translation))
                   / (np.max(np.abs(obs)) + 1e-300))
        H = new
        if step <= tol:
            break
    return H
