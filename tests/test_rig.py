"""The rig model: delta / whole-face forms, limits, mute, masks, parts, target edits,
immutability and the validation of bad input."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import BlendrigError, Combination, Inbetween, Part, Rig, ShapeError, evaluate


def _dyadic(rng, shape, scale=64):
    """Values that are exact in binary floating point, so sums and differences are exact."""
    return rng.integers(-scale, scale, size=shape) / 64.0


# ---------------------------------------------------------------- whole-face <-> delta form
def test_whole_face_and_delta_forms_convert_exactly(make_rig):
    rng = np.random.default_rng(1)
    base = make_rig(K=3)
    neutral = _dyadic(rng, (base.V, 3))
    shapes = _dyadic(rng, (3, base.V, 3))
    rig = Rig.from_shapes(neutral, shapes, ("a", "b", "c"), base.faces)
    # paper 001 eq. 6: d_k = b_k - b0, and back b_k = b0 + d_k
    np.testing.assert_array_equal(rig.deltas, shapes - neutral[None])
    np.testing.assert_array_equal(rig.shapes, shapes)
    again = Rig.from_shapes(rig.neutral, rig.shapes, rig.names, rig.faces)
    np.testing.assert_array_equal(again.deltas, rig.deltas)
    # the whole-face target k is what evaluation gives at the unit weight e_k
    for k in range(3):
        np.testing.assert_array_equal(evaluate(rig, np.eye(3)[k]), shapes[k])


def test_whole_face_form_round_trip_of_random_values_is_within_rounding(make_rig):
    rig = make_rig(K=5, seed=3)
    back = Rig.from_shapes(rig.neutral, rig.shapes, rig.names, rig.faces)
    np.testing.assert_allclose(back.deltas, rig.deltas, rtol=0, atol=1e-15)


def test_from_shapes_checks_the_shape_count(make_rig):
    rig = make_rig(K=2)
    with pytest.raises(ShapeError, match=r"shapes must have shape \(3, 30, 3\); got \(2, 30, 3\)"):
        Rig.from_shapes(rig.neutral, rig.shapes, ("a", "b", "c"), rig.faces)


# ---------------------------------------------------------------- limits, mute, masks
def test_limits_default_to_unit_interval_and_can_be_overridden(make_rig):
    rig = make_rig(K=3)
    np.testing.assert_array_equal(rig.limits, np.tile([0.0, 1.0], (3, 1)))
    wider = rig.with_limits("t1", -1.0, 2.0)
    np.testing.assert_array_equal(wider.limits[1], [-1.0, 2.0])
    np.testing.assert_array_equal(wider.limits[[0, 2]], [[0, 1], [0, 1]])
    np.testing.assert_array_equal(rig.limits[1], [0.0, 1.0])  # the original is unchanged
    given = make_rig(K=3, limits=[[0, 1], [-2, 3], [0, 0.5]])
    np.testing.assert_array_equal(given.limits[1], [-2, 3])


def test_limits_with_min_above_max_are_refused(make_rig):
    rig = make_rig(K=3)
    with pytest.raises(BlendrigError, match="limits must have min <= max; not so for t2"):
        rig.with_limits("t2", 1.0, 0.0)
    with pytest.raises(ShapeError, match=r"limits must have shape \(3, 2\)"):
        make_rig(K=3, limits=np.zeros((2, 2)))


def test_limits_do_not_clamp_evaluation(make_rig):
    # limits are slider ranges for UIs and solvers; evaluation extrapolates linearly
    rig = make_rig(K=2)
    np.testing.assert_allclose(evaluate(rig, [2.0, -1.0]), rig.neutral + 2 * rig.deltas[0] - rig.deltas[1])


def test_a_muted_target_contributes_nothing(make_rig):
    rig = make_rig(K=3)
    w = np.array([0.3, 0.7, 0.5])
    muted = rig.with_muted("t1")
    assert muted.muted.tolist() == [False, True, False]
    np.testing.assert_allclose(evaluate(muted, w), evaluate(rig, [0.3, 0.0, 0.5]))
    np.testing.assert_allclose(evaluate(muted.with_muted("t1", False), w), evaluate(rig, w))


def test_muting_also_silences_inbetweens_and_combinations(make_rig):
    rig = make_rig(K=3)
    extra = rig.with_inbetween("t1", 0.5, np.ones((rig.V, 3))).with_combination(("t0", "t1"), np.ones((rig.V, 3)))
    w = np.array([0.6, 0.5, 0.2])
    np.testing.assert_allclose(evaluate(extra.with_muted("t1"), w), evaluate(rig, [0.6, 0, 0.2]))


def test_a_mask_scales_its_target_per_vertex(make_rig):
    rig = make_rig(K=2)
    mask = np.linspace(0, 1, rig.V)
    masked = rig.with_mask("t0", mask)
    w = np.array([0.8, 0.4])
    want = rig.neutral + 0.8 * rig.deltas[0] * mask[:, None] + 0.4 * rig.deltas[1]
    np.testing.assert_allclose(evaluate(masked, w), want, rtol=0, atol=1e-14)
    np.testing.assert_allclose(evaluate(masked.with_mask("t0", None), w), evaluate(rig, w))
    with pytest.raises(ShapeError, match=r"mask must have shape \(30,\); got \(29,\)"):
        rig.with_mask("t0", mask[:-1])
    with pytest.raises(ShapeError, match="masks must have one entry per target"):
        rig.replace(masks=(None,))


def test_a_mask_applies_to_the_targets_inbetweens(make_rig):
    rig = make_rig(K=1)
    mid = np.full((rig.V, 3), 0.25)
    mask = (rig.neutral[:, 0] > 0).astype(float)
    masked = rig.with_inbetween("t0", 0.5, mid).with_mask("t0", mask)
    np.testing.assert_allclose(evaluate(masked, [0.5]), rig.neutral + mid * mask[:, None])


# ---------------------------------------------------------------- parts
def _two_part_rig(make_rig):
    a, b = make_rig(nx=4, ny=3, K=2, seed=1), make_rig(nx=3, ny=3, K=2, seed=2)
    neutral = np.concatenate([a.neutral, b.neutral + [5.0, 0, 0]])
    deltas = np.concatenate([a.deltas, b.deltas], axis=1)
    faces = np.concatenate([a.faces, b.faces + a.V])
    parts = (Part("head", 0, a.V, 0, a.M), Part("eyes", a.V, a.V + b.V, a.M, a.M + b.M))
    return Rig(neutral, deltas, ("x", "y"), faces, parts=parts), a, b


def test_part_view_has_its_own_vertices_faces_and_deltas(make_rig):
    rig, a, b = _two_part_rig(make_rig)
    eyes = rig.part("eyes")
    assert (eyes.V, eyes.M, eyes.names) == (b.V, b.M, ("x", "y"))
    np.testing.assert_array_equal(eyes.faces, b.faces)
    np.testing.assert_array_equal(eyes.deltas, b.deltas)
    assert eyes.parts == (Part("eyes", 0, b.V, 0, b.M),)
    w = np.array([0.3, 0.9])
    np.testing.assert_allclose(evaluate(eyes, w), evaluate(rig, w)[a.V:])
    np.testing.assert_allclose(evaluate(rig.part("head"), w), evaluate(rig, w)[: a.V])
    assert rig.parts[1].vertices == slice(a.V, a.V + b.V)
    with pytest.raises(BlendrigError, match="unknown part 'teeth'; parts are head, eyes"):
        rig.part("teeth")


def test_a_rig_without_a_part_table_is_one_part(make_rig):
    rig = make_rig()
    assert rig.parts == (Part("mesh", 0, rig.V, 0, rig.M),)


def test_parts_must_tile_the_arrays(make_rig):
    rig, a, b = _two_part_rig(make_rig)
    with pytest.raises(BlendrigError, match="parts must tile the vertex and face arrays in order"):
        rig.replace(parts=(rig.parts[1], rig.parts[0]))
    with pytest.raises(BlendrigError, match=r"parts cover \d+ vertices"):
        rig.replace(parts=rig.parts[:1])


# ---------------------------------------------------------------- target edits
def test_add_target_appends_or_inserts_and_replaces_an_existing_one(make_rig):
    rig = make_rig(K=2)
    d = np.full((rig.V, 3), 0.5)
    added = rig.with_target("new", d, limits=(-1, 1))
    assert added.names == ("t0", "t1", "new")
    np.testing.assert_array_equal(added.deltas[2], d)
    np.testing.assert_array_equal(added.limits[2], [-1, 1])
    assert added.muted.tolist() == [False] * 3 and added.default_weights.tolist() == [0.0] * 3
    first = rig.with_target("new", d, index=0)
    assert first.names == ("new", "t0", "t1")
    np.testing.assert_array_equal(first.deltas[1:], rig.deltas)
    replaced = rig.with_target("t1", d)
    assert replaced.names == rig.names
    np.testing.assert_array_equal(replaced.deltas[1], d)
    np.testing.assert_array_equal(replaced.deltas[0], rig.deltas[0])
    with pytest.raises(ShapeError, match=r"delta of 'bad' must have shape \(30, 3\); got \(3, 3\)"):
        rig.with_target("bad", np.zeros((3, 3)))
    with pytest.raises(BlendrigError, match="index must be in 0..2"):
        rig.with_target("new", d, index=5)


def test_remove_target_drops_its_inbetweens_and_combinations(make_rig):
    rig = make_rig(K=3)
    one = np.ones((rig.V, 3))
    rig = rig.with_inbetween("t1", 0.5, one).with_inbetween("t2", 0.5, one)
    rig = rig.with_combination(("t0", "t1"), one).with_combination(("t0", "t2"), one)
    rig = rig.with_mask("t2", np.zeros(rig.V))
    out = rig.without_targets(["t1"])
    assert out.names == ("t0", "t2")
    assert [b.target for b in out.inbetweens] == ["t2"]
    assert [c.members for c in out.combinations] == [("t0", "t2")]
    assert out.masks[0] is None and out.masks[1] is not None
    np.testing.assert_array_equal(out.deltas, rig.deltas[[0, 2]])
    with pytest.raises(BlendrigError, match=r"unknown target 't9'"):
        rig.without_targets(["t9"])
    assert rig.without_targets([]) is rig


def test_rename_follows_into_inbetweens_and_combinations(make_rig):
    rig = make_rig(K=2)
    one = np.ones((rig.V, 3))
    rig = rig.with_inbetween("t0", 0.5, one).with_combination(("t0", "t1"), one, "min")
    out = rig.renamed({"t0": "jawOpen"})
    assert out.names == ("jawOpen", "t1")
    assert out.inbetweens[0].target == "jawOpen" and out.inbetweens[0].name == "jawOpen@0.50"
    assert out.combinations[0].members == ("jawOpen", "t1") and out.combinations[0].method == "min"
    w = np.array([0.7, 0.4])
    np.testing.assert_allclose(evaluate(out, w), evaluate(rig, w))
    swapped = rig.renamed({"t0": "t1", "t1": "t0"})
    assert swapped.names == ("t1", "t0")
    with pytest.raises(BlendrigError, match="names must be unique; repeated: t1"):
        rig.renamed({"t0": "t1"})
    with pytest.raises(BlendrigError, match="unknown target 'tx'"):
        rig.renamed({"tx": "y"})


def test_reorder_permutes_targets_and_keeps_evaluation(make_rig):
    rig = make_rig(K=3).with_limits("t2", -1, 1).with_muted("t0").with_mask("t1", np.full(30, 0.5))
    out = rig.reordered(["t2", "t0", "t1"])
    assert out.names == ("t2", "t0", "t1")
    np.testing.assert_array_equal(out.limits, rig.limits[[2, 0, 1]])
    assert out.muted.tolist() == [False, True, False]
    assert out.masks[2] is not None and out.masks[0] is None
    w = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(evaluate(out, w[[2, 0, 1]]), evaluate(rig, w))
    with pytest.raises(BlendrigError, match="permutation"):
        rig.reordered(["t0", "t1"])


def test_unknown_target_suggests_close_names(make_rig):
    rig = make_rig(K=3)
    with pytest.raises(BlendrigError, match=r"unknown target 't11' \(the rig has 3 targets\); did you mean t1"):
        rig.index("t11")


def test_inbetween_and_combination_validation(make_rig):
    rig = make_rig(K=2)
    one = np.ones((rig.V, 3))
    with pytest.raises(BlendrigError, match="must be finite, not 0 or 1; got 1.0"):
        rig.with_inbetween("t0", 1.0, one)
    with pytest.raises(BlendrigError, match="in-between refers to unknown target 'zz'"):
        rig.replace(inbetweens=(Inbetween("zz", 0.5, one),))
    with pytest.raises(BlendrigError, match="two or more distinct members"):
        rig.with_combination(("t0", "t0"), one)
    with pytest.raises(BlendrigError, match="refers to unknown targets"):
        rig.with_combination(("t0", "q"), one)
    with pytest.raises(BlendrigError, match="combination method must be one of 'product', 'min'; got 'max'"):
        rig.with_combination(("t0", "t1"), one, "max")
    with pytest.raises(BlendrigError, match="must not repeat a member set"):
        rig.replace(combinations=(Combination(("t0", "t1"), one), Combination(("t0", "t1"), one)))
    # replacing an in-between at the same weight keeps one
    twice = rig.with_inbetween("t0", 0.5, one).with_inbetween("t0", 0.5, 2 * one)
    assert len(twice.inbetweens) == 1 and twice.inbetweens[0].delta[0, 0] == 2


# ---------------------------------------------------------------- immutability
def test_arrays_are_read_only_and_edits_return_new_rigs(make_rig):
    rig = make_rig(K=2)
    for arr in (rig.neutral, rig.deltas, rig.faces, rig.limits, rig.muted, rig.default_weights):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr.flat[0] = arr.flat[0]
        with pytest.raises(ValueError):
            arr.flags.writeable = True
    with pytest.raises(AttributeError):
        rig.names = ("a", "b")  # type: ignore[misc]
    before = np.array(rig.deltas)
    edited = rig.with_target("t0", np.zeros((rig.V, 3)))
    assert edited is not rig
    np.testing.assert_array_equal(rig.deltas, before)


def test_the_callers_arrays_are_neither_frozen_nor_aliased():
    rng = np.random.default_rng(0)
    neutral = rng.normal(size=(4, 3))
    deltas = rng.normal(size=(2, 4, 3))
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    mask = np.ones(4)
    rig = Rig(neutral, deltas, ("a", "b"), faces, masks=(mask, None))
    for arr in (neutral, deltas, faces, mask):
        assert arr.flags.writeable
    for own, theirs in ((rig.neutral, neutral), (rig.deltas, deltas), (rig.faces, faces), (rig.masks[0], mask)):
        assert not np.shares_memory(own, theirs)
    keep = np.array(rig.deltas)
    deltas[:] = 0
    neutral[:] = 0
    np.testing.assert_array_equal(rig.deltas, keep)
    assert np.abs(rig.neutral).sum() > 0


def test_evaluating_caches_but_the_cache_does_not_leak_into_edits(make_rig):
    rig = make_rig(K=2)
    evaluate(rig, [1, 0])
    assert rig.cache
    edited = rig.with_target("t0", np.zeros((rig.V, 3)))
    assert not edited.cache
    np.testing.assert_allclose(evaluate(edited, [1, 0]), rig.neutral)


# ---------------------------------------------------------------- bad input
def test_deltas_with_another_vertex_count_are_refused(make_rig):
    rig = make_rig(K=2)
    with pytest.raises(ShapeError, match=r"deltas must have shape \(K, V, 3\) with K=2 from names and V=30 from neutral; got \(2, 29, 3\)"):
        Rig(rig.neutral, rig.deltas[:, :29], rig.names, rig.faces)
    with pytest.raises(ShapeError, match=r"K=3 from names .* got \(2, 30, 3\)"):
        Rig(rig.neutral, rig.deltas, ("a", "b", "c"), rig.faces)


def test_duplicate_names_are_refused(make_rig):
    rig = make_rig(K=3)
    with pytest.raises(BlendrigError, match="names must be unique; repeated: a"):
        Rig(rig.neutral, rig.deltas, ("a", "b", "a"), rig.faces)


def test_non_finite_values_and_bad_faces_are_refused(make_rig):
    rig = make_rig(K=2)
    bad = np.array(rig.neutral)
    bad[3, 1] = np.nan
    with pytest.raises(ShapeError, match="neutral contains 1 NaN or inf values"):
        Rig(bad, rig.deltas, rig.names, rig.faces)
    d = np.array(rig.deltas)
    d[1, 2, 0] = np.inf
    with pytest.raises(ShapeError, match="deltas contains 1 NaN or inf"):
        Rig(rig.neutral, d, rig.names, rig.faces)
    with pytest.raises(ShapeError, match=r"faces must index vertices 0..29; got values 0..30"):
        Rig(rig.neutral, rig.deltas, rig.names, np.array([[0, 1, 30]]))
    with pytest.raises(ShapeError, match=r"faces must have shape \(M, 3\)"):
        Rig(rig.neutral, rig.deltas, rig.names, np.array([[0, 1, 2, 3]]))
    with pytest.raises(ShapeError, match="at least one vertex"):
        Rig(np.zeros((0, 3)), np.zeros((0, 0, 3)), (), np.zeros((0, 3), int))


def test_a_rig_with_no_targets_evaluates_to_its_neutral(make_rig):
    rig = make_rig(K=0)
    assert rig.K == 0 and rig.deltas.shape == (0, rig.V, 3)
    np.testing.assert_array_equal(evaluate(rig, np.zeros(0)), rig.neutral)
    np.testing.assert_array_equal(evaluate(rig, np.zeros((3, 0))), np.broadcast_to(rig.neutral, (3, rig.V, 3)))


# ---------------------------------------------------------------- drivers, flags, subsets
def _driven(make_rig):
    from blendrig import Driver

    rig = make_rig(K=4, seed=3)
    return (rig.with_driver("t3", Driver(0.1, (("t0", 0.5),), (("t1", "t2", 2.0),)))
               .with_flags("t3", "augmented"))


def test_drive_sets_driven_targets_from_the_others_and_clips_to_limits(make_rig):
    rig = _driven(make_rig).with_limits("t3", 0.0, 1.0)
    W = np.array([[0.2, 0.5, 0.4, 0.9], [1.0, 1.0, 1.0, 0.0]])
    out = rig.drive(W)
    assert out[0, 3] == pytest.approx(0.1 + 0.5 * 0.2 + 2.0 * 0.5 * 0.4)
    assert out[1, 3] == 1.0  # 2.6 clipped to the slider's limit
    np.testing.assert_array_equal(out[:, :3], W[:, :3])
    np.testing.assert_array_equal(rig.drive(W[0]), out[0])
    with pytest.raises(ShapeError, match=r"weights must have shape \(K,\) or \(T, K\) with K=4"):
        rig.drive(np.zeros((2, 3)))


def test_edits_keep_drivers_and_flags_consistent(make_rig):
    rig = _driven(make_rig)
    W = np.random.default_rng(0).random((5, 4))
    ren = rig.renamed({"t1": "jawOpen", "t3": "aug_1"})
    assert set(ren.drivers) == {"aug_1"} and ren.flags == {"aug_1": ("augmented",)}
    assert ren.drivers["aug_1"].products == (("jawOpen", "t2", 2.0),)
    np.testing.assert_allclose(ren.drive(W), rig.drive(W))
    back = ren.reordered(("aug_1", "t2", "jawOpen", "t0"))
    np.testing.assert_allclose(back.drive(W[:, [3, 2, 1, 0]]), rig.drive(W)[:, [3, 2, 1, 0]])
    # removing an input: its terms go (the target is gone, so it reads as 0)
    cut = rig.without_targets(["t2"])
    assert cut.drivers["t3"].products == () and cut.drivers["t3"].linear == (("t0", 0.5),)
    Wc = np.delete(W, 2, axis=1)
    Wz = W.copy()
    Wz[:, 2] = 0.0
    np.testing.assert_allclose(cut.drive(Wc)[:, 2], rig.drive(Wz)[:, 3])
    # removing the driven target drops its driver and flags
    gone = rig.without_targets(["t3"])
    assert not gone.drivers and not gone.flags
    with pytest.raises(BlendrigError, match="reads unknown targets"):
        rig.replace(drivers={"t3": {"bias": 0, "linear": {"nope": 1.0}, "pairs": []}})
    with pytest.raises(BlendrigError, match="must not read 't3' itself"):
        rig.replace(drivers={"t3": {"bias": 0, "linear": {"t3": 1.0}}})
    with pytest.raises(BlendrigError, match="drivers: 'x' is not a target"):
        rig.replace(drivers={"x": {"bias": 0}})
    # a misspelt key is refused, not dropped (its product terms would silently vanish)
    with pytest.raises(BlendrigError, match="the driver of 't3': a driver's keys are .*got products"):
        rig.replace(drivers={"t3": {"bias": 0, "products": [["t0", "t1", 1.0]]}})


def test_old_files_with_drivers_in_metadata_get_typed_fields(make_rig):
    rig = make_rig(K=3)
    old = rig.replace(metadata={"drivers": {"t2": {"bias": 0.5, "linear": {"t0": 1.0}, "pairs": []}},
                                "flags": {"t2": ["augmented"]}, "source": "x"})
    assert dict(old.metadata) == {"source": "x"}
    assert old.drivers["t2"].bias == 0.5 and old.flags["t2"] == ("augmented",)
    assert old.metadata_document()["drivers"]["t2"] == {"bias": 0.5, "linear": {"t0": 1.0}, "pairs": []}


@pytest.mark.parametrize("suffix", [".npz", ".glb", ""])
def test_drivers_and_flags_survive_rename_save_load(make_rig, tmp_path, suffix):
    import blendrig

    rig = _driven(make_rig).renamed({"t3": "aug_1"})
    path = tmp_path / f"rig{suffix}"
    blendrig.save(rig, path)
    back = blendrig.load(path)
    assert back.flags == {"aug_1": ("augmented",)}
    assert back.drivers["aug_1"] == rig.drivers["aug_1"]
    W = np.random.default_rng(1).random((4, 4))
    np.testing.assert_allclose(back.drive(W), rig.drive(W))


def test_subset_keeps_masks_inbetweens_combinations_and_parts(make_rig):
    from blendrig import Part

    base = make_rig(nx=6, ny=5, K=3, seed=4)
    rng = np.random.default_rng(4)
    V = base.V
    half = V // 2
    faces_a = base.faces[np.all(base.faces < half, axis=1)]
    faces_b = base.faces[np.all(base.faces >= half, axis=1)]
    rig = base.replace(
        faces=np.vstack([faces_a, faces_b]), polygon_ids=None,
        parts=(Part("a", 0, half, 0, len(faces_a)), Part("b", half, V, len(faces_a), len(faces_a) + len(faces_b))),
        masks=(rng.random(V), None, None), metadata={"rigid_vertices": [0, 1, half + 2]},
    ).with_inbetween("t0", 0.5, rng.normal(size=(V, 3))).with_combination(("t1", "t2"), rng.normal(size=(V, 3)))
    ids = np.array([half + 3, 1, 0, half + 2, 2] + list(range(half + 4, V)))
    sub = rig.subset(ids)
    keep = np.unique(ids)
    W = rng.random((3, 3))
    # the subset evaluates exactly the kept vertices of the whole rig
    np.testing.assert_allclose(blendrig_eval(sub, W), blendrig_eval(rig, W)[:, keep])
    assert [p.name for p in sub.parts] == ["a", "b"]
    assert sub.parts[0].vertex_stop == 3 and sub.V == len(keep)
    assert sub.metadata["rigid_vertices"] == [0, 1, 3]
    np.testing.assert_array_equal(sub.masks[0], rig.masks[0][keep])
    # the faces kept are those whose three vertices are kept, renumbered
    new = {int(v): i for i, v in enumerate(keep)}
    want = {tuple(new[int(v)] for v in f) for f in rig.faces if all(int(v) in new for v in f)}
    assert {tuple(map(int, f)) for f in sub.faces} == want
    part = rig.part("b")
    assert part.V == V - half and part.parts == (Part("b", 0, V - half, 0, len(faces_b)),)
    with pytest.raises(BlendrigError, match="vertex_ids"):
        rig.subset([V])


def blendrig_eval(rig, W):
    from blendrig import evaluate

    return evaluate(rig, W)


def test_cache_keeps_a_bounded_number_per_kind(make_rig):
    from blendrig.rig import CACHE_PER_KIND
    from blendrig.solve import solve_weights

    rig = make_rig(K=3)
    frames = np.repeat(rig.neutral[None], 2, axis=0)
    rng = np.random.default_rng(0)
    for _ in range(CACHE_PER_KIND + 5):  # a new confidence vector each time
        solve_weights(rig, frames, confidences=rng.random(rig.V) + 0.1)
    systems = [k for k in rig.cache if isinstance(k, tuple) and k[0] == "solve.system"]
    assert len(systems) == CACHE_PER_KIND


def test_scaled_and_in_units(make_rig):
    rig = make_rig(K=2).replace(units="m").with_inbetween("t0", 0.5, np.ones((30, 3)))
    cm = rig.in_units("cm")
    assert cm.units == "cm"
    np.testing.assert_allclose(cm.neutral, 100 * rig.neutral)
    np.testing.assert_allclose(cm.inbetweens[0].delta, 100.0)
    np.testing.assert_allclose(blendrig_eval(cm, [[0.3, 0.7]]), 100 * blendrig_eval(rig, [[0.3, 0.7]]))
    with pytest.raises(BlendrigError, match="units are unknown"):
        rig.replace(units=None).in_units("cm")
    with pytest.raises(BlendrigError, match="factor must be a finite number > 0"):
        rig.scaled(0)


def test_names_must_not_be_one_string_and_weights_must_be_real(make_rig):
    rig = make_rig(K=3)
    with pytest.raises(BlendrigError, match="names must be a sequence of target names, not one str"):
        Rig(rig.neutral, rig.deltas, "abc", rig.faces)
    with pytest.raises(ShapeError, match="weights must be real numbers; got a complex array"):
        evaluate(rig, np.array([1j, 0, 0]))
