"""The ``blendrig`` command line: ``blendrig COMMAND ...``.

Thin by design: parse, call the library, print. No algorithm lives here.

Adding a command
----------------
Write ``blendrig/cli/<module>.py`` with ``register(subparsers)``, which adds one sub-parser per
command (use :func:`blendrig.cli._common.add_command`) and sets ``func`` to the function that
runs it. Then list each command it adds in :data:`COMMANDS` (``cli/_commands.py``: command ->
module, one-line summary). Modules are imported only when their command runs (or for ``COMMAND --help``), so
``blendrig --help`` stays fast.

Mark the command's paths by their argparse type (``existing_path`` for inputs, ``output_path``
/ ``output_dir`` for outputs, from :mod:`blendrig.cli._common`): an output that would overwrite
an input is then refused before the command runs (``--force`` writes anyway), and the table of
``tests/fault/test_out_equals_in.py`` must list the new command's paths.

Contract (ARCHITECTURE.md, README "What blendrig promises"): every command has ``--help`` and
``--json`` (one JSON object as the last line of stdout); exit status 0 on success, 2 on a user
or environment error (exactly one line on stderr, no traceback; notes and warnings of a failed
run are held back, ``-v`` shows them), 1 on an internal failure, 130 on Ctrl-C, 143 on SIGTERM.
"""

from __future__ import annotations

import sys
from importlib import import_module
from typing import Sequence

__all__ = ["main", "COMMANDS", "build_parser"]

from ._commands import COMMANDS  # the table, in its own module: cli._grammar reads it too

EPILOG = """\
examples:
  blendrig demo                                  # embedded sample -> ./demo-output
  blendrig info face.glb
  blendrig convert ict/generic_neutral_mesh.obj face.glb --names arkit
  blendrig eval face.glb take.csv -o take.glb
  blendrig render face.glb --weights take.csv --frames 0,100,200 -o sheet.png

Run `blendrig COMMAND --help` for each command's options; add --json for a machine-readable
last line."""


def build_parser(command: str | None = None):
    """The top-level parser; only ``command``'s module is imported (None: none of them)."""
    from ._common import Formatter, Parser

    parser = Parser(
        prog="blendrig", formatter_class=Formatter,
        description="blendrig: build, evaluate, convert and render blendshape facial rigs.",
        epilog=EPILOG,
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"blendrig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    if command is not None:
        # the command's module registers every command it holds (solve + solve-landmarks, ...)
        import_module(f"{__name__}.{COMMANDS[command][0]}").register(sub)
    for name, (_, summary) in COMMANDS.items():
        if name not in sub.choices:
            # A placeholder: enough for the command list in `blendrig --help`.
            sub.add_parser(name, help=summary, add_help=False)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The command named in ``argv`` (the first non-option word), if it is a known one."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
        if word in ("-h", "--help", "--version"):
            return None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``blendrig`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    from ._common import run_command

    args_list = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(args_list)
    try:
        parser = build_parser(command)
        args = parser.parse_args(args_list)
    except SystemExit as exc:  # --help, --version, and argparse usage errors (status 2)
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2 if args_list else 0
    return run_command(args)


def _command_line():
    from ._grammar import COMMAND_LINE

    return COMMAND_LINE


def _register_grammar() -> None:
    """Hand the command line's grammar to :mod:`blendrig.batch` (which never imports the CLI)."""
    from ..batch.take import use_command_line

    use_command_line(_command_line)


_register_grammar()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
