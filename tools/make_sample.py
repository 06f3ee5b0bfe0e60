#!/usr/bin/env python
"""Regenerate the embedded sample in src/blendrig/data/ from ../shared/data.

Sources (MIT only; facecap has no licence and is never shipped):

* ICT-FaceKit light model (``ict-facekit/``): the generic neutral, the 57 expression OBJs and
  identity 000;
* the Live Link Face take ``livelinkface/alex_rom_3.csv``.

What it writes (deterministic: the same inputs give the same arrays):

* ``sample_rig.npz`` — a rig .npz (float32, compressed): ICT's face, mouth socket, eye sockets,
  gums and tongue, teeth and both eyeballs (geometries #0 and #2-#8 of ICT's README; the head and
  neck, the transparent eye meshes and the eyelash strips are left out), triangulated, with
  UVs, as five parts (the face skin with its mouth and eye sockets, gums and tongue,
  teeth, and the two eyeballs). Vertex displacements shorter than ``ZERO_TOL`` times the bounding-
  box diagonal are set to exact zeros and the rest rounded to ``2**-QUANT_BITS`` cm, which lets
  the compressed file shrink to a few MB; the largest change to any vertex is about 4 µm.
* ``sample_identity.npz`` — ``neutral (V,3)`` float32 of identities/identity000.obj on the same
  vertices.
* ``sample_performance.csv`` — the most active 10 s of the Live Link take, resampled to 30 fps
  (the phone dropped a few frames), times from 0, the 52 ARKit names, the head/eye channels.
* ``sample_session.csv`` — a longer window (``SESSION_SECONDS`` at 30 fps) of the same take for the
  personalization demo: the one with the most ``jawOpen · mouthFunnel`` activity (the demo plants
  a mouth shape driven by that product, so the session must exercise it).
* ``LICENSE-ICT-FaceKit``, ``LICENSE-LiveLinkFace``, ``CREDITS.md``.

Usage: ``python tools/make_sample.py [--shared ../shared/data] [--out src/blendrig/data]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# ICT-FaceKit README, "Face Model Topology": (geometry, vertex range, polygon range), stop excluded.
ICT_GEOMETRIES = [
    ("face", (0, 9409), (0, 9230)),
    ("mouthSocket", (11248, 13294), (11144, 13226)),
    ("eyeSocket_L", (13294, 13678), (13226, 13630)),
    ("eyeSocket_R", (13678, 14062), (13630, 14034)),
    ("gumsTongue", (14062, 17039), (14034, 17006)),
    ("teeth", (17039, 21451), (17006, 21496)),
    ("eyeball_L", (21451, 23021), (21496, 23094)),
    ("eyeball_R", (23021, 24591), (23094, 24692)),
]
# Parts of the sample (consecutive geometries). The mouth and eye sockets' polygons share
# vertices with the face (they are one skin), so they are one part; the rest are separate meshes.
PARTS = [
    ("face", ("face", "mouthSocket", "eyeSocket_L", "eyeSocket_R")),
    ("gumsTongue", ("gumsTongue",)),
    ("teeth", ("teeth",)),
    ("eyeball_L", ("eyeball_L",)),
    ("eyeball_R", ("eyeball_R",)),
]
ZERO_TOL = 1e-5         # of the bounding-box diagonal: shorter displacements become exact zeros
QUANT_BITS = 16         # deltas rounded to multiples of 2**-16 cm (7.6e-6 cm)
PERFORMANCE_SECONDS = 10.0
PERFORMANCE_FPS = 30.0
SESSION_SECONDS = 60.0
SESSION_DRIVERS = ("jawOpen", "mouthFunnel")
WEIGHT_DECIMALS = 6     # the take's own values carry 10 decimals; 6 is far below what shows

CREDITS = """\
# Credits of the embedded sample

The files in this folder are derived from two MIT-licensed data sets by `tools/make_sample.py`.

## sample_rig.npz, sample_identity.npz — ICT-FaceKit

