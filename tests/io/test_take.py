"""A take written with its rig and its source, and the files beside a take (blendrig.io.take),
with the end of a solve (blendrig.solve.take) and the rigid set's sources (solve.rigid.rigid_set):
what the CLI's solve and the batch's solve now both call."""

from __future__ import annotations

import json

import numpy as np
import pytest

import blendrig
from blendrig.errors import BlendrigError
from blendrig.evaluate import evaluate
from blendrig.io.take import read_vertex_ids, take_times, write_per_frame, write_take
from blendrig.solve.rigid import rigid_set, rigid_vertices
from blendrig.solve.take import error_summary, finish_take


def test_write_take_keeps_the_solved_rows_and_says_what_a_rebuilt_glb_cannot_hold(make_rig, tmp_path):
    rig = make_rig(K=3, seed=1)
    W = np.random.default_rng(0).uniform(size=(6, 3))
    W[2] = np.nan  # an unsolved frame
    times = take_times(6, None, 10.0)
    yaw = np.linspace(0, 0.1, 6)
    done = write_take(rig, tmp_path / "t.npz", times, W, {"HeadYaw": yaw})
    back = blendrig.load_weights(tmp_path / "t.npz")
    assert done.kind == "animation .npz" and done.notes == ()
    np.testing.assert_allclose(back.times, np.delete(times, 2))
    np.testing.assert_allclose(back.weights, np.delete(W, 2, axis=0))
    np.testing.assert_allclose(back.channels["HeadYaw"], np.delete(yaw, 2))
    glb = write_take(rig, tmp_path / "t.glb", times, W, {"HeadYaw": yaw})
    assert glb.kind == "animated glb" and len(glb.notes) == 1 and "HeadYaw" in glb.notes[0]
    with pytest.raises(BlendrigError, match=r"cap.npz: no frame could be solved"):
        write_take(rig, tmp_path / "n.csv", times, np.full((6, 3), np.nan), frames="cap.npz")
    with pytest.raises(BlendrigError, match=r"cannot write weights as '.txt'"):
        write_take(rig, tmp_path / "t.txt", times, W)
    with pytest.raises(BlendrigError, match=r"weights must have shape \(T, K\) with K=3"):
        write_take(rig, tmp_path / "t.csv", times, W[:, :2])


def test_take_times_use_the_frames_times_only_when_they_increase():
    np.testing.assert_array_equal(take_times(3, [0.0, 0.5, 1.0]), [0.0, 0.5, 1.0])
    np.testing.assert_allclose(take_times(3, [0.0, 0.0, 1.0], 20.0), [0.0, 0.05, 0.1])
    np.testing.assert_allclose(take_times(2), [0.0, 1 / 30])
    with pytest.raises(BlendrigError, match="fps must be a number > 0"):
        take_times(2, None, -1.0)


def test_vertex_ids_from_text_json_and_npy(tmp_path):
    (tmp_path / "a.txt").write_text("1, 2 # markers\n3\n")
    (tmp_path / "b.json").write_text(json.dumps({"rigid_vertices": [4, 5, 6], "other": [1]}))
    np.save(tmp_path / "c.npy", np.array([7.0, 8.0]))
    assert read_vertex_ids(tmp_path / "a.txt").tolist() == [1, 2, 3]
    assert read_vertex_ids(tmp_path / "b.json", "rigid", ("rigid_vertices",)).tolist() == [4, 5, 6]
    assert read_vertex_ids(tmp_path / "c.npy").dtype == np.int64
    (tmp_path / "d.json").write_text(json.dumps({"x": [1], "y": [2]}))
    with pytest.raises(BlendrigError, match="d.json: a JSON object must hold one of rigid_vertices"):
        read_vertex_ids(tmp_path / "d.json", "rigid", ("rigid_vertices",))
    (tmp_path / "e.txt").write_text("1.5\n")
    with pytest.raises(BlendrigError, match="e.txt: cannot read marker vertex ids"):
        read_vertex_ids(tmp_path / "e.txt", "marker")


