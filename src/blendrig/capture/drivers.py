"""Ways from a frame's landmarks to the rig's weights (``--driver``).

* :class:`ArkitDriver` (``arkit``) — MediaPipe's 52 scores, matched to the rig's targets by name
  (:func:`blendrig.names.map_names`; targets with a driver are set by it, as
  :func:`blendrig.map_to_rig` does); the head from MediaPipe's transformation matrix.
* :class:`FitDriver` (``fit``) — rig-agnostic: the rig itself fitted to the 2D landmarks with
  :func:`blendrig.solve.solve_landmarks` (weights + head pose through a pinhole camera, or weak
  perspective) through a landmark → surface map (:mod:`.surface_map`), warm-started from the
  frame before; its L2 term pulls toward MediaPipe's scores mapped by name where the rig has
  such names (the geometry corrects them), toward the neutral otherwise.
* :class:`EmotionDriver` (``emotion``) — paper 004: a per-user Gaussian mixture over the
  similarity-normalized 68 landmarks (:mod:`blendrig.capture.emotion`) gives the weights of six
  expression targets (:func:`blendrig.capture.emotion.expression_rig` adds them when the rig
  lacks them, from the subject's own shapes when the model has them): by default the mix of
  the six shapes closest to the frame (they blend), with ``paper=True`` the posteriors, as the
  paper has it (they switch; see :mod:`blendrig.capture.paper`).

Every driver has ``rig`` (the rig its weights are for), ``step(observation, image_size) ->
(weights (K,), head Similarity or None)`` and ``reset()`` (the face was lost).
"""

from __future__ import annotations

import numpy as np

from ..errors import BlendrigError
from ..rig import Rig
from ..transform import Similarity

__all__ = ["ArkitDriver", "FitDriver", "EmotionDriver", "make_driver", "DRIVERS", "FLIP"]

DRIVERS = ("arkit", "fit", "emotion")
# camera axes (x right, y down, z forward) -> the rig's (x right, y up, z toward the viewer):
# a face looking into the camera has head rotation identity in the rig's frame
FLIP = np.diag([1.0, -1.0, -1.0])


def _check_rig(rig) -> Rig:
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    return rig


def spread_points(points, n: int | None) -> np.ndarray:
    """Indices of ``n`` of the (L, 3) ``points`` spread evenly (farthest point sampling from the
    first; all of them, in order, when ``n`` is None or >= L)."""
    P = np.asarray(points, np.float64)
    if n is None or n >= len(P):
        return np.arange(len(P))
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 8:
        raise BlendrigError(f"max_points must be an integer >= 8 or None; got {n!r}")
    chosen = [0]
    d = np.linalg.norm(P - P[0], axis=1)
    for _ in range(n - 1):
        j = int(np.argmax(d))
        chosen.append(j)
        d = np.minimum(d, np.linalg.norm(P - P[j], axis=1))
    return np.sort(np.asarray(chosen))


class ArkitDriver:
    """MediaPipe's scores on the rig by name.

    Raises
    ------
    BlendrigError
        None of MediaPipe's 52 names matches a target of the rig.
    """

    name = "arkit"

    def __init__(self, rig: Rig):
        from ..names import map_names
        from .landmarks import BLENDSHAPE_NAMES

        self.rig = _check_rig(rig)
        self.mapping = map_names(BLENDSHAPE_NAMES, rig.names)
        if len(self.mapping.unmatched_source) == len(BLENDSHAPE_NAMES):
            raise BlendrigError(f"the arkit driver found none of MediaPipe's 52 ARKit names among the rig's "
                                f"{rig.K} targets ({', '.join(rig.names[:4])}...); use --driver fit")
        self._matrix = self.mapping.matrix()
        unmatched = set(self.mapping.unmatched_target)
        self._driven = tuple(n for n in rig.names if n in unmatched and n in rig.drivers)
        self._lo, self._hi = (np.ascontiguousarray(rig.limits[:, i], np.float64) for i in (0, 1))

    def weights(self, obs) -> np.ndarray:
        """The rig's weights (K,) from the observation's scores, inside the rig's limits."""
        if obs.scores is None:
            raise BlendrigError(f"the arkit driver needs MediaPipe's scores; the {obs.layout} landmarker "
                                "gives none (use --driver fit or emotion)")
        sc = obs.scores
        w = self._matrix @ np.where(np.isfinite(sc), sc, 0.0)
        if self._driven:
            w = self.rig.drive(w[None], only=self._driven)[0]
        return np.clip(w, self._lo, self._hi)

    def step(self, obs, image_size=None):
        w = self.weights(obs)
        head = None
        if obs.head_matrix is not None:
            M = obs.head_matrix
            # MediaPipe's metric camera looks down -z with y up: the rig's own axes
            head = Similarity(M[:3, :3], M[:3, 3], 1.0)
        return w, head

    def reset(self) -> None:
        pass


