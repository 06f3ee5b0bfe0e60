"""Issue 10's planted-truth matrix: broken-frame detection and augmentation on captures nobody
tuned them to.

Two templates (the embedded ICT face and an ARKit-sized synthetic face) × three glitch kinds
(noise, a swapped frame, a flattened frame) × four placements (random, inside the busiest
windows of the missing shape, the paper's 300-frame grid, bursts of three) × ``--heldout`` 0,
0.2 and 0.3. A planted person (own neutral, changed deltas, one shape the template lacks,
driven by jawOpen·mouthFunnel + mouthPucker²) is captured over the embedded 60 s session with
noise at 1e-4 of the face size; noise glitches are 2% of it. Bars, for every case: every glitch
excluded; at most 1% of the real frames showing the missing shape excluded; the first added
target's |cos| with the planted shape >= 0.95; the LR RMSE within 10% of a run with the
glitches given by hand.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from blendrig.experiments.glitches import all_cases, covering_cases, run_case

# CI runs 15 covering cases of the matrix (see covering_cases); the full 72 cases run
# with BLENDRIG_FULL_MATRIX=1 or as `python benchmarks/glitch_matrix.py` (which writes the table)
CASES = all_cases() if os.environ.get("BLENDRIG_FULL_MATRIX") == "1" else covering_cases()


@pytest.mark.slow
@pytest.mark.parametrize("template, kind, placement, heldout", CASES,
                         ids=["-".join(map(str, c)) for c in CASES])
def test_glitches_excluded_missing_shape_kept(template, kind, placement, heldout):
    s = run_case(template, kind, placement, heldout)
    assert s["glitches"] >= 5
    assert s["glitches_kept"] == [], s
    assert s["active_lost_fraction"] <= 0.01, s
    assert s["cos"] >= 0.95, s
    assert s["lr_rmse_ratio"] <= 1.10, s


def test_a_glitch_inside_a_burst_is_its_own_segment():
    # the segment test on planted residuals: a smooth burst of a shape with one noise frame
    # inside it, a run of three glitches that continue each other, and a lone glitch
    from blendrig.personalize.broken import detect_broken

    rng = np.random.default_rng(0)
    T, n = 200, 300
    shape = rng.normal(size=n)
    act = np.exp(-0.5 * ((np.arange(T) - 60) / 8.0) ** 2)  # a burst around frame 60
    R = act[:, None] * shape + 1e-3 * rng.normal(size=(T, n))
    R[60] += 3.0 * rng.normal(size=n)                        # inside the burst
    glitch = rng.normal(size=n)
    R[120:123] += 2.0 * glitch                               # three frames that agree
    R[170] += 2.0 * rng.normal(size=n)                       # alone
    mse = np.einsum("ij,ij->i", R, R) / n
    rep = detect_broken(mse, lambda idx: R[idx])
    assert rep.broken.tolist() == [60, 120, 121, 122, 170]
    assert set(range(52, 69)) - {60} <= set(rep.kept.tolist())  # the burst itself is kept
    # unordered frames: the recurrence test keeps nothing here but the burst
    rep2 = detect_broken(mse, lambda idx: R[idx], temporal=False, min_support=3)
    assert 170 in rep2.broken.tolist() and 60 not in rep2.kept.tolist()


def test_a_real_segment_beside_a_glitch_is_kept_when_its_other_end_is_a_fast_change():
    # the facecap / Live Link failure: a glitch inside a burst spoils the extrapolation of the
    # real frames right after it, and those frames end at a fast real change (the residual
    # turns to another direction from one frame to the next). The real frames must be kept:
    # from the glitch's side, the line through the two frames before the glitch lands close.
    from blendrig.personalize.broken import detect_broken

    rng = np.random.default_rng(1)
    T, n = 200, 300
    a, b = rng.normal(size=n), rng.normal(size=n)
    t = np.arange(T)
    act = np.exp(-0.5 * ((t - 60) / 8.0) ** 2)
    R = np.where((t < 66)[:, None], act[:, None] * a, act[:, None] * b) + 1e-3 * rng.normal(size=(T, n))
    R[60] += 3.0 * rng.normal(size=n)                        # the glitch, in the burst
    mse = np.einsum("ij,ij->i", R, R) / n
    rep = detect_broken(mse, lambda idx: R[idx])
    assert rep.broken.tolist() == [60]
    assert set(range(52, 69)) - {60} <= set(rep.kept.tolist())


@pytest.mark.slow
@pytest.mark.parametrize("heldout", [0.0, 0.3])
def test_real_frames_beside_glitches_kept_on_facecap_with_the_live_link_take(facecap_glb, livelink_csv, heldout):
    # a template and a take the matrix never used: the three.js facecap head (52 ARKit targets)
    # driven by the real Live Link take, glitches inside the missing shape's busiest windows;
    # with 30% held out those windows lie in the held-out frames, where the missing shape leaves
    # a large smooth residual that a glitch only doubles
    import blendrig
    from blendrig.experiments.glitches import make_session, score
    from blendrig.personalize import capture_weights, personalize, personalize_session

    rig = blendrig.load(facecap_glb)
    anim = blendrig.load_weights(livelink_csv)
    W = capture_weights(rig, anim.weights, anim.names)
    x = rig.neutral
    size = float(np.linalg.norm(np.ptp(x, axis=0)))
    u = x / size
    person = x + 0.003 * size * np.stack([np.sin(8 * u[:, 1]), np.cos(6 * u[:, 0]),
                                          np.sin(4 * u[:, 0] + 2 * u[:, 1])], axis=1)
    sess = make_session(rig, person, W, kind="noise", placement="busy", seed=3)
    res = personalize_session(rig, sess.frames, sess.weights, heldout=heldout, max_targets=1)
    hand = personalize(rig, sess.frames, sess.weights, exclude=sess.glitches,
                       train=np.arange(len(sess.weights) - len(res.heldout)))
    s = score(sess, res, hand.mse_lr)
    assert s["glitches_kept"] == [], s
    # nothing but the glitches: the real frames right beside them stay (they were lost before)
    assert s["excluded"] == sorted(sess.glitches.tolist()), s
    assert s["cos"] >= 0.95 and s["lr_rmse_ratio"] <= 1.10, s


def test_a_glitch_on_a_large_smooth_residual_is_broken():
    # a shape the fit lacks, strongly active over a long stretch (frames held out of the fit):
    # a noise glitch twice the residual's size there surprises only ~0.89 (< JUMP), but its
    # neighbours follow their trajectory closely, so it is a lone spike on a calm stretch
    from blendrig.personalize.broken import JUMP, detect_broken

    rng = np.random.default_rng(2)
    T, n = 300, 400
    shape = rng.normal(size=n)
    t = np.arange(T)
    act = 0.5 + 0.4 * np.sin(t / 40.0)                       # always well above the noise
    R = act[:, None] * shape + 1e-3 * rng.normal(size=(T, n))
    R *= ((t > 150) & (t < 250))[:, None]                    # the stretch: frames 151-249
    g = rng.normal(size=n)
    g -= (g @ R[200]) / (R[200] @ R[200]) * R[200]
    R[200] += 2.0 * np.linalg.norm(R[200]) / np.linalg.norm(g) * g
    R += 1e-4 * rng.normal(size=(T, n))
    mse = np.einsum("ij,ij->i", R, R) / n
    cos = 2.0 / np.sqrt(5.0)                                 # the glitch's surprise, about
    assert cos < JUMP
    rep = detect_broken(mse, lambda idx: R[idx])
    assert rep.broken.tolist() == [200]
    assert set(range(151, 250)) - {200} <= set(rep.kept.tolist())
