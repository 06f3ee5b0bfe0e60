"""Shared pieces of the command modules: the parser class, common options, output and errors."""

from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

__all__ = [
    "Parser", "Formatter", "UserError", "add_command", "run_command", "EXIT_CLOSED_PIPE", "emit",
    "note", "progress",
    "progress_bar", "Bar",
    "parse_frames", "existing_path", "output_path", "to_jsonable", "weights_for_rig",
]


class UserError(Exception):
    """A problem with the command line that argparse cannot see (exit status 2)."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit status 2)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


class Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's paragraphs and the examples as written."""


def add_command(subparsers, name: str, func: Callable[[argparse.Namespace], dict],
                summary: str, description: str, examples: Sequence[str]) -> argparse.ArgumentParser:
    """Add command ``name`` with ``--json`` and ``--quiet``; ``func(args)`` returns the JSON dict.

    ``description`` says what the command does; ``examples`` are shown under it in ``--help``.
    """
    epilog = "examples:\n" + "\n".join(f"  {e}" for e in examples)
    p = subparsers.add_parser(
        name, help=summary, description=textwrap.dedent(description).strip(), epilog=epilog,
        formatter_class=Formatter,
    )
    p.add_argument("--json", action="store_true",
                   help="print one JSON object with the results as the last line of stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or notes")
    p.set_defaults(func=func, command=name)
    return p


#: Exit status when stdout or stderr is a pipe that closed early (``blendrig info face.glb | head
#: -1``): the environment ended the output, which is no failure of blendrig, so it gets the user
#: error status and nothing more is printed.
EXIT_CLOSED_PIPE = 2


def run_command(args: argparse.Namespace) -> int:
    """Run ``args.func`` and map failures to exit statuses: 2 user error, 1 internal failure.

    A closed stdout or stderr (the reader of a pipe went away) ends the command quietly with
    :data:`EXIT_CLOSED_PIPE`: no traceback, no "internal error", nothing left to flush at exit.
    """
    try:
        return _run(args)
    except BrokenPipeError:
        _quiet_closed_pipes()
        return EXIT_CLOSED_PIPE


def _run(args: argparse.Namespace) -> int:
    from ..errors import BlendrigError

    import warnings

    prog = f"blendrig {args.command}"

    shown: set[str] = set()

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        # library warnings (say, a texture that cannot be decoded) as one line, each once
        text = " ".join(str(message).split())
        if text not in shown:
            shown.add(text)
            print(f"{prog}: warning: {text}", file=sys.stderr, flush=True)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = one_line_warning
            result = args.func(args)
    except BrokenPipeError:
        raise  # run_command ends quietly
    except (BlendrigError, UserError) as exc:
        _fail(prog, str(exc))
        return 2
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        _fail(prog, f"{where}{exc.strerror or exc}")
        return 2
    except KeyboardInterrupt:
        _fail(prog, "interrupted")
        return 130
    except Exception as exc:  # a bug in blendrig: say so, keep the traceback on request
        if os.environ.get("BLENDRIG_DEBUG"):
            import traceback

            traceback.print_exc()
        _fail(prog, f"internal error: {type(exc).__name__}: {exc} "
                    "(set BLENDRIG_DEBUG=1 for the traceback; please report it)")
        return 1
    if getattr(args, "json", False):
        print(json.dumps(to_jsonable(result or {})), flush=True)
    return 0


def _quiet_closed_pipes() -> None:
    """Point a closed stdout/stderr at /dev/null, so that what is still buffered for it cannot
    fail again when the interpreter flushes at exit ("Exception ignored ... BrokenPipeError")."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
            continue  # nothing pending, or the stream still works
        except (BrokenPipeError, OSError, ValueError):
            pass
        try:
            fd = stream.fileno()
        except (AttributeError, OSError, ValueError):
            continue  # not a file descriptor (an in-memory stream): nothing flushes it at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, fd)
        finally:
            os.close(devnull)


def _fail(prog: str, message: str) -> None:
    one_line = " ".join(str(message).split()) or "failed"
    print(f"{prog}: error: {one_line}", file=sys.stderr, flush=True)


def emit(args: argparse.Namespace, text: str) -> None:
    """Print human-readable ``text`` unless ``--json`` was given (then only the JSON prints)."""
    if not getattr(args, "json", False):
        print(text, flush=True)


def note(args: argparse.Namespace, text: str) -> None:
    """One line on stderr (unless ``--quiet``): facts worth knowing that are not errors."""
    if not getattr(args, "quiet", False):
        print(" ".join(text.split()), file=sys.stderr, flush=True)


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


def existing_path(text: str) -> Path:
    """argparse type: a path that must exist (a missing one is a one-line usage error)."""
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file or folder")
    return p


def output_path(text: str) -> Path:
    """argparse type: an output path whose folder must exist."""
    p = Path(text)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: folder {parent} does not exist")
    return p


def parse_frames(text: str) -> list[int]:
    """argparse type: ``0,100,200`` or ranges ``0:300:50`` (start:stop:step, stop excluded)."""
    out: list[int] = []
    try:
        for item in filter(None, (s.strip() for s in text.split(","))):
            if ":" in item:
                parts = [int(x) if x else None for x in item.split(":")]
                start, stop = parts[0] or 0, parts[1]
                step = parts[2] if len(parts) > 2 and parts[2] else 1
                if stop is None or step <= 0:
                    raise ValueError(item)
                out.extend(range(start, stop, step))
            else:
                out.append(int(item))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"frames must be integers separated by commas (e.g. 0,100,200) or start:stop:step; got {text!r}"
        ) from None
    if not out:
        raise argparse.ArgumentTypeError("frames: give at least one frame index")
    if min(out) < 0:
        raise argparse.ArgumentTypeError(f"frames must be >= 0; got {min(out)}")
    return out


def to_jsonable(value: Any) -> Any:
    """A command's result as plain JSON (:func:`blendrig.validate.json_values`); NaN/inf become
    null."""
    from ..validate import json_values

    return json_values(value, "the command's result", nonfinite="null")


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
    """``blendrig.load(path)``, with ``neutral=`` for an OBJ/PLY folder when ``--neutral`` is given."""
    from ..io import load

    if neutral is None:
        return load(path)
    if path.suffix.lower() in (".glb", ".gltf", ".npz"):
        raise UserError(f"--neutral names the neutral mesh of an OBJ or PLY folder; {path} is a "
                        f"{path.suffix} file, which holds its own neutral")
    return load(path, neutral=neutral)
