"""The automatic landmark map with a planted landmarker (no MediaPipe): a "landmarker" that
reports where chosen vertices project in each render must get those vertices back, through the
z-buffer and the perspective-correct barycentrics; the landmark rig it makes is exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.capture.landmarks import FaceObservation
from blendrig.capture.surface_map import (DEFAULT_VIEWS, SurfaceMap, build_surface_map, fingerprint,
                                          view_camera)
from blendrig.data import sample_rig
from blendrig.errors import BlendrigError
from blendrig.evaluate import evaluate

VIEWS = DEFAULT_VIEWS[:3]
SIZE = 256


class Projecting:
    """Reports the pixels of ``vertex_ids`` in the i-th view (plus ``noise`` px), layout ibug68."""

    layout = "ibug68"

    def __init__(self, rig, vertex_ids, noise=0.0, views=VIEWS, blind=()):
        self.rig, self.ids, self.noise, self.views, self.blind = rig, np.asarray(vertex_ids), noise, views, blind
        self.i = 0
        self.rng = np.random.default_rng(0)

    def detect(self, image, box=None):
        i, self.i = self.i, self.i + 1
        if i in self.blind:
            return None
        cam = view_camera(np.asarray(self.rig.neutral), *self.views[i])
        sx, sy = cam.project(np.asarray(self.rig.neutral)[self.ids], SIZE, SIZE)[:2]
        pts = np.stack([sx - 0.5, sy - 0.5], axis=1) + self.noise * self.rng.standard_normal((len(self.ids), 2))
        return FaceObservation(pts, "ibug68", np.zeros(4))


@pytest.fixture(scope="module")
def rig():
    return sample_rig()


@pytest.fixture(scope="module")
def ids(rig):
    return np.asarray(rig.metadata["landmarks_multipie68"])


@pytest.fixture(scope="module")
def planted(rig, ids):
    return build_surface_map(rig, Projecting(rig, ids), views=VIEWS, size=SIZE)


def test_the_planted_vertices_come_back(rig, ids, planted):
    m = planted
    assert m.layout == "ibug68" and m.fingerprint == fingerprint(rig)
    # the jaw line and the brows' outer ends sit on the silhouette in the side views: dropped
    assert m.valid.sum() >= 54 and m.valid[27:60].all()  # the nose, the eyes, the outer lips
    d = np.linalg.norm(m.points(rig) - rig.neutral[ids], axis=1)[m.valid]
    # a visible vertex comes back exactly (to the sub-pixel rounding of its projection); a few
    # are hidden in a view (an eye corner behind the eyeball, the inner lips of a closed mouth),
    # which puts them on the surface in front of them
    assert np.median(d) < 1e-3 and np.mean(d < 0.02) > 0.65 and d.max() < 0.3, np.round(d, 3)
    assert np.median(m.reprojection_px[m.valid]) < 0.05


def test_the_landmark_rig_is_the_rig_at_those_points(rig, planted):
    w = np.random.default_rng(1).uniform(0, 1, (3, rig.K))
    small = planted.landmark_rig(rig)
    np.testing.assert_allclose(evaluate(small, w), planted.points(rig, evaluate(rig, w))[:, planted.ids],
                               atol=1e-9)


def test_views_that_disagree_drop_the_landmark(rig, ids):
    # 3 px of noise per view: the views' 3D points no longer agree within 0.1% of the diagonal
    m = build_surface_map(rig, Projecting(rig, ids, noise=3.0), views=VIEWS, size=SIZE, agree=0.001)
    assert m.valid.sum() < 20


def test_too_few_views_with_a_face_is_an_error(rig, ids):
    with pytest.raises(BlendrigError, match="found the face in 1 of 3 renders"):
        build_surface_map(rig, Projecting(rig, ids, blind=(0, 1)), views=VIEWS, size=SIZE)
    with pytest.raises(BlendrigError, match="min_views must be an integer in 1..3"):
        build_surface_map(rig, Projecting(rig, ids), views=VIEWS, min_views=4)
    with pytest.raises(BlendrigError, match="size must be an integer number of pixels"):
        build_surface_map(rig, Projecting(rig, ids), size=10)


def test_a_map_checks_its_mesh(planted, make_rig):
    with pytest.raises(BlendrigError, match="belongs to another mesh"):
        planted.check(make_rig(nx=3, ny=3, K=1))
    assert isinstance(planted, SurfaceMap)
