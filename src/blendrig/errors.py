"""The exceptions blendrig raises.

Every error a user can cause is a :class:`BlendrigError` (a ``ValueError``), so callers can
catch one type; the CLI turns it into one line on stderr and exit code 2.
"""

from __future__ import annotations

__all__ = [
    "BlendrigError",
    "ShapeError",
    "FormatError",
    "UnsupportedError",
    "MissingDependencyError",
    "WriteError",
    "UsageError",
    "ENVIRONMENT_ERRNOS",
]

import errno

# errno values of OSErrors that are the environment's (a path, a permission, a full disk), not
# a bug of blendrig: the CLI and a batch's take report them with the file named (exit 2).
ENVIRONMENT_ERRNOS = frozenset({
    errno.ENOENT, errno.EISDIR, errno.ENOTDIR, errno.EACCES, errno.EPERM, errno.EROFS,
    errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EEXIST, errno.ENAMETOOLONG, errno.ELOOP,
    errno.EIO, errno.ENXIO, errno.ETXTBSY, errno.EMFILE, errno.ENFILE, errno.ENOTEMPTY,
    errno.EXDEV, errno.EBUSY,
})


class BlendrigError(ValueError):
    """Base class of every error caused by bad input or a bad option."""


class ShapeError(BlendrigError):
    """An array has the wrong shape, dtype or non-finite values."""


class FormatError(BlendrigError):
    """A file cannot be read: truncated, corrupted, or not what its suffix says.

    The message names the file and the field.
    """

    def __init__(self, path, message: str):
        self.path = str(path) if path is not None else None
        super().__init__(f"{self.path}: {message}" if self.path else message)


class UnsupportedError(FormatError):
    """A file needs a feature (say, a required glTF extension) blendrig does not support."""


class MissingDependencyError(BlendrigError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""

    def __init__(self, package: str, extra: str):
        super().__init__(
            f"this feature needs the package {package!r}; install it with "
            f"`pip install 'blendrig[{extra}]'`"
        )


class WriteError(BlendrigError):
    """A write failed because of the file system (read-only, permissions, disk full).

    ``path`` is the target, ``errno`` the operating system's error number (None when blendrig
    refused before trying). The old content of the target, if any, is unchanged.
    """

    def __init__(self, path, reason: str, errno: int | None = None):
        self.path = str(path)
        self.errno = errno
        super().__init__(f"cannot write {path}: {reason}")


class UsageError(Exception):
    """A problem with how a command was asked (its options together) that its parser cannot see:
    the CLI's exit status 2, a batch take's one-line reason. Not a BlendrigError: it is about
    the command line, not about data."""


def unparsable() -> tuple[type[BaseException], ...]:
    """What numpy's .npy header parser raises beyond ValueError on a broken header (it falls
    back on tokenize, and ast may recurse too deep): for ``except (ValueError, *unparsable())``
    around any ``np.load`` of a user's file (evaluated only when something was raised)."""
    import tokenize

    return (tokenize.TokenError, SyntaxError, RecursionError)
