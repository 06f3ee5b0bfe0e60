"""Facts about the ICT-FaceKit light face model that the experiments rely on (from its
README and ``vertex_indices.json`` in ``../shared/data/ict-facekit``)."""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError
from ..rig import Part, Rig

__all__ = ["ICT_FACE_VERTICES", "ASYMMETRIC_POSES", "face_region"]

ICT_FACE_VERTICES = 9409  # ICT-FaceKit README: geometry #0 "Face" is vertices [0:9408]
# One-sided poses for the retargeting check (ICT/_L _R names; missing ones are skipped).
ASYMMETRIC_POSES = (
    {"eyeBlink_L": 1.0}, {"eyeBlink_R": 1.0}, {"mouthSmile_L": 1.0}, {"mouthSmile_R": 1.0},
    {"mouthSmile_L": 1.0, "eyeSquint_L": 0.6}, {"browOuterUp_R": 1.0}, {"mouthFrown_L": 1.0},
    {"eyeBlink_L": 1.0, "mouthSmile_L": 0.7},
)


def face_region(rig: Rig, n: int = ICT_FACE_VERTICES) -> Rig:
    """The first ``n`` vertices of a rig and the triangles among them (ICT's face region), as
    one part named "face" (:meth:`blendrig.Rig.subset`: masks, in-betweens and combinations
    are cut to match)."""
    if not 0 < n <= rig.V:
        raise BlendrigError(f"n must be in 1..{rig.V}; got {n}")
    sub = rig.subset(np.arange(n))
    return sub.replace(parts=(Part("face", 0, sub.V, 0, sub.M),))
