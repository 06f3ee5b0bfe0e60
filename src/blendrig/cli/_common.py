"""Shared pieces of the command modules: the parser class, common options, output and errors.

How a command runs (exit statuses, the one error line, held notes) is in :mod:`._run`; which
paths are inputs and outputs, and the check that an output never overwrites an input, in
:mod:`._paths`.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from contextlib import contextmanager
from typing import Callable, Iterable, Sequence

from . import _run
from ._paths import existing_path, output_dir, output_path
from ._run import (EXIT_CLOSED_PIPE, EXIT_TERMINATED, Terminated, UserError, run_command,
                   to_jsonable)

__all__ = [
    "Parser", "Formatter", "UserError", "add_command", "run_command", "EXIT_CLOSED_PIPE", "emit",
    "note", "progress", "face_size_note",
    "progress_bar", "Bar",
    "parse_frames", "existing_path", "output_path", "output_dir", "to_jsonable", "weights_for_rig",
    "Terminated", "EXIT_TERMINATED", "MAX_FRAME_INDICES",
]


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit status 2), and which
    takes no abbreviated options (``--forc`` is not ``--force``: a typo must not become another
    option, least of all one that writes over an input)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        """Option values that start with "-" parse (``--up -y``, ``--from -1,2``): where an
        option that takes one value is followed by a word that is none of this parser's options,
        the two are read as ``--option=word``. argparse alone reads such a word as an unknown
        option and fails."""
        if args is None:
            args = sys.argv[1:]
        args = list(args)
        out, i = [], 0
        while i < len(args):
            a = args[i]
            act = self._option_string_actions.get(a) if isinstance(a, str) else None
            nxt = args[i + 1] if i + 1 < len(args) else None
            if (act is not None and act.nargs is None and act.option_strings and a.startswith("--")
                    and isinstance(nxt, str) and nxt.startswith("-") and len(nxt) > 1 and nxt != "--"
                    and nxt.split("=", 1)[0] not in self._option_string_actions
                    and not getattr(act, "const", None) and type(act).__name__ in ("_StoreAction", "_AppendAction")):
                out.append(f"{a}={nxt}")
                i += 2
                continue
            out.append(a)
            i += 1
        return super().parse_known_args(out, namespace)


class Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's paragraphs and the examples as written."""


def _size(text: str) -> int:
    from ..errors import BlendrigError
    from ..validate import parse_size

    try:
        return parse_size(text, "--max-memory")
    except BlendrigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def number(kind=float, *, lo=None, hi=None, above: bool = False, what: str = "a number"):
    """An argparse type: a finite ``kind`` (int or float) in [lo, hi] (``above``: lo itself
    excluded); the one line names ``what`` was expected (argparse adds the option)."""
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            v = None
        ok = v is not None and v == v and abs(v) != float("inf")
        if ok and lo is not None:
            ok = v > lo if above else v >= lo
        if ok and hi is not None:
            ok = v <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f"must be {what}; got {text!r}")
        return v

    return parse


#: An argparse type: an integer >= 1.
count = number(int, lo=1, what="an integer >= 1")


def port(text: str) -> int:
    """An argparse type: a TCP port, 0..65535 (0: any free port)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer port 0..65535; got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be 0..65535 (0: any free port); got {v}")
    return v


def add_command(subparsers, name: str, func: Callable[[argparse.Namespace], dict],
                summary: str, description: str, examples: Sequence[str]) -> argparse.ArgumentParser:
    """Add command ``name`` with the options every command has; ``func(args)`` returns the JSON
    dict.

    Every command gets ``--json``, ``-q/--quiet``, ``-v/--verbose`` (notes and warnings as they
    happen, also before an error), ``--force`` (write even where an output is an input) and
    ``--max-memory SIZE``. Mark paths by their type (:func:`existing_path` for inputs,
    :func:`output_path` / :func:`output_dir` for outputs): :func:`run_command` refuses an output
    that would overwrite an input before the command runs. ``description`` says what the
    command does; ``examples`` are shown under it in ``--help``.
    """
    epilog = "examples:\n" + "\n".join(f"  {e}" for e in examples)
    p = subparsers.add_parser(
        name, help=summary, description=textwrap.dedent(description).strip(), epilog=epilog,
        formatter_class=Formatter,
    )
    p.add_argument("--json", action="store_true",
                   help="print one JSON object with the results as the last line of stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or notes")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="print notes and warnings as they happen; without it they are held back "
                        "when the command fails, so an error is one line")
    p.add_argument("--force", action="store_true",
                   help="write an output even where it is (or is inside) an input; without it "
                        "that is refused, because the input would be lost")
    p.add_argument("--max-memory", type=_size, metavar="SIZE",
                   help="refuse requests that need more memory than SIZE (8G, 512M; default: "
                        "$BLENDRIG_MAX_MEMORY, else half the machine's memory)")
    p.set_defaults(func=func, command=name, _parser=p)
    return p


def emit(args: argparse.Namespace, text: str) -> None:
    """Print human-readable ``text`` unless ``--json`` was given (then only the JSON prints)."""
    if not getattr(args, "json", False):
        _run.print_stdout(text)


def note(args: argparse.Namespace, text: str) -> None:
    """One line on stderr (unless ``--quiet``): facts worth knowing that are not errors.

    While a command runs the line is held and printed when the command succeeds, so that a
    failed command prints its error line only; ``--verbose`` prints it at once."""
    if getattr(args, "quiet", False) and _run.NOTES.get() is None:
        return
    _run.say(" ".join(text.split()))


def face_size_note(args: argparse.Namespace, rig, out, flag: str | None = None) -> None:
    """The one warning line when the face written to ``out`` is under 1 cm or over 10 m across
    (:func:`blendrig.io.face_size.face_size_warning`); ``flag``: how to say its units (default:
    convert's ``--from-units`` on the rig)."""
    from pathlib import Path

    from ..io.face_size import RIG_UNITS_FLAG, face_size_warning

    line = face_size_warning(rig, Path(out).name, flag or RIG_UNITS_FLAG)
    if line:
        note(args, line)


def _show_bar(args: argparse.Namespace, total: int, min_total: int) -> bool:
    return (not getattr(args, "quiet", False) and total >= min_total
            and hasattr(sys.stderr, "isatty") and sys.stderr.isatty())


def progress(args: argparse.Namespace, iterable: Iterable, total: int, desc: str, min_total: int = 2):
    """A tqdm bar on stderr for long jobs; plain iteration when quiet, not a tty, or short."""
    if not _show_bar(args, total, min_total):
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit="chunk", leave=False, file=sys.stderr)