From the ICT Face Model Light of **ICT-FaceKit** by the USC Institute for Creative Technologies,
Vision and Graphics Lab (https://github.com/ICT-VGL/ICT-FaceKit, `FaceXModel/`), MIT licence:
see `LICENSE-ICT-FaceKit`. Copyright (c) 2020 USC Institute for Creative Technologies.
ICT-FaceKit's core contributors: Kalle Bladin, Owen Ingraham, Yajie Zhao, Pratusha Prasad,
Xinglei Ren, Bipin Kishore, Marcel Ramos; interns: Yuka Murata, Tal Rastopchin, Xiang Li.
Publication: R. Li, K. Bladin, Y. Zhao, et al., "Learning Formation of Physically-Based Face
Attributes", CVPR 2020.

Changes: only the face, mouth socket, eye sockets, gums and tongue, teeth and eyeballs are kept
(the head and neck, eyelashes and transparent eye meshes are removed); quads are split into
triangles; target deltas below 1e-5 of the bounding-box diagonal are zeroed and the rest rounded
to 2^-16 cm; positions are stored as float32. `sample_identity.npz` is `identities/identity000.obj`
on the same vertices.

## sample_performance.csv — Live Link Face take

From `anim/alex_rom_3.csv` of **LiveLinkFace-CSV-Retarget-For-Motionbuilder** by Alexandre
Donciu-Julin (https://github.com/alexdjulin/LiveLinkFace-CSV-Retarget-For-Motionbuilder), MIT
licence: see `LICENSE-LiveLinkFace`. Copyright (c) 2021 Alexandre Donciu-Julin.

Changes: a {seconds:g} s window starting at {start:.3f} s of the take (the most active one),
resampled to {fps:g} fps, times shifted to start at 0, curve names in ARKit spelling, values
rounded to {decimals} decimals. `sample_session.csv`: likewise, a {session_seconds:g} s window
starting at {session_start:.3f} s (the one with the most jawOpen x mouthFunnel activity).
"""


def build_rig(ict: Path):
    """The sample rig: the kept ICT geometries, quantized deltas, the parts of PARTS."""
    from blendrig import Part
    from blendrig.io.obj import read_obj_rig

    full = read_obj_rig(ict / "generic_neutral_mesh.obj", units="cm")
    poly = full.polygon_ids
    keep_v = np.concatenate([np.arange(a, b) for _, (a, b), _ in ICT_GEOMETRIES])
    tri_sets = [np.flatnonzero((poly >= a) & (poly < b)) for _, _, (a, b) in ICT_GEOMETRIES]
    keep_f = np.concatenate(tri_sets)
    new_index = np.full(full.V, -1, dtype=np.int64)
    new_index[keep_v] = np.arange(keep_v.size)
    faces = new_index[full.faces[keep_f]]
    if (faces < 0).any():
        raise SystemExit("a kept triangle uses a removed vertex: the ICT ranges do not match the file")
    sizes = {name: (b - a, tris.size) for (name, (a, b), _), tris in zip(ICT_GEOMETRIES, tri_sets)}
    parts, v0, f0 = [], 0, 0
    for name, members in PARTS:
        nv = sum(sizes[g][0] for g in members)
        nf = sum(sizes[g][1] for g in members)
        parts.append(Part(name, v0, v0 + nv, f0, f0 + nf))
        v0, f0 = v0 + nv, f0 + nf
    neutral = full.neutral[keep_v]
    deltas = np.array(full.deltas[:, keep_v])
    diagonal = float(np.linalg.norm(neutral.max(axis=0) - neutral.min(axis=0)))
    deltas[np.linalg.norm(deltas, axis=2) <= ZERO_TOL * diagonal] = 0.0
    deltas = np.round(deltas * 2.0**QUANT_BITS) / 2.0**QUANT_BITS
    # float32 storage: round the neutral now so the saved file and the metadata agree
    neutral = neutral.astype(np.float32).astype(np.float64)
    _, polygon_ids = np.unique(poly[keep_f], return_inverse=True)
    landmarks = json.loads((ict / "vertex_indices.json").read_text()).get("idx_to_landmark_verts")
    metadata = {
        "source": "ICT-FaceKit light model (MIT), generic_neutral_mesh.obj + expressions/",
        "license": "MIT; see blendrig/data/LICENSE-ICT-FaceKit and CREDITS.md",
        "ict_vertex_ranges": [list(r) for _, r, _ in ICT_GEOMETRIES],
        "delta_zero_tolerance": ZERO_TOL * diagonal,
        "delta_quantum": 2.0**-QUANT_BITS,
    }
    if landmarks is not None and max(landmarks) < ICT_GEOMETRIES[0][1][1]:
        # the face comes first and is kept whole, so ICT's landmark ids stay valid
        metadata["landmarks_multipie68"] = [int(i) for i in landmarks]
    rig = full.replace(
        neutral=neutral, deltas=deltas, faces=faces, uvs=None if full.uvs is None else full.uvs[keep_f],
        parts=tuple(parts), masks=None, polygon_ids=polygon_ids.reshape(-1), metadata=metadata,
    )
    return rig, keep_v


def build_identity(ict: Path, keep_v: np.ndarray) -> np.ndarray:
    from blendrig.io.obj import read_obj

    positions = read_obj(ict / "identities" / "identity000.obj")[0]
    return positions[keep_v].astype(np.float32)


def build_performance(csv: Path, seconds: float = PERFORMANCE_SECONDS, drivers=None):
    """The most active window of the take: largest summed per-curve standard deviation, or with
    ``drivers`` (two curve names) the largest sum of their product."""
    from blendrig import Animation
    from blendrig.io.csv import read_weights_csv

    take = read_weights_csv(csv)
    grid = take.times[0] + np.arange(0.0, take.duration + 1e-9, 1.0 / PERFORMANCE_FPS)
    w = take.sample(grid)
    n = int(round(seconds * PERFORMANCE_FPS))
    if len(grid) < n:
        raise SystemExit(f"{csv}: the take is shorter than {seconds} s")
    step = int(PERFORMANCE_FPS)  # candidate windows start on whole seconds
    starts = range(0, len(grid) - n + 1, step)
    if drivers is None:
        best = max(starts, key=lambda s: float(w[s:s + n].std(axis=0).sum()))
    else:
        prod = w[:, take.names.index(drivers[0])] * w[:, take.names.index(drivers[1])]
        best = max(starts, key=lambda s: float(prod[s:s + n].sum()))
    t = grid[best:best + n]
    weights = np.round(w[best:best + n], WEIGHT_DECIMALS)
    chans = {k: np.round(v, WEIGHT_DECIMALS) for k, v in take.sample_channels(t).items()}
    anim = Animation(np.arange(n) / PERFORMANCE_FPS, weights, take.names, chans, "linear")
    return anim, float(t[0] - take.times[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data",
                    help="the real-data folder (default: ../shared/data)")
    ap.add_argument("--out", type=Path, default=ROOT / "src" / "blendrig" / "data",
                    help="where to write the sample (default: src/blendrig/data)")
    args = ap.parse_args(argv)
    ict, live = args.shared / "ict-facekit", args.shared / "livelinkface"
    for need in (ict / "generic_neutral_mesh.obj", live / "alex_rom_3.csv"):
        if not need.exists():
            print(f"make_sample: {need} not found; pass --shared", file=sys.stderr)
            return 2
    args.out.mkdir(parents=True, exist_ok=True)

    from blendrig.atomic import atomic_path
    from blendrig.io.csv import write_weights_csv
    from blendrig.io.npz import write_rig

    rig, keep_v = build_rig(ict)
    write_rig(rig, args.out / "sample_rig.npz", dtype=np.float32)
    identity = build_identity(ict, keep_v)
    with atomic_path(args.out / "sample_identity.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, neutral=identity,
                                source=np.array("ICT-FaceKit identities/identity000.obj (MIT)"))
    anim, start = build_performance(live / "alex_rom_3.csv")
    write_weights_csv(anim, args.out / "sample_performance.csv")
    session, session_start = build_performance(live / "alex_rom_3.csv", SESSION_SECONDS, SESSION_DRIVERS)
    write_weights_csv(session, args.out / "sample_session.csv")

    shutil.copyfile(ict / "LICENSE", args.out / "LICENSE-ICT-FaceKit")
    shutil.copyfile(live / "LICENSE", args.out / "LICENSE-LiveLinkFace")
    (args.out / "CREDITS.md").write_text(CREDITS.format(
        seconds=PERFORMANCE_SECONDS, start=start, fps=PERFORMANCE_FPS, decimals=WEIGHT_DECIMALS,
        session_seconds=SESSION_SECONDS, session_start=session_start))
    for name in ("sample_rig.npz", "sample_identity.npz", "sample_performance.csv", "sample_session.csv"):
        size = (args.out / name).stat().st_size
        print(f"wrote {args.out / name} ({size / 1e6:.2f} MB)")
    print(f"sample rig: {rig.V} vertices, {rig.M} triangles, {rig.K} targets, {len(rig.parts)} parts; "
          f"performance: {anim.T} frames from {start:.1f} s of the take")
    return 0


if __name__ == "__main__":
    sys.exit(main())
