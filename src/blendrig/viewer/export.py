"""The page's downloads (pose, session or rig as glb, CSV or npz), written by the library.

A face's glb is mostly its targets: writing ICT-FaceKit's 57 with their NORMAL deltas takes
5–6 s here, while the poses and sessions the page exports differ from the rig only in the mesh
weights and an animation. So the first glb of a rig (the rig as it is, no animation) is
written whole by :func:`blendrig.io.save` and kept, and every later glb of that rig is the kept
file edited by :func:`blendrig.io.gltf.edit.update_gltf`: its unchanged targets keep their
bytes, only the weights and a session's animation are written (1.3 s on ICT-FaceKit). Read
back, the two give the same rig, pose and animation (tests/viewer/test_session.py).

A rig read from a .glb/.gltf is written onto that file (:func:`blendrig.io.save` with
``source``): the avatar's other meshes, materials, textures, skeleton and skin weights are in
every glb the page downloads, not only the face (tests/test_path_matrix.py).
"""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path

from ..rig import Rig

__all__ = ["Exports"]


class Exports:
    """The exports of one session: the kept glb of the rig they were last made from."""

    def __init__(self):
        self._lock = threading.Lock()  # two exports at once: one writes the base
        self._base: tuple[Rig, bytes] | None = None

    def base(self, rig: Rig, source: Path | None = None) -> bytes:
        """The glb of ``rig`` as it is (written whole the first time, then kept); written onto
        ``source`` (the .glb/.gltf the rig was read from) when given, so that the file's other
        meshes, materials, textures and skin are kept."""
        from ..io import save

        scene = source if source is not None and Path(source).suffix.lower() in (".glb", ".gltf") \
            and Path(source).is_file() else None
        with self._lock:
            if self._base is None or self._base[0] is not rig:  # a new target: a new rig
                with tempfile.TemporaryDirectory(prefix="blendrig-view-") as tmp:
                    out = save(rig, Path(tmp) / "rig.glb", **({"source": scene} if scene else {}))
                    self._base = (rig, Path(out).read_bytes())
            return self._base[1]

    def write(self, rig: Rig, kind: str, fmt: str, animation=None, source: Path | None = None) -> bytes:
        """The file's bytes: ``kind`` "pose" (``animation``'s one frame as the rig's pose),
        "session" (the rig and ``animation``) or "rig"; ``fmt`` "glb", "csv" (pose, session)
        or "npz" (rig); ``source``: the rig's own .glb/.gltf (its scene is kept in a glb).
        Arguments checked by :meth:`blendrig.viewer.Session.write`."""
        from ..io import save, save_weights
        from ..io.gltf.edit import update_gltf

        with tempfile.TemporaryDirectory(prefix="blendrig-view-") as tmp:
            out = Path(tmp) / f"{kind}.{fmt}"
            if fmt == "csv":
                save_weights(animation, out)
            elif fmt == "npz":
                save(rig, out)
            else:
                base = self.base(rig, source)
                if kind == "rig":
                    return base
                src = Path(tmp) / "base.glb"
                src.write_bytes(base)
                if kind == "pose":
                    update_gltf(src, out, rig=rig.replace(default_weights=animation.weights[0]))
                else:
                    update_gltf(src, out, rig=rig, animation=animation)
            return out.read_bytes()
