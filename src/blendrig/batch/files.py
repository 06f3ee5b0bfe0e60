"""What a batch knows of its inputs' files without reading them: sizes and modification times.

A resume record (:mod:`blendrig.batch.records`) and a worker's kept rigs
(:mod:`blendrig.batch.worker`) both say "the same files" with these.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["_stat", "rig_files"]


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
