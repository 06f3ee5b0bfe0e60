"""Weight curves: the Animation type, sampling and resampling, and mapping curves onto a rig."""

from .curves import INTERPOLATIONS, Animation
from .mapping import RigCurves, map_to_rig

__all__ = ["Animation", "INTERPOLATIONS", "RigCurves", "map_to_rig"]
