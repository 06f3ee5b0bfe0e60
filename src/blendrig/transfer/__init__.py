"""Moving rigs and performances between characters (issue 14; paper 001 §5.3, §8.1).

* :func:`transfer_rig` — deformation transfer of a whole rig onto a new neutral (same topology,
  or any topology through a :class:`Correspondence` from marker pairs and registration);
* :func:`rig_from_examples` — example-based facial rigging (Li, Weise & Pauly 2010): the whole
  rig of a person from a generic rig, the person's neutral and a few example expressions;
* :func:`blendrig.map_to_rig` (by name), :func:`clone_by_mapping`, :func:`fit_linear_cloning` —
  expression cloning (parallel parameterization; the linear map learned from corresponding
  poses);
* :func:`movement_match` — retargeting under the target's limits by matching temporal
  derivatives (Seol et al. 2012) instead of clipping frame by frame.
"""

from __future__ import annotations

from importlib import import_module

_EXPORTS = {
    "transfer_rig": "deform", "TransferResult": "deform", "source_shapes": "deform",
    "PoissonSystem": "gradients",
    "rig_from_examples": "examples", "ExampleRigResult": "examples",
    "Correspondence": "correspondence", "read_markers": "correspondence",
    "correspond": "register", "register": "register",
    "read_mapping": "cloning", "clone_by_mapping": "cloning", "fit_linear_cloning": "cloning",
    "LinearCloning": "cloning",
    "movement_match": "movement", "parse_limit": "movement", "clip_frames": "movement", "Limit": "movement",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
