"""Issue 16's checks on real data (slow): the ICT rig's coherence, blendshape vs PCA sparsity of
the real Live Link take on it, and the take's simplification (at most 7 % of the keys at 0.01)."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig import Animation

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def take(livelink_csv):
    return blendrig.load_weights(livelink_csv)


def test_ict_coherence_and_sparsity(ict_rig, take):
    from blendrig.analysis.coherence import encodings, mutual_coherence
    from blendrig.experiments.ict import face_region

    face = face_region(ict_rig)
    c = mutual_coherence(face)
    # ICT's targets overlap (not orthogonal, §7.1) but none is a duplicate of another
    assert 0.5 < c.max < 1 and c.duplicates == ()
    assert np.allclose(c.matrix, c.matrix.T, equal_nan=True)
    w = blendrig.map_to_rig(take, face).weights[::8]
    e = encodings(face, w)
    # Fig. 14 holds here only as exact zeros: the capture leaves about a quarter of the weights at
    # 0, PCA none. By Hoyer's measure and by entries above 5 % PCA is sparser on this take (its
    # first components carry nearly all the energy of a captured, not authored, animation).
    assert e.zeros_blendshape > 0.2 and e.zeros_pca < 0.01
    assert e.sparsity_pca > e.sparsity_blendshape


def test_real_take_simplifies_to_under_7_percent(take):
    from blendrig.animation.keys import simplify

    anim = Animation(take.times, take.weights, take.names)
    r = simplify(anim, 0.01)
    assert r.keys_before == 4030 * 52
    assert r.fraction <= 0.07
    assert np.abs(r.animation.sample(anim.times) - anim.weights).max() <= 0.01 + 1e-9
