"""blendrig: a toolkit for blendshape facial animation.

>>> import blendrig                                   # doctest: +SKIP
>>> rig = blendrig.load("face.glb")                   # doctest: +SKIP
>>> frames = blendrig.evaluate(rig, weights)          # (T, V, 3)  doctest: +SKIP

Most names below are loaded on first use (PEP 562), so ``import blendrig`` costs little beyond
numpy and the rig, and a command or a solve pays only for the modules it touches.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from .errors import BlendrigError, FormatError, ShapeError, UnsupportedError
# `evaluate` is also the name of a submodule: importing that module later would set the
# package attribute to the module, so the function is bound here, before anything imports it
from .evaluate import evaluate

__version__ = "0.1.0"

# public name -> the module that holds it
_LAZY = {
    "Rig": "rig", "Part": "rig", "Inbetween": "rig", "Combination": "rig", "Driver": "rig",
    "Animation": "animation", "RigCurves": "animation", "map_to_rig": "animation",
    "load": "io", "save": "io", "load_weights": "io", "save_weights": "io",
    "solve_weights": "solve",
    "PoseCorrective": "rig",
}

__all__ = [
    "Rig", "Part", "Inbetween", "Combination", "Driver", "Animation", "RigCurves",
    "load", "save", "load_weights", "save_weights", "evaluate", "solve_weights", "map_to_rig",
    "BlendrigError", "FormatError", "ShapeError", "UnsupportedError",
    "PoseCorrective",
]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load on first use
    from .animation import Animation, RigCurves, map_to_rig
    from .io import load, load_weights, save, save_weights
    from .rig import Combination, Driver, Inbetween, Part, PoseCorrective, Rig
    from .solve import solve_weights


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
