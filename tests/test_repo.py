"""The repository ships only the library: no large files outside the embedded sample's folder."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LIMIT = 500_000
DATA_FOLDERS = ("src/blendrig/data/",)


def _tracked() -> list[str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.fail("git and the repository's .git are needed to list the tracked files")
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    return [p for p in out.stdout.decode().split("\0") if p]


def test_no_tracked_file_over_500_kb_outside_the_data_folders():
    files = _tracked()
    assert len(files) > 100, "git ls-files listed almost nothing: not the project's checkout"
    big = [(p, (ROOT / p).stat().st_size) for p in files
           if (ROOT / p).is_file() and not p.startswith(DATA_FOLDERS)
           and (ROOT / p).stat().st_size > LIMIT]
    assert not big, f"tracked files over {LIMIT} bytes outside {DATA_FOLDERS}: {big}"


def test_no_npz_debris_at_the_root():
    assert not [p for p in _tracked() if "/" not in p and p.endswith(".npz")]
