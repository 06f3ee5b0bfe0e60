"""Batch manifests: which takes to run, with their inputs, outputs and options.

A manifest is a CSV (a header row, then one take per row) or a JSON file (a list of take
objects, or ``{"options": ..., "takes": [...]}`` whose ``options`` every take gets first).
Its columns (keys) are the command's inputs and ``output``, optionally ``take`` (a name for the
report) and ``options`` (more options of the command, as on its command line:
``--l2 0.1 --rigid``). Relative paths are relative to the manifest's folder, also paths given
inside ``options``.

======================  ====================================  ===========================
command                 required columns                       optional columns
======================  ====================================  ===========================
solve                   rig, frames, output                    markers, rigid_vertices
eval                    rig, weights, output                   (none)
personalize             template, capture, output              capture_weights
transfer                source, target_neutral, output         markers
======================  ====================================  ===========================
"""

from __future__ import annotations

import csv
import json
import shlex
from dataclasses import dataclass
from pathlib import Path

from ..errors import BlendrigError

__all__ = ["COMMANDS", "Row", "Manifest", "read_manifest", "MAX_TAKES"]

#: command -> (required input columns, optional input columns). Every command has ``output``.
COMMANDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "solve": (("rig", "frames"), ("markers", "rigid_vertices")),
    "eval": (("rig", "weights"), ()),
    "personalize": (("template", "capture"), ("capture_weights",)),
    "transfer": (("source", "target_neutral"), ("markers",)),
}
#: Columns every manifest may have besides the inputs.
COMMON = ("output", "take", "options")
#: Takes one manifest may list at most (a larger library is split into several manifests).
MAX_TAKES = 100_000


@dataclass(frozen=True)
class Row:
    """One take as the manifest gives it.

    Attributes
    ----------
    where : str            "manifest.csv line 4" / "manifest.json take 3" (for messages)
    name : str             the ``take`` column, else the output's file name
    paths : dict           column -> absolute path (inputs and ``output``)
    options : tuple of str the command's extra options, shell-split, paths made absolute later
    """

    where: str
    name: str
    paths: dict
    options: tuple[str, ...]


@dataclass(frozen=True)
class Manifest:
    """A read manifest: its file, the command and its rows (in the manifest's order)."""

    path: Path
    command: str
    rows: tuple[Row, ...]

    @property
    def folder(self) -> Path:
        return self.path.parent


def _split(text, where: str) -> tuple[str, ...]:
    if text is None or text == "":
        return ()
    if isinstance(text, list) and all(isinstance(t, str) for t in text):
        return tuple(text)
    if not isinstance(text, str):
        raise BlendrigError(f"{where} must be a string or a list of strings; got {type(text).__name__}")
    try:
        return tuple(shlex.split(text))
    except ValueError as exc:
        raise BlendrigError(f"{where} {text!r} do not parse ({exc})") from None


def _records(path: Path) -> tuple[list[tuple[str, dict]], tuple[str, ...], list[str] | None]:
    """(where, values) per take, the options every take gets first, and the CSV header."""
    suffix = path.suffix.lower()
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise BlendrigError(f"{path}: not a text file (a manifest is CSV or JSON)") from None
    if suffix == ".json":
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise BlendrigError(f"{path}: not valid JSON ({exc})") from None
        common: tuple[str, ...] = ()
        if isinstance(data, dict):
            unknown = sorted(set(data) - {"options", "takes"})
            if unknown or "takes" not in data:
                raise BlendrigError(f"{path}: a JSON manifest is a list of takes or an object with "
                                    f"'takes' (and optionally 'options'); got keys {sorted(data)}")
            common = _split(data.get("options"), f"{path}: options")
            data = data["takes"]
        if not isinstance(data, list) or not all(isinstance(t, dict) for t in data):
            raise BlendrigError(f"{path}: 'takes' must be a list of objects (one per take)")
        return [(f"{path.name} take {i + 1}", t) for i, t in enumerate(data)], common, None
    if suffix != ".csv":
        raise BlendrigError(f"{path}: a manifest is a .csv or .json file; got {path.suffix or 'no suffix'!r}")
    reader = csv.reader(text.splitlines())
    try:
        header = next(reader)
    except StopIteration:
        raise BlendrigError(f"{path}: empty manifest (a header row, then one take per row)") from None
    except csv.Error as exc:
        raise BlendrigError(f"{path}: line 1: {exc}") from None
    header = [h.strip().lower().replace("-", "_") for h in header]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise BlendrigError(f"{path}: line 1: column {dup!r} appears twice")
    out = []
    try:
        for values in reader:
            line = reader.line_num
            if not any(v.strip() for v in values):
                continue
            if len(values) != len(header):
                raise BlendrigError(f"{path}: line {line}: {len(values)} fields; the header has {len(header)}")
            out.append((f"{path.name} line {line}", dict(zip(header, (v.strip() for v in values)))))
    except csv.Error as exc:
        raise BlendrigError(f"{path}: line {reader.line_num}: {exc}") from None
    return out, (), header


