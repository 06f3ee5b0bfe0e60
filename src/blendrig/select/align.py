"""Every scan carried onto the neutral once, before base selection (paper 003 §6.2).

Scans of one person never share a pose: each arrives with a few degrees of head rotation and a
few millimetres of offset. A base chosen in its own pose adds that rigid motion to every
expression it helps rebuild, so selection aligns ALL expressions — the bases it will pick
included — to the neutral once, and then works in the neutral's frame.

Two ways (``method``):

* ``"stable"`` (the default) — a rigid motion per scan fitted on the vertices that expressions
  move least. Those are not known before alignment (a scan's raw offset from the neutral is its
  expression plus its pose), so: (1) a trimmed rigid Procrustes on every vertex (the half that
  move most are dropped and the fit repeated; :func:`blendrig.solve.rigid.align_frames`); (2) the
  vertices whose largest motion over the aligned scans is in the lowest ``STABLE_FRACTION`` are
  taken as the stable set; (3) a trimmed rigid Procrustes of every scan on that set. An
  expression then keeps all of its own motion (a jaw drop stays a jaw drop, not a jaw drop
  half-cancelled by a head tilt).
* ``"procrustes"`` (the paper's, :func:`blendrig.solve.rigid.procrustes`) — the one similarity
  (rotation, translation, scale) that best carries the whole scan onto the whole neutral.
  Pose-equivariant and with no parameter, but an expression's own motion tilts and shrinks it
  a little (its centroid and spread are part of what is fitted away).
* ``"none"`` — the scans are used as they are (they must already share the neutral's frame).
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError
from ..solve.rigid import Similarity, align_frames, procrustes
from ..validate import as_array, check_choice

__all__ = ["ALIGN", "STABLE_FRACTION", "align_scans", "face_size"]

ALIGN = ("stable", "procrustes", "none")
# fraction of the vertices (least moving over the aligned scans) the stable fit uses
STABLE_FRACTION = 0.25
# more vertices than this add time, not accuracy, to the first (all-vertex) pass
_FIRST_PASS_MAX = 4000


def face_size(neutral) -> float:
    """The face's size: the diagonal of the neutral's bounding box (mesh units)."""
    X = as_array(neutral, "neutral", (None, 3))
    return float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))


def align_scans(neutral, scans, method: str = "stable"):
    """Carry every scan onto ``neutral`` (see the module docstring).

    Parameters
    ----------
    neutral : (V, 3) array
    scans : (E, V, 3) array
    method : "stable", "procrustes" or "none"

    Returns
    -------
    aligned : (E, V, 3) array      the scans in the neutral's frame
    transforms : Similarity        batch of E: neutral frame -> each scan's own frame
                                   (``transforms.apply(aligned) ≈ scans``)
    """
    check_choice(method, "align", ALIGN)
    X = as_array(neutral, "neutral", (None, 3))
    V = X.shape[0]
    Y = as_array(scans, "scans", (None, V, 3))
    E = Y.shape[0]
    if method == "none" or E == 0:
        return Y.copy(), Similarity.identity(E)
    if method == "procrustes":
        H = procrustes(Y, X)                        # scan -> neutral, whole face, with scale
        return H.apply(Y), H.inverse()
    if V < 12:
        raise BlendrigError(f"align='stable' needs at least 12 vertices; got {V} (use 'procrustes')")
    first = np.arange(V)
    if V > _FIRST_PASS_MAX:  # an even subsample is enough to find the still half
        first = np.unique(np.linspace(0, V - 1, _FIRST_PASS_MAX).astype(np.int64))
    _, H0 = align_frames(Y[:, first], X, vertex_ids=first, robust="trimmed", trim=0.5,
                         scale=False)
    rough = H0.inverse().apply(Y)
    motion = np.sqrt(np.max(np.sum((rough - X) ** 2, axis=2), axis=0))
    n = max(8, int(np.ceil(STABLE_FRACTION * V)))
    stable = np.sort(np.argsort(motion, kind="stable")[:n])
    aligned, H = align_frames(Y, X, vertex_ids=stable, robust="trimmed", trim=0.25, scale=False)
    return aligned, H
