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

import functools

import numpy as np
import pytest

from blendrig.experiments.glitches import KINDS, PLACEMENTS, make_session, score
from blendrig.personalize import capture_weights, personalize, personalize_session

HELDOUT = (0.0, 0.2, 0.3)


@functools.lru_cache(maxsize=None)
def _template(name: str):
    """(template, the person's neutral, the session's weights on the template's targets)."""
    from blendrig.data import sample_identity, sample_rig, sample_session
    from blendrig.experiments.ict import face_region
    from blendrig.experiments.synthetic import arkit_face

    anim = sample_session()
    if name == "ict":
        rig = sample_rig()
        tpl = face_region(rig.part("face"))
        ident = np.asarray(sample_identity())[rig.parts[0].vertices][:tpl.V]
    else:
        tpl = arkit_face()
        x = tpl.neutral
        # a different person: a smooth few-millimetre change of the face's shape
        ident = x + 0.004 * np.stack([np.sin(20 * x[:, 1]), np.cos(15 * x[:, 0]),
                                      np.sin(10 * x[:, 0] + 5 * x[:, 1])], axis=1)
    return tpl, ident, capture_weights(tpl, anim.weights, anim.names)


@functools.lru_cache(maxsize=4)
def _session(name: str, kind: str, placement: str):
    tpl, ident, W = _template(name)
    return make_session(tpl, ident, W, kind=kind, placement=placement, seed=1)


@pytest.mark.slow
@pytest.mark.parametrize("heldout", HELDOUT, ids=lambda h: f"heldout{h:g}")
@pytest.mark.parametrize("placement", PLACEMENTS)
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("template", ["arkit", "ict"])
def test_glitches_excluded_missing_shape_kept(template, kind, placement, heldout):
    tpl = _template(template)[0]
    sess = _session(template, kind, placement)
    assert len(sess.glitches) >= 5
    res = personalize_session(tpl, sess.frames, sess.weights, heldout=heldout, max_targets=1)
    n_train = len(sess.weights) - len(res.heldout)
    hand = personalize(tpl, sess.frames, sess.weights, exclude=sess.glitches, train=np.arange(n_train))
    s = score(sess, res, hand.mse_lr)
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
