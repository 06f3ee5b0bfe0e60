"""The One Euro filter: value for value the reference package's (oneeurofilter, by the method's
authors), vectorised over channels; less jitter than the raw curve on a still signal, less lag
than a heavy low-pass on a step."""

from __future__ import annotations

import os

import numpy as np
import pytest

from blendrig.capture.oneeuro import OneEuroFilter, one_euro
from blendrig.errors import BlendrigError


def _reference():
    try:
        from OneEuroFilter import OneEuroFilter as Ref
    except ImportError:
        if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
            raise
        pytest.skip("oneeurofilter (the [dev] extra) is not installed")
    return Ref


@pytest.mark.parametrize("beta", [0.0, 0.7, 5.0])
def test_matches_the_reference_package(beta):
    Ref = _reference()
    rng = np.random.default_rng(0)
    T = 300
    t = 1.0 + np.cumsum(rng.uniform(0.01, 0.06, T))  # uneven steps; the package reads t = 0 as "no time"
    X = np.stack([np.sin(3 * t), np.cos(5 * t)], axis=1) + rng.normal(0, 0.05, (T, 2))
    ours = one_euro(X, times=t, min_cutoff=1.3, beta=beta, d_cutoff=0.9)
    for c in range(2):
        ref = Ref(30.0, 1.3, beta, 0.9)
        want = np.array([ref(x, tt) for x, tt in zip(X[:, c], t)])
        np.testing.assert_allclose(ours[:, c], want, rtol=0, atol=1e-12)


def test_jitter_down_and_a_step_followed():
    rng = np.random.default_rng(1)
    still = 0.3 + rng.normal(0, 0.02, 300)
    f = one_euro(still, fps=30)
    assert f[30:].std() < 0.5 * still[30:].std()
    step = np.r_[np.zeros(30), np.ones(30)]
    s = one_euro(step, fps=30)
    # past half-way within two frames of the step (beta makes the cut-off follow the speed)
    assert np.argmax(s > 0.5) - 30 <= 2
    slow = one_euro(step, fps=30, beta=0.0)
    assert np.argmax(slow > 0.5) > np.argmax(s > 0.5)


def test_bad_input():
    with pytest.raises(BlendrigError, match="min_cutoff must be a number > 0"):
        OneEuroFilter(min_cutoff=0)
    with pytest.raises(BlendrigError, match="beta must be"):
        OneEuroFilter(beta=-1)
    f = OneEuroFilter()
    f([0.0, 1.0])
    with pytest.raises(BlendrigError, match=r"shape \(2,\)"):
        f([0.0, 1.0, 2.0])
    assert np.isfinite(f([np.nan, 1.0])).all()  # a NaN holds the channel
