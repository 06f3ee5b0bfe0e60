"""Rig compression (paper 001 §7.10): every method meets its worst-vertex tolerance, sizes are
counted as stored, the decompressed rig plays as a plain glb, bad options are refused."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig import Rig
from blendrig.analysis.compress import compress, compression_curve, face_size, parse_tolerance
from blendrig.errors import BlendrigError


@pytest.fixture
def local_rig(make_rig):
    """A grid rig whose targets each move one patch of vertices (localized, like delta targets)."""
    base = make_rig(nx=12, ny=10, K=6, seed=0, units="cm")
    d = np.zeros_like(base.deltas)
    rng = np.random.default_rng(1)
    for k in range(base.K):
        near = np.linalg.norm(base.neutral[:, :2] - rng.uniform(-1, 1, 2), axis=1) < 0.45
        d[k, near] = rng.normal(scale=0.2, size=(near.sum(), 3)) * (0.45 - np.linalg.norm(
            base.neutral[near, :2] - base.neutral[near, :2].mean(0), axis=1))[:, None]
    return base.replace(deltas=d)


@pytest.mark.parametrize("method", ["sparse", "pca", "blocks"])
def test_each_method_meets_its_tolerance(local_rig, method):
    for tol in (1e-3, 1e-2):
        c = compress(local_rig, method, tol, block=32)
        assert c.max_error <= tol * (1 + 1e-5)
        err = np.linalg.norm(c.deltas() - local_rig.deltas, axis=2).max()
        assert err == pytest.approx(c.max_error, rel=1e-6, abs=1e-9)
        assert c.ratio == c.dense_nbytes / c.nbytes
    # a looser tolerance never costs more bytes
    assert compress(local_rig, method, 0.05, block=32).nbytes <= compress(local_rig, method, 1e-3, block=32).nbytes


def test_sizes_are_what_is_stored(local_rig):
    c = compress(local_rig, "sparse", 1e-6)
    nnz = int(np.count_nonzero(np.linalg.norm(local_rig.deltas, axis=2) > 1e-6))
    assert c.nbytes == (local_rig.K + 1) * 4 + nnz * 16
    assert sum(a.nbytes for a in c.arrays().values()) == c.nbytes
    assert c.dense_nbytes == local_rig.K * local_rig.V * 12
    p = compress(local_rig, "pca", 1.0, rank=2)
    assert p.nbytes == (local_rig.K * 2 + 2 * 3 * local_rig.V) * 4
    b = compress(local_rig, "blocks", 1e-3, block=32)
    assert b.arrays()["order"].shape == (local_rig.V,)
    assert sorted(b.arrays()["order"].tolist()) == list(range(local_rig.V))


def test_pca_at_full_rank_is_exact_and_global_rank_is_costly(local_rig):
    c = compress(local_rig, "pca", 1.0, rank=local_rig.K)
    assert c.max_error < 1e-5
    # localized targets resist PCA: sparse storage compresses them better at the same tolerance
    assert compress(local_rig, "sparse", 1e-3).ratio > compress(local_rig, "pca", 1e-3).ratio


def test_curve_and_tolerance_parsing(local_rig):
    rows = compression_curve(local_rig, "sparse", [1e-3, 1e-2, 1e-1])
    assert [r["ratio"] for r in rows] == sorted(r["ratio"] for r in rows)
    assert parse_tolerance("1%", local_rig) == pytest.approx(0.01 * face_size(local_rig))
    assert parse_tolerance("0.2", local_rig) == 0.2
    for bad in ("0", "-1%", "x", "nan"):
        with pytest.raises(BlendrigError, match="tolerance must be"):
            parse_tolerance(bad, local_rig)


def test_compressed_rig_plays_as_a_plain_glb(local_rig, tmp_path):
    c = compress(local_rig, "sparse", 1e-3)
    path = blendrig.save(c.to_rig(local_rig), tmp_path / "small.glb")
    back = blendrig.load(path)
    assert back.names == local_rig.names and back.units == "cm"
    np.testing.assert_allclose(back.deltas, c.deltas(), atol=1e-6)


def test_errors(local_rig):
    with pytest.raises(BlendrigError, match="method must be one of 'sparse', 'pca', 'blocks'"):
        compress(local_rig, "zip")
    with pytest.raises(BlendrigError, match="tolerance must be a positive number"):
        compress(local_rig, "sparse", 0.0)
    with pytest.raises(BlendrigError, match=r"rank must be an integer in 1\.\.6"):
        compress(local_rig, "pca", 1e-3, rank=7)
    with pytest.raises(BlendrigError, match="block must be an integer >= 8"):
        compress(local_rig, "blocks", 1e-3, block=2)
    with pytest.raises(BlendrigError, match="no targets"):
        compress(Rig(local_rig.neutral, np.zeros((0, local_rig.V, 3)), (), local_rig.faces), "sparse")


def test_a_muted_target_keeps_its_shape(local_rig):
    rig = local_rig.with_muted("t0")
    c = compress(rig, "sparse", 1e-3)
    assert np.linalg.norm(c.to_rig(rig).deltas[0] - rig.deltas[0], axis=1).max() <= 1e-3
    assert c.to_rig(rig).muted[0]


def test_compressed_glb_passes_the_khronos_validator(local_rig, tmp_path, gltf_validator):
    for method in ("sparse", "blocks"):
        c = compress(local_rig, method, 1e-2, block=32)
        report = gltf_validator(blendrig.save(c.to_rig(local_rig), tmp_path / f"{method}.glb"))
        assert report["issues"]["numErrors"] == 0
