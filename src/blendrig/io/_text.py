"""Fast parsing of whitespace-separated numbers in text mesh files (private).

OBJ and ASCII PLY files are mostly numbers. Splitting them line by line in Python is slow for
rigs of 58 files of 27k vertices, so the payload of all relevant lines is joined once and parsed
by numpy in a single C call; per-line token counts come from a vectorised scan of the bytes.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import FormatError

_WS = np.zeros(256, dtype=bool)
_WS[[9, 10, 11, 12, 13, 32]] = True


def token_counts(payload: bytes, n_lines: int) -> np.ndarray:
    """Number of whitespace-separated tokens in each of the ``n_lines`` lines of ``payload``,
    (n_lines,) int. Every line, the first too, starts after a ``\\n``."""
    if n_lines == 0:
        return np.zeros(0, dtype=np.int64)
    a = np.frombuffer(payload, dtype=np.uint8)
    ws = _WS[a]
    starts = ~ws
    starts[1:] &= ws[:-1]
    line_of = np.cumsum(a == 10) - 1
    return np.bincount(line_of[starts], minlength=n_lines)[:n_lines]


def parse_numbers(payload: bytes, count: int | None, dtype, path, what: str, line_numbers=None) -> np.ndarray:
    """Parse ``payload`` (lines each after a ``\\n``) as whitespace-separated numbers.

    ``count`` is the number of tokens expected (None: any). On a bad token the error names the
    file and, when ``line_numbers`` are given, the file line of the first offending line.
    """
    values = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            values = np.fromstring(payload, dtype=dtype, sep=" ")
        except ValueError:
            values = None
    if values is not None and (count is None or values.size == count):
        return values
    raise FormatError(path, _bad_line(payload.split(b"\n")[1:], line_numbers, dtype, what))


def _bad_line(lines, line_numbers, dtype, what: str) -> str:
    """Find the first line of ``lines`` that does not parse (the slow path of an error)."""
    conv = float if np.dtype(dtype).kind == "f" else int
    if lines is not None:
        for i, line in enumerate(lines):
            for tok in line.split():
                try:
                    conv(tok)
                except ValueError:
                    where = f"line {line_numbers[i]}" if line_numbers is not None else f"{what} {i}"
                    text = line.decode("utf-8", "replace").strip()[:80]
                    return f"{where}: cannot read {what} {text!r} (bad number {tok.decode('utf-8', 'replace')[:20]!r})"
    return f"cannot read the {what} values (unexpected text or truncated file)"


def check_finite(values: np.ndarray, path, what: str, line_numbers=None) -> None:
    """Raise a FormatError naming the first row of ``values`` (N, C) with NaN or inf."""
    if values.size and not np.isfinite(values).all():
        row = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        where = f" (line {line_numbers[row]})" if line_numbers is not None else ""
        raise FormatError(path, f"{what} {row}{where} is not finite: {values[row].tolist()}")


def format_rows(fmt_row: str, values: np.ndarray) -> str:
    """Format an (N, C) array with one ``fmt_row`` per row (C-level %-formatting, fast)."""
    if values.shape[0] == 0:
        return ""
    return (fmt_row * values.shape[0]) % tuple(values.ravel().tolist())


# Records whose last line, cut short, still parses (``v 0.1 0.2 0.`` is three numbers).
_RECORDS = (b"v", b"vt", b"vn", b"vp", b"f", b"l", b"p")


def check_complete(path, data: bytes) -> None:
    """Refuse an OBJ that ends inside a record: every OBJ writer ends its lines, so a last data
    line without a newline is a file cut short (a copy or download that stopped), which would
    otherwise load as fewer vertices, or as vertices without faces."""
    if not data or data.endswith((b"\n", b"\r")):
        return
    cut = data.rfind(b"\n") + 1
    words = data[cut:].split()
    if words and words[0] in _RECORDS:
        line = data.count(b"\n") + 1
        raise FormatError(path, f"line {line}: the file ends inside a {words[0].decode()!r} record "
                                "(no newline after it): it looks truncated. If it is complete, end "
                                "it with a newline")
