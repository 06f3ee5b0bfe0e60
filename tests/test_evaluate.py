"""Evaluation: in-betweens, combinations, correctives, batches, dtypes, out=, the sparse path,
a naive reference loop and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import BlendrigError, ShapeError, evaluate
from blendrig.edit import extract_corrective
from blendrig.evaluate import Evaluator, basis, expand_weights, expanded_names


def _naive(rig, w):
    """Reference: f = b0 + sum_k w_k m_k d_k + in-betweens (hat weights) + correctives, one
    frame, written from the definitions without the stacked basis."""
    w = np.where(rig.muted, 0.0, np.asarray(w, float))
    f = np.array(rig.neutral)
    by_target = {}
    for b in rig.inbetweens:
        by_target.setdefault(b.target, []).append((b.weight, b.delta))
    for k, name in enumerate(rig.names):
        mask = np.ones(rig.V) if rig.masks[k] is None else rig.masks[k]
        knots = sorted([(0.0, np.zeros((rig.V, 3))), (1.0, rig.deltas[k])] + by_target.get(name, []),
                       key=lambda kv: kv[0])
        x = w[k]
        i = 1
        while i < len(knots) - 1 and x >= knots[i][0]:
            i += 1
        (x0, d0), (x1, d1) = knots[i - 1], knots[i]
        t = (x - x0) / (x1 - x0)
        f += ((1 - t) * d0 + t * d1) * mask[:, None]
    for c in rig.combinations:
        ws = [w[rig.index(m)] for m in c.members]
        f += (np.prod(ws) if c.method == "product" else min(ws)) * c.delta
    return f


@pytest.fixture
def full_rig(make_rig):
    """Four targets with masks, a mute, two in-betweens on one target, one on another and two
    combinations (product and min)."""
    rng = np.random.default_rng(7)
    rig = make_rig(K=4, seed=5)
    sh = (rig.V, 3)
    rig = rig.with_inbetween("t0", 0.3, rng.normal(size=sh)).with_inbetween("t0", 0.7, rng.normal(size=sh))
    rig = rig.with_inbetween("t2", 0.5, rng.normal(size=sh))
    rig = rig.with_combination(("t0", "t1"), rng.normal(size=sh))
    rig = rig.with_combination(("t1", "t2", "t3"), rng.normal(size=sh), "min")
    return rig.with_mask("t3", rng.uniform(size=rig.V))


# ---------------------------------------------------------------- in-betweens
def test_inbetween_is_exact_at_its_knots_and_linear_between(make_rig):
    rig = make_rig(K=2)
    mid = np.random.default_rng(1).normal(size=(rig.V, 3))
    d = rig.deltas[0]
    rig = rig.with_inbetween("t0", 0.5, mid)
    at = lambda x: evaluate(rig, [x, 0.0]) - rig.neutral  # noqa: E731
    np.testing.assert_allclose(at(0.0), 0, atol=1e-15)
    np.testing.assert_allclose(at(0.5), mid, rtol=0, atol=1e-14)     # the stored shape, exactly
    np.testing.assert_allclose(at(1.0), d, rtol=0, atol=1e-14)
    np.testing.assert_allclose(at(0.25), mid / 2, atol=1e-14)        # midway: the average
    np.testing.assert_allclose(at(0.75), (mid + d) / 2, atol=1e-14)
    # beyond the last knot the last segment continues; below 0 the first one
    np.testing.assert_allclose(at(1.5), d + (d - mid), atol=1e-13)
    np.testing.assert_allclose(at(-0.5), -mid, atol=1e-13)


def test_several_inbetweens_and_one_above_one(make_rig):
    rig = make_rig(K=1)
    rng = np.random.default_rng(2)
    a, b, c = (rng.normal(size=(rig.V, 3)) for _ in range(3))
    d = rig.deltas[0]
    rig = rig.with_inbetween("t0", 0.6, b).with_inbetween("t0", 0.2, a).with_inbetween("t0", 1.5, c)
    at = lambda x: evaluate(rig, [x]) - rig.neutral  # noqa: E731
    for x, want in [(0.2, a), (0.6, b), (1.0, d), (1.5, c), (0.4, (a + b) / 2), (0.8, (b + d) / 2),
                    (1.25, (d + c) / 2), (0.1, a / 2), (2.0, c + (c - d))]:
        np.testing.assert_allclose(at(x), want, atol=1e-13, err_msg=f"w={x}")


def test_a_negative_inbetween_shapes_the_negative_side(make_rig):
    rig = make_rig(K=1)
    neg = np.full((rig.V, 3), 0.3)
    rig = rig.with_inbetween("t0", -1.0, neg)
    np.testing.assert_allclose(evaluate(rig, [-1.0]), rig.neutral + neg)
    np.testing.assert_allclose(evaluate(rig, [-0.5]), rig.neutral + neg / 2)
    np.testing.assert_allclose(evaluate(rig, [0.5]), rig.neutral + rig.deltas[0] / 2)


def test_expanded_weights_are_hat_functions_in_glTF_order(full_rig):
    names = expanded_names(full_rig)
    assert names == ("t0", "t1", "t2", "t3", "t0@0.30", "t0@0.70", "t2@0.50", "t0*t1", "t1*t2*t3")
    W = expand_weights(full_rig, [0.5, 0.4, 0.25, 0.9])
    want = {"t0": 0.0, "t0@0.30": 0.5, "t0@0.70": 0.5, "t2": 0.0, "t2@0.50": 0.5,
            "t1": 0.4, "t3": 0.9, "t0*t1": 0.2, "t1*t2*t3": 0.25}
    np.testing.assert_allclose(W, [want[n] for n in names], atol=1e-15)
    assert expand_weights(full_rig, np.zeros((3, 4))).shape == (3, 9)
    assert basis(full_rig).shape == (10, 3 * full_rig.V)


# ---------------------------------------------------------------- combinations and correctives
def test_combination_weight_is_the_product_or_the_minimum(make_rig):
    rig = make_rig(K=3)
    c = np.random.default_rng(3).normal(size=(rig.V, 3))
    w = np.array([0.5, 0.8, 0.2])
    lin = evaluate(rig, w)
    prod = rig.with_combination(("t0", "t1", "t2"), c)
    np.testing.assert_allclose(evaluate(prod, w) - lin, 0.5 * 0.8 * 0.2 * c, atol=1e-14)
    low = rig.with_combination(("t0", "t1"), c, "min")
    np.testing.assert_allclose(evaluate(low, w) - lin, 0.5 * c, atol=1e-14)
    # inactive when a member is at zero
    np.testing.assert_allclose(evaluate(prod, [0.0, 1, 1]), evaluate(rig, [0.0, 1, 1]))


def test_extracted_corrective_reproduces_the_sculpt_at_its_pose(make_rig):
    rig = make_rig(K=3)
    sculpt = rig.neutral + np.random.default_rng(4).normal(scale=0.2, size=(rig.V, 3))
    w = np.array([0.6, 0.5, 0.3])
    for method in ("product", "min"):
        fixed = extract_corrective(rig, ("t0", "t1"), w, sculpt, method=method)
        np.testing.assert_allclose(evaluate(fixed, w), sculpt, atol=1e-12)
        # the linear part is untouched: with t1 off the corrective is off
        np.testing.assert_allclose(evaluate(fixed, [0.6, 0, 0.3]), evaluate(rig, [0.6, 0, 0.3]))
    # extracting again at another pose replaces the corrective rather than stacking one more
    w2 = np.array([0.9, 0.9, 0.0])
    again = extract_corrective(fixed, ("t1", "t0"), w2, sculpt)
    assert len(again.combinations) == 1
    np.testing.assert_allclose(evaluate(again, w2), sculpt, atol=1e-12)
    with pytest.raises(BlendrigError, match=r"does not activate combination t0\*t1"):
        extract_corrective(rig, ("t0", "t1"), [0.5, 0, 0], sculpt)


# ---------------------------------------------------------------- the vectorised path
def test_vectorised_evaluation_equals_a_naive_per_target_loop(full_rig):
    rig = full_rig.with_muted("t1", True)
    rng = np.random.default_rng(8)
    W = rng.uniform(-0.3, 1.4, size=(25, rig.K))
    frames = evaluate(rig, W)
    for t in range(len(W)):
        np.testing.assert_allclose(frames[t], _naive(rig, W[t]), rtol=0, atol=1e-12)
    frames2 = evaluate(full_rig, W)
    np.testing.assert_allclose(frames2[3], _naive(full_rig, W[3]), atol=1e-12)


def test_batch_equals_single_frames(full_rig):
    W = np.random.default_rng(9).uniform(size=(40, full_rig.K))
    batch = evaluate(full_rig, W)
    assert batch.shape == (40, full_rig.V, 3)
    for t in (0, 7, 39):
        single = evaluate(full_rig, W[t])
        assert single.shape == (full_rig.V, 3)
        np.testing.assert_allclose(single, batch[t], rtol=0, atol=1e-13)


def test_float32_and_float64_agree(full_rig):
    W = np.random.default_rng(10).uniform(size=(20, full_rig.K))
    f64 = evaluate(full_rig, W)
    for w in (W, W[0]):
        f32 = evaluate(full_rig, w, dtype=np.float32)
        assert f32.dtype == np.float32
        np.testing.assert_allclose(f32, f64 if w.ndim == 2 else f64[0], rtol=0, atol=1e-5)
    assert evaluate(full_rig, W).dtype == np.float64


def test_out_is_reused_and_checked(full_rig):
    rig = full_rig
    W = np.random.default_rng(11).uniform(size=(5, rig.K))
    for dtype in (np.float64, np.float32):
        out = np.full((5, rig.V, 3), np.nan, dtype)
        got = evaluate(rig, W, out=out)
        assert got is out
        np.testing.assert_allclose(out, evaluate(rig, W), atol=1e-5)
        one = np.empty((rig.V, 3), dtype)
        assert evaluate(rig, W[2], out=one) is one
        np.testing.assert_allclose(one, out[2], atol=1e-6)
    with pytest.raises(ShapeError, match=r"out must be a C-contiguous float64 array of shape \(5, 30, 3\); got float64 \(4, 30, 3\)"):
        evaluate(rig, W, out=np.empty((4, rig.V, 3)))
    with pytest.raises(ShapeError, match=r"out must be a C-contiguous float64 array of shape \(30, 3\); got float32"):
        evaluate(rig, W[0], out=np.empty((rig.V, 3), np.float32), dtype=np.float64)
    with pytest.raises(ShapeError, match="non-contiguous"):
        evaluate(rig, W, out=np.empty((5, rig.V, 6))[:, :, ::2])
    ro = np.empty((5, rig.V, 3))
    ro.flags.writeable = False
    with pytest.raises(ShapeError, match="out must be writeable"):
        evaluate(rig, W, out=ro)
    with pytest.raises(ShapeError, match="out must be a numpy array"):
        evaluate(rig, W, out=[[0.0] * 3] * rig.V)  # type: ignore[arg-type]


def test_the_callers_weights_are_not_modified(full_rig):
    W = np.random.default_rng(12).uniform(size=(3, full_rig.K))
    keep = W.copy()
    evaluate(full_rig.with_muted("t0"), W)
    np.testing.assert_array_equal(W, keep)
    assert W.flags.writeable


# ---------------------------------------------------------------- the sparse path
def _sparse_rig(make_rig):
    """Localized targets: each moves a few vertices only (a third of its entries non-zero at most)."""
    rig = make_rig(nx=10, ny=8, K=6, seed=13)
    rng = np.random.default_rng(13)
    d = np.array(rig.deltas)
    for k in range(rig.K):
        d[k, rng.uniform(size=rig.V) > 0.1 + 0.1 * k] = 0.0
    return rig.replace(deltas=d)


@pytest.mark.parametrize("T", [1, 4, 16, 17, 40])
def test_sparse_and_dense_paths_agree(make_rig, T):
    rig = _sparse_rig(make_rig)
    W = np.random.default_rng(T).uniform(-0.5, 1.5, size=(T, rig.K))
    dense = Evaluator(rig, sparse=False)(W)
    for mode in (True, "auto"):
        for dtype in (np.float64, np.float32):
            ev = Evaluator(rig, dtype, sparse=mode)
            np.testing.assert_allclose(ev(W), dense, rtol=0, atol=1e-12 if dtype == np.float64 else 1e-5)
            np.testing.assert_allclose(ev(W[0]), dense[0], rtol=0, atol=1e-12 if dtype == np.float64 else 1e-5)
    assert Evaluator(rig, sparse=False).sparse_terms.size == 0
    assert Evaluator(rig, sparse=True).sparse_terms.tolist() == list(range(rig.K))


def test_auto_goes_sparse_only_when_the_csr_form_is_much_smaller(make_rig):
    rig = make_rig(K=3)
    assert Evaluator(rig, sparse="auto").sparse_terms.size == 0       # random deltas: dense
    d = np.array(rig.deltas)
    d[:, 3:] = 0.0                     # three vertices of 30 move: a tenth of the bytes
    assert Evaluator(rig.replace(deltas=d), sparse="auto").sparse_terms.tolist() == [0, 1, 2]
    # a tolerance counts too: tiny values do not make a target dense
    noisy = d + 1e-9 * np.random.default_rng(0).normal(size=d.shape)
    assert Evaluator(rig.replace(deltas=noisy), sparse="auto").sparse_terms.size == 0
    assert Evaluator(rig.replace(deltas=noisy), sparse="auto", tol=1e-6).sparse_terms.size == 3


def test_tolerance_drops_tiny_values_from_sparse_terms_only(make_rig):
    rig = _sparse_rig(make_rig)
    d = np.array(rig.deltas)
    tiny = (np.abs(d) > 0) & (np.abs(d) < 0.05)
    W = np.random.default_rng(14).uniform(size=(3, rig.K))
    lossy = Evaluator(rig, sparse=True, tol=0.05)
    # the same as a dense evaluation of the rig with those values zeroed
    np.testing.assert_allclose(lossy(W), Evaluator(rig.replace(deltas=np.where(tiny, 0, d)), sparse=False)(W), atol=1e-12)
    assert not np.allclose(lossy(W), evaluate(rig, W))
    # tol only acts on sparse terms: with sparse=False the evaluation stays exact
    np.testing.assert_allclose(Evaluator(rig, sparse=False, tol=0.05)(W), evaluate(rig, W), atol=1e-12)
    # tol=0 is lossless
    np.testing.assert_allclose(Evaluator(rig, sparse=True, tol=0.0)(W), evaluate(rig, W), atol=1e-12)
    # long batches take the dense product, which ignores the tolerance
    W40 = np.random.default_rng(15).uniform(size=(40, rig.K))
    np.testing.assert_allclose(lossy(W40), evaluate(rig, W40), atol=1e-12)


def test_sparse_path_includes_inbetweens_combinations_and_masks(full_rig):
    W = np.random.default_rng(16).uniform(size=(2, full_rig.K))
    np.testing.assert_allclose(Evaluator(full_rig, sparse=True)(W), Evaluator(full_rig, sparse=False)(W), atol=1e-12)


def test_evaluator_options_are_checked(grid_rig):
    with pytest.raises(BlendrigError, match="sparse must be 'auto', True or False; got 'yes'"):
        Evaluator(grid_rig, sparse="yes")
    with pytest.raises(BlendrigError, match="tol must be a finite number >= 0; got -1.0"):
        Evaluator(grid_rig, tol=-1)
    with pytest.raises(BlendrigError, match="tol must be a number"):
        Evaluator(grid_rig, tol="x")  # type: ignore[arg-type]
    with pytest.raises(BlendrigError, match="dtype must be float32 or float64; got int64"):
        Evaluator(grid_rig, np.int64)
    with pytest.raises(BlendrigError, match="dtype must be float32 or float64; got float16"):
        evaluate(grid_rig, np.zeros(grid_rig.K), dtype=np.float16)
    with pytest.raises(BlendrigError, match="rig must be a Rig; got dict"):
        evaluate({}, np.zeros(3))  # type: ignore[arg-type]


# ---------------------------------------------------------------- bad weights
def test_bad_weights_are_refused_with_clear_messages(grid_rig):
    K = grid_rig.K
    w = np.zeros(K)
    w[1] = np.nan
    with pytest.raises(ShapeError, match="weights contains 1 NaN or inf values"):
        evaluate(grid_rig, w)
    with pytest.raises(ShapeError, match=r"weights must have shape \(K,\) or \(T, K\) with K=4; got \(5,\)"):
        evaluate(grid_rig, np.zeros(5))
    with pytest.raises(ShapeError, match=r"with K=4; got \(2, 3\)"):
        evaluate(grid_rig, np.zeros((2, 3)))
    with pytest.raises(ShapeError, match=r"with K=4; got \(1, 2, 4\)"):
        evaluate(grid_rig, np.zeros((1, 2, 4)))
    with pytest.raises(ShapeError, match=r"with K=4; got \(\)"):
        evaluate(grid_rig, 0.5)
    with pytest.raises(ShapeError, match="weights must be a numeric array"):
        evaluate(grid_rig, ["a", "b", "c", "d"])


def test_an_empty_batch_gives_no_frames(grid_rig):
    assert evaluate(grid_rig, np.zeros((0, grid_rig.K))).shape == (0, grid_rig.V, 3)


# ---------------------------------------------------------------- real data
def test_ict_rig_evaluates_its_own_targets(ict_rig):
    rig = ict_rig
    assert (rig.V, rig.K) == (26719, 57)
    k = rig.index("jawOpen")
    np.testing.assert_allclose(evaluate(rig, np.eye(rig.K)[k]), rig.shapes[k], atol=1e-12)
    W = np.random.default_rng(17).uniform(size=(3, rig.K))
    f32 = evaluate(rig, W, dtype=np.float32)
    np.testing.assert_allclose(f32, evaluate(rig, W), atol=1e-3)  # cm units, values ~10
    np.testing.assert_allclose(Evaluator(rig, sparse=True)(W[0]), evaluate(rig, W[0]), atol=1e-10)
