"""Different topologies: marker files, the saved correspondence, registration on a planted
pair (a finer grid onto a coarser one), and ICT onto MediaPipe's canonical face (slow)."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from blendrig import Rig
from blendrig.errors import FormatError, ShapeError
from blendrig.geometry import triangulate
from blendrig.transfer import transfer_rig
from blendrig.transfer.correspondence import Correspondence, read_markers
from blendrig.transfer.register import correspond, similarity_from_markers

MARKERS = resources.files("blendrig") / "data" / "transfer" / "ict_to_mediapipe_markers.csv"


def _grid(n, size=2.0):
    xs = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(xs, xs)
    pos = np.stack([X.ravel(), Y.ravel(), 0.2 * np.exp(-(X.ravel() ** 2 + Y.ravel() ** 2))], axis=1)
    quads = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i)
             for j in range(n - 1) for i in range(n - 1)]
    return pos, triangulate(quads)[0]


def _corners(n):
    return [0, n - 1, n * n - 1, n * (n - 1), (n * n) // 2]


def test_similarity_from_markers_is_exact_on_a_planted_similarity():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(6, 3))
    a = 0.7
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    s, R2, t = similarity_from_markers(P, 1.8 * P @ R.T + [1, 2, 3])
    assert np.isclose(s, 1.8) and np.allclose(R2, R) and np.allclose(t, [1, 2, 3])


def test_a_fine_grid_onto_a_coarse_one_moved(tmp_path):
    # the source: a fine grid with a bump that rises; the target: a coarser grid of the same
    # surface, rotated and moved. The transferred rise must rise in the target's frame.
    src_pos, src_faces = _grid(21)
    up = np.zeros_like(src_pos)
    up[:, 2] = 0.3 * np.exp(-((src_pos[:, 0] ** 2 + src_pos[:, 1] ** 2) / 0.2))
    src = Rig(src_pos, up[None], ("rise",), src_faces)
    tgt0, tgt_faces = _grid(9)
    a = 0.5
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    tgt = tgt0 @ R.T + [3.0, 0.0, 1.0]
    pairs = np.stack([_corners(21), _corners(9)], axis=1)
    corr, info = correspond(src_pos, src_faces, tgt, tgt_faces, pairs)
    assert info["marker_rms"] < 1e-2 and info["vertex_distance_mean"] < 0.02
    assert np.allclose(corr.rotation, R, atol=1e-6)
    res = transfer_rig(src, tgt, faces=tgt_faces, correspondence=corr)
    d = res.rig.deltas[0]
    centre = 40  # the middle vertex of the 9x9 grid
    assert d[centre, 2] > 0.2 and np.abs(d[centre, :2]).max() < 0.05
    assert sum(res.flipped_triangles.values()) == 0
    # saved and read back: the same correspondence, and the same transfer
    path = corr.save(tmp_path / "c.npz")
    back = Correspondence.load(path)
    for f in ("triangles", "vertex_triangles", "barycentric", "rotation"):
        assert np.array_equal(getattr(back, f), getattr(corr, f))
    again = transfer_rig(src, tgt, faces=tgt_faces, correspondence=back)
    assert np.array_equal(again.rig.deltas, res.rig.deltas)
    with pytest.raises(ShapeError, match="correspondence is for a target of 81 vertices"):
        transfer_rig(src, tgt[:-1], faces=tgt_faces[:-2], correspondence=back)


def test_marker_files_and_registration_refuse_bad_input(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("source,target\n0,0\n1,1\n2,2\n")
    with pytest.raises(FormatError, match="too few markers: 3 pairs; at least 4"):
        read_markers(p, 10, 10)
    p.write_text("source,target\n0,0\n1,1\n2,2\n3,12\n")
    with pytest.raises(FormatError, match="line 5: target vertex 12 is out of range .the target has 10"):
        read_markers(p, 10, 10)
    p.write_text("source,target\n0,0\n1,1\n2,2\n2,3\n")
    with pytest.raises(FormatError, match="source vertex appears in two"):
        read_markers(p, 10, 10)
    p.write_text("a,b\n")
    with pytest.raises(FormatError, match="header must be source,target"):
        read_markers(p, 10, 10)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(FormatError, match="cannot read a correspondence"):
        Correspondence.load(tmp_path / "bad.npz")
    pos, faces = _grid(5)
    two = np.concatenate([pos, pos + 5]), np.concatenate([faces, faces + 25])
    with pytest.raises(ShapeError, match="in 2 disconnected pieces"):
        correspond(pos, faces, *two, np.stack([_corners(5), _corners(5)], axis=1))


def test_the_shipped_markers_pair_the_same_points(ict_dir, shared_data):
    # after one similarity the paired points lie within 0.32 cm RMS (the faces' proportions
    # differ); a pair on the wrong side or feature would be centimetres off
    from blendrig.io.obj import read_obj

    src = read_obj(ict_dir / "generic_neutral_mesh.obj")[0]
    tgt = read_obj(shared_data / "mediapipe-canonical" / "canonical_face_model.obj")[0]
    pairs = read_markers(MARKERS, len(src), len(tgt))
    assert len(pairs) == 20
    s, R, t = similarity_from_markers(src[pairs[:, 0]], tgt[pairs[:, 1]])
    res = np.linalg.norm(src[pairs[:, 0]] @ (s * R).T + t - tgt[pairs[:, 1]], axis=1)
    assert np.sqrt((res ** 2).mean()) < 0.4 and res.max() < 1.0, res  # worst: the chin, 0.86 cm


@pytest.mark.slow
def test_ict_onto_mediapipe(ict_rig, shared_data, tmp_path):
    from blendrig.io.obj import read_obj

    pos, faces, _, _ = read_obj(shared_data / "mediapipe-canonical" / "canonical_face_model.obj")
    corr, info = correspond(ict_rig.neutral, ict_rig.faces, pos, faces, read_markers(MARKERS, ict_rig.V, len(pos)))
    assert info["marker_rms"] < 0.05 and info["surface_rms"] < 0.2  # cm
    res = transfer_rig(ict_rig, pos, faces=faces, correspondence=corr)
    # MediaPipe's eyes and mouth are closed sheets: in a blink the sheet copies ICT's eyelid
    # triangles, which fold in ICT itself. Measured: eyeBlink_L 4 (its source triangles fold in
    # 2), eyeBlink_R 2 (1), mouthClose 3 (13); every other target none
    assert sum(res.flipped_triangles.values()) <= sum(res.source_flipped.values())
    assert max(res.flipped_triangles.values()) <= 5
    folds = {k for k, v in res.flipped_triangles.items() if v}
    assert folds <= {"eyeBlink_L", "eyeBlink_R", "mouthClose", "eyeSquint_L", "eyeSquint_R"}, folds
    rig = res.rig
    d = lambda n: rig.deltas[rig.index(n)]  # noqa: E731
    chin, lower_lip, upper_lip = 152, 17, 0
    assert d("jawOpen")[chin, 1] < -0.5 and d("jawOpen")[lower_lip, 1] < -0.3  # the jaw drops
    assert abs(d("jawOpen")[upper_lip, 1]) < 0.5 * abs(d("jawOpen")[chin, 1])
    # eyeBlink_L closes the subject's left eye (+x): its upper lid comes down, the right one stays
    # (measured -0.13 cm, where ICT's own lid drops 0.81 cm: the sheet that closes the eye
    # opening resists the slide of the lid)
    assert d("eyeBlink_L")[386, 1] < -0.1 and abs(d("eyeBlink_L")[159, 1]) < 0.05
    # mouthSmile_L pulls the left mouth corner (291) out and up
    assert d("mouthSmile_L")[291, 1] > 0.1 and d("mouthSmile_L")[291, 0] > 0.05
    assert abs(d("mouthSmile_L")[61]).max() < abs(d("mouthSmile_L")[291]).max()
