"""``blendrig demo``: the main job on the embedded sample, written to one folder.

The demo is a list of steps (:data:`STEPS`); each takes the shared :class:`Demo` state, writes
its files into ``demo.output_dir``, and returns a dict merged into the ``--json`` result and a
line for the summary. Later issues extend the demo by appending a step.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ._common import add_command, emit, output_dir

# Frames on the demo's contact sheet (evenly spaced over the performance).
SHEET_FRAMES = 6


@dataclass
class Demo:
    """What the steps share: the sample, its weights mapped onto the rig, and the folder."""

    args: argparse.Namespace
    output_dir: Path
    rig: object = None
    animation: object = None
    times: np.ndarray | None = None
    weights: np.ndarray | None = None
    files: list[str] = field(default_factory=list)

    def path(self, name: str) -> Path:
        p = self.output_dir / name
        self.files.append(str(p))
        return p


def step_load(demo: Demo) -> tuple[dict, str]:
    from ..animation import map_to_rig
    from ..data import sample_performance, sample_rig

    demo.rig, demo.animation = sample_rig(), sample_performance()
    curves = map_to_rig(demo.animation, demo.rig)  # the summary line says what matched
    demo.times, demo.weights = curves.times, curves.weights
    mapping = curves.mapping
    rig = demo.rig
    return (
        {"vertices": rig.V, "targets": rig.K, "frames": int(len(demo.times)),
         "unmatched_curves": list(mapping.unmatched_source), "undriven_targets": list(mapping.unmatched_target)},
        f"sample rig: {rig.V} vertices, {rig.M} triangles, {rig.K} targets, {len(rig.parts)} parts; "
        f"performance: {len(demo.times)} frames ({demo.animation.duration:.1f} s), "
        f"{demo.animation.K - len(mapping.unmatched_source)} of {demo.animation.K} curves drive the rig",
    )


def step_animated_glb(demo: Demo) -> tuple[dict, str]:
    from .eval import write_animated_glb

    path = write_animated_glb(demo.rig, demo.path("sample_performance.glb"), demo.times, demo.weights)
    return {"glb": str(path)}, f"animated glb: {path} (open it in any glTF viewer)"


def step_contact_sheet(demo: Demo) -> tuple[dict, str]:
    from .render import render_frames

    T = len(demo.times)
    idx = sorted(set(np.linspace(0, T - 1, min(SHEET_FRAMES, T)).round().astype(int).tolist()))
    titles = [f"frame {i}  ({demo.times[i]:.2f} s)" for i in idx]
    path = render_frames(demo.rig, demo.weights[idx], titles, demo.path("contact_sheet.png"),
                         view="three-quarter", size=demo.args.size)
    return {"contact_sheet": str(path), "sheet_frames": idx}, f"contact sheet: {path} (frames {', '.join(map(str, idx))})"


#: The demo's steps, in order. Later issues append theirs: ``STEPS.append(my_step)``.
STEPS: list[Callable[[Demo], tuple[dict, str]]] = [step_load, step_animated_glb, step_contact_sheet]


def step_personalize(demo: Demo) -> tuple[dict, str]:
    from .personalize import demo_step

    return demo_step(demo)


STEPS.append(step_personalize)


def register(subparsers) -> None:
    p = add_command(
        subparsers, "demo", run,
        summary="run the main job on the embedded sample rig and performance",
        description="""
            Run blendrig's main job on the embedded sample (a face rig from ICT-FaceKit and a
            10 s Live Link Face performance, both MIT; no ../shared data needed): load the rig,
            map the performance's ARKit curves onto its targets, write the animated glb and a
            contact sheet of a few frames into OUTPUT (created if missing; its parent must exist),
            and print where.
        """,
        examples=["blendrig demo", "blendrig demo --output /tmp/demo --json"],
    )
    p.add_argument("-o", "--output", metavar="DIR", type=output_dir, default=Path("demo-output"),
                   help="the folder to write into, created if missing; its parent must exist "
                        "(default: ./demo-output)")
    p.add_argument("--size", type=int, default=320, help="pixels per frame on the contact sheet (default: 320)")


def run(args: argparse.Namespace) -> dict:
    from ..errors import BlendrigError

    out = args.output.expanduser().resolve()
    if out.exists() and not out.is_dir():
        raise BlendrigError(f"{out}: exists and is not a folder; give another --output")
    if not 16 <= args.size <= 4096:
        raise BlendrigError(f"--size must be in 16..4096; got {args.size}")
    out.mkdir(exist_ok=True)  # the parent exists (checked with the option); an OSError here
    # (a read-only or full disk) is the environment's: the command line says so in one line
    demo = Demo(args, out)
    result: dict = {}
    for step in STEPS:
        facts, line = step(demo)
        result.update(facts)
        emit(args, line)
    result["files"] = demo.files
    result["output_dir"] = str(out)
    emit(args, f"demo outputs written to {out}")
    return result
