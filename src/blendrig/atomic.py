"""Atomic writes: write beside the target, make it durable, then swap it in by one rename.

What a reader of the target sees is the old content or the new one, never a part of either,
even when the writer is killed (SIGKILL, power loss) at any instant:

* a file is written to a temporary name beside the target, flushed to disk (fsync), renamed
  over the target, and the folder is fsynced so the rename itself is durable;
* a folder is built under a temporary name beside the target, every file and folder in it is
  fsynced, and it is swapped with the old folder by ``renameat2(RENAME_EXCHANGE)`` (Linux 3.15+,
  through ctypes): the target name always exists. Where the platform or file system has no
  exchange, the old folder is renamed aside and the new one renamed in; between those two
  renames (microseconds) the target name does not exist, and a writer killed exactly then leaves
  the old folder under its temporary name, which the next write to the target renames back.

Temporary names are ``.NAME.blendrig-PID-TOKEN...`` (PID the writer's process id). A writer
removes its own on any exception, SIGTERM included (the CLI turns SIGTERM into an exception).
A writer killed by SIGKILL cannot; the next write to the same target removes the stale ones of
writers no longer running (:func:`clean_stale`).

Failures of the file system (read-only folder, no permission, disk full) are a
:class:`WriteError` naming the target: a user or environment error, not a bug.
"""

from __future__ import annotations

import contextlib
import errno as _errno
import os
import secrets
import shutil
from pathlib import Path
from typing import Iterator

from .errors import BlendrigError, WriteError

__all__ = ["atomic_path", "atomic_dir", "WriteError", "clean_stale", "temp_names", "TEMP_TAG"]

#: Marks blendrig's temporary names: ``.NAME.blendrig-PID-TOKEN...``.
TEMP_TAG = "blendrig"

# errno values that say something about the environment of a write (the folder, the disk, the
# permissions), never about blendrig: they become a WriteError with a readable reason.
WRITE_ERRNOS = {
    _errno.EROFS: "the file system is read-only",
    _errno.EACCES: "permission denied",
    _errno.EPERM: "operation not permitted",
    _errno.ENOSPC: "no space left on the device",
    _errno.EDQUOT: "disk quota exceeded",
    _errno.EFBIG: "the file is too large for the file system",
    _errno.ENAMETOOLONG: "the file name is too long",
    _errno.EIO: "input/output error",
    _errno.EEXIST: "a file of that name appeared meanwhile",
    _errno.ENOTDIR: "a part of the path is not a folder",
    _errno.EISDIR: "it is a folder",
    _errno.ELOOP: "too many symbolic links",
}


def _as_path(path, name: str = "path") -> Path:
    if isinstance(path, (str, os.PathLike)) and not isinstance(path, bytes):
        p = Path(path)
        if str(p):
            return p
    raise BlendrigError(f"{name} must be a file path (str or os.PathLike); got {type(path).__name__} {path!r:.60}")


def _parent(target: Path) -> Path:
    return target.parent if str(target.parent) else Path(".")


def _reason(exc: OSError, target: Path, folder: Path | None = None) -> str:
    """Why a write failed, in words; ``folder`` when the temporary name could not be made."""
    text = WRITE_ERRNOS.get(exc.errno or -1, exc.strerror or str(exc))
    if folder is not None:
        text = f"in folder {folder}: {text}"
    return text + ("; the existing one is unchanged" if os.path.lexists(target) else "")


def _check_parent(target: Path) -> Path:
    parent = _parent(target)
    if not parent.is_dir():
        raise WriteError(target, f"folder {parent} does not exist" if not parent.exists()
                         else f"{parent} is not a folder")
    return parent


def temp_names(target) -> list[Path]:
    """blendrig's temporary files and folders of ``target`` (its own and stale ones)."""
    target = Path(target)
    parent = _parent(target)
    head = f".{target.name}.{TEMP_TAG}-"
    try:
        return sorted(parent / n for n in os.listdir(parent) if n.startswith(head))
    except OSError:
        return []


def _writer_pid(name: str, head: str) -> int | None:
    digits = name[len(head):].split("-", 1)[0]
    return int(digits) if digits.isdigit() else None


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True  # our own: another write of this process may be in flight
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process: leave its files alone
    return True


def clean_stale(target) -> list[Path]:
    """Remove the temporary files and folders that killed writers left beside ``target``.

    Only names of blendrig's pattern whose writer process no longer runs are touched. When the
    target itself is missing and a stale copy of the old folder exists (a writer killed between
    the two renames of the fallback swap), that copy is renamed back to the target first.
    Returns what was removed or restored.
    """
    target = Path(target)
    head = f".{target.name}.{TEMP_TAG}-"
    done = []
    stale = [p for p in temp_names(target) if (pid := _writer_pid(p.name, head)) is not None
             and not _alive(pid)]
    for p in stale:
        if p.name.endswith(".old") and not os.path.lexists(target):
            with contextlib.suppress(OSError):
                os.rename(p, target)
                done.append(p)
                continue
        with contextlib.suppress(OSError):
            _remove(p)
            done.append(p)
    return done


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    else:
        p.unlink()


def _temp_name(target: Path, suffix: str) -> Path:
    return _parent(target) / f".{target.name}.{TEMP_TAG}-{os.getpid()}-{secrets.token_hex(4)}{suffix}"


