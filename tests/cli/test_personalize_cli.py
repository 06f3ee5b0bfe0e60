"""``blendrig personalize``: outputs, --json keys, report, one-line errors."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import blendrig

KEYS = {"output", "method", "rmse_template", "rmse_lr", "rmse_ae", "rmse_final", "added_targets",
        "top10_before", "top10_after", "augmentation", "table2", "excluded_frames",
        "seconds_generation"}




def _files(tmp_path, make_rig, T=400):
    rng = np.random.default_rng(0)
    tpl = make_rig(nx=10, ny=8, K=4, seed=0)
    W = rng.random((T, tpl.K)) ** 2
    shape = np.zeros((tpl.V, 3))
    shape[:, 2] = 0.3 * np.exp(-np.sum(tpl.neutral[:, :2] ** 2, axis=1) / 0.1)
    F = tpl.neutral + 0.02 + np.einsum("tk,kvc->tvc", W, tpl.deltas * 1.2)
    F += (W[:, 0] * W[:, 1])[:, None, None] * shape + rng.normal(scale=0.001, size=F.shape)
    if T > 150:
        F[150] += rng.normal(scale=0.1, size=F[150].shape)
    blendrig.save(tpl, tmp_path / "tpl.npz")
    np.savez(tmp_path / "cap.npz", frames=F.astype(np.float32), weights=W, names=np.array(tpl.names))
    return tpl


def test_personalize_writes_rig_report_and_json(cli, tmp_path, make_rig):
    tpl = _files(tmp_path, make_rig)
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--report",
                         tmp_path / "rep", "--json", "-q")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert KEYS <= set(res)
    assert 150 in res["excluded_frames"]
    assert res["rmse_lr"] < res["rmse_template"] and res["rmse_final"] < res["rmse_lr"]
    assert res["added_targets"][0] == "aug_1" and len(res["top10_before"]) == 10
    rig = blendrig.load(tmp_path / "me.npz")
    assert rig.K == tpl.K + len(res["added_targets"]) and rig.flags.get("aug_1") == ("augmented",)
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "Table 3" in html and (tmp_path / "rep" / "fig12_template_vs_lr.png").exists()
    # the ten worst frames after augmentation are at least the median frame, so the noise
    # bound (ten frames at the median) is never below the reduction reached
    assert 0 < res["table3_reduction"] <= res["table3_noise_bound"] < 1
    assert "the reduction can reach at most" in html


def test_personalize_errors_are_one_line(cli, tmp_path, make_rig):
    _files(tmp_path, make_rig, T=3)
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--ridge", "0",
                         "--exclude", "none")
    assert code == 2 and "regularization is required" in err and len(err.strip().splitlines()) == 1
    other = make_rig(nx=5, ny=5, K=4)
    blendrig.save(other, tmp_path / "other.npz")
    code, out, err = cli("personalize", "--template", tmp_path / "other.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz")
    assert code == 2 and "frames have 80 vertices but the template has 25" in err, err
    # the mesh is judged before the channel names (a capture of another rig with other names)
    np.savez(tmp_path / "cap2.npz", frames=np.zeros((5, 80, 3), np.float32), weights=np.zeros((5, 2)),
             names=np.array(["foo", "bar"]))
    code, out, err = cli("personalize", "--template", tmp_path / "other.npz", "--capture",
                         tmp_path / "cap2.npz", "-o", tmp_path / "me.npz")
    assert code == 2 and "80 vertices but the template has 25" in err and len(err.strip().splitlines()) == 1
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--ridge", "lots")
    assert code == 2 and "--ridge" in err


def test_personalize_retarget_pictures(cli, tmp_path, make_rig):
    tpl = _files(tmp_path, make_rig, T=300)
    rng = np.random.default_rng(5)
    blendrig.save_weights(blendrig.Animation(np.arange(12) / 30.0, rng.random((12, tpl.K)), tpl.names),
                          tmp_path / "other.csv")
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--report", tmp_path / "rep",
                         "--retarget", tmp_path / "other.csv", "--retarget-frames", "3", "-q")
    assert code == 0, err
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "Retargeting (Figs. 18–20)" in html and "other.csv frame 11" in html
    assert sorted(p.name for p in (tmp_path / "rep").glob("retarget_*.png")) == [f"retarget_{i}.png" for i in range(3)]
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me2.npz", "--retarget", tmp_path / "other.csv")
    assert code == 2 and "--retarget needs --report" in err and not (tmp_path / "me2.npz").exists()


def test_eval_sets_added_targets_by_their_drivers(cli, tmp_path, make_rig):
    # retargeting from the command line: another performer's curves name only the template's
    # targets; `eval` fills the added target from its driver (the planted shape follows w0*w1)
    tpl = _files(tmp_path, make_rig)
    code, _, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                       tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "-q")
    assert code == 0, err
    me = blendrig.load(tmp_path / "me.npz")
    assert "aug_1" in me.drivers and "drivers" not in me.metadata
    rng = np.random.default_rng(9)
    Wb = rng.random((20, tpl.K))
    blendrig.save_weights(blendrig.Animation(np.arange(20) / 30.0, Wb, tpl.names), tmp_path / "other.csv")
    code, out, err = cli("eval", tmp_path / "me.npz", tmp_path / "other.csv", "-o", tmp_path / "out.npz")
    assert code == 0, err
    assert "set by their drivers: aug_1" in err and "not driven" not in err
    from blendrig.io.sequence import load_sequence

    seq = load_sequence(tmp_path / "out.npz")
    w_aug = np.asarray(seq.weights)[:, list(seq.names).index("aug_1")]
    assert np.corrcoef(w_aug, Wb[:, 0] * Wb[:, 1])[0, 1] > 0.9


def test_renamed_personalized_rig_still_drives_its_added_target(cli, tmp_path, make_rig):
    # issue 9 §3: `convert me --names arkit` then `eval` on a personalized rig: the drivers
    # follow the renamed inputs through a glb, and the result equals eval on the original
    names = {"t0": "jawOpen", "t1": "mouthFunnel", "t2": "eyeBlink_L", "t3": "eyeBlink_R"}
    tpl = _files(tmp_path, make_rig)
    blendrig.save(tpl.renamed(names), tmp_path / "tpl.npz")
    with np.load(tmp_path / "cap.npz") as z:
        cap = dict(z)
    cap["names"] = np.array([names[n] for n in tpl.names])
    np.savez(tmp_path / "cap.npz", **cap)
    code, _, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                       tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "-q")
    assert code == 0, err
    code, _, err = cli("convert", tmp_path / "me.npz", tmp_path / "me_arkit.glb", "--names", "arkit")
    assert code == 0, err
    me = blendrig.load(tmp_path / "me_arkit.glb")
    assert "eyeBlinkLeft" in me.names and "aug_1" in me.drivers
    assert set(me.drivers["aug_1"].inputs) <= set(me.names)
    rng = np.random.default_rng(3)
    Wb = rng.random((15, tpl.K))
    # Live Link spellings of the template's channels
    ll = ("JawOpen", "MouthFunnel", "EyeBlinkLeft", "EyeBlinkRight")
    blendrig.save_weights(blendrig.Animation(np.arange(15) / 30.0, Wb, ll), tmp_path / "take.csv")
    for rig in ("me.npz", "me_arkit.glb"):
        code, _, err = cli("eval", tmp_path / rig, tmp_path / "take.csv", "-o", tmp_path / f"{rig}.out.npz")
        assert code == 0, err
        assert "set by their drivers: aug_1" in err
    from blendrig.io.sequence import load_sequence

    a = load_sequence(tmp_path / "me.npz.out.npz")
    b = load_sequence(tmp_path / "me_arkit.glb.out.npz")
    np.testing.assert_allclose(b.frames, a.frames, atol=1e-5)  # the glb stores float32
    w = np.asarray(b.weights)[:, list(b.names).index("aug_1")]
    assert np.ptp(w) > 0.1  # the added target moves with the take


def test_heldout_frames_are_scored_in_the_json_and_the_report(cli, tmp_path, make_rig, torch):
    _files(tmp_path, make_rig)
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--heldout", "0.25",
                         "--autoencoder", "40", "--report", tmp_path / "rep", "--json", "-q")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    held = res["rmse_heldout"]
    assert set(held) == {"template", "lr", "ae", "final"} and all(v is not None for v in held.values())
    assert held["lr"] < held["template"]
    rows = {r["method"]: r for r in res["table2"]}
    assert set(rows) == {"template", "linear regression", "autoencoder"}
    assert rows["linear regression"]["rmse_heldout"] == pytest.approx(held["lr"])
    # the generation kept is the one with the lower held-out error
    best = min(("linear regression", "autoencoder"), key=lambda m: rows[m]["rmse_heldout"])
    assert res["method"] == best
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "RMSE, held-out frames" in html and "compute time (s)" in html
    assert f"On the held-out frames (neither generation was fitted on them), <b>{best}</b>" in html
    assert "Autoencoder training" in html and (tmp_path / "rep" / "autoencoder_loss.png").exists()
    # each added target on its own, with its driver's held-out score and the frame it came from
    assert "<h2>Added targets</h2>" in html and (tmp_path / "rep" / "added_aug_1.png").exists()
    assert "held-out R²" in html and "Built from frame" in html


def test_personalize_onto_a_glb_template_keeps_its_file(cli, tmp_path):
    # issue 11: the personalized rig is written onto the template's own glb: materials, images,
    # the skin and the meshes without targets survive, and the added target is there
    import json as _json

    from blendrig.io.gltf.container import read_container
    from blendrig.testing.avatar import build_avatar

    src = build_avatar(tmp_path / "avatar.glb")
    tpl = blendrig.load(src)
    rng = np.random.default_rng(2)
    W = rng.random((200, tpl.K)) ** 2
    person = tpl.replace(deltas=1.15 * tpl.deltas)
    F = blendrig.evaluate(person, W) + rng.normal(scale=1e-5, size=(200, tpl.V, 3))
    np.savez(tmp_path / "cap.npz", frames=F.astype(np.float32), weights=W, names=np.array(tpl.names))
    code, out, err = cli("personalize", "--template", src, "--capture", tmp_path / "cap.npz",
                         "-o", tmp_path / "me.glb", "--max-targets", "1", "-q")
    assert code == 0, err
    a, _ = read_container(src)
    b, _ = read_container(tmp_path / "me.glb")
    for key in ("materials", "images", "textures", "skins", "nodes"):
        assert _json.dumps(a.get(key), sort_keys=True) == _json.dumps(b.get(key), sort_keys=True), key
    assert len(a["meshes"]) == len(b["meshes"])
    me = blendrig.load(tmp_path / "me.glb")
    np.testing.assert_allclose(me.deltas[:tpl.K], 1.15 * tpl.deltas, atol=2e-3 * np.abs(tpl.deltas).max())


def test_personalize_paper_preset(cli, tmp_path, make_rig):
    # --paper is personalize_session(paper=True): the paper's frames ignored, plain LR, the
    # same rig as from Python; an option it overrides is refused in one line
    from blendrig.personalize import paper_rule, personalize_session

    tpl = _files(tmp_path, make_rig, T=400)
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--paper", "--json", "-q")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["paper"] and res["ridge"] == 0 and res["tie"] == 0
    assert res["excluded_frames"] == paper_rule(400).tolist() and 150 not in res["excluded_frames"]
    cap = np.load(tmp_path / "cap.npz")
    s = personalize_session(tpl, cap["frames"], cap["weights"], names=list(cap["names"]), paper=True)
    rig = blendrig.load(tmp_path / "me.npz")
    assert rig.names == s.rig.names
    np.testing.assert_allclose(rig.deltas, s.rig.deltas, atol=1e-6)
    for bad, what in ((["--ridge", "1"], "--paper sets --ridge 0"),
                      (["--exclude", "none"], "--paper sets --exclude paper")):
        code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                             tmp_path / "cap.npz", "-o", tmp_path / "me2.npz", "--paper", *bad)
        assert code == 2 and what in err and len(err.strip().splitlines()) == 1, err
    code, out, err = cli("personalize", "--help")
    assert "--paper" in out and "exactly as paper 000 writes it" in out


def test_personalize_autoencoder_table2_is_the_converged_one(cli, tmp_path, make_rig, torch):
    # --autoencoder N is a cap: the AE trains until its validation error stops falling, and the
    # JSON, the summary line and the report's Table 2 give its epochs, time and how it stopped
    _files(tmp_path, make_rig, T=500)
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--heldout", "0.2",
                         "--autoencoder", "1000", "--max-targets", "0", "--report", tmp_path / "rep",
                         "--json")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    ae = next(r for r in res["table2"] if r["method"] == "autoencoder")
    assert res["autoencoder_converged"] and res["autoencoder_epochs"] == ae["epochs"] < 1000
    assert ae["rmse_heldout"] < res["rmse_heldout"]["template"]
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "epochs trained" in page and f"<td>{ae['epochs']}</td>" in page
    assert f"convergence (best epoch {ae['best_epoch']})" in page and "stopped falling" in page
    assert (tmp_path / "rep" / "autoencoder_loss.png").exists()
    code, out, err = cli("personalize", "--template", tmp_path / "tpl.npz", "--capture",
                         tmp_path / "cap.npz", "-o", tmp_path / "me.npz", "--autoencoder", "-1")
    assert code == 2 and "--autoencoder must be a number of epochs >= 0; got -1" in err


def test_personalize_person_stores_the_calibration_on_the_template(cli, tmp_path, make_rig, monkeypatch):
    # issue 30 item 4: a person whose neutral rests at 0.25 t0 + 0.3 t1 of the template;
    # --person stores the template's weights of the personalized neutral in the cache (keyed by
    # the template), where `capture --rig TEMPLATE --person NAME` finds it; nothing else written
    from blendrig.capture.calibrate import calibration_path, stored_calibration

    cache = tmp_path / "cache"
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    rng = np.random.default_rng(3)
    tpl = make_rig(nx=10, ny=8, K=4, seed=0)
    d = tpl.deltas.copy()
    d[:, :20] = 0.0  # two still rows (a skull) the rigid alignment reads the head pose on
    tpl = dataclasses.replace(tpl, deltas=d)
    off = np.array([0.25, 0.3, 0.0, 0.0])
    W = rng.random((200, tpl.K)) ** 2
    F = tpl.neutral + np.einsum("tk,kvc->tvc", W + off, tpl.deltas) + rng.normal(scale=0.001, size=(200, tpl.V, 3))
    work = tmp_path / "work"
    work.mkdir()
    blendrig.save(tpl, work / "tpl.npz")
    np.savez(work / "cap.npz", frames=F.astype(np.float32), weights=W, names=np.array(tpl.names))
    args = ("personalize", "--template", work / "tpl.npz", "--capture", work / "cap.npz", "-o", work / "me.npz",
            "--max-targets", "0")
    code, out, err = cli(*args, "--person", "ana", "--json")
    assert code == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    p = calibration_path(blendrig.load(work / "tpl.npz"), "ana")
    assert res["calibration_file"] == str(p) and p.is_file() and cache in p.parents
    lines = [ln for ln in err.splitlines() if "calibration" in ln]
    assert len(lines) == 1 and str(p) in lines[0] and "--person ana" in lines[0], err
    cal = stored_calibration(tpl, "ana")
    assert cal.origin == "personalization" and cal.person == "ana"
    np.testing.assert_allclose(cal.offset, off, atol=0.01)
    assert sorted(x.name for x in work.iterdir()) == ["cap.npz", "me.npz", "tpl.npz"]
    # --no-calibration: not stored; no --person: not stored either
    p.unlink()
    code, out, err = cli(*args, "--person", "ana", "--no-calibration", "--json")
    assert code == 0 and json.loads(out.strip().splitlines()[-1])["calibration_file"] is None and not p.exists()
    code, out, err = cli(*args, "--json")
    assert code == 0 and not p.exists() and "calibration" not in err
    # a name that is no file name fails at once, one line
    code, out, err = cli(*args, "--person", "../ana")
    assert code == 2 and "person must be" in err and len(err.strip().splitlines()) == 1, err
