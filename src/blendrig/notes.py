"""Note lines: what a step could not keep or chose for the user, said in one line each.

:func:`say` prints a note on stderr, or, while :data:`NOTES` holds a list in this thread's
context, appends it there (a batch take's notes go into its record; the CLI holds a command's
notes until it succeeds, see ``blendrig.cli._run``).
"""

from __future__ import annotations

import contextvars
import sys

__all__ = ["NOTES", "say", "to_stderr"]

#: While set (in this thread's context), note lines go into this list instead of stderr.
NOTES: contextvars.ContextVar = contextvars.ContextVar("blendrig_notes", default=None)


def say(line: str) -> None:
    """One note line: into :data:`NOTES` when it is set, else on stderr."""
    collect = NOTES.get()
    if collect is not None:
        collect.append(str(line))
        return
    to_stderr(line)


def to_stderr(line: str) -> None:
    """``line`` on stderr; a broken pipe is raised (the command's status is the reader's), any
    other failure (a full or closed stderr) is dropped: there is nowhere left to say it."""
    try:
        print(line, file=sys.stderr, flush=True)
    except BrokenPipeError:
        raise
    except OSError:
        pass
