"""Weight curves onto a rig: names matched across conventions, driven targets filled.

What every consumer of a performance needs before evaluating it on a rig (``blendrig eval``,
``render --weights``, the demo, retargeting onto a personalized rig, and a Python user):

1. the curves' names matched to the rig's targets with :func:`blendrig.names.map_names` (Live
   Link's ``BrowInnerUp`` feeds ICT's ``browInnerUp_L`` and ``browInnerUp_R``);
2. targets no curve reaches but that have a driver (:class:`blendrig.rig.Driver`, e.g. those
   personalization added) set by it from the others, so a performance captured on any device
   plays the rig's own added shapes;
3. optionally resampled and clipped to the slider limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig
from .curves import Animation

__all__ = ["RigCurves", "map_to_rig"]


@dataclass(frozen=True, eq=False)
class RigCurves:
    """An animation's curves as slider values of one rig (what :func:`map_to_rig` returns).

    Attributes
    ----------
    times : (T,) array            seconds
    weights : (T, K) array        in the rig's target order
    names : tuple of K str        the rig's target names
    mapping : blendrig.names.NameMap
    driven : tuple of str         targets without a curve, set by their drivers
    undriven : tuple of str       targets without a curve or a driver (kept at 0)
    unmatched_curves : tuple of str   curves that match no target
    unpredicted : tuple of str    the undriven targets that personalization added but whose
                                  driver did not predict them (flagged "undriven")
    channels : mapping            the animation's extra channels (head and eye rotations), at
                                  ``times``
    units : str or None           the length unit of the translation channels (the take's)
    expressions : tuple of str    the undriven targets that are a VRM avatar's expressions
                                  (flagged "vrm_expression": each the sum of morph targets that
                                  curves may drive themselves)
    """

    times: np.ndarray
    weights: np.ndarray
    names: tuple[str, ...]
    mapping: object
    driven: tuple[str, ...]
    undriven: tuple[str, ...]
    unmatched_curves: tuple[str, ...]
    channels: dict
    unpredicted: tuple[str, ...] = ()
    units: str | None = None
    expressions: tuple[str, ...] = ()

    def report(self) -> str:
        """One line for a person: what was set by drivers, what matched nothing ('' if all
        matched)."""
        parts = []
        if self.driven:
            parts.append(f"{len(self.driven)} added target(s) set by their drivers: {', '.join(self.driven)}")
        if self.unmatched_curves:
            parts.append(f"{len(self.unmatched_curves)} curve(s) match no target: "
                         + ", ".join(self.unmatched_curves))
        plain = [n for n in self.undriven if n not in self.unpredicted and n not in self.expressions]
        if self.expressions:
            # the take drives the morph targets themselves: the expressions on top would add them twice
            parts.append(f"{len(self.expressions)} VRM expression(s) not driven (kept at 0; each adds morph "
                         f"targets the curves can set directly): " + ", ".join(self.expressions))
        if self.unpredicted:
            parts.append(f"{len(self.unpredicted)} added target(s) have no driver that predicts them "
                         f"(kept at 0; set them by a solve or by hand): " + ", ".join(self.unpredicted))
        if plain:
            parts.append(f"{len(plain)} target(s) not driven (kept at 0): " + ", ".join(plain))
        return "; ".join(parts)

    def animation(self) -> Animation:
        """The curves as an :class:`Animation` named after the rig's targets (linear keys)."""
        return Animation(self.times, self.weights, self.names, channels=self.channels, units=self.units)


def map_to_rig(animation: Animation, rig: Rig, *, fps: float | None = None,
               clip: bool = False) -> RigCurves:
    """The curves of ``animation`` as slider values of ``rig`` (see the module docstring).

    Parameters
    ----------
    animation : Animation
    rig : Rig
    fps : float, optional
        Resample the curves to this rate first (linear).
    clip : bool
        Clamp every weight to the rig's slider limits.

    Returns
    -------
    RigCurves

    Raises
    ------
    BlendrigError
        When no curve matches any of the rig's targets (a wrong file or rig).

    Examples
    --------
    >>> curves = map_to_rig(blendrig.load_weights("take.csv"), rig)    # doctest: +SKIP
    >>> frames = blendrig.evaluate(rig, curves.weights)                 # doctest: +SKIP
    """
    from ..names import map_names

    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    if fps is not None:
        animation = animation.resample(fps)
    mapping = map_names(animation.names, rig.names)
    weights = np.asarray(mapping.apply(animation.weights), dtype=np.float64)
    unmatched = list(mapping.unmatched_target)
    if rig.K and len(unmatched) == rig.K and not rig.drivers:
        raise BlendrigError(
            f"none of the {animation.K} weight curves matches a target of the rig "
            f"(curves: {', '.join(animation.names[:5])}...; targets: {', '.join(rig.names[:5])}...)")
    driven = tuple(n for n in unmatched if n in rig.drivers)
    if driven:
        weights = rig.drive(weights, only=driven)
    if clip:
        weights = np.clip(weights, rig.limits[:, 0], rig.limits[:, 1])
    undriven = tuple(n for n in unmatched if n not in rig.drivers)
    return RigCurves(
        times=np.asarray(animation.times, dtype=np.float64), weights=weights, names=rig.names,
        mapping=mapping, driven=driven, undriven=undriven,
        unmatched_curves=tuple(mapping.unmatched_source), channels=dict(animation.channels),
        unpredicted=tuple(n for n in undriven if "undriven" in rig.flags.get(n, ())), units=animation.units,
        expressions=tuple(n for n in undriven if "vrm_expression" in rig.flags.get(n, ())))
