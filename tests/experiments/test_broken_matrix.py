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

# CI runs the covering quarter of the matrix (see covering_cases); the full 72 cases run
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
