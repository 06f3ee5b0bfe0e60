"""Input and output paths of the commands: argparse types that mark them, and the one check that
an output never overwrites an input (``blendrig solve a.glb s.npz -o s.npz``).

A command marks its paths by their argparse type: :func:`existing_path` for what it reads,
:func:`output_path` for a file or folder it writes, :func:`output_dir` for a folder it writes
into (``--report``, ``demo -o``). Options named ``output``, ``report`` or ``per_frame`` are
outputs whatever their type. :func:`check_paths` runs before every command
(:func:`blendrig.cli._common.run_command`) and refuses, unless ``--force``:

* an output that is the same file as an input (same resolved path, or same inode: a hard
  link or a symlink);
* an output folder that contains an input (writing it would replace the input), a report
  folder among them;
* an output that would replace a file an input rig or frame folder reads (an existing mesh,
  sidecar or .npz inside it, or a folder of it);
* two outputs that are the same path.
"""

from __future__ import annotations

import argparse
import os
import stat
from pathlib import Path

__all__ = ["existing_path", "existing_file", "output_path", "output_dir", "check_paths", "check_devices", "OUTPUT_DESTS"]

#: Options that are outputs whatever their argparse type (``-o/--output``, ``--report``,
#: ``--per-frame``): a command written before the types marked paths is still checked.
OUTPUT_DESTS = ("output", "report", "per_frame")
# Files an OBJ/PLY rig or frame folder reads besides its meshes (sidecar, masks, frame extras).
_FOLDER_READS = (".obj", ".ply", ".json", ".npz")


def _kind_of(p: Path) -> str:
    mode = p.stat().st_mode
    for test, name in ((stat.S_ISFIFO, "named pipe (FIFO)"), (stat.S_ISCHR, "character device"),
                       (stat.S_ISBLK, "block device"), (stat.S_ISSOCK, "socket")):
        if test(mode):
            return name
    return "special file"


def existing_path(text: str) -> Path:
    """argparse type: a file or folder to read. Missing paths, broken symbolic links and
    special files (a FIFO would block the read forever, a device never ends) are one-line
    usage errors."""
    p = Path(text)
    if p.is_symlink() and not p.exists():
        raise argparse.ArgumentTypeError(
            f"{text}: a broken symbolic link (it points to {os.readlink(p)}, which does not exist)")
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file or folder")
    if not (p.is_file() or p.is_dir()):
        raise argparse.ArgumentTypeError(
            f"{text}: is a {_kind_of(p)}, not a regular file or folder; blendrig reads files and folders")
    return p


def existing_file(text: str) -> Path:
    """argparse type: a file read alone (a sculpt, a single mesh), checked as
    :func:`existing_path`; an output beside it is no conflict, as it is beside an OBJ rig that
    reads its folder."""
    return existing_path(text)


def _writable_place(text: str) -> Path:
    p = Path(text)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(
            f"{text}: folder {parent} does not exist" if not parent.exists()
            else f"{text}: {parent} is not a folder")
    if p.exists() and not (p.is_file() or p.is_dir()):
        # replacing /dev/null or a FIFO by a regular file is never what was meant
        raise argparse.ArgumentTypeError(
            f"{text}: is a {_kind_of(p)}; blendrig writes regular files and folders")
    return p


def output_path(text: str) -> Path:
    """argparse type: a file or folder to write, replaced as a whole; its folder must exist."""
    return _writable_place(text)


def output_dir(text: str) -> Path:
    """argparse type: a folder to write files into (created when missing; its parent must
    exist). An existing file of that name is a usage error."""
    p = _writable_place(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: a file of that name exists; give a folder")
    return p


# ---------------------------------------------------------------------------- the check
def _roles(parser) -> tuple[list, list]:
    """The parser's input and output actions."""
    ins, outs = [], []
    for action in getattr(parser, "_actions", ()):
        if action.type in (output_path, output_dir) or (
                action.dest in OUTPUT_DESTS and action.type is not existing_path):
            outs.append(action)
        elif action.type in (existing_path, existing_file):
            ins.append(action)
    return ins, outs


def _values(args, action) -> list[Path]:
    value = getattr(args, action.dest, None)
    if value is None:
        return []
    items = value if isinstance(value, (list, tuple)) else [value]
    return [Path(v) for v in items if isinstance(v, (str, os.PathLike))]


def _label(action) -> str:
    return action.option_strings[-1] if action.option_strings else (action.metavar or action.dest.upper())


def _resolved(p: Path) -> Path:
    try:
        return p.resolve()
    except (OSError, RuntimeError):
        return Path(os.path.abspath(p))


def _inside(child: Path, folder: Path) -> bool:
    return child != folder and folder in child.parents


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _conflict(out: Path, inp: Path, alone: bool = False) -> str | None:
    """Why writing ``out`` would destroy ``inp`` (read ``alone``: no files beside it), or None."""
    ro, ri = _resolved(out), _resolved(inp)
    if ro == ri or (out.exists() and _same(out, inp)):
        return "is the same file as"
    if out.is_dir() and _inside(ri, ro):
        return "is a folder that contains"
    # an OBJ/PLY rig (its neutral file or its folder) or a frame folder reads beside itself
    scope = ri if inp.is_dir() else (ri.parent if ri.suffix.lower() in (".obj", ".ply") else None)
    if scope is not None and not alone and _inside(ro, scope) and out.exists() and (
            out.is_dir() or ro.suffix.lower() in _FOLDER_READS):
        return "would replace a file read by"
    return None


def check_devices(parser, args) -> str | None:
    """An output that is a device, FIFO or socket, as a message (outputs without the
    :func:`output_path` type get its check here); ``--force`` does not skip it."""
    for action in _roles(parser)[1]:
        for out in _values(args, action):
            if out.exists() and not (out.is_file() or out.is_dir()):
                return f"{_label(action)} {out}: is a {_kind_of(out)}; blendrig writes regular files and folders"
    return None


def check_paths(parser, args) -> str | None:
    """The first output that would overwrite an input (or another output), as a message; None
    when there is none. ``--force`` skips the check (see the module docstring)."""
    ins, outs = _roles(parser)
    inputs = [(a, p) for a in ins for p in _values(args, a)]
    outputs = [(a, p) for a in outs for p in _values(args, a)]
    for oa, out in outputs:
        for ia, inp in inputs:
            why = _conflict(out, inp, alone=ia.type is existing_file)
            if why:
                return (f"{_label(oa)} {out} {why} the input {_label(ia)} {inp}; writing it would "
                        f"destroy the input: give another output path, or --force to write anyway")
    seen: dict[Path, str] = {}
    for oa, out in outputs:
        key = _resolved(out)
        if key in seen:
            return (f"{_label(oa)} {out} is the same path as {seen[key]}; give each output its own "
                    f"path")
        seen[key] = f"{_label(oa)} {out}"
    return None
