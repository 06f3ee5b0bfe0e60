"""The size check every command that writes a face makes: a face under 1 cm or over 10 m across
is a face in other units than the ones assumed (a scan in millimetres read as metres)."""

from __future__ import annotations

import numpy as np

__all__ = ["LARGEST", "PHRASE", "RIG_UNITS_FLAG", "SMALLEST", "face_across", "face_size_warning"]

#: Metres: a face smaller or larger than this is in other units than assumed.
SMALLEST, LARGEST = 0.01, 10.0
#: The words every face-size warning holds (a batch finds its takes' warnings by them).
PHRASE = "a face is 1 cm to 10 m across"
#: How to say a rig file's units, for commands that have no units flag of their own.
RIG_UNITS_FLAG = "the rig's units (blendrig convert RIG FIXED --from-units mm|cm|m)"


def face_across(rig) -> float:
    """The rig's largest extent (bounding box) in metres (a rig of unknown units: as metres)."""
    from ..errors import BlendrigError
    from ..rig import UNITS, Rig

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    ext = float(np.ptp(np.asarray(rig.neutral, dtype=np.float64), axis=0).max()) if rig.V else 0.0
    return ext * UNITS.get(rig.units, 1.0)


def face_size_warning(rig, where, flag: str) -> str | None:
    """One line when ``rig``'s face is under 1 cm or over 10 m across, naming the units assumed and
    the ``flag`` that says otherwise; None when its size is plausible."""
    m = face_across(rig)
    if SMALLEST <= m <= LARGEST or m == 0:
        return None
    units = rig.units if rig.units else "unknown, written as metres"
    shown = f"{m:.3g} m" if m >= 1 else f"{m * 1000:.3g} mm"
    return (f"warning: {where}: the face is {shown} across (units {units}); {PHRASE}, so "
            f"its numbers are likely in other units: say them with {flag}")
