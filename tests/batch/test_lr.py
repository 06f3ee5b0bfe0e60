"""The chunked LR (paper 000 §3.1.1 as a reduction of the normal sums over frame chunks) gives
the in-memory fit_lr's rig, from a memory-mapped .npy, an uncompressed or compressed .npz and a
folder of frames; bad captures are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.batch.frames import open_frames
from blendrig.batch.lr import fit_lr_chunked
from blendrig.errors import BlendrigError, FormatError
from blendrig.evaluate import evaluate
from blendrig.personalize import fit_lr


@pytest.fixture(scope="module")
def session(tmp_path_factory, grid_rig_maker):
    rig = grid_rig_maker(nx=12, ny=10, K=5, seed=4)
    rng = np.random.default_rng(3)
    T = 240
    W = rng.uniform(0, 1, (T, rig.K))
    person = rig.replace(deltas=rig.deltas * 1.2 + rng.normal(scale=0.01, size=rig.deltas.shape))
    F = (evaluate(person, W) + rng.normal(scale=2e-3, size=(T, rig.V, 3))).astype(np.float32)
    d = tmp_path_factory.mktemp("lr")
    np.save(d / "cap.npy", F)
    np.savez(d / "stored.npz", frames=F)
    np.savez_compressed(d / "packed.npz", frames=F)
    (d / "folder").mkdir()
    for t in range(T):
        np.save(d / "folder" / f"f{t}.npy", F[t])
    return rig, F, W, d


@pytest.mark.parametrize("name", ["cap.npy", "stored.npz", "packed.npz", "folder"])
@pytest.mark.parametrize("ridge", ["auto", 0.0, 3.0])
def test_chunked_lr_is_the_in_memory_fit(session, name, ridge):
    rig, F, W, d = session
    ref = fit_lr(rig, F, W, ridge=ridge)
    got = fit_lr_chunked(rig, d / name, W, ridge=ridge, chunk_frames=37)
    assert got.ridge == ref.ridge
    np.testing.assert_allclose(got.theta, ref.theta, rtol=0, atol=1e-10)
    np.testing.assert_allclose(got.rig(rig).deltas, ref.rig(rig).deltas, rtol=0, atol=1e-10)


def test_sources_map_what_they_can(session):
    _, F, _, d = session
    assert open_frames(d / "cap.npy").mapped and open_frames(d / "stored.npz").mapped
    assert not open_frames(d / "packed.npz").mapped  # a compressed member is read whole
    for name in ("cap.npy", "stored.npz", "packed.npz", "folder"):
        src = open_frames(d / name)
        assert src.shape == F.shape
        np.testing.assert_array_equal(src.read(50, 61), F[50:61])


def test_a_train_subset_and_names(session):
    rig, F, W, d = session
    train = np.arange(0, 200)
    ref = fit_lr(rig, F, W, ridge="auto", train=train)
    got = fit_lr_chunked(rig, d / "cap.npy", W, names=rig.names, ridge="auto", train=train, chunk_frames=64)
    np.testing.assert_allclose(got.theta, ref.theta, rtol=0, atol=1e-10)


def test_bad_captures_are_refused(session, tmp_path, make_rig):
    rig, F, W, d = session
    with pytest.raises(BlendrigError, match=r"capture frames have shape \(240, 120, 3\); the template has 30 vertices"):
        fit_lr_chunked(make_rig(K=5), d / "cap.npy", W)
    with pytest.raises(BlendrigError, match=r"weights must have one row per frame \(240\); got 10 rows"):
        fit_lr_chunked(rig, d / "cap.npy", W[:10])
    np.save(tmp_path / "flat.npy", np.zeros((4, 5)))
    with pytest.raises(FormatError, match=r"flat\.npy.*frames must have shape \(T, V, 3\); got \(4, 5\)"):
        open_frames(tmp_path / "flat.npy")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not an archive")
    with pytest.raises(FormatError, match=r"junk\.npz.*cannot read its frames"):
        open_frames(tmp_path / "junk.npz")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match=r"no \.npy, \.obj or \.ply frames in the folder"):
        open_frames(tmp_path / "empty")
