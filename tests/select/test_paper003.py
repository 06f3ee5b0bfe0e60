"""Paper 003 as it means it: every scan aligned (bases included), the stop that waits for small
errors, the per-patch pose of §6.1, and the ``paper=True`` preset against the equations."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.errors import BlendrigError
from blendrig.experiments.synthetic import arkit_face, moved_scans
from blendrig.select import select_bases
from blendrig.select.align import align_scans, face_size
from blendrig.select.local import LocalModel, make_patches
from blendrig.transform import rotation_from_vector


def _grid(n=16):
    xs = np.linspace(-1, 1, n)
    gx, gy = np.meshgrid(xs, xs)
    return np.stack([gx.ravel(), gy.ravel(), 0.2 * gx.ravel() ** 2], axis=1)


def _spanned(nb=9, nc=10, seed=0):
    """1 + nb + nc (default 20) expressions that 3 targets span exactly: A (large), B, C (3%
    smaller than B), on disjoint compact regions; 1 of A, nb of (a A + B), nc of (a A + C)."""
    rng = np.random.default_rng(seed)
    X = _grid()
    D = np.zeros((3, len(X), 3))
    for k, (cx, cy) in enumerate([(-0.5, 0.5), (0.5, 0.5), (0.0, -0.5)]):
        fall = np.clip(1 - np.hypot(X[:, 0] - cx, X[:, 1] - cy) / 0.4, 0, None) ** 2
        D[k] = fall[:, None] * rng.normal(size=(len(X), 3))
    D /= np.linalg.norm(D.reshape(3, -1), axis=1)[:, None, None]
    D *= np.array([3.0, 1.0, 0.97])[:, None, None]
    W = np.array([[1, 0, 0]] + [[a, 1, 0] for a in rng.uniform(0, 0.3, nb)]
                 + [[a, 0, 1] for a in rng.uniform(0, 0.3, nc)], float)
    return X, X + np.einsum("ek,kvc->evc", W, D)


_moved = moved_scans  # ±3°, 1 % of the face size (the check)


# ---------------------------------------------------------------------------- the stop
@pytest.mark.parametrize("model", ["local", "global"])
def test_stop_waits_until_errors_are_small(model):
    X, Y = _spanned()
    # the change rate alone (tol=inf, the old rule) quits after 2 bases, the error still high
    old = select_bases(X, Y, model=model, n_patches=9, tol=np.inf)
    assert len(old.order) == 2 and old.stopped_by == "rate"
    assert old.errors[-1] >= 0.79 * old.errors[0] and old.rates[-1] < 0.1
    s = select_bases(X, Y, model=model, n_patches=9)          # both must hold
    assert len(s.order) >= 3 and s.stopped_by == "rate"
    assert s.errors[-1] <= 0.01 * s.errors[0]
    assert s.errors_relative[1] > 0.005                       # not small at 2: why it went on
    assert sorted(s.names[:3]) != sorted(old.names)           # the third base is the C family


def test_tol_is_in_units_of_the_face_size():
    X, Y = _spanned()
    rng = np.random.default_rng(1)
    Y = Y + rng.normal(scale=2e-4, size=Y.shape)              # a floor the bases cannot rebuild
    a = select_bases(X, Y, model="global", tol=0.02)
    b = select_bases(10 * X, 10 * Y, model="global", tol=0.02)  # same faces in other units
    np.testing.assert_array_equal(a.order, b.order)
    np.testing.assert_allclose(b.face_size, 10 * a.face_size)
    np.testing.assert_allclose(a.errors_relative, b.errors_relative, rtol=1e-6)
    k = len(a.order) - 1
    assert a.stopped_by == "rate" and a.rates[k] < 0.1 and a.errors_relative[k] <= 0.02
    assert not np.any((a.rates[:k] < 0.1) & (a.errors_relative[:k] <= 0.02))
    # below the noise floor the rule never holds: selection runs to the count
    c = select_bases(X, Y, model="global", tol=1e-6, max_bases=6)
    assert c.stopped_by == "count" and len(c.order) == 6
    with pytest.raises(BlendrigError, match="tol must be a number >= 0"):
        select_bases(X, Y, tol=float("nan"))


# ---------------------------------------------------------------------------- alignment
def _alignment_bar(X, Y, model, **kw):
    Ym = _moved(X, Y)
    still = select_bases(X, Y, model=model, rate=0.0, max_bases=6, **kw)
    moved = select_bases(X, Ym, model=model, rate=0.0, max_bases=6, **kw)
    raw = select_bases(X, Ym, model=model, rate=0.0, max_bases=6, rigid="none", **kw)
    return still, moved, raw


@pytest.mark.parametrize("model", ["local", "global"])
def test_moved_scans_select_as_well_as_aligned_ones_synthetic(model):
    rig = arkit_face()
    X, Y = np.asarray(rig.neutral), np.asarray(rig.shapes)
    still, moved, raw = _alignment_bar(X, Y, model, faces=rig.faces)
    # ±3°, 1% of the face size: the error after 6 bases within 5% of the aligned run
    assert abs(moved.errors[5] / still.errors[5] - 1) <= 0.05
    assert abs(moved.errors_units[5] / still.errors_units[5] - 1) <= 0.05
    if model == "global":  # without alignment the same scans select much worse
        assert raw.errors_units[5] > 1.2 * still.errors_units[5]


@pytest.mark.slow
@pytest.mark.parametrize("model", ["local", "global"])
def test_moved_scans_select_as_well_as_aligned_ones_embedded_ict(model):
    from blendrig.data import sample_rig
    from blendrig.experiments.ict import face_region

    rig = face_region(sample_rig())
    X, Y = np.asarray(rig.neutral), np.asarray(rig.shapes)
    still, moved, raw = _alignment_bar(X, Y, model, faces=rig.faces, uvs=rig.uvs)
    assert abs(moved.errors[5] / still.errors[5] - 1) <= 0.05
    assert abs(moved.errors_units[5] / still.errors_units[5] - 1) <= 0.05
    if model == "global":
        assert raw.errors_units[5] > 1.2 * still.errors_units[5]


def test_bases_are_aligned_too():
    rig = arkit_face()
    X, Y = np.asarray(rig.neutral), np.asarray(rig.shapes)
    Ym = _moved(X, Y, seed=3)
    s = select_bases(X, Ym, model="global", rate=0.0, max_bases=4)
    size = face_size(X)
    # what selection works on does not depend on the scans' poses: bases and the rest alike
    still = select_bases(X, Y, model="global", rate=0.0, max_bases=4)
    np.testing.assert_allclose(s.aligned, still.aligned, atol=1e-9 * size)
    np.testing.assert_array_equal(s.order, still.order)
    np.testing.assert_allclose(s.transforms.apply(s.aligned), Ym, atol=1e-12)
    # and it is the scans in the neutral's frame: a tenth of the raw offset for most scans
    off = np.abs(s.aligned - Y).max(axis=(1, 2))
    raw = np.abs(Ym - Y).max(axis=(1, 2))
    assert raw.min() > 0.01 * size
    assert np.median(off) < 0.1 * raw.min() and off.max() < 0.7 * raw.min()


def test_align_scans_bad_input():
    X = _grid(4)
    with pytest.raises(BlendrigError, match="align must be one of"):
        align_scans(X, X[None], "icp")
    with pytest.raises(BlendrigError, match="at least 12 vertices"):
        align_scans(X[:5], X[None, :5] + 0.1, "stable")


# ---------------------------------------------------------------------------- the paper preset
def _umeyama(src, dst):
    """Independent similarity Procrustes (src -> dst): centroids, SVD, det fix, scale."""
    ms, md = src.mean(0), dst.mean(0)
    A, B = src - ms, dst - md
    U, S, Vt = np.linalg.svd(B.T @ A)
    d = np.sign(np.linalg.det(U @ Vt))
    Dg = np.diag([1, 1, d])
    R = U @ Dg @ Vt
    s = np.trace(np.diag(S) @ Dg) / np.sum(A * A)
    return s * A @ R.T + md


def _disparity(a, b):
    """Independent normalized Procrustes disparity: both centred and scaled to unit norm, b
    carried onto a by the best similarity with a proper rotation, the sum of squares left."""
    a = (a - a.mean(0)) / np.linalg.norm(a - a.mean(0))
    b = (b - b.mean(0)) / np.linalg.norm(b - b.mean(0))
    return float(np.sum((_umeyama(b, a) - a) ** 2))


def _paper_energy(model, Y, alpha, R, T, lambda_o=7.0):
    """E_M + E_O of paper 003 §6.1 for a 3D scan, written out patch by patch: patch i's vertex v
    at R_i (U(v) + Σ_n α_i^n D^n(v)) + T_i; E_M its distance to the scan, E_O neighbours'
    disagreement on shared vertices."""
    p = model.patches
    U, D = model.neutral, model.deltas

    def y(i, v):
        return (U[v] + np.tensordot(alpha[i], D[:, v], axes=1)) @ R[i].T + T[i]

    e = sum(np.sum((y(i, p.members(i)) - Y[p.members(i)]) ** 2) for i in range(p.P))
    e += lambda_o * sum(np.sum((y(i, s) - y(j, s)) ** 2) for (i, j), s in zip(p.pairs, p.shared))
    return float(e)


def _jaw_target(X, B, seed=0):
    """A combination of the bases with its lower half turned about a hinge (no blend of the
    bases gives it; rigid patches can)."""
    rng = np.random.default_rng(seed)
    Y = X + np.einsum("n,nvc->vc", rng.uniform(0.2, 0.8, len(B)), B - X)
    low = X[:, 1] < 0
    Rj = rotation_from_vector([0.15, 0.0, 0.0])
    Y[low] = (Y[low] - [0, 0, 0]) @ Rj.T
    return Y


def test_patch_pose_fit_minimizes_the_papers_energy():
    X = _grid(14)
    rng = np.random.default_rng(0)
    B = X + rng.normal(scale=0.03, size=(3, len(X), 3))
    m = LocalModel(X, B, make_patches(X, n_patches=9))
    Y = _jaw_target(X, B)
    f = m.fit_mesh(Y, rigid=False, pose="patch", tol=1e-13, max_iter=100)
    A, R, T = f.alpha[0], f.rotations[0], f.translations[0]
    E = _paper_energy(m, Y, A, R, T)
    np.testing.assert_allclose(E, f.energy[0], rtol=1e-9)
    # below the energy of the fit without poses (every R_i = I, T_i = 0)
    g = m.fit_mesh(Y, rigid=False)
    I3 = np.broadcast_to(np.eye(3), R.shape)
    assert E < 0.5 * _paper_energy(m, Y, g.alpha[0], I3, np.zeros_like(T))
    # a minimum: no small move of any patch's weights, rotation or translation lowers it
    for i in (0, 4, 8):
        for _ in range(4):
            dA = A.copy()
            dA[i] += rng.normal(scale=1e-4, size=A.shape[1])
            dR = R.copy()
            dR[i] = rotation_from_vector(rng.normal(scale=1e-4, size=3)) @ R[i]
            dT = T.copy()
            dT[i] += rng.normal(scale=1e-4, size=3)
            assert _paper_energy(m, Y, dA, dR, dT) >= E * (1 - 1e-9)
    # the fused mesh is the posed patches fused
    p = m.patches
    pid = np.repeat(np.arange(p.P), p.sizes)
    x = X[p.index] + np.einsum("sn,nsc->sc", A[pid], (B - X)[:, p.index])
    np.testing.assert_allclose(f.mesh[0], p.fuse @ (np.einsum("sab,sb->sa", R[pid], x) + T[pid]),
                               atol=1e-12)


def test_patch_pose_fit_is_exact_for_a_moved_blend():
    X = _grid(12)
    rng = np.random.default_rng(2)
    B = X + rng.normal(scale=0.05, size=(3, len(X), 3))
    m = LocalModel(X, B, make_patches(X, n_patches=9))
    a = np.array([0.3, 0.5, -0.2])
    Y = (X + np.einsum("n,nvc->vc", a, B - X)) @ rotation_from_vector([0.05, -0.03, 0.02]).T + [0.1, 0, 0.05]
    f = m.fit_mesh(Y, rigid=False, pose="patch")
    assert f.energy[0] < 1e-20
    np.testing.assert_allclose(f.mesh[0], Y, atol=1e-9)
    np.testing.assert_allclose(f.alpha[0], np.tile(a, (9, 1)), atol=1e-8)


def test_paper_preset_reproduces_the_equations():
    """paper=True on planted scans: Procrustes-aligned scans, the first base farthest from the
    neutral, each next the worst rebuilt by the posed local fit, errors the max Procrustes
    disparity (scipy's, an independent implementation), stop by the rule."""

    X = _grid(12)
    rng = np.random.default_rng(4)
    B = X + rng.normal(scale=0.03, size=(3, len(X), 3))
    Y = np.array([_jaw_target(X, B, seed=k) for k in range(5)]
                 + [X + rng.uniform(0, 1) * (B[k % 3] - X) for k in range(3)])
    Ym = _moved(X, Y, seed=5)
    s = select_bases(X, Ym, paper=True, n_patches=9, rate=0.0, max_bases=4)
    assert s.settings["align"] == "procrustes" and s.settings["pose"] == "patch"
    assert s.model == "local" and s.settings["paper"] is True
    aligned = np.array([_umeyama(y, X) for y in Ym])
    np.testing.assert_allclose(s.aligned, aligned, atol=1e-10)
    d0 = [_disparity(y, X) for y in aligned]
    assert s.order[0] == int(np.argmax(d0))
    np.testing.assert_allclose(s.initial_error, max(d0), rtol=1e-6)
    patches = make_patches(X, n_patches=9)
    for k in range(1, 4):
        m = LocalModel(X, aligned[s.order[:k]], patches)
        free = [e for e in range(len(Y)) if e not in s.order[:k]]
        rec = m.fit_mesh(aligned[free], rigid=False, pose="patch").mesh
        d = [_disparity(aligned[e], r) for e, r in zip(free, rec)]
        np.testing.assert_allclose(s.errors[k - 1], max(d), rtol=1e-5, atol=1e-12)
        assert s.order[k] == free[int(np.argmax(d))]


def test_paper_preset_stops_by_the_rule_and_can_be_overridden():
    X, Y = _spanned(nb=3, nc=3)
    assert len(select_bases(X, Y, n_patches=9, tol=np.inf).order) == 2   # the rate alone quits
    s = select_bases(X, Y, paper=True, n_patches=9)
    assert len(s.order) >= 3 and s.errors[-1] <= 0.01 * s.errors[0] and s.stopped_by == "rate"
    o = select_bases(X, Y, paper=True, n_patches=9, rigid="stable", pose="face", max_bases=3)
    assert o.settings["align"] == "stable" and o.settings["pose"] == "face" and o.settings["paper"]
    d = select_bases(X, Y, n_patches=9, max_bases=3)
    assert d.settings["align"] == "stable" and d.settings["pose"] == "face" and not d.settings["paper"]
    with pytest.raises(BlendrigError, match="pose='patch'.*needs model='local'"):
        select_bases(X, Y, model="global", pose="patch")
    with pytest.raises(BlendrigError, match="pose must be one of"):
        select_bases(X, Y, pose="head")


@pytest.mark.slow
def test_ict_66_alignment_bar_and_local_beats_global(ict_rig, ict_dir):
    """Real data: ICT's 66 random expressions (53 listed + 13 mixes), moved by ±3° and 1%."""
    import json

    FACE = 9409
    listed = json.loads((ict_dir / "vertex_indices.json").read_text())["expressions"]
    X = np.asarray(ict_rig.neutral[:FACE])
    D = np.asarray(ict_rig.deltas[[ict_rig.index(n) for n in listed], :FACE])
    rng = np.random.default_rng(0)   # the benchmark's 66
    mixes = [np.einsum("k,kvc->vc", rng.uniform(0.3, 1.0, 3), D[rng.choice(len(listed), 3, replace=False)])
             for _ in range(13)]
    Y = X + np.concatenate([D, np.array(mixes)])
    keep = np.all(ict_rig.faces < FACE, axis=1)
    patches = make_patches(X, faces=ict_rig.faces[keep], uvs=ict_rig.uvs[keep], n_patches=100)
    Ym = _moved(X, Y)
    for model in ("local", "global"):
        ref = select_bases(X, Y, model=model, patches=patches, rate=0.0, max_bases=6)
        mov = select_bases(X, Ym, model=model, patches=patches, rate=0.0, max_bases=6)
        assert abs(mov.errors_units[5] / ref.errors_units[5] - 1) <= 0.05
        assert abs(mov.errors[5] / ref.errors[5] - 1) <= 0.05
    # the paper's claim: to the same error the local model needs fewer bases (measured: 5
    # against 9 at 0.5% of the face size); both stop by the rule, under 0.5%
    loc = select_bases(X, Y, patches=patches, max_bases=25)
    glo = select_bases(X, Y, model="global", max_bases=25)
    assert loc.stopped_by == glo.stopped_by == "rate"
    assert loc.errors_relative[-1] <= 0.005 and glo.errors_relative[-1] <= 0.005
    nl = loc.bases_to_reach(0.005 * loc.face_size, units=True)
    ng = glo.bases_to_reach(0.005 * glo.face_size, units=True)
    assert nl is not None and ng is not None and nl < ng


def test_scans_that_only_move_are_nothing_to_select():
    X = _grid(8)
    Y = _moved(X, np.stack([X, X, X]), seed=2)       # the neutral itself, turned and shifted
    with pytest.raises(BlendrigError, match="only by a rigid motion"):
        select_bases(X, Y, model="global")
    with pytest.raises(BlendrigError, match="rate must be a finite number"):
        select_bases(X, Y, rate="fast")


def test_fit_mesh_pose_options_are_checked():
    from blendrig.select.local import GlobalModel

    X = _grid(6)
    B = X[None] + 0.01
    m = LocalModel(X, B, make_patches(X, n_patches=4))
    with pytest.raises(BlendrigError, match="pose must be one of"):
        m.fit_mesh(X, pose="skull")
    with pytest.raises(BlendrigError, match="max_iter must be an integer >= 0"):
        m.fit_mesh(X, pose="patch", max_iter=-1)
    with pytest.raises(BlendrigError, match="tol must be a finite number >= 0"):
        m.fit_mesh(X, pose="patch", tol=float("nan"))
    with pytest.raises(BlendrigError, match="GlobalModel has no patches"):
        GlobalModel(X, B).fit_mesh(X, pose="patch")
