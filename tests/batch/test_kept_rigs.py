"""Every mode's take reads its rig from the worker's kept rigs (blendrig.batch.worker), in this
process (no cluster): eval, personalize and transfer takes write what their command writes, a
second take of the same rig does not read it again, and a rig changed on disk is read again
(a file rewritten; a target of an OBJ rig rewritten in place, which also reruns its take)."""

from __future__ import annotations

import io
import os
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest

import blendrig
from blendrig.batch.jobs import prepare, run_take
from blendrig.batch.manifest import read_manifest
from blendrig.batch.worker import cached_rig, forget_rigs, rig_reads
from blendrig.evaluate import evaluate


def cli(*argv) -> None:
    from blendrig.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in argv])
    assert code == 0, err.getvalue()


def same_npz(a, b) -> None:
    """The same members with the same dtypes, shapes and values (a zip's own timestamps aside)."""
    with np.load(a, allow_pickle=False) as x, np.load(b, allow_pickle=False) as y:
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape, k
            assert x[k].tobytes() == y[k].tobytes(), k


def bump(path, seconds: int = 1) -> None:
    """Move ``path``'s mtime on (a rewrite within one clock tick would otherwise look unchanged)."""
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + seconds * 10**9))


def run(d, command, text) -> list:
    (d / "m.csv").write_text(text)
    outcomes = [run_take(t) for t in prepare(read_manifest(d / "m.csv", command))]
    assert all(o["status"] == "done" for o in outcomes), outcomes
    return outcomes


@pytest.fixture
def folder(tmp_path, grid_rig_maker):
    from blendrig.io.sequence import Sequence, save_sequence

    forget_rigs()
    rig = grid_rig_maker(nx=8, ny=7, K=4, seed=4)
    rng = np.random.default_rng(3)
    W = rng.uniform(0, 1, (36, rig.K))
    blendrig.save(rig, tmp_path / "face.npz")
    np.savetxt(tmp_path / "w.csv", np.column_stack([np.arange(36) / 30, W]), delimiter=",",
               header="time," + ",".join(rig.names), comments="")
    F = evaluate(rig.replace(deltas=rig.deltas * 1.2), W) + rng.normal(scale=1e-3, size=(36, rig.V, 3))
    save_sequence(Sequence(F, times=np.arange(36) / 30, weights=W, names=rig.names), tmp_path / "session.npz")
    other = rig.neutral * [1.1, 0.9, 1.0] + rng.normal(scale=0.01, size=rig.neutral.shape)
    (tmp_path / "other.obj").write_text("".join(f"v {x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in other)
                                        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in rig.faces))
    (tmp_path / "ref").mkdir()
    (tmp_path / "got").mkdir()
    yield tmp_path
    forget_rigs()


def test_eval_takes_write_what_blendrig_eval_writes_from_one_read(folder):
    d = folder
    cli("eval", d / "face.npz", d / "w.csv", "-o", d / "ref" / "a.npz")
    cli("eval", d / "face.npz", d / "w.csv", "-o", d / "ref" / "a.glb")
    before = rig_reads()
    run(d, "eval", "rig,weights,output\nface.npz,w.csv,got/a.npz\nface.npz,w.csv,got/a.glb\n")
    assert rig_reads() == before + 1  # the second take used the kept rig
    same_npz(d / "got" / "a.npz", d / "ref" / "a.npz")
    assert (d / "got" / "a.glb").read_bytes() == (d / "ref" / "a.glb").read_bytes()


def test_personalize_and_transfer_takes_write_what_their_commands_write(folder):
    d = folder
    cli("personalize", "--template", d / "face.npz", "--capture", d / "session.npz", "-o", d / "ref" / "me.npz",
        "--max-targets", "1")
    cli("transfer", "--source", d / "face.npz", "--target-neutral", d / "other.obj", "-o", d / "ref" / "other.npz")
    before = rig_reads()
    run(d, "personalize", "template,capture,output,options\nface.npz,session.npz,got/me.npz,--max-targets 1\n")
    run(d, "transfer", "source,target_neutral,output\nface.npz,other.obj,got/other.npz\n")
    assert rig_reads() == before + 1  # one rig file: read by the first take, kept for the second
    same_npz(d / "got" / "me.npz", d / "ref" / "me.npz")
    same_npz(d / "got" / "other.npz", d / "ref" / "other.npz")


