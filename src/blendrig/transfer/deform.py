"""Deformation transfer of a whole rig onto a new neutral (paper 001 §8.1, model transfer).

Every source shape (each target, in-between and combination shape, as a whole face) gives one
deformation gradient per triangle; the new character's shapes come from one factored Poisson
system (:class:`~blendrig.transfer.gradients.PoissonSystem`). The result is a full rig: names,
limits, mutes, masks, drivers, flags, in-betweens, combinations and parts carried over.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..rig import Combination, Inbetween, Rig
from ..solve.rigid import procrustes
from ..validate import as_array, progress_callback, vertex_ids
from .gradients import PoissonSystem, flipped, frame_inverses

__all__ = ["transfer_rig", "TransferResult", "source_shapes"]

# shapes per right-hand-side batch: bounds the (V, 3k) arrays (26,719 x 192 doubles: 41 MB on ICT)
CHUNK = 64


@dataclass(frozen=True, eq=False)
class TransferResult:
    """What :func:`transfer_rig` made and what it measured.

    Attributes
    ----------
    rig : Rig
        The new character's rig.
    seconds, seconds_factor : float
        Whole transfer; building and factoring the system (part of ``seconds``).
    flipped_triangles : dict of str to int
        Per transferred shape (targets, ``target@w`` in-betweens, ``a*b`` combinations), the
        triangles that turned over against the new neutral.
    source_flipped : dict of str to int
        The same count on the source rig: a flip that the source has too is the source's. For
        a different topology, the target triangles whose source triangle (the one each copies)
        turns over in the source.
    degenerate_triangles : int
        Target triangles left out of the energy (zero area).
    fixed_vertices : int
        Vertices whose motion was given (pins, rigid parts, vertices on no usable triangle).
    """

    rig: Rig
    seconds: float
    seconds_factor: float
    flipped_triangles: dict = field(default_factory=dict)
    source_flipped: dict = field(default_factory=dict)
    degenerate_triangles: int = 0
    fixed_vertices: int = 0

    @property
    def seconds_per_target(self) -> float:
        n = max(len(self.flipped_triangles), 1)
        return (self.seconds - self.seconds_factor) / n


def source_shapes(rig: Rig) -> tuple[list[str], np.ndarray]:
    """Every shape the rig holds, as whole faces: ``(labels, (S, V, 3) deltas)`` — targets,
    then in-betweens (their own delta), then combinations (members at 1 plus the corrective,
    the face the artist sculpted)."""
    labels = list(rig.names)
    deltas = [rig.deltas]
    if rig.inbetweens:
        labels += [b.name for b in rig.inbetweens]
        deltas.append(np.stack([b.delta for b in rig.inbetweens]))
    if rig.combinations:
        labels += [c.name for c in rig.combinations]
        deltas.append(np.stack([c.delta + sum(rig.deltas[rig.index(m)] for m in c.members)
                                for c in rig.combinations]))
    return labels, np.concatenate(deltas)


def _rigid_motion(P, D):
    """Best rotation R (k, 3, 3) and centroid motion (k, 3) of points P (n, 3) moved by D
    (k, n, 3) (Kabsch: :func:`blendrig.solve.rigid.procrustes` without scale)."""
    Q = P[None] + D
    return procrustes(P, Q, scale=False).rotation, Q.mean(axis=1) - P.mean(axis=0)


def _radius(P) -> float:
    return float(np.sqrt(((P - P.mean(axis=0)) ** 2).sum(axis=1).mean()))


def transfer_rig(source: Rig, neutral, *, faces=None, correspondence=None, pinned=None,
                 rigid=(), progress=None) -> TransferResult:
    """The source rig's deformations on a new neutral.

    Parameters
    ----------
    source : Rig
    neutral : (V', 3) array
        The new character's rest face.
    faces : (M', 3) int array, optional
        The new neutral's triangles; default the source's (same topology, V' = V).
    correspondence : Correspondence, optional
        For a different topology (:func:`blendrig.transfer.register.correspond`): the source
        triangle and the source surface point of each target triangle and vertex.
    pinned : (P,) int array, optional
        Target vertices that do not move in any shape.
    rigid : sequence of (R,) int arrays
        Target vertex groups that move as rigid bodies (an eye, the teeth): each follows the
        best rigid motion of the corresponding source points.
    progress : callable, optional
        ``progress(done, total, message=None)`` over the shapes.

    Returns
    -------
    TransferResult
    """
    t0 = time.perf_counter()
    if not isinstance(source, Rig):
        raise BlendrigError(f"source must be a Rig; got {type(source).__name__}")
    progress = progress_callback(progress)
    same = correspondence is None
    tgt_faces = source.faces if faces is None else np.asarray(faces, dtype=np.int64)
    neutral = as_array(neutral, "neutral", (None, 3))
    if same:
        if faces is not None and (tgt_faces.shape != source.faces.shape
                                  or not np.array_equal(tgt_faces, source.faces)):
            raise BlendrigError(f"the target's faces differ from the source's ({len(tgt_faces)} "
                                f"vs {source.M} triangles): pass a correspondence for a different topology")
        if neutral.shape[0] != source.V:
            raise ShapeError(f"topology mismatch: the source rig has {source.V} vertices, the target "
                             f"neutral {neutral.shape[0]}; give marker pairs for a different topology")
    elif correspondence.n_target_vertices != neutral.shape[0] or correspondence.n_target_faces != len(tgt_faces):
        raise ShapeError(f"the correspondence is for a target of {correspondence.n_target_vertices} vertices "
                         f"and {correspondence.n_target_faces} triangles; this one has {neutral.shape[0]} "
                         f"and {len(tgt_faces)}")
    if source.M == 0:
        raise BlendrigError("the source rig has no faces; deformation transfer needs triangles")
    V = neutral.shape[0]
    pins = np.zeros(0, np.int64) if pinned is None else vertex_ids(pinned, "pinned", V, min_count=0, what="the target")
    groups = [vertex_ids(g, f"rigid[{i}]", V, what="the target") for i, g in enumerate(rigid)]
    fixed = np.unique(np.concatenate([pins, *groups])) if (pins.size or groups) else pins
    system = PoissonSystem(neutral, tgt_faces, fixed)
    labels, deltas = source_shapes(source)
    S = len(labels)
    src_inv, _ = frame_inverses(source.neutral, source.faces)
    # where each target vertex sits on the source (same topology: itself)
    if same:
        src_points = source.neutral
        at_vertex = lambda d: d  # noqa: E731 - source deltas at target vertices
    else:
        correspondence.check_source(source.V, source.M)
        src_points = correspondence.points_on(source.neutral, source.faces)
        at_vertex = lambda d: correspondence.vectors_on(d, source.faces)  # noqa: E731
    out = np.empty((S, V, 3))
    fixed_ids = system.fixed
    pos = {int(v): i for i, v in enumerate(fixed_ids)}
    for start in range(0, S, CHUNK):
        stop = min(start + CHUNK, S)
        d = deltas[start:stop]
        if same:
            rhs = system.rhs_from_shapes(source.neutral, d, src_inv)
        else:
            rhs = system.rhs_from_shapes(source.neutral, d, src_inv, source.faces,
                                         correspondence.triangles, correspondence.rotation)
        ref = at_vertex(d)  # (k, V, 3): the source's motion where each target vertex sits
        fv = np.zeros((stop - start, len(fixed_ids), 3))
        unused = system.unused
        if unused.size:
            # vertices on no usable triangle follow the source where they sit
            fv[:, [pos[int(v)] for v in unused]] = ref[:, unused]
        for g in groups:
            R, move = _rigid_motion(src_points[g], ref[:, g])
            c = neutral[g].mean(axis=0)
            scale = _radius(neutral[g]) / max(_radius(src_points[g]), 1e-300)
            new = np.einsum("kij,nj->kni", R, neutral[g] - c) + c + scale * move[:, None]
            fv[:, [pos[int(v)] for v in g]] = new - neutral[g][None]
        if pins.size:
            fv[:, [pos[int(v)] for v in pins]] = 0.0
        u = system.solve(rhs, fv)
        _place_pieces(system, u, ref, neutral, src_points)
        out[start:stop] = u
        if progress is not None:
            progress(stop, S, None)
    flips = flipped(neutral, out, tgt_faces, system.valid)
    if same:
        src_flips = flipped(source.neutral, deltas, source.faces)
    else:
        # the target triangles whose source triangle turns over in the source itself
        f = source.faces[correspondence.triangles]
        ok = np.ones(len(f), bool)
        src_flips = flipped(source.neutral, deltas, f, ok)
    rig = _assemble(source, neutral, tgt_faces, out, labels, correspondence)
    return TransferResult(
        rig=rig, seconds=time.perf_counter() - t0, seconds_factor=system.seconds_factor,
        flipped_triangles=dict(zip(labels, flips.tolist())),
        source_flipped=dict(zip(labels, src_flips.tolist())),
        degenerate_triangles=int(np.count_nonzero(~system.valid)),
        fixed_vertices=int(len(fixed) + system.unused.size))


def _place_pieces(system: PoissonSystem, u, ref, neutral, src_points) -> None:
    """Shift each piece fixed only by its gauge vertex so that its mean motion is the source's
    mean motion where it sits, scaled by the size ratio (gradients say nothing of where a piece
    goes: without this a moving eyeball would stay put)."""
    import scipy.sparse as sp

    if not system.gauge.size:
        return
    piece = np.full(system.n_components, -1)
    piece[system.label[system.gauge]] = np.arange(system.gauge.size)
    which = piece[system.label]
    ids = np.flatnonzero(which >= 0)
    n = system.gauge.size
    count = np.bincount(which[ids], minlength=n).astype(float)
    # (pieces, V) averaging matrix over the gauged pieces' vertices
    avg = sp.csr_matrix((1.0 / count[which[ids]], (which[ids], ids)), shape=(n, system.V))
    k = u.shape[0]
    flat = lambda a: a.transpose(1, 0, 2).reshape(system.V, 3 * k)  # noqa: E731
    radius = lambda P: np.sqrt(np.maximum(avg @ (P * P).sum(axis=1) - ((avg @ P) ** 2).sum(axis=1), 0))  # noqa: E731
    rs = radius(src_points)
    scale = np.divide(radius(neutral), rs, out=np.ones(n), where=rs > 0)
    want = (avg @ flat(ref)).reshape(n, k, 3) * scale[:, None, None]
    shift = want - (avg @ flat(u)).reshape(n, k, 3)
    u[:, ids] += shift[which[ids]].transpose(1, 0, 2)


def _assemble(source: Rig, neutral, faces, out, labels, correspondence) -> Rig:
    """The new rig from the transferred shapes (order of :func:`source_shapes`)."""
    K = source.K
    deltas = out[:K]
    i = K
    inb = []
    for b in source.inbetweens:
        inb.append(Inbetween(b.target, b.weight, out[i]))
        i += 1
    comb = []
    for c in source.combinations:
        members = sum(deltas[source.index(m)] for m in c.members)
        comb.append(Combination(c.members, out[i] - members, c.method))
        i += 1
    lost = [c.inbetween_name(w) for c in source.combinations for w, _ in c.inbetweens] + \
        [f"pose corrective {c.name}" for c in source.correctives]
    if lost:
        import warnings

        warnings.warn(f"deformation transfer does not carry {', '.join(lost[:5])}"
                      + (f" and {len(lost) - 5} more" if len(lost) > 5 else "")
                      + " (combinations' in-betweens and pose correctives); the new rig has none", stacklevel=3)
    same = correspondence is None
    if same:
        masks = source.masks
        extra = dict(uvs=source.uvs, parts=source.parts, polygon_ids=source.polygon_ids)
        meta = dict(source.metadata)
    else:
        masks = tuple(None if m is None else correspondence.values_on(m[None, :, None], source.faces)[0, :, 0]
                      for m in source.masks)
        extra = {}
        meta = {k: v for k, v in source.metadata.items() if k != "rigid_vertices"}
    meta["transferred_from"] = {"vertices": source.V, "triangles": source.M}
    return Rig(neutral, deltas, source.names, faces, limits=source.limits, muted=source.muted,
               masks=masks, inbetweens=tuple(inb), combinations=tuple(comb),
               default_weights=source.default_weights, units=source.units, metadata=meta,
               drivers=source.drivers, flags=source.flags, **extra)
