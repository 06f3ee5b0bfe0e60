"""Issue 28, part 2: expression weights that blend, and the subject's own expression shapes.

Planted truth (the embedded sample rig's 68 landmark vertices projected, no renders: fast):
a face halfway between two expressions, pure expressions held out, a slow transition, and a
subject whose expressions are not the recipes.
"""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.capture.drivers import EmotionDriver
from blendrig.capture.emotion import (EXPRESSIONS, RECIPES, EmotionModel, expression_rig,
                                      fit_expression_recipes, simplex_fit, train_emotion)
from blendrig.capture.layout68 import N_POINTS
from blendrig.capture.landmarks import FaceObservation
from blendrig.testing.planted_emotion import (SUBJECT, planted_blend, planted_expressions,
                                              planted_transition, switch_rate)
from blendrig.data import sample_rig
from blendrig.errors import BlendrigError, ShapeError
from blendrig.evaluate import evaluate

PAIRS = [("happiness", "surprise"), ("anger", "disgust"), ("sadness", "happiness"), ("surprise", "anger")]


@pytest.fixture(scope="module")
def base():
    return sample_rig()


@pytest.fixture(scope="module")
def model(base):
    X, y, _, _ = planted_expressions(base, 90, seed=0)
    return train_emotion(X, y)


@pytest.fixture(scope="module")
def heldout(base):
    X, y, _, _ = planted_expressions(base, 20, seed=1)
    return X, y


@pytest.fixture(scope="module")
def subject(base):
    """A subject with SUBJECT's expressions: its model (with its fitted shapes) and frames."""
    X, y, W, rig = planted_expressions(base, 90, seed=2, recipes=SUBJECT)
    model = train_emotion(X, y)
    model.recipes = fit_expression_recipes(model, base)
    return model, np.array(y), W, rig


# --------------------------------------------------------------------------- (a) blending
@pytest.mark.parametrize("a,b", PAIRS)
def test_a_50_50_face_gets_both_expressions(model, base, a, b):
    lm = planted_blend(base, {a: 0.5, b: 0.5})
    post = model.posteriors(lm)[0]
    assert post.max() > 0.99            # the paper's posteriors: all on one component (the bug)
    w = dict(zip(model.labels, model.mixture(lm)[0]))
    assert w[a] >= 0.25 and w[b] >= 0.25, w
    assert w[a] + w[b] >= 0.9, w
    assert sum(model.mixture(lm)[0]) == pytest.approx(1.0)


def test_blend_weights_follow_the_mix(model, base):
    got = [dict(zip(model.labels, model.mixture(planted_blend(base, {"happiness": 1 - s, "surprise": s}))[0]))
           for s in (0.2, 0.4, 0.6, 0.8)]
    share = [g["surprise"] / (g["happiness"] + g["surprise"]) for g in got]
    assert np.all(np.diff(share) > 0.1), share          # more surprise, more of its weight
    np.testing.assert_allclose(share, [0.2, 0.4, 0.6, 0.8], atol=0.12)


def test_pure_expressions_keep_their_label(model, heldout):
    X, y = heldout
    for method in ("mixture", "posterior"):
        acc = np.mean(np.array(model.classify(X, method)) == np.array(y))
        assert acc >= 0.95, (method, acc)
    W = model.mixture(X)
    own = W[np.arange(len(y)), [model.labels.index(e) for e in y]]
    assert np.median(own[np.array(y) != "neutral"]) > 0.75   # a 60-100 % expression: most of its weight


def test_switching_falls_on_a_slow_transition(model, base):
    lm, truth = planted_transition(base, "happiness", "surprise", 90, seed=3)
    cols = [model.labels.index("happiness"), model.labels.index("surprise")]
    post, mix = model.posteriors(lm), model.mixture(lm)
    before, after = switch_rate(post), switch_rate(mix)
    assert before >= 0.03, before                         # the posteriors jump (several times)
    assert after <= before / 3 and after <= 0.02, (before, after)
    rmse = lambda W: float(np.sqrt(np.mean((W[:, cols] - truth) ** 2)))  # noqa: E731
    assert rmse(mix) < 0.1 and rmse(post) > 0.2, (rmse(mix), rmse(post))


