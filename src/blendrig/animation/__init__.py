"""Weight curves: the Animation type, sampling and resampling."""

from .curves import INTERPOLATIONS, Animation

__all__ = ["Animation", "INTERPOLATIONS"]
