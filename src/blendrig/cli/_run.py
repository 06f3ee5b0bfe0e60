"""How every command runs (private): the checks before it, exit statuses, the one error line,
held notes and warnings, closed and full output streams, SIGTERM.

:func:`run_command` is the one place a command's failures become exit statuses, so every
command, whoever writes it, keeps the contract of ARCHITECTURE.md and the README ("What blendrig
promises").
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any


from ..errors import ENVIRONMENT_ERRNOS, UsageError as UserError  # noqa: F401  (UserError: the commands' name)
from ..notes import NOTES  # noqa: F401  (a batch take's notes: blendrig.notes)


class Terminated(BaseException):
    """SIGTERM arrived: unwinds like Ctrl-C, so atomic writes remove their temporary files."""


#: Exit status when stdout or stderr is a pipe that closed early (``blendrig info face.glb | head
#: -1``): the reader took what it wanted and went away, which is no failure (issue 26: 0, and
#: nothing on stderr, every time, whether the reader left before the output or after it).
EXIT_CLOSED_PIPE = 0
#: Exit status after SIGTERM (128 + 15, as a shell reports a process killed by it).
EXIT_TERMINATED = 143

class _Held:
    """The notes and warnings of the running command: printed when it succeeds, dropped (and
    counted in the error line) when it fails, printed as they come with ``--verbose``."""

    def __init__(self, verbose: bool):
        self.verbose = verbose
        self.lines: list[str] = []

    def say(self, line: str) -> None:
        if self.verbose:
            _to_stderr(line)
        else:
            self.lines.append(line)

    def release(self) -> None:
        for line in self.lines:
            _to_stderr(line)
        self.lines = []


_held: _Held | None = None


def _to_stderr(line: str) -> None:
    from ..notes import to_stderr

    to_stderr(line)


class _StreamError(Exception):
    """stdout could not be written (a full device): the environment's failure (exit 2)."""

    def __init__(self, exc: OSError):
        super().__init__(f"cannot write to standard output: {exc.strerror or exc}")


def run_command(args: argparse.Namespace) -> int:
    """Run ``args.func`` and map failures to exit statuses: 2 user or environment error, 1
    internal failure, 130 Ctrl-C, 143 SIGTERM.

    Before the command runs, outputs that would overwrite inputs are refused (``--force``
    skips that). A user error is exactly one line on stderr: notes and warnings of the failed
    run are held back (``-v`` prints them as they come). A closed stdout or stderr (the reader
    of a pipe went away) ends the command quietly with :data:`EXIT_CLOSED_PIPE`, as Unix tools
    do; a full one (``> /dev/full``) is a one-line error.
    """
    import signal
    import threading

    global _held
    previous = previous_int = None
    termed: list[int] = []
    if threading.current_thread() is threading.main_thread():
        def on_term(signum, frame):
            termed.append(signum)
            raise Terminated()

        previous = signal.signal(signal.SIGTERM, on_term)
        # Ctrl-C (SIGINT) raises KeyboardInterrupt, also where the process was started with
        # SIGINT ignored (a shell's background job, `cmd &`, inherits SIG_IGN), so that it ends
        # every command with 130 and its outputs written, as SIGTERM does
        previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    hook = sys.unraisablehook

    def unraisable(info):
        # Terminated raised inside a __del__ or a finalizer is swallowed there; `termed` ends
        # the command below, so it needs no traceback on stderr
        # (and after SIGTERM, a finalizer's complaint about the half-closed file it interrupted)
        if not termed and not (isinstance(info.exc_type, type) and issubclass(info.exc_type, Terminated)):
            hook(info)

    sys.unraisablehook = unraisable
    _held = _Held(bool(getattr(args, "verbose", False)))
    try:
        code = _run(args)
        if termed and code == 0:
            # the handler's exception was swallowed where Python ignores exceptions (a __del__
            # or a finalizer run by the garbage collector mid-command): the command finished
            # (its writes are whole), and SIGTERM still ends it as SIGTERM does
            _fail(f"blendrig {args.command}", "terminated")
            return EXIT_TERMINATED
        return code
    except BrokenPipeError:
        _quiet_closed_pipes()
        # the command did its work: its notes are said as when the reader stays (the same
        # stderr every time, whenever the reader left), unless stderr is what closed
        if _held is not None:
            try:
                for line in _held.lines:
                    print(line, file=sys.stderr, flush=True)
            except (OSError, ValueError):
                _quiet_closed_pipes()
            _held.lines = []
        return EXIT_CLOSED_PIPE
    except Terminated:  # arrived while _run was already handling another exception
        _fail(f"blendrig {args.command}", "terminated")
        return EXIT_TERMINATED
    finally:
        _held = None
        sys.unraisablehook = hook
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)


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
            _held.say(f"{prog}: warning: {text}")

    try:
        with warnings.catch_warnings():
            warnings.showwarning = one_line_warning
            result = _call(args)
        if getattr(args, "json", False):
            # the result first: when stdout is closed or full, the held notes stay held
            print_stdout(json.dumps(to_jsonable(result or {})))
        _held.release()
    except BrokenPipeError:
        raise  # run_command ends quietly
    except (BlendrigError, UserError, _StreamError) as exc:
        _fail(prog, str(exc))
        return 2
    except OSError as exc:
        if exc.errno not in ENVIRONMENT_ERRNOS:
            return _internal(prog, exc)
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        _fail(prog, f"{where}{exc.strerror or exc}")
        return 2
    except MemoryError:
        _fail(prog, "out of memory (the machine has less free memory than this job needs; "
                    "--max-memory lowers the limit blendrig checks requests against)")
        return 2
    except KeyboardInterrupt:
        _fail(prog, "interrupted")
        return 130
    except Terminated:
        _fail(prog, "terminated")
        return EXIT_TERMINATED
    except Exception as exc:  # a bug in blendrig: say so, keep the traceback on request
        if _caused_by_term(exc):
            # SIGTERM interrupted a library's cleanup (zipfile closing a half-written member),
            # which then raised its own error over ours: still a termination
            _fail(prog, "terminated")
            return EXIT_TERMINATED
        return _internal(prog, exc)
    return 0


