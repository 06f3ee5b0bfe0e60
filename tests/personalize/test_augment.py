"""Augmentation (paper 000 §3.2) recovers a planted missing shape."""

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.personalize import augment, personalize


def _planted(make_rig, T=700, seed=2):
    rng = np.random.default_rng(seed)
    tpl = make_rig(nx=14, ny=12, K=5, seed=0)
    W = rng.random((T, tpl.K)) ** 2
    shape = np.zeros((tpl.V, 3))
    shape[:, 2] = 0.4 * np.exp(-np.sum((tpl.neutral[:, :2] - 0.2) ** 2, axis=1) / 0.08)
    F = tpl.neutral + np.einsum("tk,kvc->tvc", W, tpl.deltas) + (W[:, 0] * W[:, 1])[:, None, None] * shape
    F += rng.normal(scale=0.001, size=F.shape)
    return tpl, W, F.astype(np.float32), shape


def test_augment_finds_planted_shape(make_rig):
    tpl, W, F, shape = _planted(make_rig)
    pers = personalize(tpl, F, W, exclude="none")
    aug = augment(pers.rig, F, W, max_targets=3)
    assert aug.added[0] == "aug_1"
    assert aug.rig.flags.get("aug_1") == ("augmented",)
    assert aug.reduction >= 0.8 and aug.stopped_by == "fraction"
    r = np.corrcoef(aug.rig.deltas[aug.rig.index("aug_1")].ravel(), shape.ravel())[0, 1]
    assert abs(r) > 0.9
    step = aug.steps[0]
    assert len(step.top10_before) == 10 and step.top10_before[0]["frame"] == step.frame
    assert step.error_after < 0.2 * step.error_before
    assert np.all(aug.mse_after <= aug.mse_before + 1e-9)
    _mse_is_the_rigs(aug, pers.rig, F)


def _mse_is_the_rigs(aug, start, F):
    """Each step's MSE comes from the frames' projections (no pass over the capture): it must
    be the MSE of the final rig and weights, measured frame by frame."""
    from blendrig.personalize import lsq

    theta = np.vstack([(aug.rig.neutral - start.neutral).reshape(1, -1), aug.rig.deltas.reshape(aug.rig.K, -1)])
    direct = lsq.frame_mse(F, lsq.design(aug.weights), theta, start.neutral)
    np.testing.assert_allclose(aug.mse_after, direct, rtol=1e-6, atol=1e-6 * direct.max())


def test_excluded_frame_is_never_the_worst(make_rig):
    tpl, W, F, shape = _planted(make_rig)
    pers = personalize(tpl, F, W, exclude="none")
    worst = int(np.argmax(pers.mse_lr))
    aug = augment(pers.rig, F, W, exclude=[worst], max_targets=1)
    assert aug.steps[0].frame != worst


def test_pinv_mode_and_zero_targets(make_rig):
    tpl, W, F, shape = _planted(make_rig, T=300)
    pers = personalize(tpl, F, W, exclude="none")
    aug = augment(pers.rig, F, W, max_targets=1, resolve="pinv")
    assert aug.rig.K == tpl.K + 1 and aug.reduction > 0.5
    _mse_is_the_rigs(aug, pers.rig, F)
    none = augment(pers.rig, F, W, max_targets=0)
    assert none.rig.K == tpl.K and none.added == ()
    with pytest.raises(BlendrigError, match="resolve must be"):
        augment(pers.rig, F, W, resolve="magic")
    with pytest.raises(BlendrigError, match="no frames left"):
        augment(pers.rig, F, W, exclude=np.arange(len(W)))


def test_no_gain_stops_and_drops_the_candidate(make_rig):
    # a rig that already holds the product shape: what is left is noise, so a new target
    # cannot cut the worst frames' error and the min_gain rule stops before keeping one
    tpl, W, F, shape = _planted(make_rig)
    pers = personalize(tpl, F, W, exclude="none")
    first = augment(pers.rig, F, W, max_targets=1)
    again = augment(first.rig, F, first.weights, max_targets=3, target_fraction=1.0, min_gain=0.05)
    assert again.stopped_by == "gain" and again.added == ()
    assert again.rig.K == first.rig.K
    np.testing.assert_allclose(again.mse_after, again.mse_before)
    # with the rule off the same call keeps adding targets that fit single noisy frames
    forced = augment(first.rig, F, first.weights, max_targets=2, target_fraction=1.0, min_gain=0.0)
    assert len(forced.added) == 2
    with pytest.raises(BlendrigError, match="min_gain must be in"):
        augment(pers.rig, F, W, min_gain=1.5)


