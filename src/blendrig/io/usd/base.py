"""What every USD module shares (private): usd-core's modules, the stage's units and axis, prim
naming, and opening/exporting stages with USD's own diagnostics turned into blendrig errors."""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from ...errors import BlendrigError, FormatError, MissingDependencyError

#: The suffixes of USD files blendrig reads and writes.
SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
FORMAT_VERSION = 1
#: Y-up to Z-up, for row vectors (p @ Z_UP): (x, y, z) -> (x, -z, y); its transpose undoes it.
Z_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])


def pxr():
    """The ``pxr`` modules used here, as a namespace; a MissingDependencyError naming the
    ``[usd]`` extra when ``usd-core`` is not installed."""
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt
    except ImportError:
        raise MissingDependencyError("usd-core", "usd") from None
    import types

    return types.SimpleNamespace(Gf=Gf, Sdf=Sdf, Tf=Tf, Usd=Usd, UsdGeom=UsdGeom, UsdSkel=UsdSkel,
                                 UsdUtils=UsdUtils, Vt=Vt)


def prim_names(u, wanted, taken: set) -> list[str]:
    """Valid, unique prim names for ``wanted`` (USD prim names are identifiers)."""
    out = []
    for w in wanted:
        base = u.Tf.MakeValidIdentifier(str(w)) or "_"
        name, i = base, 1
        while name in taken:
            name, i = f"{base}_{i}", i + 1
        taken.add(name)
        out.append(name)
    return out


def new_stage(u, meters: float, up_axis: str):
    """An in-memory stage with its up axis and units."""
    stage = u.Usd.Stage.CreateInMemory()
    u.UsdGeom.SetStageUpAxis(stage, u.UsdGeom.Tokens.z if up_axis == "Z" else u.UsdGeom.Tokens.y)
    u.UsdGeom.SetStageMetersPerUnit(stage, meters)
    return stage


def check_suffix(p: Path, what: str) -> None:
    if p.suffix.lower() not in SUFFIXES:
        raise BlendrigError(f"{p}: {what} must end in {', '.join(SUFFIXES)}; got {p.suffix or 'no suffix'!r}")


# USD's C++ diagnostics ("Error in 'pxrInternal_...::Open' at line 1287 in file ...: 'msg'"):
# the quoted message is what a user can act on.
_QUOTED = re.compile(r"""(?:: |-- )'?(.*?)'?\s*$""")
_NAMESPACE = re.compile(r"pxrInternal_v\w*?__pxrReserved__::")


def tf_message(exc: BaseException) -> str:
    """The readable part of a Tf error: the quoted messages of its lines, joined by '; '."""
    out = []
    for line in str(exc).splitlines():
        line = line.strip()
        if not line:
            continue
        m = _QUOTED.search(line) if line.startswith(("Error", "Coding Error", "Runtime Error")) else None
        text = _NAMESPACE.sub("", m.group(1) if m else line).strip(" '")
        if text and text not in out:
            out.append(text)
    return "; ".join(out) or type(exc).__name__


@contextlib.contextmanager
def diagnostics(path):
    """Run USD calls with its C++ warnings kept off the terminal: USD writes them straight to file
    descriptor 2, which would break the CLI's one-line error. They are collected and re-issued
    as Python warnings (``path: USD: ...``) when the block ends, so the CLI holds them with its
    other notes. Redirecting descriptor 2 affects the whole process for the block's duration."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, AttributeError, ValueError):
        yield  # no descriptor 2 (embedded interpreters): nothing to guard
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", "replace")
            for line in text.splitlines():
                line = line.strip()
                if line.startswith("Warning:"):
                    msg = line.split(" -- ", 1)[-1] if " -- " in line else line[len("Warning:"):]
                    warnings.warn(f"{path}: USD: {msg.strip()}", stacklevel=3)


def open_stage(p: Path):
    """The stage of ``p`` (read-only use), or a FormatError naming the file with USD's reason."""
    from .. import check_file

    u = pxr()
    check_file(p, "a USD")
    check_suffix(p, "a USD file")
    try:
        stage = u.Usd.Stage.Open(str(p), u.Usd.Stage.LoadAll)
    except u.Tf.ErrorException as exc:
        raise FormatError(p, f"not a readable USD file: {tf_message(exc)}") from None
    if stage is None:
        raise FormatError(p, "not a readable USD file")
    return stage


@contextlib.contextmanager
def guard(p: Path):
    """Turn USD's exceptions (Tf errors) and slips on malformed values into a FormatError."""
    u = pxr()
    try:
        yield
    except BlendrigError:
        raise
    except u.Tf.ErrorException as exc:
        raise FormatError(p, f"malformed USD: {tf_message(exc)}") from None
    except (TypeError, ValueError, IndexError, KeyError, AttributeError, OverflowError) as exc:
        raise FormatError(p, f"malformed USD ({type(exc).__name__}: {exc})") from None


def export_stage(stage, p: Path) -> Path:
    """Write an in-memory stage to ``p`` atomically in the format of its suffix (``.usdz``: a
    package holding one ``.usdc`` layer)."""
    from ...atomic import atomic_path

    u = pxr()
    suffix = p.suffix.lower()
    with atomic_path(p, suffix=suffix) as tmp:  # USD picks the format from the temporary's suffix
        if suffix == ".usdz":
            with tempfile.TemporaryDirectory() as d:
                layer = Path(d) / "rig.usdc"
                _export(u, stage, layer, p)
                if not u.UsdUtils.CreateNewUsdzPackage(str(layer), str(tmp)):
                    raise FormatError(p, "USD could not write the .usdz package")
        else:
            _export(u, stage, tmp, p)
    return p


def _export(u, stage, target: Path, p: Path) -> None:
    try:
        ok = stage.GetRootLayer().Export(str(target))
    except u.Tf.ErrorException as exc:
        ok, why = False, tf_message(exc)
    else:
        why = "the layer was not written"
    if not ok:
        from ...errors import WriteError

        raise WriteError(p, f"USD: {why}")
