"""What the viewer's server knows and computes: the rigs, their data for the page, the solves.

Everything here is plain Python on top of the library (no web server), so it is tested without
a browser. The page gets each rig's neutral, faces and the deltas of *all* its linear terms
(:func:`blendrig.evaluate.expanded_names`: base targets, in-betweens, combinations) as float32,
and sums them with the derived weights of :func:`blendrig.evaluate.expand_weights`, from the
knot and combination tables sent here (``static/rigmath.js``): the sum :func:`blendrig.evaluate`
computes (on a GPU three's morph targets sum them instead). The page makes the posed mesh's
normals itself, so none are sent; the neutral and the faces come first in the rig's bytes, so
a page can draw the neutral before the deltas have arrived. The drivers' table (rig.drive) goes
with the rig: the page's driven sliders follow their drivers. A glb's meshes that are not the
rig's (no targets: facecap's eyes and teeth) go beside it, still (:mod:`.props`); a glb's
base-colour textures go with its parts and those meshes, each a PNG with a coordinate per
vertex (:mod:`.textures`).
"""

from __future__ import annotations

import math
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import BlendrigError
from ..evaluate import basis, combination_knots, corrective_table, evaluate, expanded_names, inbetween_knots, n_terms
from ..rig import UNITS, Rig
from .compare import display_fit, linear_map
from .export import Exports
from .motion import live_head_or_note, motion_or_note
from .props import Props, packed, props_or_note
from .textures import PartTextures, textures_or_note

__all__ = ["Session", "ViewRig", "region_of", "warm_solver", "REGIONS"]

#: Slider groups in the order the page shows them; a name's group is the first that matches.
REGIONS = ("eyes", "brows", "jaw", "mouth", "cheeks", "nose", "tongue", "other")
_REGION_WORDS = (
    ("brows", ("brow",)),
    ("eyes", ("eye", "blink", "pupil", "lid")),
    ("cheeks", ("cheek",)),
    ("nose", ("nose", "sneer", "nostril")),
    ("tongue", ("tongue",)),
    ("jaw", ("jaw", "chin")),
    ("mouth", ("mouth", "lip", "smile", "frown", "pucker", "funnel", "dimple", "press", "stretch",
               "roll", "shrug", "kiss", "corner")),
)
#: A rig's deltas go to the page as each term's moved vertices (ids and deltas, 16 bytes each)
#: while at most this share of (term, vertex) pairs moves, else dense (12 bytes each): a face's
#: targets are local (the sample rig's move 26% of its vertices on average).
SPARSE_UP_TO = 0.6
#: A rig with more terms than this is refused before anything is sent (the page holds every
#: term's deltas in memory: 2048 terms of a 20,000-vertex face are 490 MB).
MAX_TERMS = 2048


def warm_solver() -> threading.Thread:
    """Load the drags' box-QP kernel (numba, :mod:`blendrig.solve._active_set`) in a daemon
    thread now: loaded on first use it made the first drag of a session wait 1.5–2.5 s here.
    ``blendrig view`` starts it before loading the rig, so it is done when the page opens.
    Returns the thread."""
    def run():
        from ..solve.bounded import solve_box_qp

        try:  # one frame, as a drag update solves it (the same compiled specialization)
            solve_box_qp(np.eye(2), np.ones((1, 2)), np.zeros(2), np.ones(2), w0=np.zeros((1, 2)))
        except Exception:  # noqa: BLE001 - a warm-up only: the first drag loads it then
            pass

    thread = threading.Thread(target=run, daemon=True, name="blendrig-view-warm")
    thread.start()
    return thread


def region_of(name: str) -> str:
    """The slider group of target ``name`` (one of :data:`REGIONS`)."""
    low = name.lower()
    for region, words in _REGION_WORDS:
        if any(w in low for w in words):
            return region
    return "other"