class FitDriver:
    """The rig fitted to the landmarks through a surface map, one frame at a time.

    Parameters
    ----------
    rig : Rig
        A linear rig (in-betweens and combinations are left out of the fit).
    surface_map : SurfaceMap
        Of ``rig``'s mesh and the landmarker's layout.
    camera : Intrinsics or (fx, fy, cx, cy), optional
        The pinhole camera in pixels; default weak perspective (no camera needed).
    l2 : float, optional
        Weight of ``|w − prior|²`` in pixels² per weight² (see
        :func:`blendrig.solve.solve_landmarks`); default 300 with the scores' prior, 10 without.
    prior : "scores" or None
        ``"scores"``: the L2 term pulls toward the landmarker's own scores mapped onto the rig
        by name (MediaPipe's 52, as the ``arkit`` driver maps them; targets without a matching
        name toward 0), so the fit keeps what the scores know and corrects it where the
        landmarks disagree. None (or a landmarker without scores, or a rig none of whose names
        match): toward the neutral, geometry alone.
    max_points : int or None
        Fit this many of the mapped landmarks at most, spread evenly over the face (farthest
        point sampling): the cost per frame grows with their number, the accuracy little.
    max_iter, tol : int, float
        Levenberg–Marquardt iterations per frame at most; stop when a step gains less than
        ``tol`` of the cost (warm-started frames need a few).
    """

    name = "fit"

    def __init__(self, rig: Rig, surface_map, *, camera=None, l2: float | None = None,
                 prior: str | None = "scores", max_iter: int = 5, tol: float = 1e-5,
                 max_points: int | None = 80):
        from .surface_map import SurfaceMap

        self.rig = _check_rig(rig)
        if not isinstance(surface_map, SurfaceMap):
            raise BlendrigError(f"surface_map must be a SurfaceMap; got {type(surface_map).__name__}")
        surface_map.check(rig)
        if len(surface_map.ids) < 8:
            raise BlendrigError(f"the landmark map places only {len(surface_map.ids)} landmarks on the rig; "
                                "the fit needs at least 8")
        self.map = surface_map
        lrig = surface_map.landmark_rig(rig)
        keep = spread_points(lrig.neutral, max_points)
        self.lrig = lrig.subset(keep) if len(keep) < lrig.V else lrig
        self.ids = surface_map.ids[keep]
        self._local = np.arange(len(self.ids))
        self.camera = camera
        if prior not in ("scores", None):
            raise BlendrigError(f"prior must be 'scores' or None; got {prior!r}")
        self._prior = None
        if prior == "scores":
            try:
                self._prior = ArkitDriver(rig)
            except BlendrigError:  # no ARKit-style names: the geometry alone
                self._prior = None
        self.l2 = float(l2) if l2 is not None else (300.0 if self._prior is not None else 10.0)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        from ..solve.landmarks import FrameFitter

        # set up once: the rig's landmark basis, bounds and camera; each frame is one fit
        self._fitter = FrameFitter(self.lrig, self._local, camera=camera, weak_perspective=camera is None,
                                   l2=self.l2, max_iter=self.max_iter, tol=self.tol)
        self._zeros = np.zeros(rig.K)
        self._state = None

    def step(self, obs, image_size=None):
        if obs.layout != self.map.layout:
            raise BlendrigError(f"the landmark map is for {self.map.layout} points; the landmarker gives "
                                f"{obs.layout}")
        pts = obs.points[self.ids]
        prior = self._zeros
        if self._prior is not None and obs.scores is not None:
            prior = self._prior.weights(obs)
        got = self._fitter.fit(pts, prior, self._state)
        if got is None or not np.isfinite(got[0][0]).all():
            self._state = None
            return None, None
        self._state = got[0]
        w, R, t, s = got[0]
        # the head in the rig's frame: the camera's axes flipped back to y up, z toward the viewer
        return w.copy(), Similarity(FLIP @ R, FLIP @ t, 1.0 if self.camera is not None else float(s))

    def reset(self) -> None:
        self._state = None

    def warm_up(self) -> None:
        """Fit one made-up frame (the map's landmarks on the neutral, seen from the front) so
        the first real frame does not pay for compiling the fit's kernels (seconds: a live take
        would drop every frame meanwhile); the driver's state is left as it was."""
        P = np.asarray(self.lrig.neutral, np.float64)
        span = float(np.ptp(P[:, :2], axis=0).max()) or 1.0
        pts = np.stack([320 + 200 * P[:, 0] / span, 240 - 200 * P[:, 1] / span], axis=1)
        state = self._state
        try:
            self._fitter.fit(pts, self._zeros, None)
        except Exception:  # noqa: BLE001 - a warm-up that fails only means no warm-up
            pass
        self._state = state