def test_switch_rate_counts_jumps():
    s = np.linspace(0, 1, 101)
    assert switch_rate(np.column_stack([1 - s, s])) == 0.0
    step = (s > 0.5).astype(float)
    assert switch_rate(np.column_stack([1 - step, step])) == pytest.approx(1 / 100)
    with pytest.raises(BlendrigError, match=r"shape \(T, M\) with T >= 2"):
        switch_rate(np.zeros(5))


def test_tempered_posteriors(model, base):
    lm = planted_blend(base, {"happiness": 0.5, "surprise": 0.5})
    np.testing.assert_array_equal(model.posteriors(lm, temperature=1.0), model.posteriors(lm))
    flat = model.posteriors(lm, temperature=1e6)[0]
    np.testing.assert_allclose(flat, 1 / 6, atol=1e-3)
    with pytest.raises(BlendrigError, match="temperature must be a number > 0; got 0"):
        model.posteriors(lm, temperature=0)
    with pytest.raises(BlendrigError, match="method must be one of"):
        model.expression_weights(lm, "soft")


def test_simplex_fit_is_the_constrained_minimum():
    from scipy.optimize import minimize

    rng = np.random.default_rng(4)
    A = rng.normal(size=(20, 5))
    B = rng.normal(size=(30, 20)) + A[:, 0]
    W = simplex_fit(A, B)
    assert np.all(W >= 0) and np.allclose(W.sum(axis=1), 1.0)
    for b, w in zip(B[:8], W):
        f = lambda v, b=b: float(np.sum((A @ v - b) ** 2))  # noqa: E731
        ref = minimize(f, np.full(5, 0.2), method="SLSQP", bounds=[(0, 1)] * 5,
                       constraints=[{"type": "eq", "fun": lambda v: v.sum() - 1}], options={"ftol": 1e-14})
        assert f(w) <= ref.fun + 1e-9
    # a point inside the hull of the columns is reproduced exactly
    truth = np.array([0.1, 0.4, 0.0, 0.2, 0.3])
    np.testing.assert_allclose(simplex_fit(A, (A @ truth)[None])[0], truth, atol=1e-9)
    with pytest.raises(ShapeError, match=r"B must be a finite \(T, 20\) array; got shape \(3, 4\)"):
        simplex_fit(A, np.zeros((3, 4)))
    with pytest.raises(ShapeError, match="1 <= M <= 10"):
        simplex_fit(np.zeros((3, 12)), np.zeros((1, 3)))


# --------------------------------------------------------------------------- (b) per-subject shapes
def _shape_errors(subject, base, shapes_rig):
    """Relative RMS error (face vertices) of each expression target of ``shapes_rig`` against
    the subject's own mean expression (the weights that made its labelled frames)."""
    model, y, W, rig = subject
    face = base.parts[0].vertices
    out = {}
    for e in EXPRESSIONS[1:]:
        truth = (evaluate(rig, W[y == e].mean(axis=0)) - rig.neutral)[face]
        d = shapes_rig.deltas[shapes_rig.index(e)][face] - truth
        out[e] = float(np.sqrt((d ** 2).sum(axis=1).mean() / (truth ** 2).sum(axis=1).mean()))
    return out


def test_subject_shapes_beat_the_recipes_on_planted_truth(subject, base):
    model = subject[0]
    fitted = _shape_errors(subject, base, expression_rig(base, recipes=model.recipes))
    recipe = _shape_errors(subject, base, expression_rig(base))
    for e in fitted:
        assert fitted[e] < 0.45 and fitted[e] < 0.6 * recipe[e], (e, fitted[e], recipe[e])
    assert np.mean(list(fitted.values())) < 0.3 and np.mean(list(recipe.values())) > 0.6, (fitted, recipe)


def test_fitted_recipes_read_the_subjects_channels(subject):
    rec = subject[0].recipes
    assert rec["neutral"] == {} and set(rec) == set(EXPRESSIONS)
    assert rec["surprise"].get("jawOpen", 0) > 0.4            # SUBJECT's surprise is mostly a jaw drop
    assert rec["disgust"]["noseSneerLeft"] > rec["disgust"].get("noseSneerRight", 0) + 0.2  # one-sided
    assert rec["happiness"].get("jawOpen", 0) > 0.1            # an open smile, unlike RECIPES
    assert all(0 <= v <= 1 for r in rec.values() for v in r.values())
    assert not any(c.startswith("eyeLook") for r in rec.values() for c in r)


