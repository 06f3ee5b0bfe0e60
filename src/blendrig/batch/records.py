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

from .files import _stat, rig_files  # noqa: F401 (rig_files re-exported)
from .take import Take

__all__ = ["fingerprint", "record_path", "is_finished", "write_record", "output_state", "rig_files"]

RECORD_VERSION = 1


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
