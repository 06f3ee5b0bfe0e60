"""blendrig: a toolkit for blendshape facial animation.

>>> import blendrig                                   # doctest: +SKIP
>>> rig = blendrig.load("face.glb")                   # doctest: +SKIP
>>> frames = blendrig.evaluate(rig, weights)          # (T, V, 3)  doctest: +SKIP
"""

from .animation import Animation, RigCurves, map_to_rig
from .errors import BlendrigError, FormatError, ShapeError, UnsupportedError
from .evaluate import evaluate
from .io import load, load_weights, save, save_weights
from .rig import Combination, Driver, Inbetween, Part, Rig


def solve_weights(rig, frames, **options):
    """Weights (T, K) that reproduce ``frames``; see :func:`blendrig.solve.solve_weights`.

    Imported lazily so ``import blendrig`` does not load the numba solvers.
    """
    from .solve import solve_weights as _solve

    return _solve(rig, frames, **options)


__version__ = "0.1.0"

__all__ = [
    "Rig", "Part", "Inbetween", "Combination", "Driver", "Animation", "RigCurves",
    "load", "save", "load_weights", "save_weights", "evaluate", "solve_weights", "map_to_rig",
    "BlendrigError", "FormatError", "ShapeError", "UnsupportedError",
]