def test_per_frame_table(tmp_path):
    write_per_frame(tmp_path / "p.csv", {"frame": np.arange(3), "rmse": np.array([0.5, np.nan, 0.25]),
                                         "skipped": np.array([0, 1, 0])})
    assert (tmp_path / "p.csv").read_text().splitlines() == ["frame,rmse,skipped", "0,0.5,0", "1,,1", "2,0.25,0"]
    with pytest.raises(BlendrigError, match="every column must have 3 rows"):
        write_per_frame(tmp_path / "q.csv", {"frame": np.arange(3), "rmse": np.zeros(2)})


def test_rigid_set_takes_its_sources_in_order(make_rig):
    rig = make_rig(nx=8, ny=7, K=3, seed=4)
    least = rigid_vertices(rig)
    ids, src = rigid_set(rig, given=([1, 2, 3], "ids.txt"), beside=([4, 5, 6], "vertex_indices.json"))
    assert ids.tolist() == [1, 2, 3] and src == "ids.txt"  # what the user named comes first
    meta = rig.replace(metadata={"rigid_vertices": [0, 7, 48, 55]})
    ids, src = rigid_set(meta, beside=([1, 2, 3], "vertex_indices.json"))
    assert ids.tolist() == [0, 7, 48, 55] and src == "the rig's metadata"
    called = []
    ids, src = rigid_set(rig, beside=lambda: called.append(1) or ([9, 10, 11], "vertex_indices.json"))
    assert ids.tolist() == [9, 10, 11] and src == "vertex_indices.json" and called == [1]
    # markers: a set with fewer than 3 of its vertices among them is passed over
    ids, src = rigid_set(meta, markers=np.arange(20, 40))
    assert src.startswith("the vertices the rig's targets move least (among the markers)")
    assert set(ids.tolist()) <= set(range(20, 40))
    assert rigid_set(rig)[0].tolist() == least.tolist()


def test_finish_take_smooths_writes_and_sums_up(make_rig, tmp_path):
    rig = make_rig(K=3, seed=2)
    rng = np.random.default_rng(3)
    W = np.clip(np.cumsum(rng.normal(scale=0.05, size=(40, 3)), axis=0) + 0.5, 0, 1)
    F = evaluate(rig, W)
    res = blendrig.solve_weights(rig, F + rng.normal(scale=1e-3, size=F.shape))
    times = take_times(40, None, 30.0)
    plain = finish_take(rig, res.weights, res.rmse, res.max_error, times, tmp_path / "a.csv",
                        per_frame=tmp_path / "pf.csv")
    assert plain.kind == "weights CSV"
    assert plain.errors == error_summary(res.rmse, res.max_error)
    assert plain.errors.rmse == pytest.approx(float(np.sqrt(np.mean(res.rmse ** 2))))
    assert (tmp_path / "pf.csv").read_text().splitlines()[0] == "frame,time,rmse,max_error,skipped"
    smooth = finish_take(rig, res.weights, res.rmse, res.max_error, times, tmp_path / "b.csv",
                         smooth={"method": "rts"}, frames=lambda: F, skipped=[5])
    assert np.isnan(smooth.weights[5]).all() and not np.isnan(np.delete(smooth.weights, 5, 0)).any()
    assert not np.allclose(np.delete(smooth.weights, 5, 0), np.delete(res.weights, 5, 0))
    assert len(blendrig.load_weights(tmp_path / "b.csv").times) == 39
    with pytest.raises(BlendrigError, match="frames are needed to measure the smoothed curves"):
        finish_take(rig, res.weights, res.rmse, res.max_error, times, tmp_path / "c.csv",
                    smooth={"method": "kalman"})
    with pytest.raises(BlendrigError, match=r"rmse and max_error must have shape \(40,\)"):
        finish_take(rig, res.weights, res.rmse[:3], res.max_error, times, tmp_path / "c.csv")
