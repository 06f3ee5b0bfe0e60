"""Broken capture frames: detect them, and keep the frames that show a real expression.

A capture glitch (the tracker losing the face, a restart, a frame from elsewhere in the take, a
flattened reconstruction) gives a frame far from every rig face: its residual after a fit is
large. But a large residual can also be a shape the rig lacks (paper 000 §3.2: "the lack of a
blendshape"), which is exactly what augmentation has to find. Two things tell them apart:

1. **The judge must not have seen the candidates.** A least-squares fit bends toward every
   frame it is given: with a glitch in the fit, the frames around it get residuals pointing
   along the glitch, and the glitch looks like a shape that recurs. So the residuals are those
   of a fit *without any candidate frame* (:func:`blendrig.personalize.regression.personalize`
   refits without them, and repeats until the candidate set settles). Of the options (deleted
   residuals from the hat matrix of ``[1 | W]``, a robust fit, a refit without the candidates)
   the refit is the one whose judge has seen none of the candidates at once, and it costs one
   subtraction of their normal sums.
2. **A face moves smoothly, a glitch jumps.** A capture session is a take at video rate. A real
   expression — the missing shape included — rises and falls over several frames, so a frame's
   residual continues its neighbours' trajectory: the linear extrapolation from the two frames
   before it, ``p = 2 r_{j−1} − r_{j−2}``, lands close, and so does the one from the two
   after it. The *surprise* ``|r_j − p| / max(|r_j|, |p|)`` (in [0, 2]) is about 1 for a
   glitch: noise, another moment of the take and a flattened face are all far from any
   extrapolation, even inside a burst, where a swapped frame shares part of its neighbours'
   direction. A glitch beside a real frame spoils that frame's extrapolation from the glitch's
   side (a real segment next to a glitch would look surprising there and, were its other end a
   fast real change, be called broken: seen on the facecap head driven by the Live Link take),
   so each side offers the lines through any two of its three nearest frames (``r_{j−1},
   r_{j−2}``; ``r_{j−1}, r_{j−3}``; ``r_{j−2}, r_{j−3}``) and the closest counts; for a glitch
   they all come from real frames. Measured on the matrix's planted sessions (both templates,
   every kind and placement): glitches surprise at least 0.986 from both sides, every kept
   segment at most 0.72 from one side. The surprise is relative to the residual itself, so a
   glitch on a large smooth residual (a shape the fit lacks, strongly active, on frames held out
   of the fit) surprises less: on the facecap head with the last 30% of the Live Link take held
   out, a noise glitch 2.2 times the residual there surprised 0.89. Such a frame still breaks the
   trajectory when it surprises more than ``SPIKE`` and each of the ``CALM`` frames on that side
   continues its own trajectory ``SPIKE_RATIO`` times more closely (there: 0.06); a real change
   is rarely a lone spike on a calm stretch (a burst's edge rises over several frames, each as
   surprising as the last), and ``SPIKE`` (0.75) sits above the real frame of that take that
   0.5 excluded (0.65, at a jaw opening 0.2 of its range in one frame). So the candidate frames are cut
   into *segments* wherever a frame surprises its predecessors or they surprise it from the
   other side; a segment of at most ``max_run`` frames that surprises from both sides (the
   take's end counts as a surprise) is broken, any other is kept. A glitch inside a burst is a
   segment of its own; a run of three glitches is one segment (consecutive swapped or
   flattened frames continue each other); a burst enters and leaves smoothly.

For frames that are not a take (unordered scans), ``temporal=False`` falls back to the
recurrence test: a candidate is kept when at least ``min_support`` high-error frames more than
``gap`` frames away have residuals with ``|cos| >= cos_min`` to its own.

Candidates are the frames whose MSE is an outlier: above ``median + z · 1.4826 · MAD`` of all
frames' MSEs and above ``ratio × median``.

The paper's own rule (its capture restarted every 300 frames: drop frames at multiples of
300 ± 5) is :func:`paper_rule`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import BlendrigError

__all__ = ["BrokenFramesResult", "detect_broken", "paper_rule", "candidates"]

# Surprise (see the module text) above which a frame does not continue its neighbours.
JUMP = 0.92
# Longest run of consecutive frames a glitch may span (the paper's restarts: 300 ± 5 frames).
MAX_RUN = 11
# Frames on each side through two of which a frame's trajectory is extrapolated (three: one
# glitch beside a frame still leaves it a clean pair).
SIDE = 3
# A frame that surprises more than SPIKE (but under JUMP) still breaks the trajectory when each of
# the CALM frames before it (or after it) continues its own SPIKE_RATIO times more closely.
SPIKE = 0.75
SPIKE_RATIO = 4.0
CALM = 2


@dataclass(frozen=True)
class BrokenFramesResult:
    """What the detection saw.

    Attributes
    ----------
    broken : (n,) int          frames excluded as broken
    kept : (m,) int            high-error frames kept (they move smoothly with their neighbours,
                               or their residual recurs)
    support : dict             frame -> the evidence: with ``temporal``, the surprise of its
                               segment's first frame from the frames before it and of its last
                               frame from the frames after it ``(in, out)``; else the number of
                               distant frames sharing its residual's direction
    threshold : float          the MSE above which a frame was a candidate
    """

    broken: np.ndarray
    kept: np.ndarray
    support: dict = field(default_factory=dict)
    threshold: float = float("nan")


def paper_rule(T: int, period: int = 300, window: int = 5) -> np.ndarray:
    """Frames within ``window`` of a multiple of ``period`` (paper 000 §4.2.2), frame 0 included."""
    if period < 1 or window < 0:
        raise BlendrigError(f"period must be >= 1 and window >= 0; got {period}, {window}")
    j = np.arange(T)
    r = j % period
    return np.flatnonzero(np.minimum(r, period - r) <= window)


def candidates(mse: np.ndarray, usable: np.ndarray, z: float = 10.0,
               ratio: float = 4.0) -> tuple[np.ndarray, float]:
    """Outlier frames by a robust threshold on the per-frame MSE: (frames, threshold)."""
    mse = np.asarray(mse, np.float64)
    usable = np.asarray(usable, bool) & np.isfinite(mse)
    e = mse[usable]
    if e.size == 0:
        return np.zeros(0, np.int64), float("nan")
    med = float(np.median(e))
    mad = float(np.median(np.abs(e - med))) * 1.4826
    thr = max(med + z * mad, ratio * med)
    return np.flatnonzero(usable & (mse > thr)), thr


def detect_broken(
    mse: np.ndarray,
    residual_of,
    usable: np.ndarray | None = None,
    *,
    z: float = 10.0,
    ratio: float = 4.0,
    temporal: bool = True,
    jump: float = JUMP,
    max_run: int = MAX_RUN,
    cos_min: float = 0.5,
    min_support: int = 3,
    gap: int = 10,
    pool: int = 400,
) -> BrokenFramesResult:
    """Split the high-error frames into broken ones and ones that show a real expression.

    Parameters
    ----------
    mse : (T,) per-frame MSE of a fit that has not seen the candidates (see the module text)
    residual_of : callable
        ``residual_of(idx) -> (len(idx), 3V)`` residuals of those frames under that fit (the
        caller computes them chunk by chunk; only candidates and their neighbours, or the
        ``pool`` worst frames, are asked for).
    usable : (T,) bool, optional
        Frames that may be judged (default all).
    z, ratio : float
        The outlier threshold (see the module text).
    temporal : bool
        The frames are a take in time order (the jump test); False: unordered frames (the
        recurrence test with ``cos_min``, ``min_support``, ``gap``, ``pool``).
    jump : float in (0, 2)
        The surprise above which a frame does not continue its neighbours' trajectory.
    max_run : int
        Longest segment that can be a glitch.
    """
    mse = np.asarray(mse, np.float64)
    T = mse.shape[0]
    usable = np.ones(T, bool) if usable is None else np.asarray(usable, bool)
    if usable.shape != (T,):
        raise BlendrigError(f"usable must have shape ({T},); got {usable.shape}")
    if not 0 < float(jump) < 2:
        raise BlendrigError(f"jump must be in (0, 2); got {jump}")
    if int(max_run) != max_run or max_run < 1:
        raise BlendrigError(f"max_run must be a positive integer; got {max_run!r}")
    usable = usable & np.isfinite(mse)
    cand, thr = candidates(mse, usable, z, ratio)
    if cand.size == 0:
        return BrokenFramesResult(np.zeros(0, np.int64), np.zeros(0, np.int64), {}, thr)
    if temporal:
        return _by_jumps(cand, thr, residual_of, T, float(jump), int(max_run))
    return _by_recurrence(mse, cand, thr, residual_of, usable, z, ratio, cos_min, min_support, gap, pool)


def _by_jumps(cand: np.ndarray, thr: float, residual_of, T: int, jump: float, max_run: int) -> BrokenFramesResult:
    """The segment test of the module text."""
    is_cand = np.zeros(T, bool)
    is_cand[cand] = True
    # the candidates and the SIDE + CALM frames on each side of them
    reach = SIDE + CALM
    look = np.unique(np.concatenate([cand + k for k in range(-reach, reach + 1)]))
    look = look[(look >= 0) & (look < T)]
    R = np.asarray(residual_of(look), np.float64)
    pos = {int(f): i for i, f in enumerate(look)}

    def surprise(f: int, side: int) -> float:
        """How far r_f lies from the closest line through two of the ``SIDE`` nearest frames
        on ``side`` (-1: before, +1: after; with one frame left before the take's end, that
        frame itself); 2 (the most) beyond the take's ends."""
        near = [f + k * side for k in range(1, SIDE + 1) if 0 <= f + k * side < T]
        if not near:
            return 2.0
        r = R[pos[f]]
        nr = float(np.linalg.norm(r))
        preds = [R[pos[near[0]]]] if len(near) == 1 else []
        for i, a in enumerate(near):
            for b in near[i + 1:]:
                # the line through frames a and b (distances da < db from f), evaluated at f
                da, db = abs(a - f), abs(b - f)
                preds.append(R[pos[a]] + (R[pos[a]] - R[pos[b]]) * (da / (db - da)))
        return min(float(np.linalg.norm(r - p) / max(nr, float(np.linalg.norm(p)), 1e-300)) for p in preds)

    def jumps(f: int, side: int) -> bool:
        """r_f breaks the trajectory on ``side``: it surprises more than ``jump``, or more than
        SPIKE while the CALM frames on that side follow their own trajectory SPIKE_RATIO times
        more closely (a glitch on a large smooth residual, see the module text)."""
        s = surprise(f, side)
        if s > jump:
            return True
        if s <= SPIKE:
            return False
        calm = [surprise(f + k * side, side) for k in range(1, CALM + 1)
                if all(0 <= f + j * side < T and (f + j * side) in pos for j in range(k, k + SIDE + 1))]
        return len(calm) == CALM and s > SPIKE_RATIO * max(calm)

    broken, kept, support = [], [], {}
    run_starts = np.flatnonzero(np.diff(np.concatenate([[0], is_cand.astype(np.int8)])) == 1)
    for s in run_starts:
        e = s
        while e + 1 < T and is_cand[e + 1]:
            e += 1
        seg = [int(s)]
        for f in range(int(s) + 1, int(e) + 1):
            if jumps(f, -1) or jumps(f - 1, +1):  # the take breaks here
                _judge(seg, surprise, jumps, max_run, broken, kept, support)
                seg = []
            seg.append(f)
        _judge(seg, surprise, jumps, max_run, broken, kept, support)
    return BrokenFramesResult(np.array(sorted(broken), np.int64), np.array(sorted(kept), np.int64),
                        support, thr)


