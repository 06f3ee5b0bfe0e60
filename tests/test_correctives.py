"""Pose-space (RBF) correctives (paper 001 §6.2–6.3) and combinations with in-betweens (§3.3):
the rig fields, evaluation against planted truth, the Jacobian, the nonlinear solve and drag."""

import numpy as np
import pytest

from blendrig import evaluate
from blendrig.errors import BlendrigError
from blendrig.evaluate import expand_weights, expanded_names, n_terms
from blendrig.rbf import KERNELS
from blendrig.rig import Combination, PoseCorrective


def _direct_rbf(x, poses, deltas, kernel, width, affine):
    """An independent RBF interpolant: the kernel written out per pair, the system assembled
    entry by entry and solved with lstsq (not blendrig.rbf)."""
    def phi(a, b):
        r = np.sqrt(sum((ai - bi) ** 2 for ai, bi in zip(a, b))) / width
        return {"gaussian": np.exp(-r * r), "inverse_multiquadric": 1 / np.sqrt(1 + r * r),
                "multiquadric": np.sqrt(1 + r * r), "cubic": r ** 3,
                "thin_plate": 0.0 if r == 0 else r * r * np.log(r)}[kernel]
    P, d = poses.shape
    n = P + (1 + d if affine else 0)
    A = np.zeros((n, n))
    for i in range(P):
        for j in range(P):
            A[i, j] = phi(poses[i], poses[j])
        if affine:
            A[i, P] = A[P, i] = 1.0
            for k in range(d):
                A[i, P + 1 + k] = A[P + 1 + k, i] = poses[i, k]
    rhs = np.zeros((n, deltas[0].size))
    rhs[:P] = deltas.reshape(P, -1)
    coef = np.linalg.lstsq(A, rhs, rcond=None)[0]
    basis = [phi(x, p) for p in poses] + ([1.0, *x] if affine else [])
    return (np.array(basis) @ coef).reshape(deltas.shape[1:])


@pytest.fixture
def planted(make_rig):
    rng = np.random.default_rng(3)
    rig = make_rig(K=4, seed=1)
    sculpt = rng.normal(scale=0.05, size=(rig.V, 3))
    return rig, sculpt, rng


@pytest.mark.parametrize("kernel", KERNELS)
def test_corrective_matches_direct_rbf_and_is_exact_at_keys(planted, kernel):
    rig, sculpt, rng = planted
    r = rig.with_corrective("fix", {"t0": 1.0, "t2": 0.5}, sculpt, kernel=kernel, width=0.7)
    second = rng.normal(scale=0.05, size=(rig.V, 3))
    r = r.with_corrective("fix", {"t0": 0.4, "t2": 1.0}, second)
    pc = r.correctives[0]
    assert pc.drivers == ("t0", "t2") and pc.poses.shape == (5, 2)  # neutral, 2 anchors, 2 keys
    base = rig
    # exact at every keyed pose: the sculpt there, and the neutral and anchors untouched
    for pose, want in (({"t0": 1.0, "t2": 0.5}, sculpt), ({"t0": 0.4, "t2": 1.0}, second),
                       ({}, 0.0), ({"t0": 1.0}, 0.0), ({"t2": 0.5}, 0.0)):
        w = np.zeros(rig.K)
        for n, v in pose.items():
            w[rig.index(n)] = v
        np.testing.assert_allclose(evaluate(r, w) - evaluate(base, w), want, atol=1e-9)
    # anywhere else: the direct solve's interpolant, added to the blendshape face
    for _ in range(5):
        w = rng.uniform(-0.2, 1.2, size=rig.K)
        want = evaluate(base, w) + _direct_rbf(w[[0, 2]], pc.poses, pc.deltas, kernel, 0.7, pc.affine)
        np.testing.assert_allclose(evaluate(r, w), want, atol=1e-9)
    # the batch path, float32 too
    W = rng.uniform(0, 1, size=(7, rig.K))
    np.testing.assert_allclose(evaluate(r, W, dtype=np.float32), evaluate(r, W), atol=1e-5)
    assert len(expanded_names(r)) == n_terms(r) == expand_weights(r, W).shape[1]