def test_a_rig_changed_on_disk_is_read_again(folder, grid_rig_maker):
    d = folder
    run(d, "eval", "rig,weights,output\nface.npz,w.csv,got/old.npz\n")
    changed = blendrig.load(d / "face.npz")
    blendrig.save(changed.replace(deltas=changed.deltas * 2), d / "face.npz")
    bump(d / "face.npz")
    before = rig_reads()
    run(d, "eval", "rig,weights,output\nface.npz,w.csv,got/new.npz\n")
    assert rig_reads() == before + 1
    cli("eval", d / "face.npz", d / "w.csv", "-o", d / "ref" / "new.npz")
    same_npz(d / "got" / "new.npz", d / "ref" / "new.npz")
    old, new = np.load(d / "got" / "old.npz")["frames"], np.load(d / "got" / "new.npz")["frames"]
    assert np.abs(new - old).max() > 1e-3  # the new deltas, not the kept rig's


def rewrite_a_target(rig_folder, name: str) -> None:
    """Move the first vertex of target ``name``'s OBJ by 0.5 in x, in place (no folder changes)."""
    target = next(p for p in sorted(rig_folder.rglob("*.obj")) if p.stem == name)
    folders = {f: os.stat(f).st_mtime_ns for f in (target.parent, rig_folder)}
    text = target.read_text().splitlines()
    i = next(i for i, t in enumerate(text) if t.startswith("v "))
    x, y, z = (float(v) for v in text[i].split()[1:4])
    text[i] = f"v {x + 0.5:.6f} {y:.6f} {z:.6f}"
    target.write_text("\n".join(text) + "\n")
    bump(target)
    for f, ns in folders.items():
        os.utime(f, ns=(ns, ns))  # the folders look unchanged


@pytest.mark.parametrize("given", ["folder", "neutral file"])
def test_a_target_rewritten_in_place_in_an_obj_rig_is_read_again(tmp_path, grid_rig_maker, given):
    forget_rigs()
    rig = grid_rig_maker(K=2, seed=6)
    blendrig.save(rig, tmp_path / "face")  # an OBJ folder: the neutral, one OBJ per target
    path = tmp_path / "face"
    if given == "neutral file":
        path = next(p for p in path.glob("*.obj"))
    first = cached_rig(path)
    assert cached_rig(path) is first
    rewrite_a_target(tmp_path / "face", rig.names[0])
    again = cached_rig(path)
    assert again is not first
    k = again.names.index(rig.names[0])
    assert abs(again.deltas[k, 0, 0] - first.deltas[k, 0, 0] - 0.5) < 1e-5
    forget_rigs()


def test_a_target_rewritten_in_place_reruns_the_take_of_its_neutral_file(folder, grid_rig_maker):
    """The resume record of a take whose rig is an OBJ neutral covers the targets beside it."""
    from blendrig.batch.records import is_finished, write_record

    d = folder
    rig = blendrig.load(d / "face.npz")
    blendrig.save(rig, d / "objrig")
    neutral = next(p for p in (d / "objrig").glob("*.obj"))
    (d / "m.csv").write_text(f"rig,weights,output\n{neutral},w.csv,got/a.npz\n")
    (take,) = prepare(read_manifest(d / "m.csv", "eval"))
    assert take.rigs == (str(neutral),)
    assert run_take(take)["status"] == "done"
    write_record(d / "state", take, {"seconds": 0.0})
    assert is_finished(d / "state", take)
    rewrite_a_target(d / "objrig", rig.names[1])
    assert not is_finished(d / "state", take)


def test_outside_a_take_loads_are_not_kept(folder):
    from blendrig.batch.worker import kept_rigs

    with kept_rigs():
        kept = blendrig.io.load(folder / "face.npz")
        assert blendrig.io.load(folder / "face.npz") is kept
    assert blendrig.io.load(folder / "face.npz") is not kept  # the command line reads its file