def test_fit_expression_recipes_through_the_rigs_landmark_map(subject, base):
    """A rig without 68 landmark vertices: its MediaPipe landmark map's 68 iBUG points serve."""
    from blendrig.capture.surface_map import shipped_map

    model = subject[0]
    rec = fit_expression_recipes(model, base, landmarks=shipped_map("sample"))
    errors = _shape_errors(subject, base, expression_rig(base, recipes=rec))
    assert np.mean(list(errors.values())) < 0.4, errors
    assert rec["surprise"].get("jawOpen", 0) > 0.4


def test_fit_expression_recipes_checks_its_input(subject, base, grid_rig):
    X, y, _, _ = planted_expressions(base, 4, seed=5)
    keep = [i for i, e in enumerate(y) if e != "neutral"]
    no_neutral = train_emotion(X[keep], [y[i] for i in keep])
    with pytest.raises(BlendrigError, match="needs the subject's neutral frames; the model has happiness"):
        fit_expression_recipes(no_neutral, base)
    with pytest.raises(BlendrigError, match=r"no metadata\['landmarks_multipie68'\]"):
        fit_expression_recipes(subject[0], grid_rig)
    with pytest.raises(ShapeError, match="landmarks must hold 68 vertex ids; got 3"):
        fit_expression_recipes(subject[0], base, landmarks=[0, 1, 2])
    with pytest.raises(BlendrigError, match="model must be an EmotionModel; got dict"):
        fit_expression_recipes({}, base)


def test_expression_rig_takes_a_subjects_recipes(base):
    rig = expression_rig(base)
    own = expression_rig(rig, recipes={"surprise": {"jawOpen": 1.0}})
    assert own.K == rig.K                                     # rebuilt in place, not added
    w = np.zeros(base.K)
    w[base.index("jawOpen")] = 1.0
    np.testing.assert_allclose(own.deltas[own.index("surprise")], evaluate(base, w) - base.neutral, atol=1e-12)
    np.testing.assert_array_equal(own.deltas[own.index("anger")], rig.deltas[rig.index("anger")])
    assert own.metadata["expression_recipes"]["surprise"] == {"jawOpen": 1.0}
    # a rig's own target (not built here) is kept
    mine = expression_rig(base.with_target("surprise", np.full((base.V, 3), 0.01)), recipes={"surprise": {}})
    np.testing.assert_array_equal(mine.deltas[mine.index("surprise")], 0.01)
    with pytest.raises(BlendrigError, match=r"recipes\['surprise'\] names \['jawOpened'\], not ARKit channels"):
        expression_rig(base, recipes={"surprise": {"jawOpened": 1.0}})
    with pytest.raises(BlendrigError, match="recipes: 'joy' is not one of neutral"):
        expression_rig(base, recipes={"joy": {}})
    assert set(RECIPES) == set(EXPRESSIONS)


def test_model_keeps_its_recipes_through_a_file(subject, tmp_path):
    model = subject[0]
    back = EmotionModel.load(model.save(tmp_path / "me.npz"))
    assert back.recipes == model.recipes
    plain = EmotionModel(model.labels, model.weights, model.means, model.variances, model.reference)
    assert EmotionModel.load(plain.save(tmp_path / "plain.npz")).recipes is None


# --------------------------------------------------------------------------- the driver
def _obs(lm):
    return FaceObservation(np.asarray(lm, np.float64), "ibug68", np.array([0.0, 0.0, 256.0, 256.0]))


