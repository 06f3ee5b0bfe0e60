"""What a worker runs, in this process (no cluster): a solve take with the worker's kept rig
writes what `blendrig solve` writes; the torch backend's solve and eval takes equal NumPy's;
``--lr-only`` gives the in-memory LR's rig from a memory-mapped capture; the modes' refusals;
the kept rigs and the per-take compute threads."""

from __future__ import annotations

import io
import re
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest

import blendrig
from blendrig.batch.chunked import solve_take
from blendrig.batch.jobs import prepare, run_take
from blendrig.batch.manifest import read_manifest
from blendrig.batch.modes import apply_modes
from blendrig.errors import BlendrigError
from blendrig.evaluate import evaluate


def cli(*argv) -> int:
    from blendrig.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in argv])
    assert code == 0, err.getvalue()
    return code


@pytest.fixture(scope="module")
def folder(tmp_path_factory, grid_rig_maker):
    from blendrig.io.sequence import Sequence, save_sequence

    d = tmp_path_factory.mktemp("modes")
    rig = grid_rig_maker(nx=9, ny=8, K=6, seed=3)
    rng = np.random.default_rng(5)
    W = rng.uniform(-0.3, 1.3, (40, rig.K))  # beyond the limits: the bounds are active
    F = evaluate(rig, W) + rng.normal(scale=0.01, size=(40, rig.V, 3))
    F[7] = np.nan  # a dropout: skipped and reported
    blendrig.save(rig, d / "face.npz")
    save_sequence(Sequence(F, times=np.arange(40) / 50), d / "take.npz")
    np.savetxt(d / "w.csv", np.column_stack([np.arange(40) / 30, np.clip(W, 0, 1)]), delimiter=",",
               header="time," + ",".join(rig.names), comments="")
    (d / "out").mkdir()
    return {"d": d, "rig": rig, "W": W, "F": F}


def _takes(d, command, text, name="m.csv", **modes):
    (d / name).write_text(text)
    return apply_modes(prepare(read_manifest(d / name, command)), command, **modes)


@pytest.mark.parametrize("options", ["--l2 0.01 --per-frame {d}/out/ref_err.csv", "--rigid --smooth", ""])
def test_a_solve_take_writes_what_blendrig_solve_writes(folder, options):
    d = folder["d"]
    opts = options.format(d=d)
    cli("solve", d / "face.npz", d / "take.npz", "-o", d / "out" / "ref.csv", *opts.split())
    mine = opts.replace("ref_err", "got_err")
    (take,) = _takes(d, "solve", f"rig,frames,output,options\nface.npz,take.npz,out/got.csv,{mine}\n")
    outcome = solve_take(take)
    assert outcome["status"] == "done", outcome
    assert (d / "out" / "got.csv").read_text() == (d / "out" / "ref.csv").read_text()
    assert outcome["result"]["skipped"] == [7]
    if "per-frame" in opts:
        assert (d / "out" / "got_err.csv").read_text() == (d / "out" / "ref_err.csv").read_text()


def test_the_torch_backend_solves_and_evaluates_as_numpy(folder, torch):
    d = folder["d"]
    text = "rig,frames,output,options\nface.npz,take.npz,out/np.csv,--l2 0.01\n"
    (ref,) = _takes(d, "solve", text)
    (tt,) = _takes(d, "solve", text.replace("np.csv", "tt.csv"), backend="torch", device="cpu")
    assert tt.extra == {"backend": "torch", "device": "cpu"}
    a, b = solve_take(ref), solve_take(tt)
    assert b["status"] == "done" and b["result"]["method"] == "torch (cpu)" and b["result"]["skipped"] == [7]
    Wa = blendrig.load_weights(d / "out" / "np.csv").weights
    Wb = blendrig.load_weights(d / "out" / "tt.csv").weights
    assert Wa.shape == Wb.shape == (39, folder["rig"].K)  # the skipped frame is not written
    np.testing.assert_allclose(Wb, Wa, rtol=0, atol=1e-9)
    assert abs(a["result"]["rmse"] - b["result"]["rmse"]) < 1e-9

    cli("eval", d / "face.npz", d / "w.csv", "-o", d / "out" / "ref.npz")
    (ev,) = _takes(d, "eval", "rig,weights,output\nface.npz,w.csv,out/tt.npz\n", backend="torch", device="cpu")
    outcome = run_take(ev)
    assert outcome["status"] == "done" and outcome["result"]["backend"] == "torch (cpu)", outcome
    from blendrig.io.sequence import load_sequence

    got, ref = load_sequence(d / "out" / "tt.npz"), load_sequence(d / "out" / "ref.npz")
    np.testing.assert_allclose(got.frames, ref.frames, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got.times, ref.times)


