"""Planted truth for example-based rigging (issue 31 part 1; :func:`blendrig.transfer.rig_from_examples`).

ICT-FaceKit's own linear model makes a person's true expressions: a random identity from its
identity basis (``identities/identity000-004.obj``, each a face; the person is the generic
neutral plus a random combination of their offsets from it) plus the generic expression deltas
(the model's expressions do not depend on the identity). The method gets the person's neutral
and a few of the true expressions (with scan noise) and must build the other targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig

__all__ = ["EXAMPLES", "PlantedPerson", "planted_person", "relative_errors"]

#: The expressions given as examples (jaw, one smile, one blink, one brow, a lip shape).
EXAMPLES = ("jawOpen", "mouthSmile_L", "eyeBlink_R", "browInnerUp_L", "mouthFunnel")


@dataclass(frozen=True, eq=False)
class PlantedPerson:
    """neutral (V, 3); truth (K, V, 3) the person's true deltas; known (m,) the examples'
    target indices; scans (m, V, 3) the noisy example expressions; sigma the noise (per
    coordinate, rig units)."""

    neutral: np.ndarray
    truth: np.ndarray
    known: np.ndarray
    scans: np.ndarray
    sigma: float

    @property
    def held_out(self) -> np.ndarray:
        return np.setdiff1d(np.arange(len(self.truth)), self.known)


def planted_person(generic: Rig, identities, *, examples=EXAMPLES, sigma: float = 0.005,
                   seed: int = 0) -> PlantedPerson:
    """A person of ICT's linear model: ``identities`` (n, V, 3) identity faces on the generic
    rig's vertices; examples by target name, Gaussian noise ``sigma`` per coordinate."""
    ids = np.asarray(identities, dtype=np.float64)
    if ids.ndim != 3 or ids.shape[1:] != (generic.V, 3):
        raise BlendrigError(f"identities must have shape (n, {generic.V}, 3); got {ids.shape}")
    rng = np.random.default_rng(seed)
    c = rng.normal(size=len(ids))
    neutral = generic.neutral + np.einsum("k,kvc->vc", c, ids - generic.neutral)
    truth = np.asarray(generic.deltas, dtype=np.float64)
    known = np.array([generic.index(n) for n in examples])
    scans = neutral + truth[known] + rng.normal(scale=sigma, size=(len(known),) + neutral.shape)
    return PlantedPerson(neutral, truth, known, scans, float(sigma))


def relative_errors(deltas, truth) -> np.ndarray:
    """Per target, |D − truth| / |truth| over all vertices (Frobenius), (K,)."""
    D = np.asarray(deltas, dtype=np.float64).reshape(len(truth), -1)
    t = np.asarray(truth).reshape(len(truth), -1)
    return np.linalg.norm(D - t, axis=1) / np.maximum(np.linalg.norm(t, axis=1), 1e-300)
