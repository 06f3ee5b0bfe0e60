"""The embedded sample: loadable without ../shared, small, licensed, and reproducible."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.data import SAMPLE_FILES, sample_identity, sample_path, sample_performance, sample_rig


def test_sample_rig_shape_and_parts():
    rig = sample_rig()
    assert (rig.V, rig.K, rig.units) == (22752, 57, "cm")
    assert [p.name for p in rig.parts] == ["face", "gumsTongue", "teeth", "eyeball_L", "eyeball_R"]
    assert rig.uvs is not None and rig.uvs.shape == (rig.M, 3, 2)
    assert {"jawOpen", "eyeBlink_L", "browInnerUp_R", "mouthSmile_L"} <= set(rig.names)
    # every part is a mesh of its own: its triangles use only its vertices
    for p in rig.parts:
        f = rig.faces[p.faces]
        assert f.min() >= p.vertex_start and f.max() < p.vertex_stop, p.name
    # left is the subject's own left (+x): the left eyeball and what eyeBlink_L moves
    assert rig.part("eyeball_L").neutral[:, 0].mean() > 1.0 > -1.0 > rig.part("eyeball_R").neutral[:, 0].mean()
    d = np.linalg.norm(rig.deltas[rig.index("eyeBlink_L")], axis=1)
    assert rig.neutral[d > 0.1, 0].min() > 0
    # jawOpen moves the teeth (lower ones), the tongue and the face, not the eyeballs
    jaw = np.linalg.norm(rig.deltas[rig.index("jawOpen")], axis=1)
    assert jaw[rig.parts[2].vertices].max() > 0.5 and jaw[rig.parts[3].vertices].max() == 0


def test_sample_deltas_are_sparse_and_files_small():
    rig = sample_rig()
    assert np.mean(np.all(rig.deltas == 0, axis=2)) > 0.5
    total = 0
    for name in SAMPLE_FILES:
        with sample_path(name) as p:
            total += p.stat().st_size
    assert total < 5_000_000


def test_sample_identity_is_a_different_face_on_the_same_vertices():
    rig, person = sample_rig(), sample_identity()
    assert person.shape == (rig.V, 3) and not person.flags.writeable
    gap = np.linalg.norm(person - rig.neutral, axis=1)
    assert 0.05 < gap.mean() < 2.0  # cm: a different person, same topology and placement


def test_sample_performance_drives_the_rig():
    from blendrig.names import map_names

    anim = sample_performance()
    assert anim.T == 300 and anim.fps == pytest.approx(30.0) and anim.K == 52
    assert anim.names[0] == "eyeBlinkLeft" and "jawOpen" in anim.names
    assert anim.weights.max() > 0.5 and anim.weights.std(axis=0).sum() > 1.0
    m = map_names(anim.names, sample_rig().names)
    assert m.unmatched_source == ("tongueOut",)


def test_licences_and_credits_ship_beside_the_sample():
    from importlib import resources

    root = resources.files("blendrig.data")
    for name in ("LICENSE-ICT-FaceKit", "LICENSE-LiveLinkFace"):
        assert "MIT License" in root.joinpath(name).read_text()
    credits = root.joinpath("CREDITS.md").read_text()
    assert "ICT-FaceKit" in credits and "Donciu-Julin" in credits
    assert "facecap" not in credits.lower()


def test_unknown_sample_name():
    from blendrig import BlendrigError

    with pytest.raises(BlendrigError, match="sample name must be one of"):
        with sample_path("facecap"):
            pass


@pytest.mark.slow
def test_make_sample_reproduces_the_committed_files(shared_data, tmp_path):
    import importlib.util
    from pathlib import Path

    import blendrig

    script = Path(__file__).resolve().parents[1] / "tools" / "make_sample.py"
    spec = importlib.util.spec_from_file_location("make_sample", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--shared", str(shared_data), "--out", str(tmp_path)]) == 0

    new, old = blendrig.load(tmp_path / "sample_rig.npz"), sample_rig()
    for field in ("neutral", "deltas", "faces", "uvs", "polygon_ids", "limits"):
        np.testing.assert_array_equal(getattr(new, field), getattr(old, field), err_msg=field)
    assert new.names == old.names and new.parts == old.parts and new.units == old.units
    assert dict(new.metadata) == dict(old.metadata)
    with np.load(tmp_path / "sample_identity.npz") as z:
        np.testing.assert_array_equal(z["neutral"], sample_identity())
    a, b = blendrig.load_weights(tmp_path / "sample_performance.csv"), sample_performance()
    assert a.names == b.names
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.weights, b.weights)
    for name in ("LICENSE-ICT-FaceKit", "LICENSE-LiveLinkFace", "CREDITS.md"):
        with sample_path("rig") as p:
            assert (tmp_path / name).read_text() == (p.parent / name).read_text()