@pytest.mark.gpu
def test_the_torch_backend_on_a_gpu_or_the_reason_why_not(folder, torch):
    """Where CUDA is present the solve runs on it and equals NumPy's; where it is not (these
    machines, CI), --device cuda is refused up front with the reason and --device auto runs on
    the CPU. Never a skip: under CI=true this test proves one or the other."""
    d = folder["d"]
    ref = blendrig.solve_weights(folder["rig"], np.delete(folder["F"], 7, 0)).weights
    if torch.cuda.is_available():
        (tt,) = _takes(d, "solve", "rig,frames,output\nface.npz,take.npz,out/gpu.csv\n", backend="torch", device="cuda")
        assert solve_take(tt)["status"] == "done"
        np.testing.assert_allclose(blendrig.load_weights(d / "out" / "gpu.csv").weights, ref, rtol=0, atol=1e-9)
        return
    with pytest.raises(BlendrigError, match=r"device 'cuda': no CUDA GPU is available here \(use 'cpu' or 'auto'\)"):
        _takes(d, "solve", "rig,frames,output\nface.npz,take.npz,out/gpu.csv\n", backend="torch", device="cuda")
    assert not (d / "out" / "gpu.csv").exists()
    (tt,) = _takes(d, "solve", "rig,frames,output\nface.npz,take.npz,out/auto.csv\n", backend="torch", device="auto")
    assert solve_take(tt)["status"] == "done"
    np.testing.assert_allclose(blendrig.load_weights(d / "out" / "auto.csv").weights, ref, rtol=0, atol=1e-9)


def test_lr_only_is_the_in_memory_lr(tmp_path, grid_rig_maker):
    from blendrig.personalize import fit_lr
    from blendrig.personalize.broken import paper_rule

    rig = grid_rig_maker(nx=10, ny=9, K=5, seed=8)
    rng = np.random.default_rng(2)
    T = 620
    W = rng.uniform(0, 1, (T, rig.K))
    person = rig.replace(deltas=rig.deltas * 1.3)
    F = evaluate(person, W) + rng.normal(scale=1e-3, size=(T, rig.V, 3))
    blendrig.save(rig, tmp_path / "face.npz")
    np.save(tmp_path / "cap.npy", F)
    np.savetxt(tmp_path / "cw.csv", np.column_stack([np.arange(T) / 30, W]), delimiter=",",
               header="time," + ",".join(rig.names), comments="")
    (tmp_path / "out").mkdir()
    (take,) = _takes(tmp_path, "personalize", "template,capture,capture_weights,output,options\n"
                     "face.npz,cap.npy,cw.csv,out/me.npz,--exclude paper --heldout 0.1\n", lr_only=True)
    outcome = run_take(take)
    assert outcome["status"] == "done", outcome
    assert outcome["result"]["mode"] == "lr-only" and outcome["result"]["memory_mapped"]
    train = np.setdiff1d(np.arange(T - 62), paper_rule(T))
    ref = fit_lr(rig, F, W, ridge="auto", train=train).rig(rig)
    got = blendrig.load(tmp_path / "out" / "me.npz")
    np.testing.assert_allclose(got.deltas, ref.deltas, rtol=0, atol=1e-10)
    np.testing.assert_allclose(got.neutral, ref.neutral, rtol=0, atol=1e-10)
    assert np.abs(got.deltas - person.deltas).max() < 0.01  # it learned the person, not the template


