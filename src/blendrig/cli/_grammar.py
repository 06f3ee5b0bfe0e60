"""The command line's grammar, handed to :mod:`blendrig.batch` (which never imports the CLI).

A batch take is a command line of ``blendrig COMMAND``: its options are read by the command's own
parser, its paths found by their argparse types, and its outputs checked against its inputs as
the command checks them. :data:`COMMAND_LINE` gives those to the batch
(:func:`blendrig.batch.take.use_command_line`, registered when :mod:`blendrig.cli` is imported;
:func:`blendrig.batch.run_batch` also takes it as ``command_line=``). It pickles by reference,
so a Dask worker reads a take with the same grammar.
"""

from __future__ import annotations

from importlib import import_module

__all__ = ["CommandLine", "COMMAND_LINE"]


class CommandLine:
    """The grammar of ``blendrig COMMAND`` (:class:`blendrig.batch.take.CommandLine`)."""

    def __init__(self):
        self._parsers: dict = {}

    def parser(self, command: str):
        """The parser of ``blendrig COMMAND`` (built once per process)."""
        if command not in self._parsers:
            from ._commands import COMMANDS
            from ._common import Parser

            top = Parser(prog="blendrig")
            sub = top.add_subparsers(dest="command", parser_class=Parser)
            import_module(f"{__package__}.{COMMANDS[command][0]}").register(sub)
            self._parsers[command] = sub.choices[command]
        return self._parsers[command]

    def path_options(self, parser) -> set:
        """The options of ``parser`` whose values are paths."""
        from pathlib import Path

        from ._paths import OUTPUT_DESTS, existing_path, output_dir, output_path

        out = set()
        for a in parser._actions:
            if a.option_strings and (a.type in (existing_path, output_path, output_dir, Path)
                                     or a.dest in OUTPUT_DESTS):
                out.update(a.option_strings)
        return out

    def roles(self, parser) -> tuple:
        """(input actions, output actions) of ``parser``."""
        from ._paths import _roles

        return _roles(parser)

    def values(self, args, action) -> list:
        """The paths ``action`` holds in ``args``."""
        from ._paths import _values

        return _values(args, action)

    def check(self, parser, args) -> str | None:
        """The command's own refusal of ``args`` (a device path, an output over an input), or None."""
        from ._paths import check_devices, check_paths

        return check_devices(parser, args) or check_paths(parser, args)

    def __reduce__(self):
        return (_command_line, ())


def _command_line() -> CommandLine:
    return COMMAND_LINE


COMMAND_LINE = CommandLine()
