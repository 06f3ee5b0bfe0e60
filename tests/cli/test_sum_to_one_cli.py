"""``blendrig solve --sum-to-one`` as an outsider runs it: convex weights recovered exactly on the
sample rig (a real face), and a rig that is not linear in its weights refused in one line that
names what makes it so."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig import evaluate
from blendrig.correctives import add_corrective
from blendrig.data import sample_rig
from blendrig.io import save
from blendrig.io.csv import read_weights_csv


def test_convex_weights_are_recovered(cli, tmp_path):
    rig = sample_rig()
    truth = np.random.default_rng(5).dirichlet(np.full(rig.K, 0.3), size=8)
    save(rig, tmp_path / "face.npz")
    np.savez(tmp_path / "frames.npz", frames=evaluate(rig, truth))
    code, out, err = cli("solve", tmp_path / "face.npz", tmp_path / "frames.npz", "-o", tmp_path / "w.csv",
                         "--sum-to-one")
    assert code == 0, err
    got = read_weights_csv(tmp_path / "w.csv").weights
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(got, truth, atol=1e-6)


@pytest.mark.parametrize("kind, named", [("corrective", "pose correctives jawOpen+mouthSmile_L"),
                                         ("combination", "combination shapes jawOpen*mouthSmile_L")])
def test_a_nonlinear_rig_is_one_line(cli, tmp_path, kind, named):
    rig = sample_rig()
    w = np.zeros(rig.K)
    w[rig.index("jawOpen")], w[rig.index("mouthSmile_L")] = 1.0, 0.5
    if kind == "corrective":
        rig = add_corrective(rig, {"jawOpen": 1.0, "mouthSmile_L": 0.5}, evaluate(rig, w) + 0.01)
    else:
        rig = rig.with_combination(["jawOpen", "mouthSmile_L"], np.full((rig.V, 3), 0.01))
    save(rig, tmp_path / "face.npz")
    np.savez(tmp_path / "frames.npz", frames=evaluate(rig, w)[None])
    code, out, err = cli("solve", tmp_path / "face.npz", tmp_path / "frames.npz", "-o", tmp_path / "w.csv",
                         "--sum-to-one")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "--sum-to-one needs a rig linear in its weights" in err and named in err, err
    assert not (tmp_path / "w.csv").exists()
