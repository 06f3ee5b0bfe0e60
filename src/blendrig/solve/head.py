"""Head motion as the weight solver removes it and reports it.

:func:`head_channels` turns a head pose into animation curves (yaw / pitch / roll in radians,
x / y / z in rig units). ``align_observed`` (private) is ``solve_weights(rigid=...)``'s alignment.

The options of ``solve_weights(rigid=...)`` become one :func:`blendrig.solve.rigid.align_frames`
call: on the rig's rigid vertices (its metadata, else :func:`blendrig.solve.rigid.rigid_vertices`),
a rigid motion unless ``scale`` is asked for, robust (trimmed) by default. Head motion is a
rigid motion: fitting a scale too lets the expression leak into it (a jaw drop reads as a
shrink), which biases both the pose and the weights.
"""

from __future__ import annotations


import numpy as np

from ..errors import BlendrigError
from ..transform import Similarity
from .rigid import align_frames, rigid_vertices

__all__ = ["head_channels", "remove_head_motion", "HEAD_CHANNELS", "DEFAULTS"]

#: Channel names of :func:`head_channels` (Live Link Face's rotation names plus translations).
HEAD_CHANNELS = ("HeadYaw", "HeadPitch", "HeadRoll", "HeadX", "HeadY", "HeadZ")

DEFAULTS = {"scale": False, "robust": "trimmed"}
OPTIONS = {"scale", "robust", "trim", "loss", "tuning", "max_iter", "tol"}


def align_observed(rig, frames: np.ndarray, markers, rigid):
    """``(aligned frames, head pose)`` for ``solve_weights``' ``rigid`` option.

    ``frames`` (T, V or L, 3); ``markers`` the observed vertex ids or None. Frames whose rigid
    vertices hold NaN/inf get a NaN pose and become NaN (the solve skips or rejects them).
    """
    options = dict(DEFAULTS)
    given = dict(rigid) if isinstance(rigid, dict) else {}
    explicit = given.pop("vertex_ids", None)
    unknown = sorted(set(given) - OPTIONS)
    if unknown:
        raise BlendrigError(f"rigid options must be among vertex_ids, {', '.join(sorted(OPTIONS))}; "
                            f"got {', '.join(map(repr, unknown))}")
    options.update(given)
    T, N = frames.shape[:2]
    on_markers = markers is not None and N == len(markers)
    if explicit is not None:
        ids = np.asarray(explicit, dtype=np.int64).ravel()
    elif "rigid_vertices" in rig.metadata:
        ids = np.asarray(rig.metadata["rigid_vertices"], dtype=np.int64).ravel()
    else:
        ids = rigid_vertices(rig, among=markers if on_markers else None)
    reference = rig.neutral
    if on_markers:
        # marker frames: the rigid ids must be markers; they index the marker columns
        pos = {int(v): i for i, v in enumerate(markers)}
        missing = [int(v) for v in ids if int(v) not in pos]
        if missing and explicit is not None:
            raise BlendrigError(f"rigid vertex_ids must be among the markers; not so for "
                                f"{', '.join(map(str, missing[:8]))}")
        kept = np.array([pos[int(v)] for v in ids if int(v) in pos], dtype=np.int64)
        if len(kept) < 3:  # the rig's list barely meets the markers: derive one among them
            kept = np.array([pos[int(v)] for v in rigid_vertices(rig, among=markers)], dtype=np.int64)
        ids, reference = kept, rig.neutral[markers]
    seen = frames[:, ids]
    finite = np.isfinite(seen).all(axis=(1, 2))
    R = np.full((T, 3, 3), np.nan)
    t = np.full((T, 3), np.nan)
    s = np.full(T, np.nan)
    if finite.any():
        _, H = align_frames(seen[finite], reference, vertex_ids=ids, **options)
        R[finite], t[finite], s[finite] = H.rotation, H.translation, H.scale
    pose = Similarity(R, t, s)
    # a frame whose head pose is unknown cannot be solved in the rig's frame: it becomes NaN,
    # which the solve skips
    return remove_head_motion(frames, pose), pose


def remove_head_motion(frames, head_pose: Similarity) -> np.ndarray:
    """``head_pose⁻¹(frames)``: frames (T, N, 3) back in the rig's frame, (T, N, 3) float64.

    NaN in a frame (a marker not seen) stays NaN there; a frame whose pose is NaN becomes NaN.
    """
    if not isinstance(head_pose, Similarity) or not head_pose.batched:
        raise BlendrigError(f"head_pose must be a batched Similarity; got {head_pose!r}")
    F = np.asarray(frames, dtype=np.float64)
    T = len(head_pose)
    if F.ndim != 3 or F.shape[0] != T or F.shape[2] != 3:
        raise BlendrigError(f"frames must have shape ({T}, N, 3) for {T} poses; got {F.shape}")
    R, t, s = head_pose.rotation, head_pose.translation, head_pose.scale
    # x_rig = Rᵀ (x − t) / s, as rows: (x R − t R) / s (one pass less over the frames)
    out = np.matmul(F, R)
    out -= np.matmul(t[:, None, :], R)
    if not np.all(s == 1.0):
        out /= s[:, None, None]
    return out


def head_channels(head_pose: Similarity) -> dict[str, np.ndarray]:
    """A batched head pose as curves: ``HeadYaw``, ``HeadPitch``, ``HeadRoll`` (radians) and
    ``HeadX``, ``HeadY``, ``HeadZ`` (rig units), each (T,), NaN where the pose is NaN.

    The angles follow Live Link's head channels (:mod:`blendrig.animation.rotations`: yaw
    positive to the subject's right, pitch positive looking down, about the rig's axes with y
    up), so a solved pose plays where a Live Link take's would; the translation is the pose's
    ``t``; a fitted scale is not a channel (``head_pose.scale``).
    """
    if not isinstance(head_pose, Similarity) or not head_pose.batched:
        raise BlendrigError(f"head_pose must be a batched Similarity; got {head_pose!r}")
    R, t = head_pose.rotation, head_pose.translation
    from ..animation.rotations import angles_from_matrices

    yaw, pitch, roll = angles_from_matrices(R)  # NaN where the pose is NaN
    values = (yaw, pitch, roll, t[:, 0], t[:, 1], t[:, 2])
    return {name: np.array(v) for name, v in zip(HEAD_CHANNELS, values)}