def _judge(seg: list, surprise, jumps, max_run: int, broken: list, kept: list, support: dict) -> None:
    """A segment that breaks the trajectory on both sides and has at most ``max_run`` frames
    is broken; any other is kept."""
    s_in, s_out = surprise(seg[0], -1), surprise(seg[-1], +1)
    glitch = len(seg) <= max_run and jumps(seg[0], -1) and jumps(seg[-1], +1)
    for f in seg:
        support[f] = (s_in, s_out)
    (broken if glitch else kept).extend(seg)


def _by_recurrence(mse, cand, thr, residual_of, usable, z, ratio, cos_min, min_support, gap, pool) -> BrokenFramesResult:
    """The recurrence test for frames that are not a take (see the module text)."""
    # the frames that may vouch for a candidate: high-error ones themselves (a recurring shape
    # leaves a clear residual wherever it is active)
    wide, _ = candidates(mse, usable, z / 3.0, max(ratio / 2.0, 1.0))
    wide = wide[np.argsort(-mse[wide], kind="stable")][:pool]
    worst = np.union1d(wide, cand[np.argsort(-mse[cand])][:pool])
    R = np.asarray(residual_of(worst), np.float32)
    norms = np.linalg.norm(R, axis=1)
    R /= np.maximum(norms, 1e-30)[:, None]
    cos = np.abs(R @ R.T)
    far = np.abs(worst[:, None] - worst[None, :]) > gap
    agree = (cos >= cos_min) & far
    pos = {int(f): i for i, f in enumerate(worst)}
    broken, kept, support = [], [], {}
    for f in cand:
        if int(f) not in pos:  # beyond the pool: too many candidates to compare; keep it
            kept.append(int(f))
            continue
        s = int(agree[pos[int(f)]].sum())
        support[int(f)] = s
        (kept if s >= min_support else broken).append(int(f))
    return BrokenFramesResult(np.array(sorted(broken), np.int64), np.array(sorted(kept), np.int64), support, thr)