class Bar:
    """A tqdm bar advanced by hand, in the library's progress protocol
    (:func:`blendrig.validate.progress_callback`): ``bar(done, total, message=None)`` sets the
    count and prints the message above the bar; ``bar.write(text)`` prints a line above it."""

    def __init__(self, tqdm_bar):
        self._bar = tqdm_bar

    def __call__(self, done: int, total: int | None = None, message: str | None = None) -> None:
        if total is not None and total != self._bar.total:
            self._bar.total = int(total)
            self._bar.refresh()
        step = int(done) - self._bar.n
        if step > 0:
            self._bar.update(step)
        if message:
            self.write(message)

    def write(self, text: str) -> None:
        self._bar.write(" ".join(text.split()), file=sys.stderr)


@contextmanager
def progress_bar(args: argparse.Namespace, total: int, desc: str, unit: str = "frame",
                 min_total: int = 2):
    """``with progress_bar(args, T, "solving") as bar:`` gives a :class:`Bar` on stderr, or None
    when quiet, stderr is not a tty, or the job is short — pass it on as ``progress=bar`` so
    the library runs its silent path. The bar is gone when the block ends (also on Ctrl-C)."""
    if not _show_bar(args, total, min_total):
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit=unit, leave=False, file=sys.stderr)
    try:
        yield Bar(bar)
    finally:
        bar.close()


#: The most frame indices one ``--frames`` may list (ranges are counted before they are made).
MAX_FRAME_INDICES = 1_000_000


def parse_frames(text: str) -> list[int]:
    """argparse type: ``0,100,200`` or ranges ``0:300:50`` (start:stop:step, stop excluded,
    step >= 1), at most :data:`MAX_FRAME_INDICES` indices in all."""
    usage = (f"frames must be integers separated by commas (e.g. 0,100,200) or start:stop:step "
             f"with step >= 1; got {text!r}")
    out: list[int] = []
    try:
        for item in filter(None, (s.strip() for s in text.split(","))):
            if ":" not in item:
                out.append(int(item))
                continue
            parts = item.split(":")
            if len(parts) > 3 or not parts[1].strip():
                raise ValueError(item)
            start = int(parts[0]) if parts[0].strip() else 0
            stop = int(parts[1])
            step = int(parts[2]) if len(parts) == 3 and parts[2].strip() else 1
            if step < 1:
                raise argparse.ArgumentTypeError(f"frames: the step of {item!r} must be >= 1")
            span = range(start, stop, step)
            if len(out) + len(span) > MAX_FRAME_INDICES:  # counted, not built
                raise argparse.ArgumentTypeError(
                    f"frames: {text!r} lists {len(out) + len(span):,} indices; at most "
                    f"{MAX_FRAME_INDICES:,}")
            out.extend(span)
    except ValueError:
        raise argparse.ArgumentTypeError(usage) from None
    if not out:
        raise argparse.ArgumentTypeError("frames: give at least one frame index")
    if min(out) < 0:
        raise argparse.ArgumentTypeError(f"frames must be >= 0; got {min(out)}")
    return out


def curves_from_file(path, rig, *, animation=None, **options):
    """:func:`blendrig.io.take.curves_for_rig` (an error names the file)."""
    from ..io.take import curves_for_rig

    return curves_for_rig(path, rig, animation=animation, **options)


def weights_for_rig(args: argparse.Namespace, rig, animation, *, fps: float | None = None,
                    clip: bool = False):
    """:func:`blendrig.map_to_rig` with its report as one note on stderr; returns
    ``(times (T,), weights (T, K))``."""
    from ..animation import map_to_rig

    curves = map_to_rig(animation, rig, fps=fps, clip=clip)
    if curves.report():
        note(args, "note: " + curves.report())
    return curves.times, curves.weights


def add_neutral_option(p) -> None:
    """``--neutral NAME``: the neutral of an OBJ/PLY folder (see :func:`load_rig`)."""
    p.add_argument("--neutral", metavar="NAME",
                   help="the neutral mesh of an OBJ or PLY folder whose file names do not say "
                        "which one it is (a file name in the folder, or a path)")


def load_rig(path, neutral: str | None = None):
    """:func:`blendrig.io.take.load_rig`: ``blendrig.load(path)``, with ``neutral=`` for an
    OBJ/PLY folder when ``--neutral`` is given."""
    from ..io.take import load_rig as load

    return load(path, neutral)

