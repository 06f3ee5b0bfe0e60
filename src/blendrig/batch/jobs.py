"""One take of a batch: the command line it stands for, checked on the client, run on a worker.

A take of ``blendrig batch eval`` is exactly ``blendrig eval`` with that take's inputs, output and
options: its options are parsed by the command's own parser (so a batch accepts what the command
accepts, and a bad option is refused before any take runs), and the worker calls the command's
own function, reading its rigs from the worker's kept ones (:func:`blendrig.batch.worker.kept_rigs`).
The outputs are written by the command, atomically. Solve takes run
``blendrig solve``'s steps with the worker's kept rig (:mod:`blendrig.batch.chunked`), and the
batch's own modes (``--backend torch``, ``--lr-only``) are in :mod:`blendrig.batch.modes`.
"""

from __future__ import annotations

import os
import socket
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import BlendrigError
from .manifest import Manifest

__all__ = ["Take", "prepare", "run_take", "failure"]

# column -> the command-line form that gives it (a positional, or an option)
_FORMS = {
    "solve": (("rig", None), ("frames", None), ("output", "-o"), ("markers", "--markers"),
              ("rigid_vertices", "--rigid-vertices")),
    "eval": (("rig", None), ("weights", None), ("output", "-o")),
    "personalize": (("template", "--template"), ("capture", "--capture"), ("output", "-o"),
                    ("capture_weights", "--capture-weights")),
    "transfer": (("source", "--source"), ("target_neutral", "--target-neutral"), ("output", "-o"),
                 ("markers", "--markers")),
}
# the columns that name a rig (its files decide a resume record's fingerprint)
RIG_COLUMNS = ("rig", "template", "source")
# options a take may not set: the batch decides them (output handling, one line per failure)
_REFUSED = ("--json", "-q", "--quiet", "-v", "--verbose", "-h", "--help", "--force")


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

    @property
    def output(self) -> str:
        return self.outputs[0]


_PARSERS: dict = {}


def subparser(command: str):
    """The parser of ``blendrig COMMAND`` (built once per process)."""
    if command not in _PARSERS:
        from importlib import import_module

        from ..cli import COMMANDS
        from ..cli._common import Parser

        top = Parser(prog="blendrig")
        sub = top.add_subparsers(dest="command", parser_class=Parser)
        import_module(f"blendrig.cli.{COMMANDS[command][0]}").register(sub)
        _PARSERS[command] = sub.choices[command]
    return _PARSERS[command]


def _path_options(parser) -> set[str]:
    from pathlib import Path as _P

    from ..cli._paths import OUTPUT_DESTS, existing_path, output_dir, output_path

    out = set()
    for a in parser._actions:
        if a.option_strings and (a.type in (existing_path, output_path, output_dir, _P)
                                 or a.dest in OUTPUT_DESTS):
            out.update(a.option_strings)
    return out


def _absolute(options: tuple, path_opts: set, base: Path) -> list[str]:
    """``options`` with the values of path options made absolute (relative to ``base``)."""
    out, after = [], False
    for tok in options:
        if after:
            p = Path(tok).expanduser()
            out.append(str(p if p.is_absolute() else (base / p).absolute()))
            after = False
            continue
        opt, eq, value = tok.partition("=")
        if opt in path_opts and eq:
            p = Path(value).expanduser()
            out.append(f"{opt}={p if p.is_absolute() else (base / p).absolute()}")
        else:
            out.append(tok)
            after = tok in path_opts
    return out


def parse(command: str, argv) -> object:
    """``argv`` parsed by the command's parser; BlendrigError with argparse's message."""
    import contextlib
    import io

    parser = subparser(command)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return parser.parse_args(list(argv))
    except SystemExit:
        text = " ".join(err.getvalue().split()) or "the options do not parse"
        text = text.replace("blendrig " + command + ": error: ", "").split(" (see `")[0]
        raise BlendrigError(text) from None


