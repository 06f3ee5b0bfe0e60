"""Greedy base-expression selection (paper 003 §6.2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from blendrig.errors import BlendrigError, ShapeError
from blendrig.select.local import make_patches
from blendrig.select.greedy import select_bases

FACE = 9409


def _planted(seed=0, n=14, K=3, E=10):
    """E expressions that are sparse combinations of K true shapes (the shapes among them)."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-1, 1, n)
    gx, gy = np.meshgrid(xs, xs)
    X = np.stack([gx.ravel(), gy.ravel(), 0.2 * gx.ravel() ** 2], axis=1)
    D = rng.normal(scale=0.05, size=(K, len(X), 3))
    W = np.vstack([np.eye(K), rng.uniform(0.2, 1, (E - K, K)) * (rng.random((E - K, K)) < 0.7)])
    W[K:, 0] += 0.1
    return X, X + np.einsum("ek,kvc->evc", W, D)


@pytest.mark.parametrize("model", ["local", "global"])
def test_planted_span_is_found_and_stops_by_rate(model):
    X, Y = _planted()
    s = select_bases(X, Y, model=model, n_patches=4, rate=0.0, max_bases=3, rigid=False)
    assert s.errors[2] < 1e-6 * s.initial_error     # three bases span everything
    assert len(set(s.order)) == 3
    assert s.final_errors.max() < 1e-6 * s.initial_error
    r = select_bases(X, Y, model=model, n_patches=4, rigid=False)  # default rate 0.1
    assert r.stopped_by == "rate" and len(r.order) < len(Y)
    np.testing.assert_allclose(r.rates, (np.r_[r.initial_error, r.errors[:-1]] - r.errors)
                               / np.r_[r.initial_error, r.errors[:-1]])
    # the paper's rule: small errors AND a small change rate (or nothing left to rebuild)
    held = ((r.rates < 0.1) & (r.errors_relative <= 0.005)) | (r.errors_relative <= 1e-6)
    assert held[-1] and not held[:-1].any()
    # the first pick is the expression farthest from the neutral
    from blendrig.solve.rigid import procrustes_disparity
    assert s.order[0] == np.argmax(procrustes_disparity(np.broadcast_to(X, Y.shape), Y))
    assert s.errors_units.shape == s.errors.shape == s.rates.shape


def test_max_bases_and_rate_zero():
    X, Y = _planted(E=8)
    s = select_bases(X, Y, model="global", rate=0.0, max_bases=2)
    assert s.stopped_by == "count" and len(s.order) == 2
    s = select_bases(X, Y, model="local", n_patches=4, rate=0.0, max_bases=2, names=list("abcdefgh"))
    assert s.names == tuple("abcdefgh"[i] for i in s.order)
    assert s.bases_to_reach(s.initial_error) == 0


def test_bad_input():
    X, Y = _planted(E=4)
    with pytest.raises(BlendrigError, match="at least two expressions"):
        select_bases(X, Y[:1])
    with pytest.raises(BlendrigError, match="identical to the neutral"):
        select_bases(X, np.stack([X, X, X]))
    with pytest.raises(ShapeError, match="one topology"):
        select_bases(X, Y[:, :-1])
    with pytest.raises(BlendrigError, match="model must be one of"):
        select_bases(X, Y, model="pca")
    with pytest.raises(BlendrigError, match="names"):
        select_bases(X, Y, names=["a"])


def random_expressions(ict_rig, ict_dir, seed=0, extra=13):
    """ICT's 53 listed expressions + ``extra`` random sparse combinations (face region)."""
    listed = json.loads((ict_dir / "vertex_indices.json").read_text())["expressions"]
    X = np.asarray(ict_rig.neutral[:FACE])
    D = np.asarray(ict_rig.deltas[[ict_rig.index(n) for n in listed], :FACE])
    rng = np.random.default_rng(seed)
    mixes = []
    for _ in range(extra):
        k = rng.choice(len(listed), size=3, replace=False)
        mixes.append(np.einsum("k,kvc->vc", rng.uniform(0.3, 1.0, 3), D[k]))
    Y = X + np.concatenate([D, np.array(mixes)])
    return X, Y, list(listed) + [f"mix{i}" for i in range(extra)]