def test_reparameterize_moves_the_linear_part_out_of_the_new_target(make_rig):
    # the planted shape is driven by w0*w1 alone; eq. 9's weights are that product minus its
    # linear fit, which leaves a share of the shape in the neutral and the deltas. The
    # reparameterized step gives it back: neutral and deltas near the planted ones, and the new
    # weight near a multiple of w0*w1 (zero where either channel is)
    tpl, W, F, shape = _planted(make_rig)
    pers = personalize(tpl, F, W, exclude="none")
    err = {}
    for flag in (False, True):
        aug = augment(pers.rig, F, W, max_targets=1, reparameterize=flag)
        err[flag] = (np.sqrt(np.mean((aug.rig.neutral - tpl.neutral) ** 2)),
                     np.sqrt(np.mean((aug.rig.deltas[:tpl.K] - tpl.deltas) ** 2)))
        if flag:
            w = aug.weights[:, -1]
            prod = W[:, 0] * W[:, 1]
            scale = (w @ prod) / (prod @ prod)
            assert np.sqrt(np.mean((w - scale * prod) ** 2)) < 0.05 * np.abs(scale * prod).max()
            assert aug.reduction >= 0.8
            # the returned rig carries the new target's driver: retargeting the session's
            # coefficients sets its weight close to the solved one
            from blendrig.personalize.retarget import retarget_weights

            drv = aug.rig.drivers["aug_1"]
            assert drv.products[0][:2] == (tpl.names[0], tpl.names[1])
            wr = retarget_weights(aug.rig, W)[:, -1]
            assert np.corrcoef(wr, w)[0, 1] > 0.98
    assert err[True][0] < 0.2 * err[False][0]
    assert err[True][1] < 0.5 * err[False][1]


def test_personalize_names_the_frames_holding_nan(make_rig):
    from blendrig import evaluate
    from blendrig.errors import ShapeError

    rig = make_rig(K=3)
    W = np.random.default_rng(0).random((60, 3))
    F = evaluate(rig, W)
    F[7, 3, 1] = np.nan
    F[41] = np.inf
    with pytest.raises(ShapeError, match=r"NaN or inf in 2 frame\(s\) \(first: 7, 41\)"):
        personalize(rig, F, W)


def _with_hidden_shape(make_rig, activation, T=700, seed=3):
    """A capture whose missing shape follows ``activation(W, rng)`` (T,)."""
    rng = np.random.default_rng(seed)
    tpl = make_rig(nx=14, ny=12, K=5, seed=0)
    W = rng.random((T, tpl.K)) ** 2
    shape = np.zeros((tpl.V, 3))
    shape[:, 2] = 0.4 * np.exp(-np.sum((tpl.neutral[:, :2] - 0.2) ** 2, axis=1) / 0.08)
    a = activation(W, rng)
    F = tpl.neutral + np.einsum("tk,kvc->tvc", W, tpl.deltas) + a[:, None, None] * shape
    F += rng.normal(scale=0.001, size=F.shape)
    return tpl, W, F.astype(np.float32), a


def test_an_added_target_keeps_its_driver_only_when_it_predicts(make_rig):
    from blendrig import map_to_rig
    from blendrig.animation import Animation
    from blendrig.personalize.retarget import MIN_R2

    # driven by the device's channels: the driver predicts held-out frames and is kept
    tpl, W, F, a = _with_hidden_shape(make_rig, lambda W, rng: W[:, 0] * W[:, 1])
    pers = personalize(tpl, F, W, exclude="none")
    train = np.arange(500)
    aug = augment(pers.rig, F, W, train=train, max_targets=1)
    fit = aug.drivers
    assert fit.scored_on == "held-out frames" and fit.kept == ("aug_1",)
    assert fit.scores["aug_1"] > 0.9 and aug.rig.drivers["aug_1"].score == fit.scores["aug_1"]
    # the score is the R² of the driven weight against the solved one on the held-out frames
    held = np.arange(500, len(W))
    pred = aug.rig.drive(np.hstack([W, np.zeros((len(W), 1))]))[held, -1]
    solved = aug.weights[held, -1]
    r2 = 1 - np.sum((pred - solved) ** 2) / np.sum((solved - solved.mean()) ** 2)
    assert r2 == pytest.approx(fit.scores["aug_1"], abs=0.02)  # (the driver's weights are clipped)
    # active whenever the operator pressed a key the device never saw: nothing predicts it,
    # so the target gets no driver, is flagged, and a retargeted take leaves it at 0
    tpl, W, F, a = _with_hidden_shape(make_rig, lambda W, rng: (rng.random(len(W)) < 0.3) * rng.random(len(W)))
    pers = personalize(tpl, F, W, exclude="none")
    aug = augment(pers.rig, F, W, max_targets=1)
    fit = aug.drivers
    assert fit.scored_on.startswith("5-fold") and fit.dropped == ("aug_1",)
    assert fit.scores["aug_1"] < MIN_R2 and "aug_1" not in aug.rig.drivers
    assert "undriven" in aug.rig.flags["aug_1"]
    curves = map_to_rig(Animation.from_frames(W[:20], tpl.names), aug.rig)
    assert np.all(curves.weights[:, aug.rig.index("aug_1")] == 0) and "aug_1" in curves.undriven
    assert curves.unpredicted == ("aug_1",)
    assert "1 added target(s) have no driver that predicts them (kept at 0" in curves.report()