def _frame_count(command: str, paths: dict) -> int | None:
    if command != "solve":
        return None
    p = paths["frames"]
    if p.suffix.lower() not in (".npz", ".npy") or not p.is_file():
        return None
    from .frames import open_frames

    try:
        return open_frames(p).T
    except BlendrigError:
        return None  # the take's own run reports what is wrong with it


def prepare(manifest: Manifest) -> list[Take]:
    """The manifest's takes as :class:`Take` objects, checked: every output folder exists (all
    the missing ones named at once), options parse (a bad option is a
    BlendrigError naming the line), no output is an input of any take or inside an input folder,
    and no output is written twice (also through options such as ``--per-frame``). A take whose
    input is missing gets ``error`` (it fails alone, the others run)."""
    from ..cli._paths import _roles, _values, check_devices, check_paths

    command = manifest.command
    _check_output_folders(manifest)
    parser = subparser(command)
    popts = _path_options(parser)
    takes = []
    for i, row in enumerate(manifest.rows):
        bad = [k for k in row.options if k.partition("=")[0] in _REFUSED]
        if bad and bad[0] == "--force":
            raise BlendrigError(f"{row.where}: option --force: a batch never writes over its takes' inputs "
                                "(give the take another output)")
        if bad:
            raise BlendrigError(f"{row.where}: option {bad[0]} is the batch's to set, not a take's")
        argv: list[str] = []
        for col, flag in _FORMS[command]:
            if col in row.paths:
                argv += ([flag] if flag else []) + [str(row.paths[col])]
        argv += _absolute(row.options, popts, manifest.folder)
        error = None
        inputs = [str(row.paths[c]) for c, _ in _FORMS[command] if c in row.paths and c != "output"]
        missing = [p for p in inputs if not os.path.lexists(p)]
        if missing:
            error = f"{missing[0]}: no such file or folder"
            outputs = [str(row.paths["output"])]
        else:
            try:
                args = parse(command, argv)
            except BlendrigError as exc:
                if "no such file or folder" in str(exc):
                    error, args = str(exc), None  # an input given in the options is missing
                else:
                    raise BlendrigError(f"{row.where}: {exc}") from None
            if args is None:
                outputs = [str(row.paths["output"])]
            else:
                problem = check_devices(parser, args) or check_paths(parser, args)
                if problem:  # the command's message, less its --force: the batch's is for its state folder
                    problem = problem.replace(", or --force to write anyway", " (a batch never writes over an input)")
                    raise BlendrigError(f"{row.where}: {problem}")
                ins, outs = _roles(parser)
                inputs = [str(p.absolute()) for a in ins for p in _values(args, a)]
                outputs = [str(row.paths["output"])] + [
                    str(p.absolute()) for a in outs for p in _values(args, a) if a.dest != "output"]
        rigs = tuple(str(row.paths[c]) for c in RIG_COLUMNS if c in row.paths)
        takes.append(Take(i, row.where, row.name, command, tuple(argv), tuple(inputs), tuple(outputs),
                          error, None if error else _frame_count(command, row.paths), rigs=rigs))
    _check_across(takes, {manifest.path.resolve(): "the batch's manifest"})
    return takes


def _check_output_folders(manifest: Manifest) -> None:
    """Every take's output folder exists (the commands write into existing folders): all the
    missing ones in one message, so that a library's manifest is not mended one folder a run."""
    missing: dict = {}
    for row in manifest.rows:
        folder = row.paths["output"].parent
        if not folder.is_dir():
            missing.setdefault(folder, row.where)
    if missing:
        (first, where), n = next(iter(missing.items())), len(missing)
        others = "" if n == 1 else f" ({n - 1} more missing: " + ", ".join(
            str(f) for f in list(missing)[1:4]) + (", ..." if n > 4 else "") + ")"
        raise BlendrigError(f"{where}: the output folder {first} does not exist{others}; create the "
                            f"output folder{'s' if n > 1 else ''} first (mkdir -p)")