def _caused_by_term(exc: BaseException) -> bool:
    """Whether ``exc`` was raised while a :class:`Terminated` was being handled."""
    seen = 0
    while exc is not None and seen < 32:
        if isinstance(exc, Terminated):
            return True
        exc, seen = exc.__context__, seen + 1
    return False


def _call(args: argparse.Namespace):
    """The command, after the checks every command gets (outputs vs inputs, memory limit)."""
    from ..validate import MAX_MEMORY, memory_limit
    from ._paths import check_devices, check_paths

    parser = getattr(args, "_parser", None)
    if parser is not None:
        problem = check_devices(parser, args) or (None if getattr(args, "force", False)
                                                  else check_paths(parser, args))
        if problem:
            raise UserError(problem)
    limit = getattr(args, "max_memory", None)
    with memory_limit(MAX_MEMORY if limit is None else limit):
        return args.func(args)


def _internal(prog: str, exc: BaseException) -> int:
    if os.environ.get("BLENDRIG_DEBUG"):
        import traceback

        traceback.print_exception(exc)
    _fail(prog, f"internal error: {type(exc).__name__}: {exc} "
                "(set BLENDRIG_DEBUG=1 for the traceback; please report it)")
    return 1


def print_stdout(text: str) -> None:
    try:
        print(text, flush=True)
    except BrokenPipeError:
        raise
    except OSError as exc:  # a full device: say so once, and leave nothing to flush at exit
        _quiet_closed_pipes()
        raise _StreamError(exc) from None


def _quiet_closed_pipes() -> None:
    """Point a closed or full stdout/stderr at /dev/null, so that what is still buffered for it
    cannot fail again when the interpreter flushes at exit ("Exception ignored ...")."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
            continue  # nothing pending, or the stream still works
        except (OSError, ValueError):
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
    held = len(_held.lines) if _held is not None else 0
    if held:
        one_line += f" ({held} note(s) or warning(s) held back; -v shows them)"
        _held.lines = []
    try:
        _to_stderr(f"{prog}: error: {one_line}")
    except BrokenPipeError:  # stderr closed: the error still ends the command with its status
        _quiet_closed_pipes()


def say_now(line: str) -> None:
    """A line printed at once, also while a command runs (an address the user needs now)."""
    _to_stderr(line)


def say(line: str) -> None:
    """A note line: held while a command runs (printed when it succeeds), else printed."""
    collect = NOTES.get()
    if collect is not None:
        collect.append(line)
        return
    if _held is not None:
        _held.say(line)
    else:
        _to_stderr(line)


def to_jsonable(value: Any) -> Any:
    """A command's result as plain JSON (:func:`blendrig.validate.json_values`); NaN/inf become
    null."""
    from ..validate import json_values

    return json_values(value, "the command's result", nonfinite="null")


