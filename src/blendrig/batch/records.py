"""Resume records: a finished output says what produced it, so a rerun skips it.

After a take succeeds the batch writes one small JSON record into the state folder (one file per
output, named by a hash of the output's path), atomically. It holds the take's *fingerprint* —
the command, its full argument list (absolute paths, options), blendrig's version and each
input's size and modification time (of an OBJ/PLY rig given by its neutral file, also of its
target files and sidecar: blendrig.io reads them from beside the neutral) — and the output's own
size and modification time. A rerun
skips a take exactly when its record exists, the fingerprint is the same, and every output is
still there as written. A changed option, a touched input, a new blendrig version or a removed or
replaced output runs the take again. Inputs are compared by size and mtime, not by content: a
content hash would read the whole capture library on every rerun.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from .jobs import Take

__all__ = ["fingerprint", "record_path", "is_finished", "write_record", "output_state", "rig_files"]

RECORD_VERSION = 1


def _stat(path: str) -> list:
    """[size, mtime_ns] of a file; of a folder, the sum and the latest over its files."""
    p = Path(path)
    try:
        if p.is_dir():
            size, mtime, n = 0, p.stat().st_mtime_ns, 0
            for root, _, files in os.walk(p):
                for f in files:
                    s = os.stat(os.path.join(root, f))
                    size, mtime, n = size + s.st_size, max(mtime, s.st_mtime_ns), n + 1
            return [size, mtime, n]
        s = p.stat()
        return [s.st_size, s.st_mtime_ns]
    except OSError:
        return [None, None]


def rig_files(path: str) -> list | None:
    """[[file, size, mtime_ns], ...] of an OBJ/PLY rig given by its neutral file: the neutral,
    the target files and the sidecar that blendrig.io's folder rule reads with it; None for any
    other input (a folder's files are in :func:`_stat` already) or one that is not such a rig."""
    from ..errors import BlendrigError
    from ..io._folder import SIDECAR, find_rig_files

    p = Path(path)
    if p.suffix.lower() not in (".obj", ".ply") or not p.is_file():
        return None
    try:
        files = find_rig_files(p, p.suffix.lower())
    except (BlendrigError, OSError):
        return None  # the take's own run says what is wrong with it
    paths = [files.neutral, *(f for _, f in files.targets), files.folder / SIDECAR]
    return [[str(f), *_stat(str(f))] for f in paths if f.exists()]


def fingerprint(take: Take) -> dict:
    """What produced a take's outputs (see the module docstring)."""
    from .. import __version__

    out = {"version": RECORD_VERSION, "blendrig": __version__, "command": take.command,
           "argv": list(take.argv), "inputs": {p: _stat(p) for p in take.inputs}}
    rigs = {p: rig_files(p) for p in take.rigs}
    if any(rigs.values()):  # only then: the records of other rigs keep their fingerprint
        out["rig_files"] = {p: f for p, f in rigs.items() if f}
    if take.extra.get("lr_only"):  # another rig than the full pipeline's (a backend is not)
        out["mode"] = "lr-only"
    return out


def output_state(take: Take) -> dict:
    return {p: _stat(p) for p in take.outputs if os.path.lexists(p)}


def record_path(state: Path, take: Take) -> Path:
    key = hashlib.sha1(str(Path(take.output).resolve()).encode()).hexdigest()[:20]
    return Path(state) / "records" / f"{key}.json"


def is_finished(state: Path, take: Take) -> bool:
    """Whether ``take`` finished before with the same fingerprint and its outputs are unchanged."""
    p = record_path(state, take)
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(rec, dict) or rec.get("fingerprint") != fingerprint(take):
        return False
    outputs = rec.get("outputs")
    return isinstance(outputs, dict) and Path(take.output).exists() and outputs == output_state(take)


def write_record(state: Path, take: Take, outcome: dict) -> Path:
    """Record that ``take`` finished (atomically; after its outputs are written)."""
    from ..atomic import atomic_path

    p = record_path(state, take)
    p.parent.mkdir(parents=True, exist_ok=True)
    rec = {"fingerprint": fingerprint(take), "outputs": output_state(take), "take": take.name,
           "where": take.where, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "seconds": outcome.get("seconds"), "worker": outcome.get("worker")}
    with atomic_path(p) as tmp:
        Path(tmp).write_text(json.dumps(rec, indent=1) + "\n")
    return p
