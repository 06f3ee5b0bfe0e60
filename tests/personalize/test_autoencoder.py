"""The autoencoder generation (paper 000 §3.1.2); skipped without torch."""

import numpy as np
import pytest

from blendrig.errors import BlendrigError


def test_autoencoder_fits_and_lr_is_not_worse(make_rig):
    pytest.importorskip("torch")
    from blendrig.personalize import fit_lr
    from blendrig.personalize.autoencoder import Autoencoder
    from blendrig.personalize import lsq as _lsq

    rng = np.random.default_rng(0)
    tpl = make_rig(nx=8, ny=6, K=4, seed=0)
    W = rng.random((260, tpl.K))
    d = tpl.deltas * 1.2
    F = (tpl.neutral + 0.05 + np.einsum("tk,kvc->tvc", W, d)).astype(np.float32)
    ae = Autoencoder(epochs=15, seed=0).fit(F, W, template=tpl)
    assert ae.loss_[-1] < ae.loss_[0]
    assert ae.seconds_per_epoch_ > 0
    lr = fit_lr(tpl, F, W, ridge=0)
    mse_lr = _lsq.frame_mse(F, _lsq.design(W), lr.theta, lr.offset)
    assert np.mean(mse_lr) <= np.mean(ae.frame_mse(F, W)) + 1e-12
    assert ae.rig(tpl).K == tpl.K
    with pytest.raises(BlendrigError, match="epochs"):
        Autoencoder(epochs=0)
