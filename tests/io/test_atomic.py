"""Atomic writes: a failure keeps the old file; results get ordinary permissions."""

import os
import stat

import pytest

from blendrig.io.atomic import atomic_dir, atomic_path


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_new_file_gets_umask_mode_and_existing_file_keeps_its_mode(tmp_path):
    umask = os.umask(0o022)
    try:
        new = tmp_path / "new.bin"
        with atomic_path(new) as tmp:
            tmp.write_bytes(b"x")
        assert stat.S_IMODE(new.stat().st_mode) == 0o644
        old = tmp_path / "old.bin"
        old.write_bytes(b"y")
        os.chmod(old, 0o640)
        with atomic_path(old) as tmp:
            tmp.write_bytes(b"z")
        assert stat.S_IMODE(old.stat().st_mode) == 0o640 and old.read_bytes() == b"z"
        folder = tmp_path / "out"
        with atomic_dir(folder) as tmp:
            (tmp / "f").write_text("1")
        assert stat.S_IMODE(folder.stat().st_mode) == 0o755
    finally:
        os.umask(umask)
