"""The autoencoder generation inside the session (paper 000 §3.1.2, Table 2): trained until it
converges, scored on held-out frames, chosen on them. Needs torch (the ``torch`` fixture)."""

import numpy as np

from blendrig.personalize import personalize_session


def _session(make_rig, T=900):
    """A planted person (another neutral, deltas changed per target and vertex) on a template,
    weights that move smoothly like a take, light capture noise."""
    rng = np.random.default_rng(3)
    tpl = make_rig(nx=8, ny=6, K=4, seed=2)
    t = np.arange(T)[:, None]
    W = 0.5 + 0.45 * np.sin(t * rng.uniform(0.01, 0.05, tpl.K) + rng.uniform(0, 6, tpl.K))
    neutral = tpl.neutral + 0.05 * np.sin(2 * tpl.neutral)
    deltas = tpl.deltas * (1 + 0.4 * np.sin(3 * tpl.neutral[None] + np.arange(tpl.K)[:, None, None]))
    F = neutral + np.einsum("tk,kvc->tvc", W, deltas)
    F += rng.normal(scale=2e-3, size=F.shape)
    return tpl, F.astype(np.float32), W


def test_the_converged_autoencoder_beats_the_template_on_held_out_frames(make_rig, torch):
    tpl, F, W = _session(make_rig)
    s = personalize_session(tpl, F, W, heldout=0.2, autoencoder_epochs=2000, max_targets=0,
                            exclude="none")
    rows = {r["method"]: r for r in s.table2}
    ae, lr, template = rows["autoencoder"], rows["linear regression"], rows["template"]
    # trained until its validation error stopped falling, well before the cap
    assert ae["converged"] and ae["epochs"] < 2000 and ae["best_epoch"] <= ae["epochs"]
    assert s.autoencoder.epochs_ == ae["epochs"] and lr["epochs"] is None
    # frames no fit saw: the AE's rig is far closer to the person than the template
    assert ae["rmse_heldout"] < 0.2 * template["rmse_heldout"]
    # the generation kept is the one with the lower held-out error
    best = min((lr, ae), key=lambda r: r["rmse_heldout"])["method"]
    assert s.method == best
    facts = s.summary()
    assert facts["autoencoder_epochs"] == ae["epochs"] and facts["autoencoder_converged"]
    assert facts["rmse_heldout"]["ae"] == ae["rmse_heldout"]


def test_paper_preset_trains_the_autoencoder_in_batches_of_52(make_rig, torch):
    tpl, F, W = _session(make_rig, T=400)
    s = personalize_session(tpl, F, W, autoencoder_epochs=3, paper=True, max_targets=0)
    assert s.autoencoder.batch == 52 and s.autoencoder.epochs_ <= 3
