"""Weight curves as CSV: Epic's Live Link Face export and blendrig's plain CSV.

**Plain CSV** (ARCHITECTURE.md): header ``time,<name1>,<name2>,...``, one row per key, time in
seconds. Extra channels (head and eye rotations) are columns named ``channel:<name>``; every
other column is a weight.

**Live Link Face CSV**: header ``Timecode,BlendShapeCount,<52 PascalCase ARKit names>,HeadYaw,
HeadPitch,HeadRoll,LeftEyeYaw,...,RightEyeRoll``. The timecode is ``HH:MM:SS:FF.fff`` — hours,
minutes, seconds, then a frame number of the timecode rate with a fractional sub-frame. In the
MIT take ``../shared/data/livelinkface/alex_rom_3.csv`` the frame field runs 0–59 (a 60 fps
timecode) and rows step by ~2 frames: 4,030 rows from 13:13:04:31.652 to 13:15:18:54.561, that
is 134.382 s, a mean rate of (4030 − 1) / 134.382 = 29.98 Hz (30 Hz capture: rows 1/30 s apart
except three gaps of 2/30 s where the phone dropped a frame). The timecode rate is found from the data: the frame
number just before each seconds rollover plus one step (checked against the largest frame number
seen), rounded to a standard rate (24, 25, 30, 48, 50, 60, 120); pass ``timecode_fps`` when a take
is too short to tell. Drop-frame (29.97) timecodes are read as nominal 30.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Sequence

import numpy as np

from ..animation import Animation
from ..errors import BlendrigError, FormatError
from . import _as_path
from ..names import STYLES, convert_names
from ._text import format_rows
from ..atomic import atomic_path

__all__ = ["read_weights_csv", "write_weights_csv", "LIVELINK_CHANNELS", "CHANNEL_PREFIX"]

#: Live Link Face's head and eye rotation columns (kept as Animation.channels).
LIVELINK_CHANNELS: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll",
    "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)
#: Column prefix marking an extra channel in a plain CSV.
CHANNEL_PREFIX = "channel:"

_RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 120.0)
_TIMECODE = re.compile(r"^\s*(\d{1,3}):(\d{1,2}):(\d{1,2})[:;.](\d{1,3}(?:\.\d*)?)\s*$")


# ----------------------------------------------------------------------------- reading

def read_weights_csv(path, *, names_style: str | None = None, timecode_fps: float | None = None) -> Animation:
    """Read weight curves from a plain or a Live Link Face CSV (detected from the header).

    Parameters
    ----------
    path : str or Path
    names_style : {"arkit", "livelink", "suffix", "mediapipe"} or None
        Spelling of the weight names in the result. None keeps a plain CSV's names as written
        and turns Live Link's PascalCase into ARKit names (``EyeBlinkLeft`` → ``eyeBlinkLeft``);
        ``"livelink"`` keeps PascalCase.
    timecode_fps : float, optional
        Live Link only: the timecode's frame rate when it cannot be found from the data.

    Returns
    -------
    Animation
        ``times (T,)`` in seconds (Live Link: from 0 at the first row), ``weights (T, K)``
        exactly as written (values slightly above 1 are kept), ``channels`` (the head and eye
        rotations, or a plain CSV's ``channel:`` columns), linear interpolation.

    Raises
    ------
    FormatError
        Naming the file, line and column: a wrong header, duplicate names, non-numeric or
        non-finite cells, ragged rows, no data rows, decreasing times.
    """
    from . import check_file

    p = _as_path(path, "path")
    check_file(p, "a CSV")
    if names_style is not None and names_style not in STYLES:
        raise BlendrigError(f"names_style must be None or one of {', '.join(map(repr, STYLES))}; got {names_style!r}")
    if timecode_fps is not None and not (isinstance(timecode_fps, (int, float)) and timecode_fps > 0 and math.isfinite(timecode_fps)):
        raise BlendrigError(f"timecode_fps must be a positive number; got {timecode_fps!r}")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise FormatError(p, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FormatError(p, f"not UTF-8 text (byte {exc.start}); expected a CSV file") from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise FormatError(p, "the file is empty; expected a header 'time,<name>,...' or a Live Link Face header")
    header = [c.strip() for c in lines[0].split(",")]
    if "\x00" in lines[0]:
        raise FormatError(p, "line 1: the header contains a NUL byte")
    if len(header) >= 2 and header[0].lower() == "timecode" and header[1].lower() == "blendshapecount":
        return _read_livelink(p, header, lines, names_style, timecode_fps)
    return _read_plain(p, header, lines, names_style)


def _check_header(p: Path, header: list[str], first: int) -> None:
    seen: dict[str, int] = {}
    for i, name in enumerate(header):
        if not name:
            raise FormatError(p, f"line 1, column {i + 1}: empty column name")
        if name in seen:
            raise FormatError(p, f"line 1, column {i + 1}: duplicate column name {name!r} (also column {seen[name] + 1})")
        seen[name] = i
    if len(header) <= first:
        raise FormatError(p, f"line 1: no weight columns after {', '.join(header)!r}")


def _cells(p: Path, lines: list[str], ncol: int) -> list[list[str]]:
    rows = []
    for ln, line in enumerate(lines[1:], start=2):
        if not line.strip():
            raise FormatError(p, f"line {ln}: empty line inside the data")
        cells = line.split(",")
        if len(cells) != ncol:
            raise FormatError(p, f"line {ln}: {len(cells)} cells; the header has {ncol} columns")
        rows.append(cells)
    if not rows:
        raise FormatError(p, "no data rows after the header; an animation needs at least one frame")
    return rows


def _numbers(p: Path, rows: list[list[str]], header: list[str], first: int) -> np.ndarray:
    """Cells [first:] of every row as float64 (T, C); the first bad cell is named on failure."""
    try:
        values = np.array([r[first:] for r in rows], dtype=np.float64)
    except (ValueError, OverflowError):
        values = None
    if values is None or not np.isfinite(values).all():
        for ln, r in enumerate(rows, start=2):
            for c in range(first, len(r)):
                try:
                    v = float(r[c])
                except (ValueError, OverflowError):
                    raise FormatError(p, f"line {ln}, column {c + 1} ({header[c]}): {r[c].strip()[:40]!r} is not a number") from None
                if not math.isfinite(v):
                    raise FormatError(p, f"line {ln}, column {c + 1} ({header[c]}): {r[c].strip()!r} is not finite; values must be finite numbers")
        raise FormatError(p, "could not parse the numbers")  # pragma: no cover - defensive
    return values


def _check_times(p: Path, times: np.ndarray, label: str) -> None:
    back = np.flatnonzero(np.diff(times) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise FormatError(p, f"line {i + 2}: {label} goes backwards ({times[i]:.6g} s after {times[i - 1]:.6g} s); times must be non-decreasing")


def _split_columns(names: Sequence[str], is_channel) -> tuple[list[int], list[int]]:
    w, c = [], []
    for i, n in enumerate(names):
        (c if is_channel(n) else w).append(i)
    return w, c


def _build(p: Path, times, values, names, weight_idx, chan_idx, chan_names, names_style) -> Animation:
    wnames = [names[i] for i in weight_idx]
    try:
        if names_style is not None:
            wnames = list(convert_names(wnames, names_style))
        return Animation(
            times,
            values[:, weight_idx] if weight_idx else np.zeros((len(times), 0)),
            tuple(wnames),
            {chan_names[j]: values[:, i] for j, i in enumerate(chan_idx)},
            "linear",
        )
    except FormatError:
        raise
    except BlendrigError as exc:
        raise FormatError(p, str(exc)) from None


def _read_plain(p, header, lines, names_style) -> Animation:
    if header[0] != "time":
        raise FormatError(p, f"line 1, column 1: the header must start with 'time' (seconds) followed by the weight names, "
                             f"or be a Live Link Face header (Timecode,BlendShapeCount,...); got {header[0][:40]!r}")
    _check_header(p, header, 1)
    rows = _cells(p, lines, len(header))
    values = _numbers(p, rows, header, 0)
    times = values[:, 0]
    _check_times(p, times, "time")
    names = header[1:]
    w_idx, c_idx = _split_columns(names, lambda n: n.startswith(CHANNEL_PREFIX))
    chan_names = [names[i][len(CHANNEL_PREFIX):] for i in c_idx]
    if any(not n for n in chan_names):
        raise FormatError(p, f"line 1: a column named only {CHANNEL_PREFIX!r}; channel columns are '{CHANNEL_PREFIX}<name>'")
    return _build(p, times, values[:, 1:], names, w_idx, c_idx, chan_names, names_style)


def _read_livelink(p, header, lines, names_style, timecode_fps) -> Animation:
    _check_header(p, header, 2)
    rows = _cells(p, lines, len(header))
    times = _timecode_seconds(p, [r[0] for r in rows], timecode_fps)
    values = _numbers(p, rows, header, 1)[:, 1:]  # BlendShapeCount is checked numeric, then dropped
    _check_times(p, times, "Timecode")
    names = header[2:]
    live = {n.lower() for n in LIVELINK_CHANNELS}
    w_idx, c_idx = _split_columns(names, lambda n: n.lower() in live or n.startswith(CHANNEL_PREFIX))
    chan_names = [names[i][len(CHANNEL_PREFIX):] if names[i].startswith(CHANNEL_PREFIX) else names[i] for i in c_idx]
    style = "arkit" if names_style is None else names_style
    if style == "livelink":
        style = None  # keep the file's spelling exactly
    return _build(p, times - times[0], values, names, w_idx, c_idx, chan_names, style)


def _timecode_seconds(p: Path, cells: list[str], timecode_fps: float | None) -> np.ndarray:
    """Timecodes HH:MM:SS:FF(.sub) → seconds since midnight of the first row (T,)."""
    parts = np.empty((len(cells), 4))
    for i, cell in enumerate(cells):
        m = _TIMECODE.match(cell)
        if m is None:
            raise FormatError(p, f"line {i + 2}, column 1 (Timecode): {cell.strip()[:40]!r} is not a timecode HH:MM:SS:FF.fff")
        parts[i] = [float(g) for g in m.groups()]
    if (parts[:, 1] >= 60).any() or (parts[:, 2] >= 60).any():
        i = int(np.flatnonzero((parts[:, 1] >= 60) | (parts[:, 2] >= 60))[0])
        raise FormatError(p, f"line {i + 2}, column 1 (Timecode): {cells[i].strip()!r} has minutes or seconds >= 60")
    whole = parts[:, 0] * 3600 + parts[:, 1] * 60 + parts[:, 2]
    # A take that runs past midnight wraps from 23:59:59 to 00:00:00.
    wrap = np.concatenate([[0.0], np.cumsum(np.diff(whole) < -43200) * 86400.0])
    whole = whole + wrap
    frames = parts[:, 3]
    fps = float(timecode_fps) if timecode_fps is not None else _timecode_rate(p, whole, frames)
    if (frames >= fps + 1e-6).any():
        i = int(np.flatnonzero(frames >= fps + 1e-6)[0])
        raise FormatError(p, f"line {i + 2}, column 1 (Timecode): frame {frames[i]:g} is not below the timecode rate {fps:g}")
    return whole + frames / fps


def _timecode_rate(p: Path, whole: np.ndarray, frames: np.ndarray) -> float:
    """The timecode frame rate from the data (see the module docstring)."""
    biggest = float(frames.max())
    floor_rate = next((r for r in _RATES if r > biggest), None)
    if floor_rate is None:
        raise FormatError(p, f"Timecode frame numbers reach {biggest:g}, above every standard rate; pass timecode_fps")
    same = np.diff(whole) == 0
    rolls = np.diff(whole) == 1
    if same.any() and rolls.any():
        step = float(np.median(np.diff(frames)[same]))
        # Before a rollover: frame_before + step = rate + frame_after.
        est = float(np.median(frames[:-1][rolls] + step - frames[1:][rolls]))
        rate = min(_RATES, key=lambda r: abs(r - est))
        if abs(rate - est) <= max(1.0, 0.1 * step) + 1e-9 and rate >= floor_rate:
            return rate
    return floor_rate


# ----------------------------------------------------------------------------- writing

def write_weights_csv(animation: Animation, path, *, style: str = "plain", timecode_fps: float = 60.0) -> Path:
    """Write ``animation`` as a CSV, atomically (a failed write leaves an old file intact).

    Parameters
    ----------
    animation : Animation
        Its keys are written as rows; cubic-spline tangents are not kept (CSV has no place for
        them), and the interpolation reads back as linear.
    path : str or Path
    style : {"plain", "livelink"}
        ``"plain"``: ``time,<names>,channel:<channel>...`` with times in seconds.
        ``"livelink"``: a Live Link Face-shaped file — ``Timecode`` (from 00:00:00:00 at
        ``timecode_fps``, sub-frames to 1/1000 frame), ``BlendShapeCount`` (the number of value
        columns), the weight names in PascalCase, then the channels under their own names.
    timecode_fps : float
        Live Link only: the timecode rate (Live Link Face writes 60).

    Values are written with Python's shortest round-trip repr, so a plain CSV reads back
    bit-identical. A CSV has no place for the animation's ``units``: with translation channels
    a warning names them.
    """
    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be a blendrig Animation; got {type(animation).__name__}")
    if style not in ("plain", "livelink"):
        raise BlendrigError(f"style must be one of 'plain', 'livelink'; got {style!r}")
    if not (isinstance(timecode_fps, (int, float)) and timecode_fps > 0 and math.isfinite(timecode_fps)):
        raise BlendrigError(f"timecode_fps must be a positive number; got {timecode_fps!r}")
    p = _as_path(path, "path")
    chans = list(animation.channels)
    lengths = [c for c in chans if c in ("HeadX", "HeadY", "HeadZ") or ".translation." in c]
    if animation.units is not None and lengths:
        import warnings

        warnings.warn(f"{p.name}: a CSV holds no units: the channels {', '.join(lengths[:3])}"
                      f"{'...' if len(lengths) > 3 else ''} are in {animation.units}, which the file does not "
                      "record (write .npz to keep them)", stacklevel=2)
    if style == "plain":
        wnames = list(animation.names)
        header = ["time"] + wnames + [CHANNEL_PREFIX + c for c in chans]
        first_col = [repr(float(t)) for t in animation.times]
    else:
        wnames = list(convert_names(animation.names, "livelink"))
        live = {n.lower() for n in LIVELINK_CHANNELS}
        cnames = [c if c.lower() in live else CHANNEL_PREFIX + c for c in chans]
        header = ["Timecode", "BlendShapeCount"] + wnames + cnames
        count = str(len(wnames) + len(chans))
        first_col = [f"{tc},{count}" for tc in _format_timecodes(animation.times - animation.times[0], float(timecode_fps))]
    for i, name in enumerate(header):
        if any(ch in name for ch in ',\n\r"') or name != name.strip() or not name:
            raise BlendrigError(f"cannot write the name {name!r} (column {i + 1}) to CSV: names must be non-empty, without commas, quotes, newlines or edge spaces")
    if style == "plain":
        bad = [n for n in wnames if n.startswith(CHANNEL_PREFIX)]
        if bad:
            raise BlendrigError(f"weight name {bad[0]!r} starts with {CHANNEL_PREFIX!r}, which marks channels in a plain CSV; rename it")
    if len(set(header)) != len(header):
        dup = next(n for n in header if header.count(n) > 1)
        raise BlendrigError(f"the column name {dup!r} would appear twice in the CSV header; rename the weight or channel")
    block = np.column_stack([animation.weights] + [animation.channels[c] for c in chans]) if chans else animation.weights
    out = [",".join(header)]
    if block.shape[1]:
        # one C-level %-format of every value (%r is the shortest round-trip repr), twice as
        # fast as joining repr()s row by row; then each row gets its lead column
        rows = format_rows(",".join(["%r"] * block.shape[1]) + "\n", np.asarray(block, np.float64)).split("\n")
        out += [f"{lead},{row}" for lead, row in zip(first_col, rows)]
    else:
        out += first_col
    with atomic_path(p) as tmp:
        tmp.write_text("\n".join(out) + "\n", encoding="utf-8")
    return p


def _format_timecodes(times: np.ndarray, fps: float) -> list[str]:
    """Seconds from 0 → ``HH:MM:SS:FF.fff`` at ``fps`` (hours wrap at 24)."""
    out = []
    for t in times.tolist():
        # Round at the sub-frame resolution first so 59.9996 frames carries into the next second.
        sub = round(t * fps * 1000)
        secs, rem = divmod(sub, int(round(fps * 1000)))
        h, m, s = (secs // 3600) % 24, (secs // 60) % 60, secs % 60
        out.append(f"{h:02d}:{m:02d}:{s:02d}:{rem / 1000:06.3f}")
    return out