def _fsync(path, directory: bool = False) -> None:
    """Flush ``path`` to the disk (a folder: its entries). Folders cannot be opened everywhere
    (Windows): there it is skipped."""
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:
        if directory:
            return
        raise
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (_errno.EINVAL, _errno.ENOTSUP, _errno.EBADF):  # not fsyncable here
            raise
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    """fsync every file and folder under ``root``. In parallel: concurrent fsyncs share the file
    system's journal commits, so 60 files take about the time of 10 one after another."""
    files, dirs = [], []
    for here, _, names in os.walk(root):
        dirs.append(here)
        files += [p for p in (os.path.join(here, n) for n in names) if not os.path.islink(p)]
    if len(files) < 4:
        for f in files:
            _fsync(f)
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(16, len(files))) as pool:
            list(pool.map(_fsync, files))
    for d in dirs:
        _fsync(d, directory=True)


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGTERM and SIGINT for the block: the swap and the removal of temporary names run to
    the end, then a signal that arrived meanwhile goes to its handler (the CLI's raises, the
    default one ends the process), with the target whole and no debris. Only the main thread
    can change handlers; elsewhere the block runs as is."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    saved = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        handler = signal.getsignal(sig)
        if handler is None:
            continue  # installed outside Python: it cannot be put back, so it is left alone
        saved[sig] = handler
        signal.signal(sig, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
        for sig in pending:
            signal.raise_signal(sig)


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _mode_for(target: Path) -> int:
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    On any exception (SIGTERM in the CLI too) the temporary file is removed and an existing
    ``path`` is left untouched. ``suffix`` ends the temporary name (default ``path``'s suffix
    + ".tmp"), for writers that choose the format by the name. Raises :class:`WriteError` when
    the folder is missing, read-only or full.
    """
    target = _as_path(path)
    parent = _check_parent(target)
    if target.is_dir():
        raise WriteError(target, "a folder of that name exists; give a file path")
    if os.path.lexists(target) and not target.is_symlink() and not target.is_file():
        # renaming over /dev/null or a FIFO would replace the device itself (as root)
        raise WriteError(target, "it is a device, FIFO or socket; blendrig replaces only regular files")
    clean_stale(target)
    tmp = _temp_name(target, suffix if suffix is not None else target.suffix + ".tmp")
    try:  # created inside the try: a signal right after it still removes it
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except OSError as exc:
            raise WriteError(target, _reason(exc, target, parent), exc.errno) from None
        yield tmp
        with _signals_deferred():
            _fsync(tmp)
            # O_CREAT 0600 above; give the result the mode an ordinary write would have (an
            # existing file's own mode, else 0666 less the umask)
            os.chmod(tmp, _mode_for(target))
            os.replace(tmp, target)
            _fsync(parent, directory=True)
    except BaseException as exc:
        with _signals_deferred(), contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
            raise WriteError(target, _reason(exc, target), exc.errno) from None
        raise


# ---------------------------------------------------------------------------- folders
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_renameat2 = None  # the libc function, False when the platform has none


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names ``a`` and ``b`` in one step; False where the platform cannot."""
    global _renameat2
    if _renameat2 is None:
        _renameat2 = False
        try:
            import ctypes

            fn = ctypes.CDLL(None, use_errno=True).renameat2
            fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            fn.restype = ctypes.c_int
            _renameat2 = fn
        except (OSError, AttributeError, ImportError):
            pass
    if _renameat2 is False:
        return False
    import ctypes

    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (_errno.ENOSYS, _errno.EINVAL, _errno.ENOTSUP, _errno.EOPNOTSUPP):
        return False  # this kernel or file system has no exchange: the two-rename fallback
    raise OSError(err, os.strerror(err), str(b))


@contextlib.contextmanager
def atomic_dir(path) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces the folder ``path``.

    The new folder is swapped in by a rename-exchange where the platform has one (the target
    always exists), else by two renames (see the module docstring). On any exception the
    temporary folder is removed and an existing folder is left untouched.
    """
    target = _as_path(path)
    parent = _check_parent(target)
    if target.exists() and not target.is_dir():
        raise WriteError(target, "a file of that name exists; give a folder path")
    clean_stale(target)
    tmp = _temp_name(target, ".new")
    try:  # created inside the try: a signal right after it still removes it
        try:
            os.mkdir(tmp, 0o700)
        except OSError as exc:
            raise WriteError(target, _reason(exc, target, parent), exc.errno) from None
        yield tmp
        with _signals_deferred():
            os.chmod(tmp, 0o777 & ~_umask())  # created 0700
            _fsync_tree(tmp)
            if os.path.lexists(target) and _exchange(tmp, target):
                _fsync(parent, directory=True)  # tmp now holds the old folder
            elif os.path.lexists(target):
                old = _temp_name(target, ".old")
                os.rename(target, old)
                try:
                    os.rename(tmp, target)
                except BaseException:
                    os.rename(old, target)  # put the old folder back
                    raise
                tmp = old
                _fsync(parent, directory=True)
            else:
                os.rename(tmp, target)
                _fsync(parent, directory=True)
                return
            # the old folder, now under the temporary name: removing it is housekeeping (a
            # failure or a SIGKILL here leaves a stale name that the next write removes)
            with contextlib.suppress(OSError):
                _remove(tmp)
    except BaseException as exc:
        # tmp holds the new folder (not swapped in) or the old one (the new is in place)
        with _signals_deferred(), contextlib.suppress(OSError):
            if os.path.lexists(tmp):
                _remove(tmp)
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
            raise WriteError(target, _reason(exc, target), exc.errno) from None
        raise
