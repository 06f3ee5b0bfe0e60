"""Blendshape naming conventions and the mapping between them.

Four spellings of the ARKit family meet in practice:

=============  ======================  ====================================================
style          example                 used by
=============  ======================  ====================================================
``arkit``      ``eyeBlinkLeft``        Apple's ``ARFaceAnchor.BlendShapeLocation`` raw values
``livelink``   ``EyeBlinkLeft``        Epic's Live Link Face CSV (PascalCase)
``suffix``     ``eyeBlink_L``          ICT-FaceKit, the three.js facecap head
``mediapipe``  ``eyeBlinkLeft``        MediaPipe FaceLandmarker (ARKit names + ``_neutral``,
                                       no ``tongueOut``)
=============  ======================  ====================================================

Left / Right are the subject's own sides, as in ARKit. ``jawLeft``, ``jawRight``, ``mouthLeft``
and ``mouthRight`` are directions of a centre movement, not sides, so they keep their names in
every style. ICT splits the two symmetric ARKit channels ``browInnerUp`` and ``cheekPuff`` into
``_L`` / ``_R`` halves; :func:`map_names` feeds both halves from the one channel and averages
them the other way.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from .validate import as_array, check_choice
from .errors import BlendrigError

__all__ = [
    "ARKIT_NAMES",
    "LIVELINK_NAMES",
    "MEDIAPIPE_NAMES",
    "STYLES",
    "canonical",
    "split_half",
    "convert_name",
    "convert_names",
    "map_names",
    "NameMap",
    "side_of",
    "mirror_name",
]

# Apple's documented order (ARFaceAnchor.BlendShapeLocation, grouped Left Eye, Right Eye, Mouth
# and Jaw, Eyebrows, Cheeks, Nose, Tongue; the same order as Unreal's EARFaceBlendShape enum).
ARKIT_NAMES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft",
    "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)


def _pascal(name: str) -> str:
    return name[:1].upper() + name[1:]


def _livelink_order() -> tuple[str, ...]:
    # The Live Link Face CSV swaps two pairs relative to Apple's order: JawRight before JawLeft
    # and MouthRight before MouthLeft (as in ../shared/data/livelinkface/alex_rom_3.csv).
    order = list(ARKIT_NAMES)
    for a, b in (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight")):
        i, j = order.index(a), order.index(b)
        order[i], order[j] = order[j], order[i]
    return tuple(_pascal(n) for n in order)


#: The 52 Live Link Face CSV blendshape columns, PascalCase, in the CSV's order.
LIVELINK_NAMES: tuple[str, ...] = _livelink_order()

#: MediaPipe FaceLandmarker's 52 categories in output order: ``_neutral`` first, then the ARKit
#: names without ``tongueOut`` in alphabetical order.
MEDIAPIPE_NAMES: tuple[str, ...] = ("_neutral",) + tuple(sorted(n for n in ARKIT_NAMES if n != "tongueOut"))

STYLES = ("arkit", "livelink", "suffix", "mediapipe")

# Directions of one centre movement, not left/right halves of a bilateral pair.
_DIRECTIONAL = frozenset({"jawLeft", "jawRight", "mouthLeft", "mouthRight"})

_SEP = "_.- "


def _norm(text: str) -> str:
    """Lower case without separators: the stem comparison is case- and separator-blind."""
    return "".join(c for c in text.lower() if c not in _SEP)


# ARKit name -> (stem, side) for the 36 bilateral channels ("eyeBlinkLeft" -> ("eyeBlink", "L")).
_SIDED: dict[str, tuple[str, str]] = {}
for _n in ARKIT_NAMES:
    if _n in _DIRECTIONAL:
        continue
    for _word, _side in (("Left", "L"), ("Right", "R")):
        if _n.endswith(_word):
            _SIDED[_n] = (_n[: -len(_word)], _side)
_CENTRE = tuple(n for n in ARKIT_NAMES if n not in _SIDED)

_BY_FULL = {_norm(n): n for n in ARKIT_NAMES}
_BY_STEM = {(_norm(stem), side): n for n, (stem, side) in _SIDED.items()}
_CENTRE_BY_NORM = {_norm(n): n for n in _CENTRE}

# A side word at the end: "_L", ".l", " R", "Left", "_right" ... A bare single letter needs a
# separator ("eyeBlink_L"), a whole word does not ("browInnerUpLeft").
_SIDE_RE = re.compile(r"^(?P<stem>.+?)(?:[_.\- ]+(?P<letter>[lr])|[_.\- ]*(?P<word>left|right))$", re.IGNORECASE)


def side_of(name: str) -> tuple[str, str] | None:
    """``(stem, "L" | "R")`` when ``name`` ends in a side word (``_L``, ``.r``, ``Left``,
    ``_right`` ...; a bare letter needs a separator), else None. The one parser of side
    suffixes: :func:`mirror_name`, the ARKit matching here and the left/right ties use it."""
    m = _SIDE_RE.match(_check_name(name).strip())
    if m is None:
        return None
    return m.group("stem"), (m.group("letter") or m.group("word"))[0].upper()


def mirror_name(name: str) -> str | None:
    """The other side's spelling of ``name`` in the same style (``eyeBlink_L`` → ``eyeBlink_R``,
    ``eyeBlinkLeft`` → ``eyeBlinkRight``, ``brow.l`` → ``brow.r``); None when it has no side."""
    m = _SIDE_RE.match(_check_name(name))
    if m is None:
        return None
    if m.group("letter"):
        a, b = m.span("letter")
        letter = name[a:b]
        other = {"l": "r", "r": "l", "L": "R", "R": "L"}[letter]
    else:
        a, b = m.span("word")
        word = name[a:b]
        other = "right" if word.lower() == "left" else "left"
        if word.isupper():
            other = other.upper()
        elif word[:1].isupper():
            other = other.capitalize()
    return name[:a] + other + name[b:]


def _parse(name: str) -> tuple[str, str | None] | None:
    """(ARKit name, None) for a whole channel, (centre ARKit name, "L"/"R") for a half of one."""
    key = _norm(name)
    if key in _BY_FULL:
        return _BY_FULL[key], None
    sided = side_of(name)
    if sided is None:
        return None
    stem, side = _norm(sided[0]), sided[1]
    if (stem, side) in _BY_STEM:
        return _BY_STEM[(stem, side)], None
    if stem in _CENTRE_BY_NORM:
        return _CENTRE_BY_NORM[stem], side
    return None


def _check_name(name, label: str = "name") -> str:
    if not isinstance(name, str):
        raise BlendrigError(f"{label} must be a str; got {type(name).__name__}")
    return name


def _check_names(names, label: str) -> tuple[str, ...]:
    if isinstance(names, str):
        raise BlendrigError(f"{label} must be a sequence of names, not one str ({names!r}); wrap it in a list")
    try:
        out = tuple(names)
    except TypeError:
        raise BlendrigError(f"{label} must be a sequence of str; got {type(names).__name__}") from None
    for i, n in enumerate(out):
        _check_name(n, f"{label}[{i}]")
    return out


def canonical(name: str) -> str | None:
    """The ARKit name for ``name`` in any supported style, or None.

    Matching ignores case and separators of the stem and accepts ``Left``/``Right``,
    ``_L``/``_R`` (also ``.L``, ``-L``, `` L``) for the side.

    >>> canonical("EyeBlinkLeft"), canonical("eyeBlink_L"), canonical("jawLeft")
    ('eyeBlinkLeft', 'eyeBlinkLeft', 'jawLeft')
    >>> canonical("browInnerUp_L") is None    # a half, see split_half
    True
    """
    parsed = _parse(_check_name(name))
    return parsed[0] if parsed is not None and parsed[1] is None else None


def split_half(name: str) -> tuple[str, str] | None:
    """``(arkit_name, "L"|"R")`` when ``name`` is one half of a centre ARKit channel
    (ICT's ``browInnerUp_L``, ``cheekPuff_R``), else None."""
    parsed = _parse(_check_name(name))
    return (parsed[0], parsed[1]) if parsed is not None and parsed[1] is not None else None


def convert_name(name: str, style: str) -> str:
    """``name`` spelled in ``style`` (one of :data:`STYLES`); a name outside the ARKit family is
    returned unchanged. Halves of centre channels are spelled ``browInnerUpLeft`` (arkit,
    mediapipe), ``BrowInnerUpLeft`` (livelink) or ``browInnerUp_L`` (suffix)."""
    check_choice(style, "style", STYLES)
    parsed = _parse(_check_name(name))
    if parsed is None:
        return name
    arkit, half = parsed
    if half is not None:
        word = {"L": "Left", "R": "Right"}[half]
        if style == "suffix":
            return f"{arkit}_{half}"
        return _pascal(arkit) + word if style == "livelink" else arkit + word
    if style == "livelink":
        return _pascal(arkit)
    if style == "suffix" and arkit in _SIDED:
        stem, side = _SIDED[arkit]
        return f"{stem}_{side}"
    return arkit


def convert_names(names: Sequence[str], style: str) -> tuple[str, ...]:
    """Each name spelled in ``style`` (see :func:`convert_name`).

    Raises BlendrigError when two names would become the same (say ``eyeBlinkLeft`` and
    ``EyeBlinkLeft``), since target and curve names must stay unique.
    """
    check_choice(style, "style", STYLES)
    src = _check_names(names, "names")
    out = tuple(convert_name(n, style) for n in src)
    seen: dict[str, str] = {}
    for a, b in zip(src, out):
        if b in seen:
            raise BlendrigError(f"names {seen[b]!r} and {a!r} both become {b!r} in style {style!r}; rename one first")
        seen[b] = a
    return out


@dataclass(frozen=True, eq=False)
class NameMap:
    """How the channels of ``source`` feed the channels of ``target``.

    Attributes
    ----------
    source, target : tuple of str
        The two name lists, in their given order (K_source and K_target long).
    pairs : tuple of (source_name, target_name)
        Every link. One source may feed several targets (``browInnerUp`` → ``browInnerUp_L``
        and ``browInnerUp_R``); a target fed by several sources takes their mean.
    unmatched_source, unmatched_target : tuple of str
        Names that take part in no pair, in their list's order.
    """

    source: tuple[str, ...]
    target: tuple[str, ...]
    pairs: tuple[tuple[str, str], ...]
    unmatched_source: tuple[str, ...]
    unmatched_target: tuple[str, ...]
    _matrix: np.ndarray = field(repr=False, default=None)  # type: ignore[assignment]

    def matrix(self) -> np.ndarray:
        """(K_target, K_source) float64: ``target_weights = M @ source_weights``. Row t holds
        1/n for each of the n sources that feed target t; unmatched targets are zero rows."""
        return self._matrix.copy()

    def apply(self, weights) -> np.ndarray:
        """Source weights (T, K_source) or (K_source,) → target weights (T, K_target) or
        (K_target,). Unmatched targets get 0."""
        shape = (len(self.source),) if np.ndim(weights) == 1 else (None, len(self.source))
        w = as_array(weights, "weights", shape)
        return w @ self._matrix.T

    def report(self) -> str:
        """A few lines for a person: how many matched, what was split or averaged, and what
        stayed unmatched on each side."""
        fan_out: dict[str, list[str]] = {}
        fan_in: dict[str, list[str]] = {}
        for s, t in self.pairs:
            fan_out.setdefault(s, []).append(t)
            fan_in.setdefault(t, []).append(s)
        lines = [
            f"matched {len(self.source) - len(self.unmatched_source)} of {len(self.source)} source names "
            f"to {len(self.target) - len(self.unmatched_target)} of {len(self.target)} target names "
            f"({len(self.pairs)} links)"
        ]
        for s, ts in fan_out.items():
            if len(ts) > 1:
                lines.append(f"  {s} feeds {', '.join(ts)}")
        for t, ss in fan_in.items():
            if len(ss) > 1:
                lines.append(f"  {t} is the mean of {', '.join(ss)}")
        lines.append("unmatched source: " + (", ".join(self.unmatched_source) or "none"))
        lines.append("unmatched target: " + (", ".join(self.unmatched_target) or "none"))
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"NameMap({len(self.pairs)} links, unmatched_source={self.unmatched_source}, "
                f"unmatched_target={self.unmatched_target})")