def read_manifest(path, command: str) -> Manifest:
    """Read and check a manifest for ``command`` (see the module docstring).

    Raises BlendrigError naming the file and the line (or take) for: an unknown command, missing
    or unknown columns, an empty required value, a non-string value, no takes, more than
    :data:`MAX_TAKES`, and two takes with the same output (paths are compared resolved).
    """
    if command not in COMMANDS:
        raise BlendrigError(f"command must be one of {', '.join(COMMANDS)}; got {command!r}")
    path = Path(path)
    if not path.is_file():
        raise BlendrigError(f"{path}: no such manifest file")
    required, optional = COMMANDS[command]
    need = required + ("output",)
    allowed = set(need) | set(optional) | set(COMMON)
    records, common, header = _records(path)
    describe = f"a {command} manifest needs columns {', '.join(need)}" + (
        f" (optional: {', '.join(optional + ('take', 'options'))})")

    def check(where, present, what: str) -> None:
        """The one check of a header's columns and of each record's keys."""
        missing = [c for c in need if c not in present]
        if missing:
            raise BlendrigError(f"{where}: missing {what}{', '.join(missing)}; {describe}")
        unknown = [c for c in present if c not in allowed]
        if unknown:
            raise BlendrigError(f"{where}: unknown {what or 'key(s) '}{', '.join(unknown)}; {describe}")

    if header is not None:
        check(path, header, "column(s) ")
    if not records:
        raise BlendrigError(f"{path}: no takes in the manifest")
    if len(records) > MAX_TAKES:
        raise BlendrigError(f"{path}: {len(records):,} takes; at most {MAX_TAKES:,} per manifest (split it)")
    base = path.parent
    rows, seen = [], {}

    for where, values in records:
        keys = {str(k).strip().lower().replace("-", "_"): v for k, v in values.items()}
        if len(keys) != len(values):  # "output" and "Output": which one was meant is not ours to guess
            spelled: dict = {}
            for k in values:
                spelled.setdefault(str(k).strip().lower().replace("-", "_"), []).append(str(k))
            dup = next(v for v in spelled.values() if len(v) > 1)
            raise BlendrigError(f"{where}: keys {' and '.join(repr(d) for d in dup)} name the same column "
                                "(keys are compared without case); keep one")
        check(where, keys, "")
        paths = {}
        for col in need + optional:
            value = keys.get(col)
            if value is None or (isinstance(value, str) and not value.strip()):
                if col in need:
                    raise BlendrigError(f"{where}: empty {col}; {describe}")
                continue
            if not isinstance(value, str):
                raise BlendrigError(f"{where}: {col} must be a path (a string); got {value!r}")
            if "\x00" in value:
                raise BlendrigError(f"{where}: {col} {value!r} holds a NUL byte, which no path can hold")
            p = Path(value).expanduser()
            paths[col] = (p if p.is_absolute() else base / p).absolute()
        out = paths["output"].resolve()
        if out in seen:
            raise BlendrigError(f"{where}: duplicate output {keys['output']} (also the output of {seen[out]})")
        seen[out] = where
        name = keys.get("take") or paths["output"].name
        options = common + _split(keys.get("options"), f"{where}: options")
        if any("\x00" in o for o in options):
            raise BlendrigError(f"{where}: options {list(options)!r} hold a NUL byte, which no option or "
                                "path can hold")
        rows.append(Row(where, str(name), paths, options))
    return Manifest(path.absolute(), command, tuple(rows))
