"""`blendrig batch` on a real Dask LocalCluster (2 worker processes on loopback): 27 takes
built from the shared data (the ICT rig, the Live Link take cut into pieces, noise) with one
worker killed mid-batch, a corrupt input that fails only its own take, a long take solved in
frame chunks, resume (a rerun does nothing; a changed option reruns its take only), and the
chunked LR reduced on the workers."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

import blendrig
from blendrig.batch.runner import run_batch
from blendrig.solve import solve_weights

PIECES, PIECE, LONG = 24, 30, 250


@pytest.fixture(scope="module")
def client(distributed):
    """The LocalCluster a batch starts (blendrig.batch.runner.local_cluster), 2 workers."""
    from blendrig.batch.runner import local_cluster

    with local_cluster(2, 1) as c:
        yield c


@pytest.fixture(scope="module")
def library(tmp_path_factory, ict_rig, livelink_csv):
    """The ICT face (every sixth vertex of its front) on the Live Link take, cut into pieces."""
    from blendrig.animation import map_to_rig
    from blendrig.evaluate import evaluate
    from blendrig.io.sequence import Sequence, save_sequence

    d = tmp_path_factory.mktemp("library")
    rig = ict_rig.subset(np.arange(0, 9000, 6))
    still = [n for n, dk in zip(rig.names, rig.deltas) if np.abs(dk).max() < 1e-4]  # < 1 µm
    rig = rig.without_targets(still)  # targets that do not move these vertices (the pupils)
    blendrig.save(rig, d / "face.npz")
    W = map_to_rig(blendrig.load_weights(livelink_csv), rig).weights
    rng = np.random.default_rng(7)
    rows, truth = ["take,rig,frames,output,options"], {}
    for i in range(PIECES):
        start = i * (len(W) - PIECE) // PIECES
        F = evaluate(rig, W[start:start + PIECE]) + rng.normal(scale=0.01, size=(PIECE, rig.V, 3))
        save_sequence(Sequence(F, times=np.arange(PIECE) / 60), d / f"piece{i}.npz")
        opts = "--l2 0.001" if i % 3 == 0 else ""
        rows.append(f"piece{i},face.npz,piece{i}.npz,out/piece{i}.csv,{opts}")
        truth[f"piece{i}"] = (F, 0.001 if opts else 0.0)
    F = evaluate(rig, W[:LONG]) + rng.normal(scale=0.01, size=(LONG, rig.V, 3))
    np.savez(d / "long.npz", frames=F)  # uncompressed: each chunk maps its own frames
    rows.append("long,face.npz,long.npz,out/long.csv,--per-frame out/long_err.csv")
    truth["long"] = (F, 0.0)
    np.save(d / "memmap.npy", F[:60].astype(np.float32))
    rows.append("memmap,face.npz,memmap.npy,out/memmap.csv,")
    truth["memmap"] = (F[:60].astype(np.float32), 0.0)
    (d / "corrupt.npz").write_bytes(b"PK\x03\x04" + os.urandom(200))
    rows.append("corrupt,face.npz,corrupt.npz,out/corrupt.csv,")
    (d / "out").mkdir()
    (d / "takes.csv").write_text("\n".join(rows) + "\n")
    return {"d": d, "rig": rig, "truth": truth}


def _check_outputs(lib, names):
    rig = lib["rig"]
    for name in names:
        F, l2 = lib["truth"][name]
        got = blendrig.load_weights(lib["d"] / "out" / f"{name}.csv")
        ref = solve_weights(rig, F, l2=l2).weights
        assert got.weights.shape == ref.shape, name
        np.testing.assert_allclose(got.weights, ref, rtol=0, atol=1e-6, err_msg=name)


def test_batch_survives_a_killed_worker_and_a_corrupt_take(client, library):
    d = library["d"]
    pids = list(client.run(os.getpid).values())
    assert len(pids) == 2
    killed = []

    def progress(done, total, message=None):
        if done == 4 and not killed:  # mid-batch: takes are running on both workers
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    res = run_batch(d / "takes.csv", "solve", client=client, chunk_frames=100, progress=progress)
    assert killed
    # the restarted worker too was spawned with the batch's allocator settings, no profiler and
    # the slower memory monitor
    def settings():
        import dask

        return (os.environ.get("MALLOC_MMAP_THRESHOLD_"), dask.config.get("distributed.worker.profile.enabled"),
                dask.config.get("distributed.worker.memory.monitor-interval"))

    assert set(client.run(settings).values()) == {(str(32 << 20), False, "500ms")}
    assert [f["take"] for f in res.failed] == ["corrupt"]
    assert "corrupt.npz" in res.failed[0]["reason"] and "not a readable .npz" in res.failed[0]["reason"]
    assert len(res.done) == PIECES + 2 and not res.skipped
    _check_outputs(library, list(library["truth"]))
    rows = {r["take"]: r for r in json.loads(res.report_json.read_text())["takes"]}
    assert rows["long"]["chunks"] == 3 and rows["corrupt"]["status"] == "failed"
    assert "corrupt.npz" in res.report.read_text()
    per_frame = (d / "out" / "long_err.csv").read_text().splitlines()
    assert len(per_frame) == LONG + 1 and per_frame[0].startswith("frame,time,rmse")
    assert not list((d / "out").glob(".*tmp*"))  # no temporary files left by the killed worker

    # a rerun does nothing (the corrupt take, never finished, is tried again and fails again)
    again = run_batch(d / "takes.csv", "solve", client=client, chunk_frames=100)
    assert again.done == [] and len(again.skipped) == PIECES + 2 and len(again.failed) == 1

    # the input mended: only that take runs; then nothing at all, without starting a cluster
    from blendrig.io.sequence import Sequence, save_sequence

    save_sequence(Sequence(library["truth"]["piece0"][0]), d / "corrupt.npz")
    mended = run_batch(d / "takes.csv", "solve", client=client, chunk_frames=100)
    assert mended.done == [str(d / "out" / "corrupt.csv")] and not mended.failed
    idle = run_batch(d / "takes.csv", "solve", chunk_frames=100)
    assert idle.done == [] and idle.workers == 0 and len(idle.skipped) == PIECES + 3

    # a changed option reruns that take only
    text = (d / "takes.csv").read_text().replace("piece1,face.npz,piece1.npz,out/piece1.csv,",
                                                 "piece1,face.npz,piece1.npz,out/piece1.csv,--l2 0.5")
    (d / "takes.csv").write_text(text)
    changed = run_batch(d / "takes.csv", "solve", client=client, chunk_frames=100)
    assert changed.done == [str(d / "out" / "piece1.csv")]
    got = blendrig.load_weights(d / "out" / "piece1.csv").weights
    np.testing.assert_allclose(got, solve_weights(library["rig"], library["truth"]["piece1"][0], l2=0.5).weights,
                               rtol=0, atol=1e-6)


def test_chunked_lr_on_the_workers(client, tmp_path, grid_rig_maker):
    from blendrig.batch.lr import fit_lr_chunked
    from blendrig.evaluate import evaluate
    from blendrig.personalize import fit_lr

    rig = grid_rig_maker(nx=10, ny=10, K=4, seed=1)
    rng = np.random.default_rng(0)
    W = rng.uniform(0, 1, (200, rig.K))
    F = evaluate(rig, W) * 1.01 + rng.normal(scale=1e-3, size=(200, rig.V, 3))
    np.save(tmp_path / "cap.npy", F)
    ref = fit_lr(rig, F, W)
    got = fit_lr_chunked(rig, tmp_path / "cap.npy", W, chunk_frames=30, client=client)
    assert got.ridge == ref.ridge
    np.testing.assert_allclose(got.theta, ref.theta, rtol=0, atol=1e-10)


def test_lr_only_and_torch_eval_on_the_workers(client, tmp_path, grid_rig_maker, torch):
    """``--lr-only`` personalize takes (a memory-mapped .npy and a folder of frames) and
    ``--backend torch`` eval takes, run by the cluster, give the in-memory results."""
    from blendrig.evaluate import evaluate
    from blendrig.io.sequence import load_sequence
    from blendrig.personalize import fit_lr

    rig = grid_rig_maker(nx=10, ny=8, K=4, seed=6)
    rng = np.random.default_rng(4)
    W = rng.uniform(0, 1, (90, rig.K))
    F = evaluate(rig.replace(deltas=rig.deltas * 1.2), W) + rng.normal(scale=1e-3, size=(90, rig.V, 3))
    blendrig.save(rig, tmp_path / "face.npz")
    np.save(tmp_path / "cap.npy", F)
    (tmp_path / "frames").mkdir()
    for t in range(90):
        np.save(tmp_path / "frames" / f"f{t}.npy", F[t])
    np.savetxt(tmp_path / "cw.csv", np.column_stack([np.arange(90) / 30, W]), delimiter=",",
               header="time," + ",".join(rig.names), comments="")
    (tmp_path / "out").mkdir()
    (tmp_path / "lr.csv").write_text("template,capture,capture_weights,output\n"
                                     "face.npz,cap.npy,cw.csv,out/a.npz\nface.npz,frames,cw.csv,out/b.npz\n")
    res = run_batch(tmp_path / "lr.csv", "personalize", client=client, lr_only=True)
    assert len(res.done) == 2 and not res.failed, res.failed
    ref = fit_lr(rig, F, W).rig(rig)
    for name in ("a", "b"):
        np.testing.assert_allclose(blendrig.load(tmp_path / "out" / f"{name}.npz").deltas, ref.deltas,
                                   rtol=0, atol=1e-10)
    # the mode is part of what produced an output: the full pipeline would rerun these takes
    assert run_batch(tmp_path / "lr.csv", "personalize", client=client, lr_only=True).done == []
    from blendrig.batch.jobs import prepare
    from blendrig.batch.manifest import read_manifest
    from blendrig.batch.records import is_finished
    from blendrig.batch.runner import state_folder

    m = read_manifest(tmp_path / "lr.csv", "personalize")
    assert not any(is_finished(state_folder(m), t) for t in prepare(m))

    (tmp_path / "ev.csv").write_text("rig,weights,output\nface.npz,cw.csv,out/e.npz\n")
    res = run_batch(tmp_path / "ev.csv", "eval", client=client, backend="torch", device="cpu")
    assert len(res.done) == 1 and not res.failed, res.failed
    np.testing.assert_allclose(load_sequence(tmp_path / "out" / "e.npz").frames, evaluate(rig, W), rtol=0, atol=1e-12)