def test_emotion_driver_blends_on_the_subjects_shapes(subject, base):
    model = subject[0]
    drv = EmotionDriver(base, model)
    assert (drv.weights, drv.shapes, drv.paper) == ("mixture", "subject", False)
    np.testing.assert_allclose(drv.rig.deltas[drv.rig.index("surprise")],
                               expression_rig(base, recipes=model.recipes).deltas[drv.rig.index("surprise")])
    lm = planted_blend(base, {"happiness": 0.5, "surprise": 0.5}, recipes=SUBJECT)
    w, head = drv.step(_obs(lm[0]))
    assert head is None and w.shape == (drv.rig.K,)
    assert w[drv.rig.index("happiness")] >= 0.25 and w[drv.rig.index("surprise")] >= 0.25
    paper = EmotionDriver(base, model, paper=True)
    assert (paper.weights, paper.shapes) == ("posterior", "subject")
    pw = paper.step(_obs(lm[0]))[0]
    assert max(pw[paper.rig.index(e)] for e in EXPRESSIONS) > 0.99
    assert EmotionDriver(base, model, shapes="recipe").rig.metadata["expression_recipes"]["surprise"] == {
        k: v for k, v in expression_rig(base).metadata["expression_recipes"]["surprise"].items()}


def test_emotion_driver_checks_its_options(model, base):
    assert model.recipes is None and EmotionDriver(base, model).shapes == "recipe"
    with pytest.raises(BlendrigError, match="shapes='subject' needs a model with the subject's expression shapes"):
        EmotionDriver(base, model, shapes="subject")
    with pytest.raises(BlendrigError, match="paper=True takes the posteriors as the weights"):
        EmotionDriver(base, model, paper=True, weights="mixture")
    with pytest.raises(BlendrigError, match="weights must be one of"):
        EmotionDriver(base, model, weights="soft")
    assert N_POINTS == 68


# --------------------------------------------------------------------------- (c) head turns
def _turned(base, W, yaw, seed=0):
    from blendrig.capture.ert import rig_frames

    rng = np.random.default_rng(seed)
    n = len(W)
    poses = np.column_stack([rng.normal(0, 2, n), np.full(n, float(yaw)) * rng.choice([-1, 1], n),
                             rng.normal(0, 5, n)])
    return rig_frames(base, W, poses, render=False)[1]


def test_frontalize_undoes_a_head_turn(base):
    from blendrig.capture.emotion import features, frontalize, sample_template

    tpl = sample_template()
    W = np.zeros((6, base.K))
    front, turned = _turned(base, W, 0.0), _turned(base, W, 30.0)
    ref = front[0] - front[0].mean(axis=0)
    ref /= np.sqrt((ref ** 2).sum(axis=1).mean())
    f = lambda lm: features(lm, ref)  # noqa: E731
    off = np.abs(f(turned) - f(front)).max()
    fixed = frontalize(turned, tpl)
    on = np.abs(f(fixed) - f(frontalize(front, tpl))).max()
    assert on < 0.25 * off, (on, off)
    # translation, scale and roll of the input change nothing
    th = 0.4
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    np.testing.assert_allclose(f(frontalize(3.0 * turned @ R.T + [50.0, -20.0], tpl)), f(fixed), atol=1e-9)
    with pytest.raises(ShapeError, match=r"template must be a finite \(68, 3\) array; got shape \(68, 2\)"):
        frontalize(turned, tpl[:, :2])


def test_a_frontal_model_keeps_expressions_of_a_turned_head(base):
    X, y, _, rig = planted_expressions(base, 60, seed=8, pose_sd=(2.0, 2.0, 5.0))
    _, yt, Wt, _ = planted_expressions(base, 10, seed=9)
    turned = _turned(rig, Wt, 30.0, seed=9)
    plain, frontal = train_emotion(X, y), train_emotion(X, y, frontal=True)
    acc = {name: float(np.mean(np.array(m.classify(turned)) == np.array(yt)))
           for name, m in (("plain", plain), ("frontal", frontal))}
    assert acc["frontal"] >= 0.9 and acc["frontal"] >= acc["plain"] + 0.2, acc
    assert frontal.info["frontal"] is True and plain.template is None


def test_frontal_models_keep_their_template_through_a_file(base, tmp_path):
    X, y, _, _ = planted_expressions(base, 6, seed=10)
    m = train_emotion(X, y, frontal=True)
    back = EmotionModel.load(m.save(tmp_path / "f.npz"))
    np.testing.assert_array_equal(back.template, m.template)
    np.testing.assert_array_equal(back.posteriors(X), m.posteriors(X))
    with pytest.raises(BlendrigError, match="paper=True reads the 68 points as they are"):
        train_emotion(X, y, paper=True, frontal=True)
