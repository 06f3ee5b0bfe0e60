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
import time
from pathlib import Path

from ..errors import BlendrigError
from .manifest import Manifest
from .take import (LOST, RIG_COLUMNS, Take, _path_options, _where, execute, failure, parse,  # noqa: F401 (re-exported)
                   subparser)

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
# options a take may not set: the batch decides them (output handling, one line per failure)
_REFUSED = ("--json", "-q", "--quiet", "-v", "--verbose", "-h", "--help", "--force")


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


def prepare(manifest: Manifest, command_line=None) -> list[Take]:
    """The manifest's takes as :class:`Take` objects, checked: every output folder exists (all
    the missing ones named at once), options parse (a bad option is a
    BlendrigError naming the line), no output is an input of any take or inside an input folder,
    and no output is written twice (also through options such as ``--per-frame``). A take whose
    input is missing gets ``error`` (it fails alone, the others run). ``command_line``: the
    grammar the options are read with (:func:`blendrig.batch.take.command_line`)."""
    from .take import command_line as grammar_of

    grammar = grammar_of(command_line)
    command = manifest.command
    _check_output_folders(manifest)
    parser = subparser(command, grammar)
    popts = _path_options(parser, grammar)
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
                args = parse(command, argv, grammar)
            except BlendrigError as exc:
                if "no such file or folder" in str(exc):
                    error, args = str(exc), None  # an input given in the options is missing
                else:
                    raise BlendrigError(f"{row.where}: {exc}") from None
            if args is None:
                outputs = [str(row.paths["output"])]
            else:
                problem = grammar.check(parser, args)
                if problem:  # the command's message, less its --force: the batch's is for its state folder
                    problem = problem.replace(", or --force to write anyway", " (a batch never writes over an input)")
                    raise BlendrigError(f"{row.where}: {problem}")
                ins, outs = grammar.roles(parser)
                inputs = [str(p.absolute()) for a in ins for p in grammar.values(args, a)]
                outputs = [str(row.paths["output"])] + [
                    str(p.absolute()) for a in outs for p in grammar.values(args, a) if a.dest != "output"]
        rigs = tuple(str(row.paths[c]) for c in RIG_COLUMNS if c in row.paths)
        takes.append(Take(i, row.where, row.name, command, tuple(argv), tuple(inputs), tuple(outputs),
                          error, None if error else _frame_count(command, row.paths), rigs=rigs,
                          grammar=grammar))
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
                             max_memory=take.extra.get("max_memory"), grammar=take.grammar)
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


