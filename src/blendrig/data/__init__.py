"""The embedded sample: a small face rig, one identity's neutral and a short performance.

Derived from MIT-licensed sources by ``tools/make_sample.py`` (see ``CREDITS.md`` and the
``LICENSE-*`` files beside this module):

* :func:`sample_rig` — the ICT-FaceKit light model's face region with the mouth socket, eye
  sockets (one "face" part), gums and tongue, teeth and the two eyeballs as parts (the back of the head, neck, eyelashes
  and the transparent eye meshes are left out), triangulated, with UVs and the 57 ICT
  expressions as targets (``_L/_R`` names), in cm. Delta displacements smaller than
  ``1e-5`` of the bounding-box diagonal are stored as exact zeros and the rest rounded to
  2**-16 cm (well below the OBJ files' own precision); that keeps the file small.
* :func:`sample_identity` — the neutral of ICT identity 000 on the same vertices: a "person"
  for personalization demos.
* :func:`sample_performance` — 10 s (300 frames at 30 fps) of a real Live Link Face take, with
  the 52 ARKit names.
* :func:`sample_session` — 60 s (1,800 frames at 30 fps) of the same take, the window with the
  most jawOpen·mouthFunnel activity: the coefficients of the personalization demo's session.

The sample works without ``../shared/data``: it ships inside the package. Loaded objects are
immutable and cached, so repeated calls are cheap.

>>> from blendrig.data import sample_rig, sample_performance     # doctest: +SKIP
>>> rig = sample_rig(); anim = sample_performance()
"""

from __future__ import annotations

import contextlib
import functools
from importlib import resources
from pathlib import Path
from typing import Iterator

import numpy as np

__all__ = ["sample_rig", "sample_identity", "sample_performance", "sample_session", "sample_path",
           "SAMPLE_FILES"]

# name -> file inside this package
SAMPLE_FILES = {
    "rig": "sample_rig.npz",
    "identity": "sample_identity.npz",
    "performance": "sample_performance.csv",
    "session": "sample_session.csv",
}


@contextlib.contextmanager
def sample_path(name: str) -> Iterator[Path]:
    """A real file path of sample file ``name`` ("rig", "identity", "performance" or "session") for the
    duration of the ``with`` block (works from a zipped install too)."""
    from ..validate import check_choice

    check_choice(name, "sample name", tuple(SAMPLE_FILES))
    ref = resources.files(__name__).joinpath(SAMPLE_FILES[name])
    with resources.as_file(ref) as path:
        if not Path(path).is_file():
            from ..errors import BlendrigError

            raise BlendrigError(
                f"the embedded sample file {SAMPLE_FILES[name]} is missing from {Path(__file__).parent}; "
                "reinstall blendrig or regenerate it with `python tools/make_sample.py`"
            )
        yield Path(path)


@functools.lru_cache(maxsize=None)
def sample_rig():
    """The sample face rig (a :class:`blendrig.Rig`: ~22,700 vertices, 57 targets, 5 parts, cm)."""
    from ..io import load

    with sample_path("rig") as path:
        return load(path)


@functools.lru_cache(maxsize=None)
def _identity() -> np.ndarray:
    with sample_path("identity") as path, np.load(path, allow_pickle=False) as z:
        neutral = np.array(z["neutral"], dtype=np.float64)
    neutral.flags.writeable = False
    return neutral


def sample_identity() -> np.ndarray:
    """The neutral face of ICT identity 000 on the sample rig's vertices, (V, 3) float64, cm.

    Same vertex order as :func:`sample_rig` (so ``sample_rig().faces`` applies). Read-only.
    """
    return _identity()


@functools.lru_cache(maxsize=None)
def sample_performance():
    """The sample performance: an :class:`blendrig.Animation` of 300 frames at 30 fps with
    the 52 ARKit curve names (``eyeBlinkLeft``, ...). Map it onto a rig with
    :func:`blendrig.names.map_names`."""
    from ..io import load_weights

    with sample_path("performance") as path:
        return load_weights(path)


@functools.lru_cache(maxsize=None)
def sample_session():
    """A longer window of the take (:class:`blendrig.Animation`, 1,800 frames at 30 fps, the 52
    ARKit names) with much jawOpen·mouthFunnel activity: the personalization demo's session."""
    from ..io import load_weights

    with sample_path("session") as path:
        return load_weights(path)
