"""Mesh-folder rigs shared by OBJ and PLY (private): which file is the neutral, which are the
targets (ARCHITECTURE.md "OBJ folder"), and the ``blendrig.json`` sidecar that lets a folder
carry what plain mesh files cannot (target order, in-betweens, combinations, limits, masks).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import BlendrigError, FormatError, unparsable
from . import _as_path
from ..rig import Combination, Inbetween, Part, Rig

TARGET_DIRS = ("expressions", "targets", "shapes", "blendshapes")
SIDECAR = "blendrig.json"
SIDECAR_FORMAT = "blendrig-mesh-folder"
SIDECAR_VERSION = 1


@dataclass
class RigFiles:
    folder: Path
    neutral: Path
    targets: list[tuple[str, Path]]
    sidecar: dict | None = None
    extras: dict = field(default_factory=dict)


def mesh_files(folder: Path, suffixes) -> list[Path]:
    """The regular files in ``folder`` with one of ``suffixes``, sorted by name. Entries of such
    a name that are not regular files (a folder named ``x.obj``, a broken symbolic link, a
    FIFO, which would block the read) are skipped with one warning naming them."""
    import warnings

    keep, skipped = [], []
    try:
        entries = sorted(folder.iterdir(), key=lambda p: p.name)
    except OSError as exc:
        raise FormatError(folder, f"cannot list the folder ({exc.strerror or exc})") from None
    for p in entries:
        if p.suffix.lower() not in suffixes:
            continue
        if p.is_file():
            keep.append(p)
        else:
            what = ("a broken symbolic link" if p.is_symlink() and not p.exists() else
                    "a folder" if p.is_dir() else "not a regular file")
            skipped.append(f"{p.name} ({what})")
    if skipped:
        warnings.warn(f"{folder}: skipped {len(skipped)} entr{'y' if len(skipped) == 1 else 'ies'} "
                      f"that {'is' if len(skipped) == 1 else 'are'} not a readable file: "
                      f"{', '.join(skipped[:5])}{' ...' if len(skipped) > 5 else ''}", stacklevel=3)
    return keep


def _files(folder: Path, suffix: str) -> list[Path]:
    return mesh_files(folder, (suffix,))


def find_rig_files(path, suffix: str, *, neutral=None, targets=None) -> RigFiles:
    """Apply the folder rule. ``suffix`` is ".obj" or ".ply"."""
    p = _as_path(path, "path")
    kind = suffix[1:].upper()
    from . import check_readable

    check_readable(p)
    if p.is_file():
        folder = p.parent
        neutral_path = p if neutral is None else _resolve(folder, neutral)
    else:
        folder = p
        sidecar = _load_sidecar(folder)
        if neutral is not None:
            neutral_path = _resolve(folder, neutral)
        elif sidecar is not None and isinstance(sidecar.get("neutral"), str):
            neutral_path = folder / sidecar["neutral"]
        else:
            found = _files(folder, suffix)
            if not found:
                raise FormatError(folder, f"no {suffix} files in the folder; expected a neutral {kind} and targets")
            cands = [f for f in found if "neutral" in f.name.lower()]
            if not cands:
                raise FormatError(
                    folder, f"no neutral {kind}: none of the {len(found)} {suffix} files has 'neutral' in its name; "
                    f"name the neutral with neutral=... (CLI: --neutral)"
                )
            if len(cands) > 1:
                raise FormatError(
                    folder, f"several {suffix} files could be the neutral ({', '.join(c.name for c in cands[:5])}); "
                    f"choose one with neutral=... (CLI: --neutral)"
                )
            neutral_path = cands[0]
    if not neutral_path.is_file():
        if neutral_path.exists() or neutral_path.is_symlink():
            from . import check_readable

            check_readable(neutral_path)
            raise FormatError(neutral_path, f"the neutral {kind} is a folder, not a file")
        raise FormatError(neutral_path, f"the neutral {kind} file does not exist")
    folder = neutral_path.parent
    if targets is not None:
        return RigFiles(folder, neutral_path, _explicit_targets(targets, suffix, neutral_path))
    sidecar = _load_sidecar(folder)
    if sidecar is not None and sidecar.get("neutral") == neutral_path.name:
        try:
            listed = [(str(t["name"]), folder / t["file"]) for t in sidecar.get("targets", [])]
        except (KeyError, TypeError) as exc:
            raise FormatError(folder / SIDECAR, f"malformed sidecar 'targets' entry ({type(exc).__name__}: {exc})") from None
        return RigFiles(folder, neutral_path, listed, sidecar)
    subs = [d for d in folder.iterdir() if d.is_dir() and d.name.lower() in TARGET_DIRS]
    subs.sort(key=lambda d: TARGET_DIRS.index(d.name.lower()))
    found = _files(subs[0], suffix) if subs else [f for f in _files(folder, suffix) if f != neutral_path]
    return RigFiles(folder, neutral_path, [(f.stem, f) for f in found])


def count_mismatch(files: RigFiles, target: Path, n_target: int, n_neutral: int) -> str:
    """The message for a target whose vertex count is not the neutral's; where the folder rule
    picked it (an unrelated mesh beside the neutral), it says so and how to keep it out."""
    msg = f"target has {n_target} vertices; the neutral {files.neutral.name} has {n_neutral}"
    if files.sidecar is None and target.parent == files.neutral.parent:
        msg += (f" (every {target.suffix} file beside a neutral is read as one of its targets: move "
                f"{target.name} out of the folder, or put the targets in an expressions/ folder beside it)")
    return msg


def _resolve(folder: Path, name) -> Path:
    q = Path(name)
    return q if q.is_absolute() or q.exists() else folder / q


def _explicit_targets(targets, suffix: str, neutral_path: Path) -> list[tuple[str, Path]]:
    if isinstance(targets, (str, Path)):
        t = Path(targets)
        if not t.is_dir():
            raise BlendrigError(f"targets must be a folder of {suffix} files or a list of files; {t} is not a folder")
        return [(f.stem, f) for f in _files(t, suffix) if f != neutral_path]
    out = []
    for t in targets:
        t = Path(t)
        if not t.is_file():
            raise FormatError(t, "target file does not exist")
        out.append((t.stem, t))
    return out


def _load_sidecar(folder: Path) -> dict | None:
    f = folder / SIDECAR
    if not f.is_file():
        return None
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise FormatError(f, f"cannot read the sidecar JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != SIDECAR_FORMAT:
        return None  # someone else's file of that name: ignore it
    version = doc.get("format_version", 0)
    if not isinstance(version, int) or isinstance(version, bool):
        raise FormatError(f, f"sidecar format_version must be an integer; got {version!r:.40}")
    if version > SIDECAR_VERSION:
        raise FormatError(f, f"sidecar format_version {doc.get('format_version')} is newer than this blendrig reads ({SIDECAR_VERSION})")
    return doc


def read_sidecar_rig(files: RigFiles, neutral, faces, uvs, polygon_ids, load_target: Callable[[Path], np.ndarray], units) -> Rig:
    """Assemble the rig from parsed files: targets (and, with a sidecar, everything else)."""
    K = len(files.targets)
    deltas = np.empty((K, neutral.shape[0], 3))
    for k, (_, f) in enumerate(files.targets):
        if not f.is_file():
            raise FormatError(f, "target file listed in the sidecar does not exist")
        np.subtract(load_target(f), neutral, out=deltas[k])
    names = tuple(n for n, _ in files.targets)
    from .npz import check_units

    sc = files.sidecar
    if sc is None:
        try:
            return Rig(neutral, deltas, names, faces, uvs=uvs, units=units, polygon_ids=polygon_ids)
        except FormatError:
            raise
        except BlendrigError as exc:  # say which file: "no vertices" means this neutral has none
            raise FormatError(files.neutral, f"cannot make a rig from it: {exc}") from None
    where = files.folder / SIDECAR
    if units is None and sc.get("units") is not None:
        try:
            check_units(sc.get("units"))
        except BlendrigError:
            raise FormatError(where, f"units {sc.get('units')!r:.40} unknown; expected m, cm or mm") from None
    try:
        inb = tuple(
            Inbetween(str(b["target"]), float(b["weight"]), load_target(files.folder / b["file"]) - neutral)
            for b in sc.get("inbetweens", [])
        )
        comb = tuple(
            Combination(tuple(c["members"]), load_target(files.folder / c["file"]) - neutral, c.get("method", "product"))
            for c in sc.get("combinations", [])
        )
        masks = None
        if sc.get("masks"):
            masks = read_masks(files.folder / sc["masks"], K)
        parts = tuple(Part(str(p["name"]), *(int(p[k]) for k in ("vertex_start", "vertex_stop", "face_start", "face_stop"))) for p in sc.get("parts", []))
        return Rig(
            neutral, deltas, names, faces,
            uvs=uvs if sc.get("uvs", True) else None, parts=parts,
            limits=sc.get("limits"), muted=sc.get("muted"), masks=masks,
            inbetweens=inb, combinations=comb, default_weights=sc.get("default_weights"),
            units=units if units is not None else sc.get("units"),
            polygon_ids=polygon_ids if sc.get("polygons", True) else None,
            metadata=sc.get("metadata") or {},
        )
    except FormatError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        if isinstance(exc, BlendrigError):
            raise FormatError(where, f"the sidecar does not match the mesh files: {exc}") from None
        raise FormatError(where, f"malformed sidecar entry ({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------------- writing
_UNSAFE = re.compile(r'[^A-Za-z0-9._+~=,()\[\]-]')


def safe_names(names, taken: set[str] | None = None) -> list[str]:
    """File stems for target names: ``*`` -> ``+``, ``@`` -> ``~``, other unsafe characters ->
    ``_``; unique without regard to case (case-insensitive file systems)."""
    taken = set() if taken is None else taken
    out = []
    for n in names:
        s = _UNSAFE.sub("_", str(n).replace("*", "+").replace("@", "~")).strip(". ") or "target"
        base, i = s, 2
        while s.lower() in taken:
            s, i = f"{base}_{i}", i + 1
        taken.add(s.lower())
        out.append(s)
    return out


def sidecar_doc(rig: Rig, neutral_name: str, target_files, inb_files, comb_files, masks_file, polygons: bool) -> dict:
    """The JSON sidecar of a written folder (file names relative to the folder)."""
    return {
        "format": SIDECAR_FORMAT,
        "format_version": SIDECAR_VERSION,
        "neutral": neutral_name,
        "targets": [{"name": n, "file": f} for n, f in zip(rig.names, target_files)],
        "inbetweens": [{"target": b.target, "weight": b.weight, "file": f} for b, f in zip(rig.inbetweens, inb_files)],
        "combinations": [{"members": list(c.members), "method": c.method, "file": f} for c, f in zip(rig.combinations, comb_files)],
        "limits": rig.limits.tolist(),
        "muted": rig.muted.tolist(),
        "default_weights": rig.default_weights.tolist(),
        "masks": masks_file,
        "units": rig.units,
        "uvs": rig.uvs is not None,
        "polygons": polygons,
        "parts": [
            {"name": p.name, "vertex_start": p.vertex_start, "vertex_stop": p.vertex_stop, "face_start": p.face_start, "face_stop": p.face_stop}
            for p in rig.parts
        ],
        "metadata": rig.metadata_document(),
    }


def read_masks(path: Path, K: int) -> tuple:
    try:
        with np.load(path, allow_pickle=False) as z:
            table, present = np.asarray(z["masks"], dtype=np.float64), np.asarray(z["present"], dtype=bool)
    except (OSError, KeyError, ValueError, *unparsable()) as exc:
        raise FormatError(path, f"cannot read the masks table ({exc})") from None
    if table.ndim != 2 or table.shape[0] != K or present.shape != (K,):
        raise FormatError(path, f"masks must be (K, V) with K={K} and present (K,); got {table.shape} and {present.shape}")
    return tuple(m if p else None for m, p in zip(table, present))


def write_masks(rig: Rig, path: Path) -> bool:
    """Write the masks table to ``path`` (.npz); False when the rig has no masks."""
    if all(m is None for m in rig.masks):
        return False
    present = np.array([m is not None for m in rig.masks])
    table = np.stack([np.ones(rig.V) if m is None else m for m in rig.masks])
    np.savez_compressed(path, masks=table, present=present)
    return True


def write_rig_folder(rig: Rig, folder, suffix: str, write_mesh, *, polygons: bool, uvs: bool, overwrite: bool) -> Path:
    """Write the folder layout shared by OBJ and PLY; ``write_mesh(path, positions)`` writes one
    mesh file with the rig's faces."""
    import json

    from ..atomic import atomic_dir

    out = Path(folder)
    check_overwrite(out, overwrite)
    tfiles = [f"expressions/{s}{suffix}" for s in safe_names(rig.names)]
    ifiles = [f"inbetweens/{s}{suffix}" for s in safe_names([b.name for b in rig.inbetweens])]
    cfiles = [f"combinations/{s}{suffix}" for s in safe_names([c.name for c in rig.combinations])]
    jobs = list(zip(tfiles, rig.deltas))
    jobs += [(f, b.delta) for f, b in zip(ifiles, rig.inbetweens)]
    jobs += [(f, c.delta) for f, c in zip(cfiles, rig.combinations)]
    with atomic_dir(out) as tmp:
        write_mesh(tmp / f"neutral{suffix}", rig.neutral)
        for sub in sorted({j[0].split("/")[0] for j in jobs}):
            (tmp / sub).mkdir()
        for rel, delta in progress(jobs, f"writing {suffix[1:].upper()} targets"):
            write_mesh(tmp / rel, rig.neutral + delta)
        masks = "masks.npz" if write_masks(rig, tmp / "masks.npz") else None
        doc = sidecar_doc(rig, f"neutral{suffix}", tfiles, ifiles, cfiles, masks, polygons)
        doc["uvs"] = uvs
        (tmp / SIDECAR).write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return out


def check_overwrite(out: Path, overwrite: bool) -> None:
    """Refuse to replace a folder blendrig did not write (atomic_dir replaces it as a whole)."""
    if out.exists() and not out.is_dir():
        raise BlendrigError(f"cannot write a rig folder to {out}: a file of that name exists")
    if out.is_dir() and any(out.iterdir()) and not (out / SIDECAR).is_file() and not overwrite:
        raise BlendrigError(
            f"{out} is a folder that blendrig did not write (no {SIDECAR}); writing would replace it. "
            f"Choose a new folder or pass overwrite=True"
        )


def progress(items, desc: str, threshold: int = 50):
    """A tqdm bar over ``items`` when there are many of them (tqdm is optional)."""
    if len(items) < threshold:
        return items
    try:
        from tqdm import tqdm
    except ImportError:
        return items
    # disable=None: no bar when stderr is not a terminal (CI logs, pipes)
    return tqdm(items, desc=desc, unit="file", leave=False, disable=None)