@pytest.mark.slow
def test_ict_local_needs_fewer_bases_than_global(ict_rig, ict_dir):
    """Paper 003's claim on ICT's 66 random expressions, measured in cm (see the report)."""
    X, Y, names = random_expressions(ict_rig, ict_dir)
    keep = np.all(ict_rig.faces < FACE, axis=1)
    patches = make_patches(X, faces=ict_rig.faces[keep], uvs=ict_rig.uvs[keep], n_patches=100)
    loc = select_bases(X, Y, names=names, patches=patches, rate=0.0, max_bases=12)
    glo = select_bases(X, Y, names=names, model="global", rate=0.0, max_bases=12)
    lm = json.loads((ict_dir / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    eyes = float(np.linalg.norm(X[lm[39]] - X[lm[42]]))     # points 40 and 43, 1-based
    assert 2.5 < eyes < 4.5                                    # cm
    threshold = 0.2  # cm, max aligned RMS over the unselected
    nl, ng = loc.bases_to_reach(threshold, units=True), glo.bases_to_reach(threshold, units=True)
    assert nl is not None and (ng is None or nl < ng)
    assert np.all(loc.errors_units[3:] < glo.errors_units[3:])


@pytest.mark.parametrize("opts", [dict(rate=0.0, max_bases=3), dict(), dict(rate=0.0)],
                         ids=["count", "rate", "everything"])
def test_progress_once_per_base_and_result_unchanged(opts):
    X, Y = _planted(E=6)
    calls = []
    loud = select_bases(X, Y, model="global", rigid=False, **opts,
                        progress=lambda k, total, message=None: calls.append((k, total, message)))
    quiet = select_bases(X, Y, model="global", rigid=False, **opts)
    # k = 1, 2, ..., len(order), each naming the base just added and its error, also when all
    # are chosen; total is the most bases the run may choose
    assert [k for k, _, _ in calls] == list(range(1, len(loud.order) + 1))
    assert {t for _, t, _ in calls} == {opts.get("max_bases", len(Y))}
    for (k, _, msg), name, e in zip(calls, loud.names, loud.errors):
        assert msg == f"base {k}: {name} (max error {e:.4g})"
    np.testing.assert_array_equal(loud.order, quiet.order)
    np.testing.assert_array_equal(loud.errors, quiet.errors)
    np.testing.assert_array_equal(loud.final_errors, quiet.final_errors)
    if opts == dict(rate=0.0):
        assert len(loud.order) == len(Y)


def test_bases_table_reads_the_curves():
    """The report's local-vs-global table: fewest bases per error level and the rule's stop,
    from the curves as selection recorded them."""
    from blendrig.select.levels import bases_table, format_bases_table

    X, Y = _planted(E=8)
    runs = [select_bases(X, Y, model=m, n_patches=4, rate=0.0) for m in ("local", "global")]
    rows = bases_table(runs, levels=(0.01, 1e-9))
    for row, s in zip(rows, runs):
        rel = np.r_[s.initial_error_units, s.errors_units] / s.face_size
        np.testing.assert_allclose(row["errors_relative"], rel)
        for lv in (0.01, 1e-9):
            k = row["levels"][lv]
            assert k is not None and rel[k] <= lv and np.all(rel[:k] > lv)
        k = row["rule_stop"]      # read with the default rate 0.1 and tol 0.005 (rate 0 ran)
        assert rel[k] <= 0.005 and s.rates[k - 1] < 0.1
        assert not np.any((s.rates[:k - 1] < 0.1) & (rel[1:k] <= 0.005))
    text = format_bases_table(rows, levels=(0.01, 1e-9))
    assert text.splitlines()[1].startswith("local") and text.splitlines()[2].startswith("global")
