"""Expression cloning (by name, by mapping, linear with held-out strength) and movement
matching under fixed and dependent limits: planted truth, the real Live Link take, errors."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.errors import BlendrigError, FormatError
from blendrig.transfer.cloning import clone_by_mapping, fit_linear_cloning, read_mapping
from blendrig.transfer.movement import clip_frames, derivative_error, movement_match, parse_limit


def test_mapping_csv_round_trip_and_names_across_conventions(tmp_path):
    p = tmp_path / "map.csv"
    p.write_text("source,target,scale\nJawOpen,jaw,0.5\neyeBlinkLeft,blink,\nmouthSmile_L,blink,2\n")
    rows = read_mapping(p)
    assert rows == [("JawOpen", "jaw", 0.5), ("eyeBlinkLeft", "blink", 1.0), ("mouthSmile_L", "blink", 2.0)]
    W = np.array([[0.4, 0.2, 0.1], [1.0, 0.0, 0.5]])  # jawOpen, eyeBlink_L, mouthSmileLeft
    out = clone_by_mapping(W, ["jawOpen", "eyeBlink_L", "mouthSmileLeft"], ["blink", "jaw", "other"], rows)
    assert np.allclose(out, [[0.2 + 0.2, 0.2, 0], [0.0 + 1.0, 0.5, 0]])
    with pytest.raises(BlendrigError, match="'JawOpen', which is not a source curve"):
        clone_by_mapping(W, ["a", "b", "c"], ["jaw", "blink"], rows)
    bad = tmp_path / "bad.csv"
    bad.write_text("source,target,scale\nJawOpen,jaw,x\n")
    with pytest.raises(FormatError, match="line 2: scale must be a number"):
        read_mapping(bad)
    bad.write_text("from,to\n")
    with pytest.raises(FormatError, match="header must be source,target,scale"):
        read_mapping(bad)


def test_linear_cloning_recovers_a_planted_map_and_picks_l2_on_held_out_poses():
    rng = np.random.default_rng(0)
    n, m, p = 6, 4, 60
    E = rng.normal(size=(m, n))
    W = rng.uniform(0, 1, size=(p, n))
    V = W @ E.T
    fit = fit_linear_cloning(W, V)
    assert np.allclose(fit.matrix, E, atol=1e-6) and fit.held_out_error < 1e-6
    # noisy targets with few poses: a positive strength wins on held-out poses
    Wn = rng.uniform(0, 1, size=(8, n))
    Vn = Wn @ E.T + rng.normal(scale=0.5, size=(8, m))
    noisy = fit_linear_cloning(Wn, Vn)
    assert noisy.l2 > 0 and noisy.errors[noisy.l2] <= noisy.errors[0.0]
    test = rng.uniform(0, 1, size=(200, n))
    assert np.abs(noisy.apply(test) - test @ E.T).mean() < np.abs(
        fit_linear_cloning(Wn, Vn, l2=0.0).apply(test) - test @ E.T).mean()
    with pytest.raises(BlendrigError, match="p >= n corresponding poses.*3 poses for 6"):
        fit_linear_cloning(W[:3], V[:3])


def test_limits_parse_and_refuse_what_they_should():
    names = ["jawOpen", "mouthSmile_L", "mouthSmile_R"]
    lim = parse_limit("jawOpen<=1-0.3*mouthSmile_L", names)
    assert lim.upper and lim.bias == 1.0 and lim.terms == (("mouthSmile_L", -0.3),)
    assert np.allclose(lim.bound({"mouthSmile_L": np.array([0.0, 1.0])}), [1.0, 0.7])
    assert parse_limit("jawOpen >= (mouthSmile_L + mouthSmile_R)/4", names).terms == (
        ("mouthSmile_L", 0.25), ("mouthSmile_R", 0.25))
    for text, msg in [("jawOpen<1", "does not parse"), ("jawOpen<=1-", "does not parse"),
                      ("jawOpen<=mouthSmile_L*mouthSmile_R", "not linear"),
                      ("jawOpen<=1-0.3*mouthSmle_L", "unknown target 'mouthSmle_L'; did you mean mouthSmile_L"),
                      ("jaw<=1", "unknown target 'jaw'"), ("jawOpen<=__import__('os')", "does not parse"),
                      ("jawOpen<=1+jawOpen", "on both sides")]:
        with pytest.raises(BlendrigError, match=msg):
            parse_limit(text, names)
    with pytest.raises(BlendrigError, match="cycle"):
        movement_match(np.zeros((5, 2)), ["a", "b"], np.zeros(2), np.ones(2),
                       [parse_limit("a<=1-b"), parse_limit("b<=1-a")])


def test_movement_matching_keeps_the_shape_where_clipping_flattens_it():
    # Fig. 8 of paper 001: a bump over the limit; the matched curve stays under it, keeps the
    # bump's derivatives better than clipping, and inside the limits equals the source
    t = np.linspace(0, 1, 200)
    s = 0.2 + 0.9 * np.exp(-((t - 0.5) / 0.1) ** 2)
    S = np.stack([s, 0.5 * np.ones_like(t)], axis=1)
    res = movement_match(S, ["jaw", "smile"], np.zeros(2), np.array([0.8, 1.0]))
    assert res.weights[:, 0].max() <= 0.8 and res.weights.min() >= 0
    assert res.derivative_error < 0.8 * res.derivative_error_clipping
    assert np.allclose(res.weights[:, 1], 0.5)
    assert res.limited_frames == int((s > 0.8).sum())
    # within the limits: the source itself
    inside = movement_match(S * 0.5, ["jaw", "smile"], np.zeros(2), np.ones(2))
    assert np.allclose(inside.weights, S * 0.5, atol=1e-9)


@pytest.fixture(scope="module")
def take(livelink_csv):
    import blendrig

    return blendrig.load_weights(livelink_csv)


def test_movement_matching_on_the_real_take(take):
    names = take.names
    W = np.asarray(take.weights)
    j, s = names.index("jawOpen"), names.index("mouthSmileLeft")
    limits = [parse_limit("jawOpen<=0.35", names), parse_limit("jawOpen<=1-0.3*mouthSmileLeft", names)]
    res = movement_match(W, names, np.zeros(take.K), np.ones(take.K), limits)
    w = res.weights
    assert w.min() >= 0 and w.max() <= 1
    assert (w[:, j] <= np.minimum(0.35, 1 - 0.3 * w[:, s])).all()
    assert res.limited_frames > 100  # the take opens the jaw past 0.35 often
    assert res.derivative_error < res.derivative_error_clipping
    jaw = lambda a: derivative_error(a[:, [j]], W[:, [j]])  # noqa: E731
    assert jaw(w) < 0.75 * jaw(res.clipped)
    clipped = clip_frames(W, names, np.zeros(take.K), np.ones(take.K), limits)
    assert np.array_equal(clipped, res.clipped)
