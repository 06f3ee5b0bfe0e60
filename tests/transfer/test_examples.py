"""Example-based facial rigging (transfer/examples.py; paper 001 §8.1, Li, Weise & Pauly 2010)."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import Rig
from blendrig.errors import BlendrigError
from blendrig.geometry import triangulate
from blendrig.transfer import rig_from_examples


def _planted(seed=0, n=14, K=8):
    """A smooth generic face (a bumpy grid with K smooth bump targets) and a person: a neutral
    bent and stretched from it whose true targets are the generic displacements (as in ICT's
    linear model: identity + generic deltas), which plain deformation transfer gets wrong."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-1, 1, n)
    X, Y = np.meshgrid(xs, xs)
    x, y = X.ravel(), Y.ravel()
    neutral = np.stack([x, y, 0.2 * np.cos(1.5 * x) * np.cos(1.5 * y)], axis=1)
    quads = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i)
             for j in range(n - 1) for i in range(n - 1)]
    faces, _ = triangulate(quads)
    deltas = []
    for _ in range(K):
        c = rng.uniform(-0.6, 0.6, 2)
        bump = np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2) / 0.3)
        deltas.append(bump[:, None] * rng.normal(scale=0.08, size=3))
    generic = Rig(neutral, np.stack(deltas), tuple(f"t{k}" for k in range(K)), faces)
    person = neutral * [1.25, 0.85, 1.4] + np.stack([0 * x, 0 * x, 0.15 * x * x], axis=1)
    return generic, person, np.stack(deltas)


def _rel(D, truth):
    return np.linalg.norm((D - truth).reshape(len(D), -1), axis=1) / np.linalg.norm(truth.reshape(len(D), -1), axis=1)


def test_planted_examples_reproduced_and_held_out_targets_improve():
    generic, person, truth = _planted()
    known = [0, 3, 5]
    sigma = 1e-4
    rng = np.random.default_rng(1)
    scans = person + truth[known] + rng.normal(scale=sigma, size=(len(known),) + person.shape)
    res = rig_from_examples(generic, person, scans)
    assert res.rig.K == generic.K and res.rig.names == generic.names
    assert res.weights.shape == (3, generic.K)
    # the examples: reproduced to their noise (RMS per vertex of 3-D noise is sigma sqrt 3)
    assert np.all(res.example_rmse < 2 * sigma * np.sqrt(3))
    assert res.residuals[-1] < 0.5 * res.residuals[0]
    # each example's own target carries it
    assert np.all(res.weights[np.arange(3), known] > 0.9)
    held = [k for k in range(generic.K) if k not in known]
    dt = _rel(np.asarray(res.transfer.deltas)[held], truth[held])
    ours = _rel(np.asarray(res.rig.deltas)[held], truth[held])
    assert ours.mean() < 0.8 * dt.mean(), (ours, dt)
    assert ours.max() < dt.max()


def test_given_weights_and_plain_prior():
    generic, person, truth = _planted(seed=2)
    known = [1, 2]
    w = np.zeros((2, generic.K))
    w[[0, 1], known] = 1.0
    res = rig_from_examples(generic, person, list(person + truth[known]), weights=w, learn_map=False,
                            iterations=2)
    assert len(res.residuals) == 3
    np.testing.assert_allclose(res.prior_weights, w)
    assert res.example_rmse.max() < 0.3 * res.residuals[0]  # LWP10: the examples pull the targets


def test_errors_name_the_argument():
    generic, person, truth = _planted(K=3)
    with pytest.raises(BlendrigError, match="neutral"):
        rig_from_examples(generic, person[:-1], [person])
    with pytest.raises(BlendrigError, match="examples"):
        rig_from_examples(generic, person, np.zeros((2, 5, 3)))
    with pytest.raises(BlendrigError, match="weights"):
        rig_from_examples(generic, person, [person], weights=np.zeros((2, 3)))
    with pytest.raises(BlendrigError, match="beta"):
        rig_from_examples(generic, person, [person], beta=-1)
    with pytest.raises(BlendrigError, match="generic must be a Rig"):
        rig_from_examples("rig", person, [person])


@pytest.mark.slow
def test_ict_person_held_out_targets_beat_transfer(ict_rig, ict_dir):
    """ICT's own linear model (identity + generic deltas) on the face: 5 noisy examples of the
    53 listed expressions; the other 48 come closer to the truth than deformation transfer."""
    import json

    from blendrig.experiments.example_rigging import planted_person, relative_errors
    from blendrig.experiments.ict import face_region
    from blendrig.io.obj import read_obj

    names = json.loads((ict_dir / "vertex_indices.json").read_text())["expressions"]
    face = face_region(ict_rig.without_targets([n for n in ict_rig.names if n not in names]).reordered(names))
    ids = np.stack([read_obj(ict_dir / "identities" / f"identity{i:03d}.obj")[0][:face.V] for i in range(5)])
    p = planted_person(face, ids, seed=0)
    res = rig_from_examples(face, p.neutral, p.scans, iterations=3)
    held = p.held_out
    dt = relative_errors(res.transfer.deltas, p.truth)[held]
    ours = relative_errors(res.rig.deltas, p.truth)[held]
    assert ours.mean() < 0.97 * dt.mean() and ours.max() < dt.max()
    assert np.all(res.example_rmse < p.sigma * np.sqrt(3))
