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
    from ..animation import Animation
    from ..io.gltf.write import write_gltf

    path = demo.path("sample_performance.glb")
    write_gltf(demo.rig, path, animation=Animation(demo.times, demo.weights, demo.rig.names))
    return {"glb": str(path)}, f"animated glb: {path} (open it in any glTF viewer)"


def step_contact_sheet(demo: Demo) -> tuple[dict, str]:
    from ..render.scene import render_weights

    T = len(demo.times)
    idx = sorted(set(np.linspace(0, T - 1, min(SHEET_FRAMES, T)).round().astype(int).tolist()))
    titles = [f"frame {i}  ({demo.times[i]:.2f} s)" for i in idx]
    path = render_weights(demo.rig, demo.weights[idx], titles, demo.path("contact_sheet.png"),
                         view="three-quarter", size=demo.args.size)
    return {"contact_sheet": str(path), "sheet_frames": idx}, f"contact sheet: {path} (frames {', '.join(map(str, idx))})"


#: The demo's steps, in order. Later issues append theirs: ``STEPS.append(my_step)``.
STEPS: list[Callable[[Demo], tuple[dict, str]]] = [step_load, step_animated_glb, step_contact_sheet]


# The demo's autoencoder: at most this many epochs (it stops once converged).
DEMO_AE_EPOCHS = 300


def step_personalize(demo: Demo) -> tuple[dict, str]:
    """The demo's step: the issue-4 experiment on the embedded sample, with its report."""
    from ..report.personalize import personalization_report
    from ..data import sample_identity, sample_rig, sample_session
    from ..experiments.personalization import face_region, retargeting_examples, run_experiment, summary

    rig = sample_rig()
    # ICT's face skin only (the sockets are hidden and dilute the per-frame means)
    face = face_region(rig.part("face"))
    ident = np.asarray(sample_identity())[rig.parts[0].vertices][:face.V]
    anim = sample_session()  # 60 s with much jawOpen·mouthFunnel (the planted shape's driver)
    try:
        import torch  # noqa: F401

        # a cap: the autoencoder trains until its validation error stops falling (Table 2
        # shows the converged one, with its epochs and time)
        epochs = DEMO_AE_EPOCHS
    except ImportError:
        epochs = 0
    res = run_experiment(face, ident, anim.weights, anim.names, broken_every=300, ae_epochs=epochs,
                         keep_frames=True)
    facts = summary(res)
    out = demo.output_dir / "personalization"
    report = personalization_report(
        out, template=face, frames=res.frames, weights=res.weights,
        personalization=res.personalization, augmentation=res.augmentation, table2=res.table2,
        retargeting=retargeting_examples(res), autoencoder=res.autoencoder,
        extra={k: facts[k] for k in ("rmse_template", "rmse_template_own_neutral", "rmse_lr", "rmse_ae",
                                     "rmse_final", "table3_reduction", "table3_noise_bound",
                                     "correlation_first_added_vs_planted", "broken_true",
                                     "retarget_rmse")})
    demo.files.append(str(report))
    row = next((r for r in res.table2 if r["method"] == "autoencoder"), None)
    ae = "" if row is None else (
        f", AE {facts['rmse_ae']:.4f} ({row['epochs']} epochs, "
        f"{'converged' if row['converged'] else 'at the cap'}, {row['seconds']:.0f} s)")
    return ({"personalization": {k: facts[k] for k in ("rmse_template", "rmse_lr", "rmse_ae", "rmse_final",
                                                       "table3_reduction", "added_targets",
                                                       "excluded_frames")},
             "personalization_table2": res.table2, "personalization_report": str(report)},
            f"personalization (planted truth): RMSE template {facts['rmse_template']:.4f}, "
            f"LR {facts['rmse_lr']:.4f}{ae}, final {facts['rmse_final']:.4f} cm; Table 3 error "
            f"-{100 * facts['table3_reduction']:.0f}% (the capture noise allows at most "
            f"-{100 * (facts['table3_noise_bound'] or 0):.0f}%); report: {report}")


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