@dataclass
class ViewRig:
    """One rig shown by the viewer, with what the page needs to draw it."""

    label: str
    rig: Rig
    path: Path | None = None
    # compare rigs: their slider weights from the main rig's, w2 = bias + w @ matrix
    matrix: np.ndarray | None = None
    bias: np.ndarray | None = None
    # a captured sequence (T, V, 3) drawn on the main rig's faces instead of a rig
    frames: np.ndarray | None = None
    times: np.ndarray | None = None
    # how the page draws it beside the main rig: {"scale", "offset" (3,)} or None (as it is)
    fit: dict | None = None
    # the file's meshes that are not the rig's (a glb's eyes and teeth), drawn still (.props)
    props: Props | None = None
    # its parts' base-colour textures (a glb's), with a coordinate per vertex (.textures)
    textures: PartTextures | None = None
    # the take's node motion of it and its props, per frame (.motion), or None
    motion: object = None
    # what a live stream's head angles turn: {"pivot", "objects"} (.motion.live_head), or None
    live_head: dict | None = None
    cache: dict = field(default_factory=dict)

    def layout(self) -> tuple[dict, list[np.ndarray]]:
        """(offsets of the arrays in :meth:`mesh_bytes`, the arrays) — cached."""
        if "layout" not in self.cache:
            rig = self.rig
            B = basis(rig, np.float32)
            arrays = {"neutral": B[0], "faces": np.ascontiguousarray(rig.faces, dtype=np.uint32).ravel()}
            D = B[1:].reshape(-1, rig.V, 3)
            if self.textures is not None:
                arrays["uv"] = self.textures.uv
            moved = np.any(D != 0, axis=2)  # (terms, V): the vertices each term moves
            if moved.size and moved.mean() <= SPARSE_UP_TO:
                # each term's moved vertices and their deltas, term after term (exact: only
                # deltas that are 0 in float32 are left out)
                arrays["delta_starts"] = np.concatenate([[0], np.cumsum(moved.sum(axis=1))]).astype(np.uint32)
                arrays["delta_ids"] = np.nonzero(moved)[1].astype(np.uint32)
                arrays["delta_values"] = D[moved]
            else:
                arrays["deltas"] = D
            offsets, chunks, at = {}, [], 0
            for key, a in arrays.items():
                a = np.ascontiguousarray(a).ravel()
                offsets[key] = [at, int(a.size), "uint32" if a.dtype == np.uint32 else "float32"]
                chunks.append(a)
                at += a.nbytes
            self.cache["layout"] = (offsets, chunks)
        return self.cache["layout"]

    def mesh_bytes(self) -> bytes:
        """The rig's arrays for the page, back to back (little-endian float32/uint32)."""
        if "bytes" not in self.cache:
            self.cache["bytes"] = packed(self.layout()[1])
        return self.cache["bytes"]

    def describe(self, index: int) -> dict:
        """The rig's JSON for the page: names, groups, limits, the evaluation tables, parts."""
        rig = self.rig
        lim = rig.limits if rig.limits is not None else np.tile([0.0, 1.0], (rig.K, 1))
        lo, hi = rig.neutral.min(axis=0), rig.neutral.max(axis=0)
        knots = [{"target": int(k), "knots": kn.tolist(), "terms": t.tolist()}
                 for k, kn, t in inbetween_knots(rig)]
        combos = [{"members": [rig.index(m) for m in c.members], "product": c.method == "product"}
                  for c in rig.combinations]
        out = {
            "index": index, "label": self.label, "V": rig.V, "K": rig.K, "M": rig.M,
            "names": list(rig.names), "regions": [region_of(n) for n in rig.names],
            "terms": list(expanded_names(rig)), "limits": np.asarray(lim, float).tolist(),
            "muted": np.asarray(rig.muted, bool).tolist(),
            "default_weights": (np.zeros(rig.K) if rig.default_weights is None
                                else np.asarray(rig.default_weights, float)).tolist(),
            "inbetweens": knots, "combinations": combos, "units": rig.units,
            "parts": [{"name": p.name, "faces": [p.face_start, p.face_stop], **tex}
                      for p, tex in zip(rig.parts, self.textures.describe() if self.textures is not None
                                        else [{}] * len(rig.parts))]
            or [{"name": "mesh", "faces": [0, rig.M]}],
            "bbox": [lo.tolist(), hi.tolist()], "layout": self.layout()[0],
            "props": self.props.describe() if self.props is not None else [],
            "motion": self.motion.describe() if self.motion is not None else None,
            "live_head": self.live_head,
            "linear": not (rig.inbetweens or rig.combinations or rig.correctives or rig.skin is not None),
            # 001 §3.3 and §6.3: combinations' own in-betweens, pose correctives (rigmath.js)
            "n_inbetweens": len(rig.inbetweens),
            "combination_inbetweens": [{"combination": int(j), "knots": kn.tolist(), "terms": t.tolist()}
                                       for j, kn, t in combination_knots(rig)],
            "correctives": [{"start": int(start), "drivers": idx.tolist(), "poses": poses.tolist(),
                             "kernel": kern, "width": float(width), "affine": bool(affine),
                             "cardinal": card.tolist()}
                            for start, idx, poses, kern, width, affine, card, _ in corrective_table(rig)],
            # rig.drive's table: a driven target's slider follows these (the page applies it)
            "drivers": [{"target": rig.index(n), "bias": d.bias,
                         "linear": [[rig.index(a), c] for a, c in d.linear],
                         "products": [[rig.index(a), rig.index(b), c] for a, b, c in d.products]}
                        for n, d in rig.drivers.items()],
        }
        if rig.skin is not None:  # a hybrid rig: the page skins after the blendshapes (rigmath.js)
            out["skin"] = skin_table(rig)
        if self.fit is not None:
            out["fit"] = self.fit
        if self.frames is not None:
            out["sequence"] = {"frames": int(self.frames.shape[0])}
        elif self.matrix is not None:
            out["map"] = {"matrix": self.matrix.tolist(), "bias": self.bias.tolist()}
        return out


