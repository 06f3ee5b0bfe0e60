"""``personalize_session(paper=True)`` against paper 000's equations written out here with plain
numpy (eqs. 4 and 7–12, §4.2.2's frames ignored, the 80% stop) on a planted session."""

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.personalize import personalize_session
from blendrig.personalize.session import PAPER

T = 620


def _session(make_rig):
    """A template, and a planted person on it: another neutral, deltas scaled per target, one
    shape the template lacks (active with w0·w1), capture noise and broken frames at 300."""
    rng = np.random.default_rng(0)
    tpl = make_rig(nx=8, ny=6, K=4, seed=0)
    W = rng.random((T, tpl.K)) ** 2
    neutral = tpl.neutral + 0.05 * np.sin(tpl.neutral)
    deltas = tpl.deltas * np.array([1.3, 0.8, 1.1, 0.9])[:, None, None]
    extra = 0.6 * np.cos(3 * tpl.neutral)
    F = neutral + np.einsum("tk,kvc->tvc", W, deltas) + (W[:, 0] * W[:, 1])[:, None, None] * extra
    F += rng.normal(scale=1e-3, size=F.shape)
    F[[300, 301, 600]] += rng.normal(scale=0.3, size=(3,) + F.shape[1:])  # broken, near 300·k
    return tpl, F.astype(np.float32), W


def _paper(F, W, target_fraction=0.8, max_targets=5):
    """The paper's method, equation by equation (no library code)."""
    T, V, _ = F.shape
    X = F.reshape(T, -1).astype(np.float64)
    r = np.arange(T) % 300
    usable = np.minimum(r, 300 - r) > 5                       # §4.2.2: 300·k ± 5 ignored
    A = np.hstack([np.ones((T, 1)), W])
    theta = np.linalg.lstsq(A[usable], X[usable], rcond=None)[0]   # eq. 4, plain LR
    lr = theta.copy()
    Wcur = W.copy()

    def mse(A_, th):
        return np.sum((X - A_ @ th) ** 2, axis=1) / V

    def top10(m):
        return np.sort(m[usable])[-10:].sum()

    m = mse(A, theta)
    base = top10(m)
    added = []
    while len(added) < max_targets and 1 - top10(m) / base < target_fraction:
        k = np.flatnonzero(usable)[np.argmax(m[usable])]       # eq. 7
        tmp = X[k] - A[k] @ theta                              # eq. 8
        tw = (X - A @ theta) @ tmp / (tmp @ tmp)               # eq. 9 (least squares per frame)
        tw[k] = 1.0
        A1 = np.hstack([A, tw[:, None]])
        theta = np.linalg.lstsq(A1[usable], X[usable], rcond=None)[0]  # LR with one more column
        Bp = theta[-1]
        Fp = X - A @ theta[:-1]                                # eq. 11
        wp = Fp @ Bp / (Bp @ Bp)                               # eq. 12: w' = B'⁺ F'
        A = np.hstack([A, wp[:, None]])
        Wcur = np.hstack([Wcur, wp[:, None]])
        m = mse(A, theta)
        added.append(int(k))
    return lr, theta, Wcur, m, added, usable


def test_the_preset_is_the_papers_equations(make_rig):
    tpl, F, W = _session(make_rig)
    lr, theta, Wp, mse, added, usable = _paper(F, W)
    assert len(added) == 1  # one target reaches the 80% here (as in the paper's experiment)
    s = personalize_session(tpl, F, W, paper=True)
    assert s.paper and s.summary()["paper"]
    np.testing.assert_array_equal(s.personalization.excluded, np.flatnonzero(~usable))
    # eq. 4: the LR generation
    fit = s.personalization.fit
    assert fit.ridge == 0 and fit.tie == 0
    np.testing.assert_allclose(fit.neutral.reshape(-1), lr[0], atol=1e-7)
    np.testing.assert_allclose(fit.deltas.reshape(tpl.K, -1), lr[1:], atol=1e-7)
    # eqs. 7–12: the added target, the weights and every frame's error
    aug = s.augmentation
    assert [st.frame for st in aug.steps] == added and aug.stopped_by == "fraction"
    assert aug.reduction >= 0.8
    rig = s.rig
    assert rig.K == tpl.K + 1
    np.testing.assert_allclose(rig.neutral.reshape(-1), theta[0], atol=1e-6)
    np.testing.assert_allclose(rig.deltas.reshape(rig.K, -1), theta[1:], atol=1e-6)
    np.testing.assert_allclose(aug.weights, Wp, atol=1e-6)  # device weights kept, w' by pinv
    np.testing.assert_allclose(aug.mse_after, mse, rtol=1e-5, atol=1e-12)


def test_the_default_differs_from_the_paper_where_documented(make_rig):
    # the default's ridge, detection, bounded re-solve and reparameterization give other
    # numbers on the same session: the preset is what makes it the paper's
    tpl, F, W = _session(make_rig)
    Wp = _paper(F, W)[2]
    s = personalize_session(tpl, F, W)
    assert not s.paper and s.personalization.fit.ridge > 0
    assert not np.allclose(s.augmentation.weights[:, -1], Wp[:, -1], atol=1e-3)
    assert set(PAPER) >= {"ridge", "exclude", "tie", "resolve", "reparameterize", "min_gain"}


def test_the_preset_refuses_options_it_overrides(make_rig):
    tpl, F, W = _session(make_rig)
    with pytest.raises(BlendrigError, match=r"paper=True sets ridge=0.0 \(the paper's\); got ridge=1.0"):
        personalize_session(tpl, F, W, paper=True, ridge=1.0)
    with pytest.raises(BlendrigError, match="paper=True sets exclude='paper'"):
        personalize_session(tpl, F, W, paper=True, exclude="none")
    with pytest.raises(BlendrigError, match="paper must be True or False; got 'yes'"):
        personalize_session(tpl, F, W, paper="yes")
    # the paper's own values are accepted
    s = personalize_session(tpl, F, W, paper=True, ridge=0, exclude="paper", tie=None, max_targets=0)
    assert s.personalization.fit.ridge == 0 and s.augmentation.steps == []