@pytest.mark.parametrize("command,text,modes,match", [
    ("solve", "rig,frames,output,options\nface.npz,take.npz,out/a.csv,--rigid\n", {"backend": "torch"},
     r"m\.csv line 2: --backend torch solves all vertices .*this take uses --rigid"),
    ("solve", "rig,frames,output\nface.npz,take.npz,out/a.csv\n", {"device": "cuda"},
     r"--device cuda is for --backend torch"),
    ("solve", "rig,frames,output\nface.npz,take.npz,out/a.csv\n", {"lr_only": True},
     r"--lr-only is for batch personalize; got batch solve"),
    ("solve", "rig,frames,output\nface.npz,take.npz,out/a.csv\n", {"backend": "jax"},
     r"backend must be one of numpy, torch; got 'jax'"),
    ("personalize", "template,capture,output\nface.npz,cap.npy,out/me.npz\n", {},
     r"m\.csv line 2: a \.npy capture is read chunk by chunk by --lr-only only"),
    ("personalize", "template,capture,output,options\nface.npz,cap.npy,out/me.npz,--report out/r\n",
     {"lr_only": True}, r"m\.csv line 2: --report needs the full pipeline"),
])
def test_modes_refuse_takes_they_cannot_run(folder, command, text, modes, match):
    d = folder["d"]
    np.save(d / "cap.npy", np.zeros((4, folder["rig"].V, 3)))
    with pytest.raises(BlendrigError, match=match):
        _takes(d, command, text, **modes)


def test_torch_device_refusals(folder, torch):
    d = folder["d"]
    text = "rig,frames,output\nface.npz,take.npz,out/a.csv\n"
    with pytest.raises(BlendrigError, match=r"device must be 'cpu', 'cuda', 'cuda:N' or 'auto'; got 'tpu'"):
        _takes(d, "solve", text, backend="torch", device="tpu", local=False)
    if not torch.cuda.is_available():
        with pytest.raises(BlendrigError, match=r"device 'cuda': no CUDA GPU is available here"):
            _takes(d, "solve", text, backend="torch", device="cuda")
    (t,) = _takes(d, "solve", text, backend="torch", device="cuda:1", local=False)  # the workers' to check
    assert t.extra["device"] == "cuda:1"
    with pytest.raises(BlendrigError, match=r"--backend torch runs batch eval and batch solve; got batch personalize"):
        apply_modes([], "personalize", backend="torch")