def test_affine_default_follows_the_kernel(planted):
    rig, sculpt, _ = planted
    g = rig.with_corrective("c", {"t0": 1, "t1": 1}, sculpt).correctives[0]
    t = rig.with_corrective("c", {"t0": 1, "t1": 1}, sculpt, kernel="thin_plate").correctives[0]
    assert not g.affine and t.affine
    # one term per sculpted pose: the neutral and the two anchors have zero deltas
    assert g.n_terms == t.n_terms == 1 and g.poses.shape == (4, 2)
    r = rig.with_corrective("c", {"t0": 1, "t1": 1}, sculpt).with_corrective("c", {"t0": 0.5}, sculpt)
    assert expanded_names(r)[rig.K:] == ("c#3", "c#4")


def test_muted_driver_reads_zero(planted):
    rig, sculpt, _ = planted
    r = rig.with_corrective("fix", {"t0": 1.0, "t1": 1.0}, sculpt).with_muted("t1")
    w = np.array([1.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(evaluate(r, w), evaluate(rig.with_muted("t1"), w), atol=1e-12)


def test_corrective_validation(planted):
    rig, sculpt, _ = planted
    V = rig.V
    pc = PoseCorrective("c", ("t0", "t1"), np.zeros((1, 2)), np.zeros((1, V, 3)))
    with pytest.raises(BlendrigError, match="unknown targets"):
        rig.replace(correctives=(PoseCorrective("c", ("t0", "zz"), np.zeros((1, 2)), np.zeros((1, V, 3))),))
    with pytest.raises(BlendrigError, match=r"poses.*\(None, 2\)|poses"):
        rig.replace(correctives=(PoseCorrective("c", ("t0", "t1"), np.zeros((1, 3)), np.zeros((1, V, 3))),))
    with pytest.raises(BlendrigError, match="deltas"):
        rig.replace(correctives=(PoseCorrective("c", ("t0", "t1"), np.zeros((2, 2)) + [[0], [1]],
                                                np.zeros((1, V, 3))),))
    with pytest.raises(BlendrigError, match="same pose twice"):
        rig.replace(correctives=(PoseCorrective("c", ("t0",), np.zeros((2, 1)), np.zeros((2, V, 3))),))
    with pytest.raises(BlendrigError, match="kernel"):
        rig.replace(correctives=(PoseCorrective("c", ("t0", "t1"), np.zeros((1, 2)), np.zeros((1, V, 3)),
                                                kernel="sinc"),))
    with pytest.raises(BlendrigError, match="width"):
        rig.replace(correctives=(PoseCorrective("c", ("t0", "t1"), np.zeros((1, 2)), np.zeros((1, V, 3)),
                                                width=0),))
    with pytest.raises(BlendrigError, match="unique names"):
        rig.replace(correctives=(pc, pc))
    with pytest.raises(BlendrigError, match="pose names"):
        rig.with_corrective("c", {"t0": 1, "t1": 1}, sculpt).with_corrective("c", {"t3": 1}, sculpt)
    with pytest.raises(BlendrigError, match="unknown target"):
        rig.with_corrective("c", {"nope": 1}, sculpt)
    # the affine term with poses on one line: singular, refused
    with pytest.raises(BlendrigError, match="singular"):
        rig.replace(correctives=(PoseCorrective("c", ("t0", "t1"), [[0, 0], [1, 1]], np.zeros((2, V, 3)),
                                                kernel="thin_plate"),))


def test_edits_keep_correctives(planted):
    rig, sculpt, rng = planted
    r = rig.with_corrective("fix", {"t0": 1.0, "t2": 0.5}, sculpt)
    w = rng.uniform(0, 1, size=rig.K)
    ids = np.arange(0, rig.V, 2)
    np.testing.assert_allclose(evaluate(r.subset(ids), w), evaluate(r, w)[ids], atol=1e-12)
    np.testing.assert_allclose(evaluate(r.scaled(2.0), w), 2 * evaluate(r, w), atol=1e-12)
    rn = r.renamed({"t0": "jaw"})
    assert rn.correctives[0].drivers == ("jaw", "t2")
    np.testing.assert_allclose(evaluate(rn, w), evaluate(r, w), atol=1e-12)
    assert r.without_targets(["t2"]).correctives == ()
    assert r.without_targets(["t1"]).correctives[0].name == "fix"


# ---------------------------------------------------------------------- combination in-betweens
def test_combination_inbetweens_hand_computed():
    """A 1-vertex planted case computed by hand: a*b (product) with an in-between at s = 0.25."""
    neutral = np.zeros((3, 3))
    deltas = np.zeros((2, 3, 3))
    deltas[0, 0, 0] = 1.0  # a moves x of vertex 0
    deltas[1, 0, 1] = 1.0  # b moves y
    from blendrig.rig import Rig

    rig = Rig(neutral, deltas, ("a", "b"), [[0, 1, 2]])
    full = np.zeros((3, 3))
    full[0, 2] = 1.0  # the combination at s = 1 lifts z by 1
    mid = np.zeros((3, 3))
    mid[0, 2] = 0.5  # at s = 0.25 it already lifts z by 0.5 (not 0.25: the sculpted ramp)
    r = rig.with_combination(("a", "b"), full).with_combination_inbetween(("a", "b"), 0.25, mid)
    assert expanded_names(r) == ("a", "b", "a*b", "a*b@0.25")
    cases = {  # (wa, wb): z of vertex 0, by hand from the knots {0: 0, 0.25: 0.5, 1: 1}
        (0.5, 0.5): 0.5,            # s = 0.25: the in-between
        (1.0, 1.0): 1.0,            # s = 1: the full combination
        (0.5, 0.25): 0.25,          # s = 0.125: half-way to the in-between
        (1.0, 0.625): 0.5 + 0.5 * (0.625 - 0.25) / 0.75,   # s = 0.625
        (1.0, 0.0): 0.0,
        (1.2, 1.0): 1.0 + 0.2 * 0.5 / 0.75,  # beyond the last knot: the last segment extended
    }
    for (a, b), z in cases.items():
        f = evaluate(r, np.array([a, b]))
        np.testing.assert_allclose(f[0], [a, b, z], atol=1e-12)
    # min combination: s = min(a, b)
    rm = rig.replace(combinations=(Combination(("a", "b"), full, "min", ((0.25, mid),)),))
    np.testing.assert_allclose(evaluate(rm, np.array([0.9, 0.25]))[0], [0.9, 0.25, 0.5], atol=1e-12)
    np.testing.assert_allclose(evaluate(rm, np.array([0.125, 1.0]))[0], [0.125, 1.0, 0.25], atol=1e-12)


def test_combination_inbetween_validation_and_edits(planted):
    rig, sculpt, _ = planted
    r = rig.with_combination(("t0", "t1"), sculpt)
    with pytest.raises(BlendrigError, match="not 1"):
        r.with_combination_inbetween(("t0", "t1"), 1.0, sculpt)
    with pytest.raises(BlendrigError, match="> 0"):
        r.with_combination_inbetween(("t0", "t1"), 0.0, sculpt)
    with pytest.raises(BlendrigError, match="no combination"):
        r.with_combination_inbetween(("t0", "t2"), 0.5, sculpt)
    with pytest.raises(BlendrigError, match="delta"):
        r.with_combination_inbetween(("t0", "t1"), 0.5, sculpt[:3])
    r = r.with_combination_inbetween(("t0", "t1"), 0.5, 2 * sculpt)
    w = np.array([0.7, 0.7, 0.1, 0.0])
    ids = np.arange(5)
    np.testing.assert_allclose(evaluate(r.subset(ids), w), evaluate(r, w)[ids], atol=1e-12)
    np.testing.assert_allclose(evaluate(r.scaled(3.0), w), 3 * evaluate(r, w), atol=1e-12)
    np.testing.assert_allclose(evaluate(r.renamed({"t1": "x"}), w), evaluate(r, w), atol=1e-12)
    assert r.renamed({"t1": "x"}).combinations[0].inbetweens[0][0] == 0.5


# ---------------------------------------------------------------------- Jacobian and solving
def _rich_rig(make_rig, kernel="gaussian"):
    rng = np.random.default_rng(5)
    rig = make_rig(K=4, seed=2)
    rig = rig.with_combination(("t1", "t3"), rng.normal(scale=0.05, size=(rig.V, 3)))
    rig = rig.with_combination_inbetween(("t1", "t3"), 0.3, rng.normal(scale=0.05, size=(rig.V, 3)))
    rig = rig.with_corrective("fix", {"t0": 1.0, "t2": 0.6}, rng.normal(scale=0.05, size=(rig.V, 3)),
                              kernel=kernel, width=0.8)
    return rig


@pytest.mark.parametrize("kernel", ["gaussian", "thin_plate", "multiquadric"])
def test_jacobian_matches_finite_differences(make_rig, kernel):
    from blendrig.solve.nonlinear import weights_jacobian

    rig = _rich_rig(make_rig, kernel)
    rig = rig.with_combination(("t0", "t3"), rig.deltas[1] * 0.3, method="min")
    rig = rig.with_combination_inbetween(("t0", "t3"), 0.45, rig.deltas[2] * 0.2)
    rng = np.random.default_rng(1)
    for _ in range(4):
        w = rng.uniform(0.05, 0.95, size=rig.K)
        E = weights_jacobian(rig, w)
        h = 1e-6
        fd = np.stack([(expand_weights(rig, w + h * e) - expand_weights(rig, w - h * e)) / (2 * h)
                       for e in np.eye(rig.K)], axis=1)
        np.testing.assert_allclose(E, fd, atol=1e-6)


def test_solve_weights_recovers_planted_weights_through_correctives(make_rig):
    from blendrig import solve_weights

    rig = _rich_rig(make_rig)
    rng = np.random.default_rng(7)
    truth = rng.uniform(0.1, 0.9, size=(6, rig.K))
    truth[0] = [1.0, 0.2, 0.6, 0.1]  # at the sculpted key
    frames = evaluate(rig, truth)
    res = solve_weights(rig, frames)
    assert res.method == "nonlinear"
    np.testing.assert_allclose(res.weights, truth, atol=1e-6)
    # without the corrective term the solve of the same frames is off: the term matters
    plain = solve_weights(rig.replace(correctives=()), frames)
    assert np.abs(plain.weights - truth).max() > 1e-3


def test_manipulate_drags_through_the_corrective(make_rig):
    from blendrig.solve.manipulate import Manipulator, manipulate

    rig = _rich_rig(make_rig)
    truth = np.array([0.9, 0.3, 0.5, 0.2])
    face = evaluate(rig, truth)
    ids = np.arange(rig.V)  # every vertex pinned: the drag must land on the planted pose
    w = manipulate(rig, ids, face[ids], weights=np.full(rig.K, 0.5), l2=1e-10)
    np.testing.assert_allclose(w, truth, atol=1e-5)
    with pytest.raises(BlendrigError, match="manipulate"):
        Manipulator(rig)


# ---------------------------------------------------------------------- files
def test_npz_keeps_correctives_and_combination_inbetweens(make_rig, tmp_path):
    from blendrig.io.npz import read_rig, write_rig

    rig = _rich_rig(make_rig, "thin_plate")
    rig = rig.with_corrective("brow", {"t3": 0.7}, np.full((rig.V, 3), 0.01), width=0.5, polynomial=False)
    back = read_rig(write_rig(rig, tmp_path / "r.npz"))
    assert [(c.name, c.drivers, c.kernel, c.width, c.polynomial) for c in back.correctives] == \
        [(c.name, c.drivers, c.kernel, c.width, c.polynomial) for c in rig.correctives]
    assert back.combinations[0].inbetweens[0][0] == 0.3
    W = np.random.default_rng(0).uniform(0, 1, size=(5, rig.K))
    np.testing.assert_allclose(evaluate(back, W), evaluate(rig, W), atol=1e-12)


def test_gltf_keeps_correctives_and_combination_inbetweens(make_rig, tmp_path):
    from blendrig.animation.curves import Animation
    from blendrig.io.gltf.read import read_gltf
    from blendrig.io.gltf.write import animation_samples, write_gltf

    rig = _rich_rig(make_rig, "thin_plate").replace(units="cm")
    path = write_gltf(rig, tmp_path / "r.glb")
    back = read_gltf(path)
    assert [(c.name, c.drivers, c.kernel, c.width) for c in back.correctives] == \
        [(c.name, c.drivers, c.kernel, c.width) for c in rig.correctives]
    np.testing.assert_allclose(back.correctives[0].poses, rig.correctives[0].poses)
    assert [w for w, _ in back.combinations[0].inbetweens] == [0.3]
    W = np.random.default_rng(0).uniform(0, 1, size=(5, rig.K))
    scale = np.abs(rig.deltas).max()
    np.testing.assert_allclose(evaluate(back, W), evaluate(rig, W), atol=1e-6 * scale)  # float32
    # the animation's morph weights: a plain player's linear interpolation of the derived weights
    # between the written keys stays close to the rig's own evaluation
    times = np.linspace(0, 1, 5)
    anim = Animation(times, np.random.default_rng(1).uniform(0, 1, size=(5, rig.K)), rig.names)
    t, out, interp = animation_samples(rig, anim, tol=1e-3)
    assert interp == "LINEAR" and len(t) > len(times)
    vals = out.reshape(len(t), -1)
    mid = 0.5 * (t[:-1] + t[1:])
    player = 0.5 * (vals[:-1] + vals[1:])
    true = expand_weights(rig, anim.sample(mid))
    assert np.abs(player - true).max() < 5e-3


def test_gltf_written_onto_its_source_keeps_correctives(make_rig, tmp_path):
    from blendrig.io import load, save

    plain = make_rig(K=4, seed=2).replace(units="cm")
    src = save(plain, tmp_path / "src.glb")
    rig = _rich_rig(make_rig, "gaussian").replace(units="cm")
    out = save(rig, tmp_path / "edited.glb", source=src)
    back = load(out)
    assert [c.name for c in back.correctives] == ["fix"] and back.combinations[0].inbetweens
    W = np.random.default_rng(4).uniform(0, 1, size=(3, rig.K))
    np.testing.assert_allclose(evaluate(back, W), evaluate(rig, W), atol=1e-6)


def test_bake_matches_its_report_and_refuses_what_it_cannot(make_rig):
    from blendrig.correctives import add_corrective, bake_correctives

    rig = make_rig(K=4, seed=1)
    rng = np.random.default_rng(2)
    w = np.array([1.0, 0.0, 0.5, 0.0])
    sculpt = evaluate(rig, w) + rng.normal(scale=0.03, size=(rig.V, 3))
    r = add_corrective(rig, {"t0": 1.0, "t2": 0.5}, sculpt, kernel="thin_plate")
    np.testing.assert_allclose(evaluate(r, w), sculpt, atol=1e-12)  # exact at its pose
    baked, rep = bake_correctives(r, samples=128, seed=3)
    assert not baked.correctives and rep.combinations == (("t0*t2",),)
    c = baked.combinations[-1]
    assert c.members == ("t0", "t2") and [x for x, _ in c.inbetweens] == [0.5]
    # the report is a measurement: another sample of poses in the box finds no larger error
    X = np.random.default_rng(5).uniform(0, [1.0, 0.5], size=(200, 2))
    W = np.zeros((200, rig.K))
    W[:, [0, 2]] = X
    err = np.sqrt(((evaluate(baked, W) - evaluate(r, W)) ** 2).sum(axis=2)).max()
    assert err <= 1.5 * rep.max_error[0] and rep.max_error[0] > 0
    assert rep.key_error[0] < 0.01 * np.abs(sculpt - evaluate(rig, w)).max()
    # three drivers: every pair and the triple, and a corrective the bake cannot take
    r3 = add_corrective(rig, {"t0": 1.0, "t1": 1.0, "t2": 0.5}, sculpt)
    _, rep3 = bake_correctives(r3, samples=64)
    assert set(rep3.combinations[0]) == {"t0*t1", "t0*t2", "t1*t2", "t0*t1*t2"}
    with pytest.raises(BlendrigError, match="one driver"):
        bake_correctives(add_corrective(rig, {"t0": 0.5}, sculpt))
    with pytest.raises(BlendrigError, match="already has the combination"):
        bake_correctives(r.with_combination(("t0", "t2"), sculpt * 0))
    with pytest.raises(BlendrigError, match="samples"):
        bake_correctives(r, samples=2)


def test_formats_that_cannot_keep_them_say_so(make_rig, tmp_path):
    from blendrig.io import save
    from blendrig.transfer.deform import transfer_rig

    rig = _rich_rig(make_rig)
    with pytest.warns(UserWarning, match=r"cannot keep t1\*t3@0.30, pose corrective fix"):
        save(rig, tmp_path / "folder")
    with pytest.warns(UserWarning, match="does not carry"):
        transfer_rig(rig, rig.neutral * 1.1)