def _check_across(takes: list[Take], protected: dict | None = None) -> None:
    """No output is another take's input (or one of ``protected``, path -> what it is: the
    manifest), lies inside an input folder, or is written twice; checked before any take runs."""
    def res(p):
        return Path(p).resolve()

    protected = protected or {}
    inputs: dict = {}
    folders: dict = {}
    for t in takes:
        for p in t.inputs:
            r = res(p)
            inputs.setdefault(r, t)
            if r.is_dir():
                folders.setdefault(r, t)
    written: dict = {}
    for t in takes:
        for p in t.outputs:
            r = res(p)
            if r in written and written[r] is not t:
                raise BlendrigError(f"{t.where}: duplicate output {p} (also written by {written[r].where})")
            written[r] = t
            if r in protected:
                raise BlendrigError(f"{t.where}: output {p} is {protected[r]}; writing it would destroy "
                                    "it: give another output path (a batch never writes over what it reads)")
            if r in inputs:
                raise BlendrigError(f"{t.where}: output {p} is an input of {inputs[r].where}")
            for parent in r.parents:
                if parent in folders:
                    raise BlendrigError(f"{t.where}: output {p} is inside the input folder {parent} "
                                        f"(of {folders[parent].where}); write it elsewhere")


def failure(exc: BaseException) -> str:
    """One line saying why a take failed (what ``blendrig COMMAND`` would print)."""
    from ..cli._run import ENVIRONMENT_ERRNOS, UserError

    if isinstance(exc, (BlendrigError, UserError)):
        return " ".join(str(exc).split())
    if isinstance(exc, OSError) and exc.errno in ENVIRONMENT_ERRNOS:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return f"{where}{exc.strerror or exc}"
    if isinstance(exc, MemoryError):
        return "out of memory"
    return f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"


def _where() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_take(take: Take, func=None) -> dict:
    """Run one take (on a worker): ``{"status": "done" | "failed", "result" | "reason",
    "seconds", "warnings", "worker"}``. Never raises for the take's own failures. ``func(args)``
    replaces the command's own function (default: the batch's mode for the take, if any)."""
    start = time.perf_counter()
    if take.error:
        return {"status": "failed", "reason": take.error, "seconds": 0.0, "warnings": [], "worker": _where()}
    from .worker import compute_threads, kept_rigs

    caught: list = []
    try:
        with compute_threads(), kept_rigs():  # the command's own rig reads: the worker's kept rigs
            result = execute(take.command, take.argv, caught, func=func or _mode(take),
                             max_memory=take.extra.get("max_memory"))
    except Exception as exc:  # the take fails alone; its reason goes into the report
        return {"status": "failed", "reason": failure(exc), "seconds": time.perf_counter() - start,
                "warnings": caught, "worker": _where()}
    return {"status": "done", "result": result, "seconds": time.perf_counter() - start,
            "warnings": caught, "worker": _where()}


def _mode(take: Take):
    """The batch's own function for a take (:mod:`blendrig.batch.modes`), or None: the command's."""
    from . import modes

    if take.command == "eval" and take.extra.get("backend") == "torch":
        return modes.eval_torch(take.extra.get("device", "cpu"))
    if take.command == "personalize" and take.extra.get("lr_only"):
        return modes.lr_only
    return None


#: Words of a note that says what an output could not hold (kept in the take's record).
LOST = ("not written", "not applied", "holds no", "dropped", "not kept", "not shown", "match no target")


def execute(command: str, argv, caught: list | None = None, func=None, max_memory: int | None = None) -> dict:
    """``blendrig COMMAND ARGV``'s function (or ``func(args)``) with its JSON result; warnings
    (one line each) are appended to ``caught``. The memory limit: the take's ``--max-memory``,
    else ``max_memory`` (the batch's), else this process's."""
    from ..cli._run import to_jsonable
    from ..validate import MAX_MEMORY, memory_limit

    args = parse(command, argv)
    args.json, args.quiet, args.verbose = True, True, False
    from ..cli._run import NOTES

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
    return to_jsonable(result or {})
