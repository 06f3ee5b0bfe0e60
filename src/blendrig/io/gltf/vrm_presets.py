"""The VRM expression presets that :func:`blendrig.io.gltf.vrm.write_vrm` builds from ARKit-style
targets, and the CSV that overrides them.

Each recipe is ``{ARKit channel: bind weight}`` (weights 0..1, VRM 1.0's scale; VRM 0.x files
get them ×100). A channel binds every morph target of the avatar that spells it in any style
blendrig knows (``eyeBlinkLeft``, ``eyeBlink_L``, ``EyeBlinkLeft``; one half of a centre
channel, ICT's ``browInnerUp_L``, binds too), on every mesh that has one (a teeth mesh's
``jawOpen`` moves with the face's). A preset none of whose channels the avatar has is not
written (the writer names it).

* **Visemes** ``aa ih ou ee oh`` — the jaw and lip shapes of the five Japanese vowels that VRM
  lip-sync drives: ``aa`` an open jaw with the lower lip dropped, ``ih`` a nearly closed jaw with
  the lip corners stretched, ``ou`` a small jaw with puckered, funnelled lips, ``ee`` a half-open
  jaw with stretched corners and a slight smile, ``oh`` a half-open jaw with funnelled lips.
* **Blinks** ``blink`` (both lids), ``blinkLeft``, ``blinkRight`` (the subject's own side, as
  ARKit and VRM).
* **Gaze** ``lookUp lookDown lookLeft lookRight`` — ``lookLeft`` turns both eyes to the subject's
  own left: the left eye looks out, the right eye in. With eye bones the writer makes a bone
  look-at instead (VRM's ``lookAt.type`` "bone"), and these presets then only move what the
  shapes move (the lids).
* **Emotions** ``happy angry sad surprised`` — the emotion driver's FACS recipes
  (:data:`blendrig.capture.emotion.RECIPES`: happiness, anger, sadness, surprise; the EMFACS
  prototypes spelled in ARKit channels, copied here because io sits below capture; a test keeps
  the two equal), and ``relaxed`` (no EMFACS prototype; VRM's "fun"/relaxed face): a soft
  closed-mouth smile (AU12 at 0.4) with the lids lowered (AU43 at 0.3).

Override or extend with a CSV ``preset,target,weight`` (a header line; ``#`` comments): the rows
of a preset replace its whole recipe; ``target`` is an ARKit channel or one of the avatar's own
target names; a preset with the single row ``preset,,0`` is left out.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

from ...errors import BlendrigError, FormatError

__all__ = ["PRESETS", "VRM0_PRESETS", "V0_FROM_V1", "V1_FROM_V0", "DEFAULT_RECIPES", "read_presets_csv",
           "recipes"]

#: VRM 1.0's expression presets (VRMC_vrm ``expressions.preset``), in the spec's order.
PRESETS: tuple[str, ...] = ("happy", "angry", "sad", "relaxed", "surprised", "aa", "ih", "ou", "ee", "oh",
                            "blink", "blinkLeft", "blinkRight", "lookUp", "lookDown", "lookLeft", "lookRight",
                            "neutral")
#: VRM 0.x's blendShapeGroup presetName values ("unknown" is a custom group, named by ``name``).
VRM0_PRESETS: tuple[str, ...] = ("unknown", "neutral", "a", "i", "u", "e", "o", "blink", "joy", "angry", "sorrow",
                                 "fun", "lookup", "lookdown", "lookleft", "lookright", "blink_l", "blink_r")
#: 1.0 preset -> 0.x presetName (``surprised`` has none in 0.x: a custom "unknown" group).
V0_FROM_V1: dict[str, str] = {
    "happy": "joy", "angry": "angry", "sad": "sorrow", "relaxed": "fun", "surprised": "unknown",
    "aa": "a", "ih": "i", "ou": "u", "ee": "e", "oh": "o", "blink": "blink", "blinkLeft": "blink_l",
    "blinkRight": "blink_r", "lookUp": "lookup", "lookDown": "lookdown", "lookLeft": "lookleft",
    "lookRight": "lookright", "neutral": "neutral"}
V1_FROM_V0: dict[str, str] = {v: k for k, v in V0_FROM_V1.items() if v != "unknown"}

_L, _R = "Left", "Right"


def _both(stem: str, w: float) -> dict[str, float]:
    return {stem + _L: w, stem + _R: w}


#: The built-in recipes (see the module docstring for each).
DEFAULT_RECIPES: dict[str, dict[str, float]] = {
    "aa": {"jawOpen": 0.8, **_both("mouthLowerDown", 0.3)},
    "ih": {"jawOpen": 0.15, **_both("mouthStretch", 0.6)},
    "ou": {"jawOpen": 0.15, "mouthPucker": 0.9, "mouthFunnel": 0.3},
    "ee": {"jawOpen": 0.3, **_both("mouthStretch", 0.4), **_both("mouthSmile", 0.2)},
    "oh": {"jawOpen": 0.5, "mouthFunnel": 0.8},
    "blink": _both("eyeBlink", 1.0),
    "blinkLeft": {"eyeBlinkLeft": 1.0},
    "blinkRight": {"eyeBlinkRight": 1.0},
    "lookUp": _both("eyeLookUp", 1.0),
    "lookDown": _both("eyeLookDown", 1.0),
    "lookLeft": {"eyeLookOutLeft": 1.0, "eyeLookInRight": 1.0},
    "lookRight": {"eyeLookInLeft": 1.0, "eyeLookOutRight": 1.0},
    # capture.emotion.RECIPES (EMFACS): happiness, anger, sadness, surprise
    "happy": {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0, "cheekSquintLeft": 0.6, "cheekSquintRight": 0.6,
              "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3},
    "angry": {"browDownLeft": 1.0, "browDownRight": 1.0, "eyeWideLeft": 0.3, "eyeWideRight": 0.3,
              "eyeSquintLeft": 0.4, "eyeSquintRight": 0.4, "mouthPressLeft": 0.6, "mouthPressRight": 0.6},
    "sad": {"browInnerUp": 0.8, "browDownLeft": 0.3, "browDownRight": 0.3, "mouthFrownLeft": 0.8,
            "mouthFrownRight": 0.8, "mouthShrugLower": 0.3},
    "surprised": {"browInnerUp": 1.0, "browOuterUpLeft": 1.0, "browOuterUpRight": 1.0,
                  "eyeWideLeft": 0.8, "eyeWideRight": 0.8, "jawOpen": 0.5},
    "relaxed": {**_both("mouthSmile", 0.4), **_both("eyeBlink", 0.3)},
}
#: Which emotion-driver expression each emotion preset spells (tests check they stay equal).
FROM_EMOTION = {"happy": "happiness", "angry": "anger", "sad": "sadness", "surprised": "surprise"}


def read_presets_csv(path) -> dict[str, dict[str, float]]:
    """``{preset: {target: weight}}`` from a CSV ``preset,target,weight`` (header; ``#`` comments).

    Raises
    ------
    FormatError
        A row that is not three fields, a preset VRM does not define, a weight that is not a
        finite number in [0, 1], a target named twice in one preset.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise FormatError(p, f"cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise FormatError(p, "is not UTF-8 text (a presets CSV has rows preset,target,weight)") from None
    out: dict[str, dict[str, float]] = {}
    header = False
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if not header:
            header = True
            if [c.lower() for c in cells] == ["preset", "target", "weight"]:
                continue
            raise FormatError(p, f"line {n}: the header must be 'preset,target,weight'; got {line[:60]!r}")
        if len(cells) != 3:
            raise FormatError(p, f"line {n}: expected 3 fields preset,target,weight; got {len(cells)}")
        preset, target, weight = cells
        if preset not in PRESETS:
            raise FormatError(p, f"line {n}: {preset!r} is no VRM expression preset; presets: {', '.join(PRESETS)}")
        try:
            w = float(weight)
        except ValueError:
            raise FormatError(p, f"line {n}: weight {weight!r} is not a number") from None
        if not (math.isfinite(w) and 0.0 <= w <= 1.0):
            raise FormatError(p, f"line {n}: weight must lie in 0..1 (VRM 1.0's scale); got {weight}")
        rec = out.setdefault(preset, {})
        if not target:
            if w != 0:
                raise FormatError(p, f"line {n}: a row without a target leaves {preset!r} out and has weight 0; got {weight}")
            continue
        if target in rec:
            raise FormatError(p, f"line {n}: {preset!r} names target {target!r} twice")
        rec[target] = w
    return out


def recipes(overrides: Mapping[str, Mapping[str, float]] | str | Path | None = None) -> dict[str, dict[str, float]]:
    """The recipes to build: :data:`DEFAULT_RECIPES` with ``overrides`` (a dict like it, or the
    path of a presets CSV) replacing the presets it names (an empty recipe leaves one out)."""
    if overrides is None:
        own: Mapping = {}
    elif isinstance(overrides, (str, Path)):
        own = read_presets_csv(overrides)
    elif isinstance(overrides, Mapping):
        own = overrides
    else:
        raise BlendrigError(f"presets must be a dict {{preset: {{target: weight}}}} or a CSV path; "
                            f"got {type(overrides).__name__}")
    book = {k: dict(v) for k, v in DEFAULT_RECIPES.items()}
    for preset, rec in own.items():
        if preset not in PRESETS:
            raise BlendrigError(f"presets: {preset!r} is no VRM expression preset; presets: {', '.join(PRESETS)}")
        if not isinstance(rec, Mapping):
            raise BlendrigError(f"presets[{preset!r}] must map target -> weight; got {type(rec).__name__}")
        clean = {}
        for t, w in rec.items():
            try:
                w = float(w)
            except (TypeError, ValueError):
                raise BlendrigError(f"presets[{preset!r}][{t!r}] must be a number in 0..1; got {w!r}") from None
            if not (math.isfinite(w) and 0.0 <= w <= 1.0):
                raise BlendrigError(f"presets[{preset!r}][{t!r}] must lie in 0..1 (VRM 1.0's scale); got {w}")
            clean[str(t)] = w
        book[preset] = clean
    return {k: v for k, v in book.items() if v}
