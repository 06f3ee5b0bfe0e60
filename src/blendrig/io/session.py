"""A capture session read once: the frames a performer made and the weights that drove them.

Personalization (paper 000) learns a performer's rig from a session: frames (T, V, 3) of the
template's mesh and the device's coefficients (T, Kc) per frame. :func:`load_session` reads one
from a sequence ``.npz`` (``frames``, ``weights``, ``names``, optional ``times`` and ``faces``),
a folder of OBJ/PLY frames (with its ``sequence.npz``), or a glb/gltf animation, and the
coefficients from the file itself or from a separate weights file (CSV, Live Link, ``.npz``).
Each file is opened once; a capture of another mesh than the template's is refused before the
frames are read in full.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BlendrigError, ShapeError

__all__ = ["CaptureSession", "load_session"]


@dataclass(frozen=True)
class CaptureSession:
    """A capture session.

    Attributes
    ----------
    frames : (T, V, 3) array
    weights : (T, Kc) array          the device's coefficients per frame
    names : tuple of Kc str          their channel names
    faces : (M, 3) int array or None the capture's triangles (an OBJ frame's, an .npz's)
    times : (T,) array or None       seconds
    """

    frames: np.ndarray
    weights: np.ndarray
    names: tuple
    faces: np.ndarray | None
    times: np.ndarray | None


def _mismatch(capture, V: int, vertices: int) -> ShapeError:
    return ShapeError(f"{capture}: the capture's frames have {V} vertices but the "
                      f"template has {vertices}: personalization needs a capture of the "
                      "template's mesh (same vertices, same order)")


def load_session(capture, *, vertices: int | None = None, weights=None) -> CaptureSession:
    """Read a capture session (see the module docstring).

    Parameters
    ----------
    capture : path        sequence .npz, folder of OBJ/PLY frames, or glb/gltf
    vertices : int, optional
        The template's vertex count: a capture of another mesh is refused (before a long read).
    weights : path, optional
        A weights file holding the coefficients (else the capture's own ``weights``/``names``).

    Examples
    --------
    >>> s = load_session("session.npz", vertices=template.V)  # doctest: +SKIP
    >>> personalize_session(template, s.frames, s.weights, names=s.names, faces=s.faces)  # doctest: +SKIP
    """
    from . import check_readable, load_weights
    from .sequence import _load_npz, _read_npz, load_sequence, natural_key

    p = Path(capture)
    check_readable(p)
    faces = None
    if p.is_file() and p.suffix.lower() == ".npz":
        d = _read_npz(p)  # the one read of the file (large members memory-mapped)
        f = d.get("frames")
        if vertices is not None and f is not None and f.ndim == 3 and f.shape[1] != vertices:
            raise _mismatch(p, f.shape[1], vertices)
        seq = _load_npz(p, d)
        if "faces" in d:
            from .npz import _get

            faces = _get(p, d, "faces", (None, 3), np.int64, optional=True)
    elif p.is_dir():
        meshes = sorted((q for q in p.iterdir() if q.suffix.lower() in (".obj", ".ply")),
                        key=lambda q: natural_key(q.name))
        if meshes and meshes[0].suffix.lower() == ".obj":
            from .obj import read_obj

            first, faces = read_obj(meshes[0])[:2]
            if vertices is not None and len(first) != vertices:
                raise _mismatch(p, len(first), vertices)
        seq = load_sequence(p)
    else:
        seq = load_sequence(p)
    if vertices is not None and seq.V != vertices:
        raise _mismatch(p, seq.V, vertices)
    if weights is not None:
        anim = load_weights(weights)
        W, names = np.asarray(anim.weights), anim.names
    elif seq.weights is not None:
        W, names = np.asarray(seq.weights), seq.names
    else:
        raise BlendrigError(f"{capture} has no weights; give the coefficients with --capture-weights")
    if len(W) != seq.T:
        raise BlendrigError(f"the capture has {seq.T} frames but the weights have {len(W)} rows")
    times = seq.times if seq.times is not None else (anim.times if weights is not None else None)
    return CaptureSession(seq.frames, W, tuple(names), faces, times)
