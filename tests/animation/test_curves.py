"""Animation: step / linear / cubic-spline sampling against hand-computed values, select,
resample, and the error paths."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.animation import INTERPOLATIONS, Animation
from blendrig.errors import BlendrigError, ShapeError


@pytest.fixture
def ramp() -> Animation:
    # two curves, keys at 0, 1, 3 s
    return Animation([0.0, 1.0, 3.0], [[0.0, 1.0], [1.0, 0.0], [0.0, 2.0]], ("a", "b"))


def test_properties(ramp):
    assert ramp.T == 3 and ramp.K == 2 and ramp.duration == 3.0
    assert ramp.fps == pytest.approx(2 / 3)
    assert Animation([1.0], [[0.5]], ("a",)).fps is None
    assert INTERPOLATIONS == ("step", "linear", "cubicspline")


def test_linear_hand_values(ramp):
    got = ramp.sample([0.0, 0.25, 1.0, 2.0, 2.5, 3.0])
    want = [[0, 1], [0.25, 0.75], [1, 0], [0.5, 1.0], [0.25, 1.5], [0, 2]]
    np.testing.assert_allclose(got, want, atol=1e-15)


def test_clamped_outside_the_keys(ramp):
    np.testing.assert_array_equal(ramp.sample([-5.0, 10.0]), [[0, 1], [0, 2]])


def test_step_hand_values(ramp):
    s = Animation(ramp.times, ramp.weights, ramp.names, interpolation="step")
    got = s.sample([0.0, 0.999, 1.0, 2.9, 3.0, 4.0])
    want = [[0, 1], [0, 1], [1, 0], [1, 0], [0, 2], [0, 2]]
    np.testing.assert_array_equal(got, want)


def test_cubicspline_hand_value():
    # keys (0, 0) and (2, 1); out-tangent at key 0 = 0.5, in-tangent at key 1 = -1 (per second).
    # u = 0.5, dt = 2: h00 = 0.5, h10 = 0.125, h01 = 0.5, h11 = -0.125
    # p = 0.125*2*0.5 + 0.5*1 + (-0.125)*2*(-1) = 0.875
    a = Animation([0.0, 2.0], [[0.0], [1.0]], ("a",), interpolation="cubicspline",
                  in_tangents=[[9.0], [-1.0]], out_tangents=[[0.5], [9.0]])
    assert a.sample([1.0])[0, 0] == pytest.approx(0.875)
    np.testing.assert_allclose(a.sample([0.0, 2.0])[:, 0], [0.0, 1.0])   # through the keys


def test_cubicspline_reproduces_a_cubic():
    # Hermite interpolation with the exact derivatives is exact for a cubic polynomial.
    f = lambda t: t ** 3 - 2 * t + 1          # noqa: E731
    df = lambda t: 3 * t ** 2 - 2             # noqa: E731
    keys = np.array([0.0, 0.4, 1.5, 3.0])
    w = np.stack([f(keys), 2 * f(keys)], axis=1)
    d = np.stack([df(keys), 2 * df(keys)], axis=1)
    a = Animation(keys, w, ("x", "y"), interpolation="cubicspline", in_tangents=d, out_tangents=d)
    t = np.linspace(0, 3, 37)
    np.testing.assert_allclose(a.sample(t), np.stack([f(t), 2 * f(t)], axis=1), atol=1e-12)


def test_cubicspline_default_tangents_are_zero():
    a = Animation([0.0, 1.0], [[0.0], [1.0]], ("a",), interpolation="cubicspline")
    assert a.in_tangents.shape == (2, 1) and not a.in_tangents.any()
    assert a.sample([0.5])[0, 0] == pytest.approx(0.5)      # smoothstep at u = 0.5
    assert a.sample([0.25])[0, 0] == pytest.approx(3 * 0.25 ** 2 - 2 * 0.25 ** 3)


def test_repeated_time_is_a_jump():
    a = Animation([0.0, 1.0, 1.0, 2.0], [[0.0], [1.0], [5.0], [6.0]], ("a",))
    np.testing.assert_allclose(a.sample([0.5, 1.0, 1.5])[:, 0], [0.5, 5.0, 5.5])


def test_single_key():
    a = Animation([0.3], [[0.2, 0.4]], ("a", "b"), {"HeadYaw": [0.1]})
    np.testing.assert_array_equal(a.sample([0.0, 1.0]), [[0.2, 0.4], [0.2, 0.4]])
    np.testing.assert_array_equal(a.sample_channels([5.0])["HeadYaw"], [0.1])


def test_channels_sampled_linearly_or_stepped():
    a = Animation([0.0, 1.0], [[0.0], [1.0]], ("a",), {"HeadYaw": [0.0, -2.0]})
    assert a.sample_channels([0.25])["HeadYaw"][0] == pytest.approx(-0.5)
    s = Animation([0.0, 1.0], [[0.0], [1.0]], ("a",), {"HeadYaw": [0.0, -2.0]}, interpolation="step")
    assert s.sample_channels([0.75])["HeadYaw"][0] == 0.0


def test_from_frames_and_resample():
    w = np.arange(10.0)[:, None] * [1.0, -1.0]
    a = Animation.from_frames(w, ("a", "b"), fps=30)
    assert a.T == 10 and a.duration == pytest.approx(9 / 30) and a.fps == pytest.approx(30)
    r = a.resample(60)
    assert r.T == 19 and r.interpolation == "linear"
    np.testing.assert_allclose(r.weights[:, 0], np.arange(19) / 2)      # a straight line stays one
    r = a.resample(7)
    assert r.T == 3                                                        # 0, 1/7, 2/7 <= 0.3 s
    np.testing.assert_allclose(r.weights[:, 0], np.arange(3) / 7 * 30)


def test_select_reorders_and_fills():
    a = Animation([0.0, 1.0], [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], ("a", "b", "c"), {"HeadYaw": [0.0, 1.0]})
    s = a.select(["c", "zz", "a"], fill=0.5)
    assert s.names == ("c", "zz", "a")
    np.testing.assert_array_equal(s.weights, [[3.0, 0.5, 1.0], [6.0, 0.5, 4.0]])
    assert tuple(s.channels) == ("HeadYaw",)
    assert a.select([]).K == 0
    c = Animation([0.0, 1.0], [[1.0, 2.0], [3.0, 4.0]], ("a", "b"), interpolation="cubicspline",
                  in_tangents=[[1.0, 2.0], [3.0, 4.0]], out_tangents=[[5.0, 6.0], [7.0, 8.0]])
    s = c.select(["b", "new"])
    np.testing.assert_array_equal(s.in_tangents, [[2.0, 0.0], [4.0, 0.0]])
    np.testing.assert_array_equal(s.out_tangents, [[6.0, 0.0], [8.0, 0.0]])


def test_immutable_and_copies():
    w = np.array([[0.0], [1.0]])
    a = Animation([0.0, 1.0], w, ("a",))
    w[0, 0] = 9.0
    assert a.weights[0, 0] == 0.0
    with pytest.raises(ValueError):
        a.weights[0, 0] = 1.0
    with pytest.raises(TypeError):
        a.channels["x"] = np.zeros(2)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(times=[], weights=np.zeros((0, 1)), names=("a",)), BlendrigError, "at least one key"),
    (dict(times=[0.0, 2.0, 1.0], weights=np.zeros((3, 1)), names=("a",)), BlendrigError, r"non-decreasing; times\[2\]=1.0"),
    (dict(times=[0.0, 1.0], weights=np.zeros((2, 2)), names=("a",)), ShapeError, r"weights must have shape \(2, 1\)"),
    (dict(times=[0.0, 1.0], weights=np.zeros((2, 2)), names=("a", "a")), BlendrigError, "unique"),
    (dict(times=[0.0, 1.0], weights=np.zeros((2, 1)), names=("a",), interpolation="bezier"), BlendrigError, "interpolation must be one of"),
    (dict(times=[0.0, np.nan], weights=np.zeros((2, 1)), names=("a",)), ShapeError, "NaN"),
    (dict(times=[0.0, 1.0], weights=[[0.0], [np.inf]], names=("a",)), ShapeError, "weights contains 1 NaN or inf"),
    (dict(times=[0.0, 1.0], weights=np.zeros((2, 1)), names=("a",), channels={"h": [1.0]}), ShapeError, r"channel 'h' must have shape \(2,\)"),
    (dict(times=[0.0, 1.0], weights=np.zeros((2, 1)), names=("a",), interpolation="cubicspline",
          in_tangents=np.zeros((3, 1))), ShapeError, "in_tangents must have shape"),
])
def test_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        Animation(**kwargs)


def test_bad_rates_and_sample_times(ramp):
    with pytest.raises(BlendrigError, match="fps must be > 0"):
        ramp.resample(0)
    with pytest.raises(BlendrigError, match="fps must be > 0"):
        Animation.from_frames(np.zeros((2, 1)), ("a",), fps=-1)
    with pytest.raises(ShapeError, match="times must have shape"):
        ramp.sample(np.zeros((2, 2)))