def test_takes_are_told_from_unordered_frames():
    from blendrig.data import sample_session
    from blendrig.personalize.regression import is_take

    W = sample_session().weights
    assert is_take(W)
    assert not is_take(np.random.default_rng(0).permutation(W))
    assert not is_take(W[:5]) and not is_take(np.zeros((100, 3)))


def test_a_steps_passes_over_the_capture_equal_the_plain_sums():
    """The fused pass (eq. 9's weights and the refit's sums in one read) and the projection
    pass, run in parts on two threads over chunks, give what plain numpy gives; the worst
    frame's weight is exactly 1 wherever its chunk falls."""
    import importlib

    A = importlib.import_module("blendrig.personalize.augment")  # the module, not the function

    rng = np.random.default_rng(5)
    T, V = 2 * A.PASS_FRAMES + 37, 40  # two parts, chunks that do not divide them
    F = rng.normal(size=(T, V, 3)).astype(np.float32)
    off = rng.normal(size=(V, 3))
    X = F.reshape(T, -1).astype(np.float64) - off.reshape(-1)
    tmp, base = rng.normal(size=3 * V), rng.normal(size=T)
    extra = rng.normal(size=(T, 2))
    for k in (3, T - 5):
        tw, XtE = A._residual_pass(F, off, tmp, base, k,
                                   lambda t, s, e: np.hstack([extra[s:e], t[:, None]]))
        want = (X @ tmp - base) / (tmp @ tmp)
        want[k] = 1.0
        np.testing.assert_allclose(tw, want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(XtE, np.hstack([extra, want[:, None]]).T @ X, rtol=1e-10)
    basis = rng.normal(size=(4, 3 * V))
    np.testing.assert_allclose(A._project_all(F, off, basis), X @ basis.T, rtol=1e-10)
    np.testing.assert_allclose(A._project_weights(F, off, extra), extra.T @ X, rtol=1e-10)


def test_augment_and_the_session_report_progress_without_changing_the_result(make_rig):
    """progress(done, total, message) once per added target (augment) and per stage
    (personalize_session); the results are the same as without it."""
    from blendrig.personalize import personalize_session

    rig, W, F, _ = _planted(make_rig, T=300)
    calls = []
    loud = augment(rig, F, W, max_targets=2, progress=lambda d, t, message=None: calls.append((d, t, message)))
    quiet = augment(rig, F, W, max_targets=2)
    assert [c[:2] for c in calls] == [(i, 2) for i in range(1, len(loud.steps) + 1)] and loud.steps
    assert all(c[2].startswith(f"added {s.name}") for c, s in zip(calls, loud.steps))
    np.testing.assert_array_equal(loud.rig.deltas, quiet.rig.deltas)

    stages = []
    a = personalize_session(rig, F, W, max_targets=2, progress=lambda d, t, message=None: stages.append((d, t)))
    b = personalize_session(rig, F, W, max_targets=2)
    assert stages[-1] == (4, 4) and [d for d, _ in stages] == sorted(d for d, _ in stages)
    assert {t for _, t in stages} == {4}  # LR, two targets at most, the end
    np.testing.assert_array_equal(a.rig.deltas, b.rig.deltas)
    with pytest.raises(BlendrigError, match="progress must be a callable"):
        augment(rig, F, W, progress=3)