def test_a_worker_keeps_its_rig_until_the_file_changes(tmp_path, grid_rig_maker):
    import os

    from blendrig.batch.worker import cached_rig, forget_rigs

    forget_rigs()
    blendrig.save(grid_rig_maker(K=3), tmp_path / "a.npz")
    first = cached_rig(tmp_path / "a.npz")
    assert cached_rig(tmp_path / "a.npz") is first
    blendrig.save(grid_rig_maker(K=5), tmp_path / "a.npz")
    st = os.stat(tmp_path / "a.npz")
    os.utime(tmp_path / "a.npz", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    again = cached_rig(tmp_path / "a.npz")
    assert again is not first and again.K == 5
    forget_rigs()


def test_a_take_computes_on_the_workers_blas_threads():
    import numba

    from blendrig.batch.worker import compute_threads, worker_env
    from blendrig.threads import one_blas_thread

    before = numba.get_num_threads()
    with one_blas_thread():  # what Dask's nanny gives a worker process
        with compute_threads():
            assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    assert worker_env(1) == {"NUMBA_NUM_THREADS": "1"}


def test_batch_personalize_lr_only_from_the_command_line(tmp_path, grid_rig_maker, distributed):
    """`blendrig batch personalize MANIFEST --lr-only --json` on its own LocalCluster."""
    import json

    from blendrig.cli.batch import main
    from blendrig.personalize import fit_lr

    rig = grid_rig_maker(nx=8, ny=6, K=3, seed=9)
    rng = np.random.default_rng(1)
    W = rng.uniform(0, 1, (60, rig.K))
    F = evaluate(rig, W) * 1.1 + rng.normal(scale=1e-3, size=(60, rig.V, 3))
    blendrig.save(rig, tmp_path / "face.npz")
    np.savez(tmp_path / "session.npz", frames=F, weights=W, names=np.array(rig.names))  # weights inside
    (tmp_path / "m.csv").write_text("template,capture,output,options\nface.npz,session.npz,me.npz,--ridge 0\n")
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(["personalize", str(tmp_path / "m.csv"), "--lr-only", "--workers", "1", "--json"])
    assert code == 0, err.getvalue()
    res = json.loads(out.getvalue())
    assert res["done"] == [str(tmp_path / "me.npz")] and res["failed"] == []
    np.testing.assert_allclose(blendrig.load(tmp_path / "me.npz").deltas, fit_lr(rig, F, W, ridge=0.0).rig(rig).deltas,
                               rtol=0, atol=1e-10)


def test_the_batchs_max_memory_holds_takes_without_their_own(folder, monkeypatch):
    """``blendrig batch ... --max-memory SIZE`` reaches the takes (a whole take, a solve chunk);
    a take's own --max-memory wins."""
    from dataclasses import replace

    from blendrig.batch.chunked import solve_part

    d = folder["d"]
    (plain, own) = _takes(d, "eval", "rig,weights,output,options\nface.npz,w.csv,out/m1.npz,\n"
                                     "face.npz,w.csv,out/m2.npz,--max-memory 1G\n")
    tight = [replace(t, extra={**t.extra, "max_memory": 1024}) for t in (plain, own)]
    failed, done = run_take(tight[0]), run_take(tight[1])
    assert failed["status"] == "failed" and re.search(r"above blendrig's memory limit of 1(\.0)? KiB", failed["reason"])
    assert done["status"] == "done" and not (d / "out" / "m1.npz").exists()
    # a compressed take: a chunk reads the whole member, a request the limit must see
    # (blendrig writes takes uncompressed, whose chunks are mapped)
    with np.load(d / "take.npz") as z:
        np.savez_compressed(d / "takez.npz", **{k: z[k] for k in z.files})
    (solve,) = _takes(d, "solve", "rig,frames,output\nface.npz,takez.npz,out/m3.csv\n")
    part = solve_part(replace(solve, extra={"max_memory": 1024}), 0, 20)
    assert re.search(r"memory limit of 1(\.0)? KiB", part["error"])
    assert "error" not in solve_part(solve, 0, 20)

    import blendrig.batch.runner as runner
    from blendrig.batch.runner import BatchResult
    from blendrig.cli.batch import main

    got = {}

    def fake(manifest, **kw):
        got.update(kw)
        return BatchResult([], [], [], d / "r.html", d / "r.json", 0.0, 0)

    monkeypatch.setattr(runner, "run_batch", fake)
    (d / "mm.csv").write_text("rig,weights,output\nface.npz,w.csv,out/m4.npz\n")
    with redirect_stdout(io.StringIO()), redirect_stderr(io.StringIO()):
        assert main(["eval", str(d / "mm.csv"), "--max-memory", "2M", "--json"]) == 0
    assert got["max_memory"] == 2 << 20
    monkeypatch.undo()
    from blendrig.batch.runner import run_batch

    for bad in ("8G", 0):
        with pytest.raises(BlendrigError, match=f"max_memory must be a number of bytes >= 1; got {bad!r}"):
            run_batch(d / "mm.csv", "eval", max_memory=bad)
