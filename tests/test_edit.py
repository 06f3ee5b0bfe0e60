"""Edits: a target from the current mix, left/right mirroring through the symmetry map, and
splitting a symmetric target into _L/_R halves."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from blendrig import BlendrigError, Rig, evaluate
from blendrig.edit import mirror_name, mirror_target, split_target, symmetry_map, target_from_mix


def _left_only(rig: Rig, seed=0) -> np.ndarray:
    """A delta that moves only vertices with x > 0 (the subject's left)."""
    d = np.random.default_rng(seed).normal(size=(rig.V, 3))
    d[rig.neutral[:, 0] <= 0] = 0.0
    return d


# ---------------------------------------------------------------- target from the mix
def test_target_from_mix_reproduces_the_mix_at_weight_one(make_rig):
    rig = make_rig(K=3).with_inbetween("t0", 0.5, np.ones((30, 3))).with_combination(("t0", "t1"), np.ones((30, 3)))
    w = np.array([0.4, 0.7, 0.2])
    out = target_from_mix(rig, "mix", w)
    assert out.names == rig.names + ("mix",)
    np.testing.assert_allclose(out.deltas[-1], evaluate(rig, w) - rig.neutral, atol=1e-14)
    np.testing.assert_allclose(evaluate(out, [0, 0, 0, 1.0]), evaluate(rig, w), atol=1e-14)
    with pytest.raises(BlendrigError, match=r"weights must have shape \(3,\); got \(2,\)"):
        target_from_mix(rig, "bad", [0.1, 0.2])


# ---------------------------------------------------------------- mirroring
def test_mirror_name_follows_the_side_conventions():
    assert mirror_name("eyeBlink_L") == "eyeBlink_R"
    assert mirror_name("eyeBlinkRight") == "eyeBlinkLeft"
    assert mirror_name("brow.L") == "brow.R"
    assert mirror_name("cheek_r") == "cheek_l"
    assert mirror_name("jawOpen") is None


def test_symmetry_map_pairs_reflected_vertices(make_rig):
    rig = make_rig(nx=6, ny=5)
    sym = symmetry_map(rig.neutral)
    assert sym.unmatched.size == 0
    np.testing.assert_allclose(rig.neutral[sym.mirror] * [-1, 1, 1], rig.neutral, atol=1e-12)
    np.testing.assert_array_equal(sym.mirror[sym.mirror], np.arange(rig.V))  # an involution


def test_mirror_reflects_the_delta_onto_the_other_side(make_rig):
    rig = make_rig(nx=6, ny=5, K=1)
    d = _left_only(rig)
    rig = rig.with_target("smile_L", d)
    out = mirror_target(rig, "smile_L")
    assert out.names[-1] == "smile_R"
    m = out.deltas[-1]
    x = rig.neutral[:, 0]
    assert np.all(m[x > 0] == 0) and np.abs(m[x < 0]).sum() > 0
    sym = symmetry_map(rig.neutral)
    np.testing.assert_allclose(m, d[sym.mirror] * [-1, 1, 1], atol=0)
    # mirroring twice gives the original back
    back = mirror_target(out, "smile_R", "again")
    np.testing.assert_allclose(back.deltas[-1], d, atol=0)
    with pytest.raises(BlendrigError, match="cannot derive a mirrored name from 't0'; pass new_name"):
        mirror_target(rig, "t0")


def test_mirror_reports_unmatched_vertices(make_rig):
    rig = make_rig(nx=6, ny=5, K=1)
    neutral = np.array(rig.neutral)
    neutral[4, 0] += 0.05            # vertex 4 loses its partner (and its partner loses it)
    rig = rig.replace(neutral=neutral).with_target("a_L", np.ones((rig.V, 3)))
    sym = symmetry_map(rig.neutral, tolerance=0.01)
    partner = 1                      # on a 6-wide row, x index 4 mirrors x index 1
    assert sorted(sym.unmatched.tolist()) == [partner, 4]
    with pytest.warns(UserWarning, match=r"2 vertices have no mirror partner within 0.01 \(2 of them move"):
        out = mirror_target(rig, "a_L", symmetry=sym)
    assert np.all(out.deltas[-1][[partner, 4]] == 0)
    with pytest.raises(BlendrigError, match="tolerance must be > 0"):
        symmetry_map(rig.neutral, tolerance=0)
    with pytest.raises(BlendrigError, match="symmetry map is for 3 vertices; the rig has 30"):
        mirror_target(rig, "a_L", symmetry=symmetry_map(np.eye(3)))


def test_mirror_about_another_axis(make_rig):
    rig = make_rig(nx=5, ny=6, K=1)
    d = np.random.default_rng(3).normal(size=(rig.V, 3))
    d[rig.neutral[:, 1] <= 0] = 0
    rig = rig.with_target("up", d)
    sym = symmetry_map(rig.neutral, axis=1)
    m = mirror_target(rig, "up", "down", symmetry=sym).deltas[-1]
    assert np.all(m[rig.neutral[:, 1] > 0] == 0)
    np.testing.assert_allclose(m, d[sym.mirror] * [1, -1, 1])


def test_ict_left_targets_move_the_subjects_left_which_is_plus_x(ict_rig):
    x = ict_rig.neutral[:, 0]
    for name in ict_rig.names:
        if name.endswith("_L"):
            e = np.sum(ict_rig.deltas[ict_rig.index(name)] ** 2, axis=1)
            share = e[x > 0].sum() / e.sum()
            # mouthLowerDown_L, the least one-sided, has 83% of its motion on +x
            assert share > 0.8, f"{name} moves {share:.0%} on +x"


def test_mirroring_ict_eye_blink_left_gives_its_right_blink(ict_rig):
    sym = symmetry_map(ict_rig.neutral)
    assert sym.unmatched.size == 0  # ICT's neutral is symmetric within 1e-3 of its diagonal
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = mirror_target(ict_rig, "eyeBlink_L", "eyeBlink_R_mirrored", symmetry=sym)
    mine = out.deltas[out.index("eyeBlink_R_mirrored")]
    theirs = ict_rig.deltas[ict_rig.index("eyeBlink_R")]
    rel = np.linalg.norm(mine - theirs) / np.linalg.norm(theirs)
    assert rel < 0.08, rel   # measured 3.8%: ICT's two blinks are sculpted, not exact mirrors
    # a tight tolerance leaves vertices unmatched and says so
    tight = symmetry_map(ict_rig.neutral, tolerance=1e-4)
    assert tight.unmatched.size > 0
    with pytest.warns(UserWarning, match=f"{tight.unmatched.size} vertices have no mirror partner"):
        mirror_target(ict_rig, "eyeBlink_L", "x", symmetry=tight)


# ---------------------------------------------------------------- splitting
def test_split_halves_sum_to_the_original_with_a_smooth_falloff(make_rig):
    rig = make_rig(nx=21, ny=3, K=3, seed=4).with_limits("t1", -1, 2)
    d = rig.deltas[1]
    out = split_target(rig, "t1", falloff=0.5)
    assert out.names == ("t0", "t1_L", "t1_R", "t2")
    np.testing.assert_array_equal(out.limits[1:3], [[-1, 2], [-1, 2]])
    left, right = out.deltas[1], out.deltas[2]
    np.testing.assert_allclose(left + right, d, rtol=0, atol=1e-15)
    x = rig.neutral[:, 0]
    ratio = np.linalg.norm(left, axis=1) / np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(ratio[x >= 0.25], 1, atol=1e-12)    # the subject's left side: all of it
    np.testing.assert_allclose(ratio[x <= -0.25], 0, atol=1e-12)
    np.testing.assert_allclose(ratio[np.isclose(x, 0)], 0.5, atol=1e-12)
    order = np.argsort(x)
    assert np.all(np.diff(ratio[order]) >= -1e-12)                 # monotone across the middle
    zone = np.abs(x) < 0.25
    assert np.all((ratio[zone] > 0) & (ratio[zone] < 1))           # a blend, not a cut
    steps = np.diff(np.unique(np.round(ratio[order], 12)))
    assert steps.max() < 0.3                                       # no jump: 0.1-wide columns
    W = np.random.default_rng(5).uniform(size=(4, rig.K))
    Wn = np.column_stack([W[:, 0], W[:, 1], W[:, 1], W[:, 2]])
    np.testing.assert_allclose(evaluate(out, Wn), evaluate(rig, W), atol=1e-14)


def test_split_names_and_bad_falloff(make_rig):
    rig = make_rig(K=2)
    out = split_target(rig, "t0", left="t0Left", right="t0Right")
    assert out.names == ("t0Left", "t0Right", "t1")
    with pytest.raises(BlendrigError, match="falloff must be > 0; got -1"):
        split_target(rig, "t0", falloff=-1)
    with pytest.raises(BlendrigError, match="unknown target 'nope'"):
        split_target(rig, "nope")


def test_split_then_mirror_on_ict(ict_rig):
    out = split_target(ict_rig, "jawOpen")
    i = out.index("jawOpen_L")
    np.testing.assert_allclose(out.deltas[i] + out.deltas[i + 1], ict_rig.deltas[ict_rig.index("jawOpen")], atol=1e-12)
    x = ict_rig.neutral[:, 0]
    e = np.sum(out.deltas[i] ** 2, axis=1)
    assert e[x > 0].sum() / e.sum() > 0.9


def test_split_and_mirror_keep_masks_inbetweens_and_limits(make_rig):
    import numpy as np

    from blendrig.edit import mirror_target, split_target
    from blendrig.evaluate import evaluate

    rig = make_rig(K=2, seed=3)
    mask = np.linspace(0, 1, rig.V)
    rig = rig.with_mask("t0", mask).with_limits("t0", -1.0, 2.0)
    rig = rig.with_inbetween("t0", 0.5, 0.3 * rig.deltas[0])
    halves = split_target(rig, "t0")
    assert halves.limits[halves.index("t0_L")].tolist() == [-1.0, 2.0]
    assert len(halves.inbetweens) == 2
    # the halves at any slider value sum to the original target's face
    for w in (0.25, 0.5, 0.8, 1.5):
        whole = evaluate(rig, [w, 0.0]) - rig.neutral
        wsplit = np.zeros(halves.K)
        wsplit[halves.index("t0_L")] = wsplit[halves.index("t0_R")] = w
        np.testing.assert_allclose(evaluate(halves, wsplit) - halves.neutral, whole, atol=1e-12)
    mirrored = mirror_target(rig.renamed({"t0": "t0_L"}), "t0_L")
    j = mirrored.index("t0_R")
    assert mirrored.masks[j] is not None and mirrored.limits[j].tolist() == [-1.0, 2.0]
    assert [b.target for b in mirrored.inbetweens] == ["t0_L", "t0_R"]
    # with_target on an existing name keeps its limits unless told otherwise
    kept = rig.with_target("t0", rig.deltas[0] * 2)
    assert kept.limits[0].tolist() == [-1.0, 2.0]