class EmotionDriver:
    """Paper 004: the expression weights of a per-user mixture on the rig's expression targets.

    Parameters
    ----------
    rig : Rig
        Expression targets are added where missing (:func:`~blendrig.capture.emotion.expression_rig`).
    model : EmotionModel
        A trained mixture (``blendrig capture train``).
    weights : "mixture" or "posterior"
        ``"mixture"`` (default): the convex mix of the model's six expression shapes closest to
        the frame (:meth:`~blendrig.capture.emotion.EmotionModel.mixture`): a face halfway
        between two expressions gets about half of each. ``"posterior"``: the paper's
        Pr(i | x, lambda) (eq. 1), all-or-nothing in 136 dimensions.
    shapes : "subject" or "recipe", optional
        The expression targets the weights drive: the subject's own (``model.recipes``, fitted by
        ``capture train``; the paper's sec. 3.1) or :data:`~blendrig.capture.emotion.RECIPES`.
        Default: the subject's when the model has them.
    paper : bool
        The paper as written: ``weights="posterior"`` and the subject's shapes (refused with
        ``weights="mixture"``).
    """

    name = "emotion"

    def __init__(self, rig: Rig, model, *, weights: str | None = None, shapes: str | None = None,
                 paper: bool = False):
        from ..validate import check_choice
        from .emotion import WEIGHT_METHODS, expression_rig  # loaded when this driver is used

        _check_rig(rig)
        if not callable(getattr(model, "posteriors", None)):
            raise BlendrigError(f"model must be an EmotionModel; got {type(model).__name__}")
        if not isinstance(paper, bool):
            raise BlendrigError(f"paper must be True or False; got {paper!r}")
        if paper and weights not in (None, "posterior"):
            raise BlendrigError(f"paper=True takes the posteriors as the weights (eq. 1); got weights={weights!r}")
        weights = weights or ("posterior" if paper else "mixture")
        check_choice(weights, "weights", WEIGHT_METHODS)
        recipes = getattr(model, "recipes", None)
        shapes = shapes or ("subject" if recipes else "recipe")
        check_choice(shapes, "shapes", ("subject", "recipe"))
        if shapes == "subject" and not recipes:
            raise BlendrigError("shapes='subject' needs a model with the subject's expression shapes "
                                "(train it with `blendrig capture train`, which fits them)")
        self.model = model
        self.weights, self.shapes, self.paper = weights, shapes, paper
        self.rig = expression_rig(rig, recipes=recipes if shapes == "subject" else None)
        index = {n: i for i, n in enumerate(self.rig.names)}
        self._cols = [(j, index[lab]) for j, lab in enumerate(model.labels) if lab in index]
        if not self._cols:
            raise BlendrigError(f"none of the model's expressions ({', '.join(model.labels)}) is a target "
                                f"of the rig ({', '.join(self.rig.names[:4])}...)")

    def expression_weights(self, lm68) -> np.ndarray:
        """(T, M) the model's weights of frames' 68 points, by this driver's ``weights``."""
        if self.weights == "posterior":
            return np.asarray(self.model.posteriors(lm68), np.float64)
        return np.asarray(self.model.mixture(lm68), np.float64)

    def step(self, obs, image_size=None):
        from .layout68 import from_mediapipe

        lm = obs.points if obs.layout == "ibug68" else from_mediapipe(obs.points)
        post = self.expression_weights(np.asarray(lm, np.float64)[None])[0]
        w = np.zeros(self.rig.K)
        for j, k in self._cols:
            w[k] = post[j]
        return w, None

    def reset(self) -> None:
        pass


def make_driver(name: str, rig: Rig, *, surface_map=None, camera=None, model=None, l2: float | None = None,
                prior: str | None = "scores", paper: bool = False):
    """The driver ``name`` ("arkit", "fit" or "emotion") for ``rig``; ``paper=True``: paper 004's
    emotion driver as written (:class:`EmotionDriver`; the other drivers are not the paper's)."""
    from ..validate import check_choice

    check_choice(name, "driver", DRIVERS)
    if paper and name != "emotion":
        raise BlendrigError(f"paper=True is paper 004's emotion driver; got driver {name!r}")
    if name == "arkit":
        return ArkitDriver(rig)
    if name == "fit":
        if surface_map is None:
            raise BlendrigError("the fit driver needs a surface_map (blendrig capture map RIG)")
        return FitDriver(rig, surface_map, camera=camera, l2=l2, prior=prior)
    if model is None:
        raise BlendrigError("the emotion driver needs a trained model (blendrig capture train ... -o MODEL.npz)")
    return EmotionDriver(rig, model, paper=paper)
