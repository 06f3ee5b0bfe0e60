"""The issue-4 experiment: real Live Link coefficients, an ICT identity, planted truth."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def experiment(ict_rig, ict_dir, livelink_csv):
    from blendrig.io.csv import read_weights_csv
    from blendrig.io.obj import read_obj
    from blendrig.experiments.personalization import face_region, run_experiment

    tpl = face_region(ict_rig)
    ident = read_obj(ict_dir / "identities" / "identity000.obj")[0][: tpl.V]
    anim = read_weights_csv(livelink_csv)
    return run_experiment(tpl, ident, anim.weights, anim.names, max_targets=3, keep_frames=True)


@pytest.mark.slow
def test_lr_beats_template_on_every_frame(experiment):
    res = experiment
    ok = np.setdiff1d(np.arange(len(res.weights)), res.broken_true)
    active = res.planted_weight > 0.05
    for rows in (np.intersect1d(ok, res.train), np.intersect1d(ok, res.heldout)):
        assert np.all(res.mse["lr"][rows] < res.mse["template"][rows])
        # the fairer comparisons: the template's deltas on the person's exact neutral (an
        # oracle) and on the neutral the session gives (least squares with the deltas held).
        # The LR face cannot express the planted product shape; its linear share leaks into
        # the neutral and the jawOpen/mouthFunnel deltas, which costs frames where the shape
        # is off (mostly the jaw closed). So per frame LR wins where the shape is active and on
        # most frames, and the personalized rig (LR refit with the added target) everywhere
        for clean in (False, True):  # against the capture and against the noise-free truth
            d = res.clean if clean else res.mse
            lr = d["lr"][rows]
            oracle = d["template_true_neutral"][rows]
            assert np.all(lr[active[rows]] < oracle[active[rows]])
            assert np.mean(lr < oracle) > 0.9
            assert np.mean(lr < d["template_own_neutral"][rows]) > 0.85
            for other in ("template", "template_own_neutral", "template_true_neutral"):
                assert res.rmse("lr", rows, clean) < res.rmse(other, rows, clean)
                assert np.all(d["augmented"][rows] < d[other][rows])


@pytest.mark.slow
def test_broken_frames_excluded_planted_frames_kept(experiment):
    res = experiment
    assert set(res.broken_true.tolist()) <= set(res.excluded.tolist())
    planted = np.setdiff1d(np.flatnonzero(res.planted_weight > 0.1), res.broken_true)
    assert len(planted) > 100
    assert np.intersect1d(planted, res.excluded).size == 0


@pytest.mark.slow
def test_augmentation_finds_the_planted_shape(experiment):
    res = experiment
    assert res.augmentation.reduction >= 0.8
    assert abs(res.correlation) > 0.9


@pytest.mark.slow
def test_retargeting_beats_template(experiment):
    r = experiment.retarget
    held = r["heldout"]
    assert np.all(held["personalized"] < held["template"])
    assert np.mean(held["personalized"]) < np.mean(held["template_own_neutral"])
    assert np.mean(held["personalized"]) < np.mean(held["template_true_neutral"])
    poses = r["poses"]
    assert len(r["pose_names"]) >= 6
    # one-sided poses beat the template as it is and the template's deltas on the session's
    # neutral, pose by pose. Against the oracle neutral they do not: no frame of the take has
    # mouthFunnel < 0.08 or mouthStretch < 0.1, so the neutral at all-zero weights is an
    # extrapolation, and the session's left/right channels move together (their asymmetry
    # stays the template's)
    assert np.all(poses["personalized"] < poses["template"])
    assert np.all(poses["personalized"] < poses["template_own_neutral"])


@pytest.mark.slow
def test_augmentation_gives_the_planted_share_back_to_the_neutral(experiment):
    # the LR neutral holds the linear share of the planted product shape; once augmentation
    # has added it, the affine part of its weight goes back into the neutral and the deltas
    res = experiment

    def err(neutral):
        return float(np.sqrt(np.mean(np.sum((neutral - res.person.neutral) ** 2, axis=1))))

    assert err(res.augmentation.rig.neutral) < 0.35 * err(res.personalization.fit.neutral)
    drv = res.augmentation.rig.drivers[res.augmentation.added[0]]
    assert drv.products[0][:2] in (("jawOpen", "mouthFunnel"), ("mouthFunnel", "jawOpen"))


@pytest.mark.slow
def test_without_the_planted_shape_lr_wins_on_every_frame(ict_rig, ict_dir, livelink_csv):
    # the control: the same person, noise, broken frames and coefficients, but no expression
    # the template lacks. Then nothing leaks into the LR face: against the capture it beats the
    # template as it is and on the exact neutral on every non-broken frame, training and held
    # out; only a few frames where the person's expression is nearly the template's are ties
    # that the fit's own noise decides (against the noise-free faces, or the fitted neutral)
    from blendrig.io.csv import read_weights_csv
    from blendrig.io.obj import read_obj
    from blendrig.experiments.personalization import face_region, run_experiment

    tpl = face_region(ict_rig)
    ident = read_obj(ict_dir / "identities" / "identity000.obj")[0][: tpl.V]
    anim = read_weights_csv(livelink_csv)
    res = run_experiment(tpl, ident, anim.weights, anim.names, max_targets=0, planted=0.0)
    ok = np.setdiff1d(np.arange(len(res.weights)), res.broken_true)
    assert set(res.broken_true.tolist()) <= set(res.excluded.tolist())
    for other in ("template", "template_true_neutral"):
        assert np.all(res.mse["lr"][ok] < res.mse[other][ok])
    for d in (res.mse, res.clean):
        for other in ("template", "template_true_neutral", "template_own_neutral"):
            assert np.mean(d["lr"][ok] < d[other][ok]) > 0.995
