"""Keyframes with splines (paper 001 §5.1) and curve simplification by dynamic programming
(§5.4): within tolerance at every sample, the fewest keys (against brute force), planted
breakpoints found, glTF CUBICSPLINE written and read back equal, the face error in rig units."""

from __future__ import annotations

import numpy as np
import pytest

import blendrig
from blendrig.animation import Animation
from blendrig.animation.keys import keyframes, simplify, tangents
from blendrig.errors import BlendrigError


def _fewest_linear_keys(t, v, tol):
    """Brute force: BFS over every valid chord (no search limits)."""
    T = len(v)
    best = [0] + [10 ** 9] * (T - 1)
    best[0] = 1
    for i in range(T):
        for j in range(i + 1, T):
            u = (t[i + 1:j] - t[i]) / (t[j] - t[i])
            if np.all(np.abs(v[i] + (v[j] - v[i]) * u - v[i + 1:j]) <= tol):
                best[j] = min(best[j], best[i] + 1)
    return best[-1]


def test_tangent_hand_values():
    t = [0.0, 1.0, 2.0, 4.0]
    v = np.array([[0.0], [1.0], [1.0], [0.0]])
    np.testing.assert_allclose(tangents(t, v, "catmull-rom")[:, 0], [1.0, 0.5, -1 / 3, -0.5])
    mono = tangents(t, v, "monotone")[:, 0]
    assert mono[1] == 0.0 and mono[2] == 0.0  # flat at the plateau: no overshoot
    assert not tangents(t, v, "flat").any()
    anim = keyframes(t, v, ["a"])
    s = anim.sample(np.linspace(0, 4, 81))
    assert s.min() >= -1e-12 and s.max() <= 1 + 1e-12


def test_keyframes_round_trip_through_gltf_cubicspline(tmp_path, make_rig):
    rig = make_rig(K=3, seed=1)
    t = np.array([0.0, 0.4, 1.0, 1.3, 2.0])
    w = np.random.default_rng(0).uniform(0, 1, (5, 3))
    anim = keyframes(t, w, rig.names, tangents_method="catmull-rom")
    path = blendrig.save(rig, tmp_path / "keys.glb", animation=anim)
    back = blendrig.load_weights(path)
    assert back.interpolation == "cubicspline"
    np.testing.assert_allclose(back.times, t, atol=1e-6)
    np.testing.assert_allclose(back.weights, w, atol=1e-6)
    np.testing.assert_allclose(back.out_tangents, anim.out_tangents, atol=1e-5)
    dense = np.linspace(0, 2, 101)
    np.testing.assert_allclose(back.sample(dense), anim.sample(dense), atol=1e-5)


def test_planted_breakpoints_are_found():
    t = np.arange(61) / 30.0
    knots_t, knots_v = [0, 0.5, 1.2, 2.0], [0.0, 1.0, 0.3, 0.3]
    v = np.interp(t, knots_t, knots_v)
    r = simplify(Animation(t, v[:, None], ("a",)), 1e-6, interpolation="linear")
    np.testing.assert_allclose(t[r.keys[0]], knots_t, atol=1e-9)
    assert r.keys_after == 4 and r.keys_before == 61 and r.max_error <= 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_linear_programme_is_optimal_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.02, 0.05, 70))
    v = np.cumsum(rng.normal(0, 0.02, 70))
    r = simplify(Animation(t, v[:, None], ("a",)), 0.015, interpolation="linear", max_gap=70)
    assert r.keys_after == _fewest_linear_keys(t, v, 0.015)
    assert r.max_error <= 0.015 + 1e-12


def test_spline_keys_are_fewer_and_within_tolerance():
    rng = np.random.default_rng(3)
    t = np.arange(300) / 30.0
    W = np.stack([np.sin(t * f) * 0.5 + 0.5 for f in (0.7, 1.9, 3.1)], axis=1) + rng.normal(0, 0.002, (300, 3))
    anim = Animation(t, W, ("a", "b", "c"))
    sp = simplify(anim, 0.01)
    lin = simplify(anim, 0.01, interpolation="linear")
    assert sp.keys_after < lin.keys_after < 300 * 3 * 0.25
    for r in (sp, lin):
        # the written curves (keys at the union of all curves' keys) stay within tolerance
        assert np.abs(r.animation.sample(t) - W).max() <= 0.01 + 1e-9
        assert r.max_error <= 0.01 + 1e-9
    assert sp.animation.interpolation == "cubicspline"
    assert sp.animation.T == len(np.unique(np.concatenate(sp.keys)))
    shared = simplify(anim, 0.01, shared=True)
    assert all(np.array_equal(shared.keys[0], k) for k in shared.keys)
    assert shared.keys_after >= sp.keys_after and shared.max_error <= 0.01 + 1e-9


def test_face_error_in_rig_units(make_rig):
    rig = make_rig(K=2, seed=5, units="cm")
    t = np.arange(120) / 30.0
    W = np.stack([0.5 + 0.5 * np.sin(t), 0.5 + 0.5 * np.cos(2 * t)], axis=1)
    anim = Animation(t, W, rig.names)
    r = simplify(anim, 0.01, rig=rig)
    faces = blendrig.evaluate(rig, W)
    approx = blendrig.evaluate(rig, r.animation.sample(t))
    assert r.face_error == pytest.approx(np.linalg.norm(faces - approx, axis=2).max(), rel=1e-9)
    ftol = 0.002
    f = simplify(anim, None, rig=rig, face_tolerance=ftol)
    assert f.face_error <= ftol and f.keys_after < 240


def test_errors():
    anim = Animation(np.arange(5) / 30, np.zeros((5, 1)), ("a",))
    for bad in (0, -1, float("nan")):
        with pytest.raises(BlendrigError, match="tolerance must be a positive number"):
            simplify(anim, bad)
    with pytest.raises(BlendrigError, match="at least 2 keys"):
        simplify(Animation([0.0], [[0.0]], ("a",)), 0.01)
    with pytest.raises(BlendrigError, match="face_tolerance needs rig="):
        simplify(anim, 0.01, face_tolerance=0.1)
    with pytest.raises(BlendrigError, match="interpolation must be one of"):
        simplify(anim, 0.01, interpolation="step")
    with pytest.raises(BlendrigError, match="strictly increasing"):
        simplify(Animation([0.0, 0.0, 1.0], np.zeros((3, 1)), ("a",)), 0.01)
    with pytest.raises(BlendrigError, match="method must be one of"):
        tangents([0, 1], [[0], [1]], "bezier")


def test_simplified_cubicspline_glb_passes_the_khronos_validator(tmp_path, make_rig, gltf_validator):
    rig = make_rig(K=2, seed=7)
    t = np.arange(90) / 30.0
    W = np.stack([0.5 + 0.5 * np.sin(t), 0.5 + 0.5 * np.cos(3 * t)], axis=1)
    r = simplify(Animation(t, W, rig.names), 0.01)
    path = blendrig.save(rig, tmp_path / "keys.glb", animation=r.animation)
    gltf_validator(path)
    back = blendrig.load_weights(path)
    assert back.interpolation == "cubicspline" and back.T == r.animation.T
    np.testing.assert_allclose(back.sample(t), W, atol=0.01 + 1e-5)
