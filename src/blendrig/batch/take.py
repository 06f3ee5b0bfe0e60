"""A take of a batch as data, and running its command line: the bottom of :mod:`blendrig.batch`.

:class:`Take` is what the client checked and a worker runs; :func:`parse` reads a take's
arguments with the command's own parser; :func:`execute` runs the command's function (or a
batch mode's) on them, its notes and warnings kept for the take's record; :func:`failure` says
in one line why a take failed.
"""

from __future__ import annotations

import os
import socket
import warnings
from dataclasses import dataclass, field
from typing import Protocol

from ..errors import BlendrigError

__all__ = ["Take", "CommandLine", "use_command_line", "command_line", "subparser", "parse", "execute",
           "failure", "LOST", "RIG_COLUMNS"]

# the columns that name a rig (its files decide a resume record's fingerprint)
RIG_COLUMNS = ("rig", "template", "source")


@dataclass(frozen=True)
class Take:
    """A take ready to run.

    Attributes
    ----------
    index : int          its position in the manifest
    where, name : str    where the manifest gives it; its name in the report
    command : str        "solve", "eval", "personalize" or "transfer"
    argv : tuple of str  the command's arguments (absolute paths)
    inputs, outputs : tuple of str   every path it reads / writes (the main output first)
    error : str or None  why it cannot run (a missing input): it fails without running
    frames : int or None its frame count when known from a header (long solve takes are split)
    rigs : tuple of str  the inputs that are rigs (the rig, template or source column)
    grammar : CommandLine or None   the command line it is read with (None: the registered one)
    """

    index: int
    where: str
    name: str
    command: str
    argv: tuple
    inputs: tuple
    outputs: tuple
    error: str | None = None
    frames: int | None = None
    extra: dict = field(default_factory=dict)
    rigs: tuple = ()
    grammar: object = None

    @property
    def output(self) -> str:
        return self.outputs[0]


class CommandLine(Protocol):
    """What a batch needs of the command line its takes are written in (``blendrig COMMAND``'s
    grammar, ``COMMAND_LINE`` of ``blendrig.cli._grammar``). The batch depends on no CLI
    module: the grammar is handed to it (:func:`use_command_line`, or ``command_line=``)."""

    def parser(self, command: str): ...
    def path_options(self, parser) -> set: ...
    def roles(self, parser) -> tuple: ...
    def values(self, args, action) -> list: ...
    def check(self, parser, args) -> str | None: ...


_REGISTERED: list = [None]


def use_command_line(factory) -> None:
    """Register the grammar takes are read with by default: ``factory()`` gives it (called when
    first needed). The command line (``blendrig.cli``) registers its own when it loads."""
    if not callable(factory):
        raise BlendrigError(f"factory must be a callable returning a CommandLine; got {type(factory).__name__}")
    _REGISTERED[0] = factory


def command_line(given=None):
    """``given``, else the registered grammar; a BlendrigError when there is none."""
    if given is not None:
        return given
    if _REGISTERED[0] is None:
        raise BlendrigError("a batch reads its takes' options with the command line's grammar: "
                            "load the blendrig command line first (blendrig.cli registers its "
                            "grammar) or pass command_line=")
    return _REGISTERED[0]()


def subparser(command: str, grammar=None):
    """The parser of ``blendrig COMMAND`` (``grammar``: see :func:`command_line`)."""
    return command_line(grammar).parser(command)


def _path_options(parser, grammar=None) -> set[str]:
    return command_line(grammar).path_options(parser)


def parse(command: str, argv, grammar=None) -> object:
    """``argv`` parsed by the command's parser; BlendrigError with argparse's message."""
    import contextlib
    import io

    parser = subparser(command, grammar)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return parser.parse_args(list(argv))
    except SystemExit:
        text = " ".join(err.getvalue().split()) or "the options do not parse"
        text = text.replace("blendrig " + command + ": error: ", "").split(" (see `")[0]
        raise BlendrigError(text) from None


def failure(exc: BaseException) -> str:
    """One line saying why a take failed (what ``blendrig COMMAND`` would print)."""
    from ..errors import ENVIRONMENT_ERRNOS, UsageError

    if isinstance(exc, (BlendrigError, UsageError)):
        return " ".join(str(exc).split())
    if isinstance(exc, OSError) and exc.errno in ENVIRONMENT_ERRNOS:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return f"{where}{exc.strerror or exc}"
    if isinstance(exc, MemoryError):
        return "out of memory"
    return f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"


def _where() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _where() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


#: Words of a note that says what an output could not hold (kept in the take's record).
LOST = ("not written", "not applied", "holds no", "dropped", "not kept", "not shown", "match no target")


def execute(command: str, argv, caught: list | None = None, func=None, max_memory: int | None = None,
            grammar=None) -> dict:
    """``blendrig COMMAND ARGV``'s function (or ``func(args)``) with its JSON result; warnings
    (one line each) are appended to ``caught``. The memory limit: the take's ``--max-memory``,
    else ``max_memory`` (the batch's), else this process's."""
    from ..validate import MAX_MEMORY, json_values, memory_limit

    args = parse(command, argv, grammar)
    args.json, args.quiet, args.verbose = True, True, False
    from ..notes import NOTES

    notes: list = []
    token = NOTES.set(notes)  # the take's notes (what an output cannot hold) go into its record
    try:
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            limit = getattr(args, "max_memory", None)
            limit = limit if limit is not None else max_memory
            with memory_limit(MAX_MEMORY if limit is None else limit):
                result = (func or args.func)(args)
    finally:
        NOTES.reset(token)
    if caught is not None:
        from ..io.face_size import PHRASE

        caught.extend(dict.fromkeys([" ".join(str(w.message).split()) for w in got]
                                    + [n for n in notes if any(w in n for w in LOST) or PHRASE in n]))
    return json_values(result or {}, "the command's result", nonfinite="null")
