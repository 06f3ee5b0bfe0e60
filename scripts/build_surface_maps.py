"""Build the landmark maps that ship in blendrig/data (run from the repository root).

* ``sample_rig_mediapipe478.npz`` — the embedded sample rig: the automatic map
  (:func:`blendrig.capture.surface_map.build_surface_map`) at a finer setting than the default
  (9 views at 512 px), so the default map can be checked against it.
* ``canonical_face_mediapipe478.npz`` — MediaPipe's canonical face (``canonical_face_model.obj``
  from ``../shared/data/mediapipe-canonical``): its vertex i *is* landmark i, so this map is
  exact by construction (landmark i on a triangle of vertex i, all its weight there); the 10
  iris points have no place on that mesh.

    .venv/bin/python scripts/build_surface_maps.py [--shared ../shared/data]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "src" / "blendrig" / "data"
FINE_VIEWS = ((0, 0), (-15, 0), (15, 0), (-28, 0), (28, 0), (0, -10), (0, 10), (-15, -8), (15, 8))


def canonical_map(rig):
    from blendrig.capture.surface_map import SurfaceMap, anchors, fingerprint

    L = 478
    tri = np.full(L, -1, np.int64)
    bary = np.zeros((L, 3))
    faces = np.asarray(rig.faces)
    for v in range(rig.V):
        f, corner = np.argwhere(faces == v)[0]
        tri[v], bary[v, corner] = f, 1.0
    zeros = np.where(tri >= 0, 0.0, np.nan)
    return SurfaceMap("mediapipe478", tri, bary, zeros, zeros, fingerprint(rig),
                      "exact: MediaPipe's canonical face, landmark i on vertex i", anchors(rig))


def main() -> None:
    import blendrig
    from blendrig.capture.surface_map import SHIPPED, build_surface_map
    from blendrig.data import sample_rig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data")
    a = ap.parse_args()
    m = build_surface_map(sample_rig(), views=FINE_VIEWS, size=512, min_views=3)
    m = type(m)(m.layout, m.tri, m.bary, m.spread, m.reprojection_px, m.fingerprint,
                "shipped: automatic map of the sample rig, 9 views at 512 px (scripts/build_surface_maps.py)",
                m.anchors)
    m.save(DATA / SHIPPED["sample"])
    print(f"{SHIPPED['sample']}: {m.summary()}")
    canon = blendrig.load(a.shared / "mediapipe-canonical" / "canonical_face_model.obj")
    c = canonical_map(canon)
    c.save(DATA / SHIPPED["canonical"])
    print(f"{SHIPPED['canonical']}: {c.summary()}")


if __name__ == "__main__":
    main()