def skin_table(rig: Rig) -> dict:
    """The rig's driven joints for the page (rigmath.js skinPose): each joint's driving target
    (index), pivot, unit axis, knots and degrees, its parent (index, -1 for none); the vertices
    the skin moves and their weights (row-major, one per joint)."""
    sk = rig.skin
    ids = np.flatnonzero(sk.weights.any(axis=1))
    return {"joints": [{"name": j.name, "target": rig.index(j.target), "pivot": j.pivot.tolist(),
                        "axis": j.axis.tolist(), "knots": list(j.knots), "degrees": list(j.degrees),
                        "parent": -1 if j.parent is None else sk.names.index(j.parent)} for j in sk.joints],
            "vertices": ids.tolist(), "weights": sk.weights[ids].reshape(-1).tolist()}


def _check_terms(view: ViewRig) -> None:
    n = n_terms(view.rig)
    if n > MAX_TERMS:
        raise BlendrigError(f"{view.label}: {n} targets, in-betweens and combinations; the viewer "
                            f"draws at most {MAX_TERMS}")


class Session:
    """The rigs and the animation of one ``blendrig view``, shared by every open page.

    Parameters
    ----------
    rig : Rig
        The rig with the sliders.
    label : str
    path : Path, optional
        The file it came from (a glb then keeps its materials when saved back).
    animation : RigCurves, optional
        Weight curves mapped onto ``rig`` (:func:`blendrig.map_to_rig`). Their head and eye
        channels (a glb take's node motion, a capture's ``HeadYaw`` ...) move the rig and its
        file's other meshes as the timeline plays (:mod:`.motion`).
    bind : mapping, optional
        Head or eye part -> node name of the rig's file (``blendrig render --bind``).
    compare : sequence of (label, Rig or BlendrigError) or (label, Rig, path)
        Rigs drawn beside it (in its units when both rigs' are known; another mesh, or one of
        another size, scaled into its box: :func:`.compare.display_fit`); a load error is shown in
        the page instead. With the rig's file, a glb's other meshes are drawn with it.
    sequences : sequence of (label, blendrig.io.sequence.Sequence or BlendrigError)
        Captured frames of the main rig's vertices drawn beside it (paper 000 Fig. 16: captured
        against template and personalized), frame by frame with the timeline.
    save_path : Path, optional
        Where "save rig" writes (else the page downloads the file).
    live : str, optional
        The address of a live capture stream (``blendrig capture --stream PORT``:
        ``http://127.0.0.1:PORT/stream``); the server relays its frames to the pages
        (:mod:`.live`), which play them through the timeline; the frames so far are kept in
        ``take`` (:class:`.live.LiveTake`) for a page that opens mid-take.
    """

    def __init__(self, rig: Rig, label: str = "rig", *, path: Path | None = None, animation=None,
                 compare=(), sequences=(), save_path: Path | None = None, live: str | None = None,
                 bind=None):
        if not isinstance(rig, Rig):
            raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
        self.main = ViewRig(label, rig, path)
        _check_terms(self.main)
        self.errors: list[str] = []
        self.main.props = props_or_note(path, rig, label, self.errors)  # eyes, teeth: drawn still
        self.main.textures = textures_or_note(path, rig, label, self.errors)
        self.animation = animation
        channels = getattr(animation, "channels", None) or None
        if channels:  # a take's head and eye motion: the rig and its other meshes move
            self.main.motion = motion_or_note(path, rig, self.main.props, channels, label, self.errors, bind)
        self.save_path = save_path
        if live is not None:
            from .live import check_url

            live = check_url(live)
            self.main.live_head = live_head_or_note(path, rig, self.main.props, label, self.errors, bind)
        self.live = live
        self.take = None
        if live is not None:
            from .live import LiveTake

            self.take = LiveTake()
        self.version = 0
        self.lock = threading.Lock()  # the rig changes (new target) while pages read it
        self.compares: list[ViewRig] = []
        for name, item, *where in compare:
            if isinstance(item, Exception):
                self.errors.append(f"{name}: {item}")
                continue
            if item.units != rig.units and item.units in UNITS and rig.units in UNITS:
                item = item.in_units(rig.units)  # a glb in metres beside a face in cm
            source = where[0] if where else None
            view = ViewRig(name, item, fit=display_fit(rig, item),
                           props=props_or_note(source, item, name, self.errors),
                           textures=textures_or_note(source, item, name, self.errors))
            if channels:  # the same take moves its head and eyes too (its own file's nodes)
                view.motion = motion_or_note(source, item, view.props, channels, name, self.errors, bind,
                                             strict=False)
            if live is not None:
                view.live_head = live_head_or_note(source, item, view.props, name, self.errors, bind, strict=False)
            if view.fit is not None and item.V == rig.V:  # the same mesh, another size
                self.errors.append(f"{name}: {1 / view.fit['scale']:.3g} times the size of {label}, drawn "
                                   "scaled to it; its heat map compares the coordinates as they are "
                                   "(give both rigs' units to have them converted)")
            try:
                _check_terms(view)
                view.matrix, view.bias = linear_map(rig, item)
            except BlendrigError as exc:
                self.errors.append(f"{name}: {exc}")
                continue
            self.compares.append(view)
        for name, item in sequences:
            if not isinstance(item, Exception) and item.V != rig.V:
                item = BlendrigError(f"{item.V} vertices per frame; {label} has {rig.V}")
            if isinstance(item, Exception):
                self.errors.append(f"{name}: {item}")
                continue
            first = np.nan_to_num(item.frames[0])  # what the capture missed is drawn at 0
            shape = Rig(first, np.zeros((0, rig.V, 3)), (), rig.faces, parts=rig.parts)
            times = item.times if item.times is not None else np.arange(item.T) / 30.0
            self.compares.append(ViewRig(name, shape, frames=item.frames, times=np.asarray(times, float),
                                         matrix=np.zeros((rig.K, 0)), bias=np.zeros(0)))
        self._linear: Rig | None = None
        self.exports = Exports()

    # ------------------------------------------------------------------ reading
    def prepare(self) -> "Session":
        """Build every rig's data for the page now, so that the first page load does not wait
        for it."""
        for view in self.rigs:
            view.mesh_bytes()
            if view.props is not None:
                view.props.data()
        self.describe()  # its first call imports and derives what the later ones reuse
        return self

    @property
    def rigs(self) -> list[ViewRig]:
        return [self.main] + self.compares

    def view(self, index: int) -> ViewRig:
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(self.rigs):
            raise BlendrigError(f"rig must be an index 0..{len(self.rigs) - 1}; got {index!r}")
        return self.rigs[index]

    def describe(self) -> dict:
        """The page's session JSON: every rig, the animation's shape, load errors."""
        from ..solve.manipulate import default_l2

        anim, t = None, None
        if self.animation is not None:
            t = np.asarray(self.animation.times, float)
        else:  # no curves: the timeline steps through the first captured sequence's frames
            t = next((v.times for v in self.compares if v.frames is not None), None)
        if t is not None:
            anim = {"frames": int(t.size), "times": t.tolist(), "weights": self.animation is not None,
                    "fps": float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 and t[-1] > t[0] else 30.0}
        return {"version": self.version, "rigs": [v.describe(i) for i, v in enumerate(self.rigs)],
                "animation": anim, "errors": list(self.errors),
                "default_l2": default_l2(self.linear_rig()), "can_save": self.save_path is not None,
                "live": self.live,
                "prior": None if getattr(self, "prior", None) is None else self.prior.source}

    def animation_bytes(self) -> bytes:
        """The animation's slider weights (T, K) as little-endian float32, in the main rig's
        target order (targets added in this session read 0)."""
        if self.animation is None:
            raise BlendrigError("this session has no animation (give --animation)")
        names = list(self.animation.names)
        rig = self.main.rig
        W = np.zeros((len(self.animation.times), rig.K), "<f4")
        for j, n in enumerate(rig.names):
            if n in names:
                W[:, j] = self.animation.weights[:, names.index(n)]
        return W.tobytes()

    def motion_bytes(self, index: int) -> bytes:
        """Rig ``index``'s node motion in the take (:meth:`.motion.Motion.data`): per frame a
        matrix per moving mesh."""
        view = self.view(index)
        if view.motion is None:
            raise BlendrigError(f"rig {index} ({view.label}): the animation moves none of its nodes "
                                "(no head or eye motion)")
        return view.motion.data()

    def linear_rig(self) -> Rig:
        """The main rig without in-betweens and combinations: what :class:`Manipulator` solves
        over (the page still shows the full evaluation)."""
        rig = self.main.rig
        if self._linear is None or self._linear.K != rig.K:
            self._linear = rig if not (rig.inbetweens or rig.combinations or rig.correctives) else \
                rig.replace(inbetweens=(), combinations=(), correctives=())
        return self._linear

    def weights(self, values, what: str = "weights") -> np.ndarray:
        """``values`` checked as the main rig's (K,) finite slider weights."""
        return finite_vector(values, self.main.rig.K, what)

    # ------------------------------------------------------------------ computing
    def frame(self, index: int, frame) -> np.ndarray:
        """Frame ``frame`` of captured sequence ``index`` (V, 3) float32 (a frame index past the
        end shows the last frame: the timeline may be longer than the capture)."""
        view = self.view(index)
        if view.frames is None:
            raise BlendrigError(f"rig {index} ({view.label}) is a rig, not a captured sequence")
        if type(frame) is not int or frame < 0:
            raise BlendrigError(f"frame must be an integer >= 0; got {frame!r}")
        return np.nan_to_num(view.frames[min(frame, view.frames.shape[0] - 1)]).astype(np.float32)

    def heat(self, index: int, weights, frame=None) -> np.ndarray:
        """Per-vertex distance (V,) float32 between the main rig at slider ``weights`` and
        compare rig ``index`` at the same weights (mapped as the page maps them), or frame
        ``frame`` of a captured sequence."""
        view = self.view(index)
        if index == 0:
            raise BlendrigError("rig must name a compare rig (1 or more) for a heat map")
        w = self.weights(weights)
        if view.frames is not None:
            return np.linalg.norm(evaluate(self.main.rig, w) - self.frame(index, frame), axis=1).astype(np.float32)
        if view.rig.V != self.main.rig.V:
            raise BlendrigError(f"{view.label} has {view.rig.V} vertices and {self.main.label} "
                                f"{self.main.rig.V}: a per-vertex error needs the same vertices")
        a = evaluate(self.main.rig, w)
        b = evaluate(view.rig, view.bias + w @ view.matrix)
        return np.linalg.norm(a - b, axis=1).astype(np.float32)

    def add_target(self, name, weights) -> str:
        """Add target ``name``: the current mix (evaluated with in-betweens and combinations)
        as one new shape of the main rig. Returns the name."""
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.\-]{1,64}", name):
            raise BlendrigError("name must be 1 to 64 letters, digits, '_', '.' or '-'; "
                                f"got {name!r}")
        w = self.weights(weights)
        with self.lock:
            rig = self.main.rig
            if name in rig.names:
                raise BlendrigError(f"the rig already has a target named {name!r}")
            if rig.K + len(rig.inbetweens) + len(rig.combinations) + 1 > MAX_TERMS:
                raise BlendrigError(f"the rig already has {MAX_TERMS} shapes, the most the viewer draws")
            delta = evaluate(rig, w) - rig.neutral
            if not np.isfinite(delta).all():  # never kept: every later save and export would fail
                raise BlendrigError("the mix gives a shape that is not finite; not added")
            self.main = ViewRig(self.main.label, rig.with_target(name, delta), self.main.path, props=self.main.props,
                                textures=self.main.textures)
            for view in self.compares:  # the new slider drives nothing in the other rigs
                view.matrix = np.vstack([view.matrix, np.zeros((1, view.rig.K))])
            self.version += 1
        return name

    def write(self, kind: str, fmt: str, frames=None, fps: float = 30.0) -> tuple[str, bytes]:
        """A file for the page to download, written by the library's writers: ``kind`` "pose"
        (frames: one (K,) pose), "session" (frames (T, K), played at ``fps``) or "rig" (the
        rig, with any targets added here); ``fmt`` "glb" or "csv". Returns (file name, bytes)."""
        from ..animation import Animation
        from ..validate import check_choice

        check_choice(kind, "what", ("pose", "session", "rig"))
        check_choice(fmt, "format", ("glb", "csv") if kind != "rig" else ("glb", "npz"))
        rig = self.main.rig
        anim = None
        if kind != "rig":
            if not isinstance(frames, list) or not frames:
                raise BlendrigError(f"frames must be a list of poses of {rig.K} weights; got "
                                    f"{type(frames).__name__ if not isinstance(frames, list) else 'none'}")
            if kind == "pose" and len(frames) != 1:
                raise BlendrigError(f"a pose export takes one pose of {rig.K} weights; got {len(frames)}")
            W = np.stack([self.weights(row, f"frames[{i}]") for i, row in enumerate(frames)])
            if not (isinstance(fps, (int, float)) and not isinstance(fps, bool) and 0 < fps <= 1000):
                raise BlendrigError(f"fps must be a number in (0, 1000]; got {fps!r}")
            anim = Animation(np.arange(len(W)) / float(fps), W, rig.names)
        # glb: the rig's own glb kept, then edited (.export: 1.3 s, not 6, on ICT-FaceKit)
        return f"{kind}.{fmt}", self.exports.write(rig, kind, fmt, anim, self.main.path)

    def save(self) -> Path:
        """Write the main rig (with the targets added here) to the ``--save`` path."""
        from ..io import save

        if self.save_path is None:
            raise BlendrigError("no --save path was given: download the rig from the page instead")
        src = self.main.path
        keep = src if src is not None and src.suffix.lower() in (".glb", ".gltf") \
            and self.save_path.suffix.lower() in (".glb", ".gltf") else None
        return save(self.main.rig, self.save_path, **({"source": keep} if keep else {}))


