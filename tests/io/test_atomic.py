"""Atomic writes: a failure keeps the old file; results get ordinary permissions."""

import os
import stat

import pytest

from blendrig.atomic import atomic_dir, atomic_path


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


# ---------------------------------------------------------------------------- interrupted writes
def _dead_pid() -> int:
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_the_next_write_removes_what_killed_writers_left(tmp_path):
    from blendrig.atomic import temp_names

    target = tmp_path / "a.txt"
    target.write_text("old")
    dead = _dead_pid()
    stale_file = tmp_path / f".a.txt.blendrig-{dead}-0bad.txt.tmp"
    stale_file.write_text("half")
    stale_dir = tmp_path / f".a.txt.blendrig-{dead}-0bad.new"
    stale_dir.mkdir()
    (stale_dir / "x").write_text("half")
    mine = tmp_path / f".a.txt.blendrig-{os.getpid()}-0own.txt.tmp"  # a write in flight here
    mine.write_text("busy")
    other = tmp_path / ".a.txt.someone-else.tmp"  # not our pattern: never touched
    other.write_text("theirs")
    with atomic_path(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert temp_names(target) == [mine] and other.read_text() == "theirs"


def test_a_writer_killed_between_the_two_renames_gets_its_old_folder_back(tmp_path):
    from blendrig.atomic import clean_stale

    target = tmp_path / "out"
    old = tmp_path / f".out.blendrig-{_dead_pid()}-0bad.old"
    old.mkdir()
    (old / "f").write_text("old data")
    assert clean_stale(target) == [old]
    assert (target / "f").read_text() == "old data" and not old.exists()


def test_folders_are_swapped_in_with_the_target_always_there(tmp_path, monkeypatch):
    """200 replacements of a folder while another thread looks: it is never missing (the
    rename-exchange); the two-rename fallback gives the same result."""
    import threading

    import blendrig.atomic as atomic

    target = tmp_path / "out"
    with atomic_dir(target) as tmp:
        (tmp / "v").write_text("0")
    monkeypatch.setattr(atomic, "_fsync", lambda *a, **k: None)  # speed: the swap is the point
    missing, stop = [], threading.Event()

    def look():
        while not stop.is_set():
            if not os.path.exists(target / "v"):
                missing.append(1)

    watcher = threading.Thread(target=look)
    watcher.start()
    try:
        for i in range(1, 201):
            with atomic_dir(target) as tmp:
                (tmp / "v").write_text(str(i))
    finally:
        stop.set()
        watcher.join()
    assert (target / "v").read_text() == "200" and not atomic.temp_names(target)
    (tmp_path / "probe-a").mkdir()
    (tmp_path / "probe-b").mkdir()
    if atomic._exchange(tmp_path / "probe-a", tmp_path / "probe-b"):  # this file system has it
        assert not missing, f"the folder was missing {len(missing)} times"
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    with atomic_dir(target) as tmp:
        (tmp / "v").write_text("fallback")
    assert (target / "v").read_text() == "fallback" and not atomic.temp_names(target)


def test_files_and_folders_are_flushed_before_the_rename(tmp_path, monkeypatch):
    calls = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(os.readlink(f"/proc/self/fd/{fd}")), real(fd)))
    with atomic_path(tmp_path / "a.bin") as tmp:
        tmp.write_bytes(b"x")
    assert any(".a.bin.blendrig-" in c for c in calls) and str(tmp_path) in calls
    calls.clear()
    with atomic_dir(tmp_path / "d") as tmp:
        for n in "abcde":
            (tmp / n).write_text(n)
    assert sum(".d.blendrig-" in c and c.endswith(tuple("abcde")) for c in calls) == 5
    assert str(tmp_path) in calls


def test_sigterm_during_the_swap_waits_for_it(tmp_path, monkeypatch):
    """A SIGTERM that lands while the new folder is being swapped in is held until the swap and
    the cleanup are done; then its handler runs: new folder in place, nothing left behind."""
    import signal

    import blendrig.atomic as atomic

    class Stop(BaseException):
        pass

    def handler(signum, frame):
        raise Stop()

    target = tmp_path / "out"
    with atomic_dir(target) as tmp:
        (tmp / "v").write_text("old")
    real_tree = atomic._fsync_tree
    monkeypatch.setattr(atomic, "_fsync_tree", lambda root: (os.kill(os.getpid(), signal.SIGTERM), real_tree(root)))
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        with pytest.raises(Stop):
            with atomic_dir(target) as tmp:
                (tmp / "v").write_text("new")
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert (target / "v").read_text() == "new" and not atomic.temp_names(target)


def test_paths_that_cannot_be_written_are_write_errors(tmp_path):
    from blendrig.errors import BlendrigError
    from blendrig.atomic import WriteError

    with pytest.raises(WriteError, match="folder .*nope does not exist"):
        with atomic_path(tmp_path / "nope" / "a.txt"):
            pass
    (tmp_path / "d").mkdir()
    with pytest.raises(WriteError, match="a folder of that name exists; give a file path"):
        with atomic_path(tmp_path / "d"):
            pass
    (tmp_path / "f").write_text("x")
    with pytest.raises(WriteError, match="a file of that name exists; give a folder path"):
        with atomic_dir(tmp_path / "f"):
            pass
    with pytest.raises(BlendrigError, match="path must be a file path .* got int 5"):
        with atomic_path(5):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f"]