def _unique(names: tuple[str, ...], label: str) -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise BlendrigError(f"{label} has the name {n!r} twice; names must be unique")
        seen.add(n)


def map_names(source: Iterable[str], target: Iterable[str]) -> NameMap:
    """Match two name lists across the conventions.

    Exact matches win first; then names with the same ARKit meaning (``EyeBlinkLeft`` ↔
    ``eyeBlink_L``); then a whole centre channel feeds both of its halves (``browInnerUp`` →
    ``browInnerUp_L``, ``browInnerUp_R``), and halves feed the whole channel as their mean.
    Each name is used by one rule at most.

    Parameters
    ----------
    source, target : sequences of str (K_source and K_target unique names)

    Returns
    -------
    NameMap
    """
    src = _check_names(source, "source")
    tgt = _check_names(target, "target")
    _unique(src, "source")
    _unique(tgt, "target")
    tgt_set = set(tgt)
    pairs: list[tuple[str, str]] = []
    used_s: set[str] = set()
    used_t: set[str] = set()

    def link(s: str, t: str) -> None:
        pairs.append((s, t))
        used_s.add(s)
        used_t.add(t)

    for s in src:
        if s in tgt_set:
            link(s, s)

    parsed_s = {s: _parse(s) for s in src if s not in used_s}
    parsed_t = {t: _parse(t) for t in tgt if t not in used_t}
    # Same meaning, one to one; the first unused name in list order wins.
    by_key_t: dict[tuple[str, str | None], list[str]] = {}
    for t, p in parsed_t.items():
        if p is not None:
            by_key_t.setdefault(p, []).append(t)
    for s, p in parsed_s.items():
        if p is None:
            continue
        for t in by_key_t.get(p, ()):
            if t not in used_t:
                link(s, t)
                break

    def free_t(key):
        return [t for t in by_key_t.get(key, ()) if t not in used_t][:1]

    # Whole centre channel -> both halves; halves -> whole (averaged in the matrix).
    for s, p in parsed_s.items():
        if s in used_s or p is None or p[1] is not None:
            continue
        halves = free_t((p[0], "L")) + free_t((p[0], "R"))
        for t in halves:
            link(s, t)
    halves_s: dict[str, list[str]] = {}
    for s, p in parsed_s.items():
        if s not in used_s and p is not None and p[1] is not None:
            halves_s.setdefault(p[0], []).append(s)
    for arkit, ss in halves_s.items():
        for t in free_t((arkit, None)):
            for s in ss:
                pairs.append((s, t))
                used_s.add(s)
            used_t.add(t)

    order_s = {n: i for i, n in enumerate(src)}
    order_t = {n: i for i, n in enumerate(tgt)}
    pairs.sort(key=lambda st: (order_t[st[1]], order_s[st[0]]))
    M = np.zeros((len(tgt), len(src)))
    for s, t in pairs:
        M[order_t[t], order_s[s]] = 1.0
    counts = M.sum(axis=1, keepdims=True)
    np.divide(M, counts, out=M, where=counts > 0)
    M.flags.writeable = False
    return NameMap(
        source=src,
        target=tgt,
        pairs=tuple(pairs),
        unmatched_source=tuple(s for s in src if s not in used_s),
        unmatched_target=tuple(t for t in tgt if t not in used_t),
        _matrix=M,
    )
