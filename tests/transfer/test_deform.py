"""Deformation transfer on one topology: exact cases with planted truth, what the new rig
carries over, pins and rigid parts, bad input; the ICT rig on its own identities (slow)."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import Rig
from blendrig.errors import BlendrigError, ShapeError
from blendrig.rig import Combination, Inbetween
from blendrig.transfer import transfer_rig
from blendrig.transfer.gradients import PoissonSystem, frames


def _full_rig(make_rig):
    base = make_rig(nx=9, ny=8, K=4, seed=3)
    d = base.deltas
    mask = np.linspace(0, 1, base.V)
    return base.replace(
        limits=np.array([[0, 1], [-1, 1], [0, 2], [0, 1]], float), muted=np.array([0, 0, 0, 1], bool),
        masks=(None, mask, None, None),
        inbetweens=(Inbetween("t0", 0.5, 0.3 * d[0] + 0.01),),
        combinations=(Combination(("t0", "t1"), 0.2 * d[2]),),
        metadata={"note": "x"}, units="cm")


def test_onto_its_own_neutral_returns_the_rig(make_rig):
    src = _full_rig(make_rig)
    res = transfer_rig(src, src.neutral)
    rig = res.rig
    assert np.abs(rig.deltas - src.deltas).max() < 1e-9
    assert np.abs(rig.inbetweens[0].delta - src.inbetweens[0].delta).max() < 1e-9
    assert np.abs(rig.combinations[0].delta - src.combinations[0].delta).max() < 1e-9
    assert rig.names == src.names and rig.units == "cm"
    assert np.array_equal(rig.limits, src.limits) and np.array_equal(rig.muted, src.muted)
    assert rig.masks[1] is not None and np.allclose(rig.masks[1], src.masks[1])
    assert rig.metadata["note"] == "x" and rig.parts == src.parts
    assert res.flipped_triangles == res.source_flipped
    assert res.seconds >= res.seconds_factor > 0


def test_onto_a_scaled_and_moved_neutral_the_deltas_scale(make_rig):
    src = _full_rig(make_rig)
    s, t = 2.5, np.array([10.0, -3.0, 7.0])
    rig = transfer_rig(src, s * src.neutral + t).rig
    assert np.abs(rig.deltas - s * src.deltas).max() < 1e-8
    assert np.abs(rig.combinations[0].delta - s * src.combinations[0].delta).max() < 1e-8


def test_no_target_no_motion(make_rig):
    src = make_rig(K=3).replace(deltas=np.zeros((3, 30, 3)))
    other = src.neutral + np.random.default_rng(1).normal(scale=0.05, size=src.neutral.shape)
    rig = transfer_rig(src, other).rig
    assert np.abs(rig.deltas).max() < 1e-12


def test_a_different_face_gets_the_deformation_not_the_deltas(make_rig):
    # a translation of the whole source face has identity gradients: the target translates as
    # one piece, by the source's translation times the size ratio (RMS radius); a stretch in x
    # stretches the target's own x extent, not the source's
    src = make_rig(K=2)
    # flat, so that the fourth vertex (the normal) is stretched only along z by the in-plane
    # stretch and the in-plane gradient is exactly diag(1.2, 1)
    n = src.neutral * [1.0, 1.0, 0.0]
    src = src.replace(neutral=n)
    stretch = np.zeros_like(n)
    stretch[:, 0] = 0.2 * n[:, 0]
    src = src.replace(deltas=np.stack([np.tile([0.3, 0.0, 0.0], (src.V, 1)), stretch]))
    tgt = n * np.array([2.0, 1.0, 1.0])
    rig = transfer_rig(src, tgt).rig
    radius = lambda p: np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean())  # noqa: E731
    assert np.allclose(rig.deltas[0], [0.3 * radius(tgt) / radius(n), 0.0, 0.0], atol=1e-9)
    assert np.allclose(rig.deltas[1][:, 0], 0.2 * tgt[:, 0], atol=1e-9)
    assert np.allclose(rig.deltas[1][:, 1:], 0, atol=1e-9)


def test_pinned_vertices_stay_and_rigid_groups_move_rigidly(make_rig):
    src = make_rig(nx=8, ny=8, K=2, seed=5)
    pins = np.arange(8)  # the bottom row
    group = np.array([27, 28, 35, 36])
    # the group rotates in the source (about z by 20 degrees) and the rest deforms
    a = np.radians(20)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    d = src.deltas.copy()
    c = src.neutral[group].mean(axis=0)
    d[0, group] = (src.neutral[group] - c) @ R.T + c - src.neutral[group]
    src = src.replace(deltas=d)
    tgt = src.neutral * 1.5
    rig = transfer_rig(src, tgt, pinned=pins, rigid=[group]).rig
    assert np.abs(rig.deltas[:, pins]).max() == 0
    moved = tgt[group] + rig.deltas[0, group]
    ct = tgt[group].mean(axis=0)
    assert np.allclose(moved - moved.mean(axis=0), (tgt[group] - ct) @ R.T, atol=1e-9)
    # distances within the group are kept in every shape (a rigid body)
    for k in range(2):
        p = tgt[group] + rig.deltas[k, group]
        assert np.allclose(np.linalg.norm(p[:, None] - p[None], axis=-1),
                           np.linalg.norm(tgt[group][:, None] - tgt[group][None], axis=-1), atol=1e-9)


def test_separate_pieces_follow_the_source(make_rig):
    # two copies of the grid side by side, not connected: each piece's translation comes from
    # the source's motion of that piece (an eyeball that moves must not stay put)
    g = make_rig(K=1, seed=2)
    neutral = np.concatenate([g.neutral, g.neutral + [5.0, 0, 0]])
    faces = np.concatenate([g.faces, g.faces + g.V])
    deltas = np.concatenate([np.tile([0, 0, 0.5], (g.V, 1)), np.tile([0, -0.25, 0], (g.V, 1))])[None]
    src = Rig(neutral, deltas, ("move",), faces)
    rig = transfer_rig(src, neutral * 2).rig
    assert np.allclose(rig.deltas[0, :g.V], [0, 0, 1.0], atol=1e-9)
    assert np.allclose(rig.deltas[0, g.V:], [0, -0.5, 0], atol=1e-9)


def test_degenerate_triangles_are_left_out_and_reported(make_rig):
    src = make_rig(K=2)
    faces = np.concatenate([src.faces, [[0, 1, 1]], [[2, 2, 2]]])
    src2 = Rig(src.neutral, src.deltas, src.names, faces)
    res = transfer_rig(src2, src2.neutral)
    assert res.degenerate_triangles == 2
    assert np.abs(res.rig.deltas - src2.deltas).max() < 1e-9


def test_fourth_vertex_frames_are_invertible():
    p = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0]], float)
    F = frames(p, np.array([[0, 1, 2]]))[0]
    assert np.allclose(F[:, 2], [0, 0, np.sqrt(6)])  # n / sqrt(|n|), |n| = 6
    assert abs(np.linalg.det(F)) > 0


def test_bad_input(make_rig):
    src = make_rig(K=2)
    with pytest.raises(ShapeError, match="topology mismatch.*30 vertices.*29"):
        transfer_rig(src, src.neutral[:-1])
    with pytest.raises(BlendrigError, match="faces differ"):
        transfer_rig(src, src.neutral, faces=src.faces[::-1])
    with pytest.raises(BlendrigError, match=r"pinned: entries 0 hold vertex ids 99, outside 0..29"):
        transfer_rig(src, src.neutral, pinned=[99])
    with pytest.raises(BlendrigError, match="source must be a Rig"):
        transfer_rig("face.glb", src.neutral)
    with pytest.raises(ShapeError, match="neutral contains 3 NaN"):
        transfer_rig(src, np.where(np.arange(30)[:, None] == 3, np.nan, src.neutral))
    with pytest.raises(BlendrigError, match="every vertex of the target is fixed"):
        PoissonSystem(src.neutral, src.faces, fixed=np.arange(30))


@pytest.mark.slow
def test_ict_onto_its_identities(ict_rig, ict_dir):
    """ICT's 53 listed expressions onto each identity: no flip the source does not have; the
    result beside ICT's own linear model (identity + generic delta), which differs where the
    identity's shape differs (deformation transfer follows each triangle's own frame)."""
    import json

    from blendrig.io.obj import read_obj

    names = json.loads((ict_dir / "vertex_indices.json").read_text())["expressions"]
    rig = ict_rig.without_targets([n for n in ict_rig.names if n not in names])
    for i in range(5):
        pos = read_obj(ict_dir / "identities" / f"identity{i:03d}.obj")[0]
        res = transfer_rig(rig, pos)
        # ICT's own expressions fold ~1,400 triangles (eyelid creases, lips, eye occlusion
        # meshes): the transfer keeps those folds, shifted by a triangle here and there (measured: at most 12 more in
        # one target of 52,220 triangles, jawOpen; the bound here is 20)
        new = {k: v - res.source_flipped[k] for k, v in res.flipped_triangles.items()}
        assert max(new.values()) <= 20, {k: v for k, v in new.items() if v > 0}
        assert sum(res.flipped_triangles.values()) <= 1.02 * sum(res.source_flipped.values())
        diff = np.linalg.norm(res.rig.deltas - rig.deltas, axis=-1)
        size = np.linalg.norm(rig.deltas, axis=-1).max(axis=1)
        # close to the linear model (a reference, not a truth): within 25% of each target's
        # largest motion everywhere, and far closer on average
        assert (diff.max(axis=1) < 0.25 * size).all()
        assert diff.mean() < 0.02 * size.mean()