#: The largest slider weight a page may send (a rig's sliders run 0..1; far beyond is a typo or
#: an attack, and 1e308 overflows the pose).
MAX_WEIGHT = 1e3


def finite_vector(values, n: int, what: str) -> np.ndarray:
    """``values`` as a (n,) float64 array of finite numbers, or a BlendrigError naming ``what``."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if not isinstance(values, (list, tuple, np.ndarray)):
        raise BlendrigError(f"{what} must be a list of {n} numbers; got {type(values).__name__}")
    if len(values) != n:
        raise BlendrigError(f"{what} must be a list of {n} numbers; got {len(values)}")
    if not all(type(v) in (int, float) for v in values):
        raise BlendrigError(f"{what} must be a list of {n} numbers; got a non-number in it")
    # the range first, on the Python numbers: 10**400 is an int no float64 holds, and a weight
    # of 1e308 is finite but overflows every pose (and every later save or export) it enters
    if not all(-MAX_WEIGHT <= v <= MAX_WEIGHT for v in values):
        if any(math.isnan(v) for v in values if type(v) is float):
            raise BlendrigError(f"{what} must be finite numbers; got NaN or infinity")
        bad = next(v for v in values if not -MAX_WEIGHT <= v <= MAX_WEIGHT)
        raise BlendrigError(f"{what} must be numbers in [-{MAX_WEIGHT:g}, {MAX_WEIGHT:g}]; got "
                            f"{str(bad)[:40]}")
    a = np.asarray(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise BlendrigError(f"{what} must be finite numbers; got NaN or infinity")
    return a
