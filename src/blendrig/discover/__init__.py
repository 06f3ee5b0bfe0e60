"""Blendshape discovery from mesh sequences (paper 001 §8.3): SPLOCS, and the PCA / ICA bases
it is compared with."""

from .splocs import Splocs, splocs

__all__ = ["Splocs", "splocs"]
