"""The batch's own ways of running a take, beside the command's function:

* ``blendrig batch eval --backend torch``: the frames evaluated by
  :func:`blendrig.batch.torch_backend.evaluate_torch` on the chosen device (CPU or CUDA) and
  written by ``blendrig eval``'s own writer, :func:`blendrig.io.take.write_curves` (a ``.npz``
  sequence or an OBJ folder; a glb/gltf or USD OUT holds the curves, so nothing is evaluated);
* ``blendrig batch personalize --lr-only``: personalization's LR rig (paper 000 §3.1.1, eq. 4)
  from a capture read chunk by chunk (:func:`blendrig.batch.fit_lr_chunked`): a memory-mapped
  ``.npy`` (T, V, 3), a sequence ``.npz`` or a folder of ``.npy``/OBJ/PLY frames, so a session
  larger than memory gives the rig the in-memory LR gives.

Both run on a worker with its kept rig (:func:`blendrig.batch.worker.cached_rig`).
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import BlendrigError, UsageError

__all__ = ["eval_torch", "lr_only", "apply_modes", "BACKENDS", "LR_ONLY_REFUSED", "EVAL_CHUNK"]

#: Frames evaluated per device call (bounds the device's memory: 256 frames of the ICT face are
#: 160 MB of float64).
EVAL_CHUNK = 256
#: personalize options that need the whole capture in memory (the full pipeline), refused with
#: ``--lr-only``: option -> (dest, value that means "not given").
LR_ONLY_REFUSED = {"--report": ("report", None), "--retarget": ("retarget", None),
                   "--autoencoder": ("autoencoder", 0)}


def eval_torch(device: str):
    """The function ``blendrig eval`` runs, evaluating on ``device`` with PyTorch."""

    def run(args) -> dict:
        from ..io.face_size import face_size_warning
        from ..io.gltf.motion import parse_bind
        from ..io.take import curves_for_rig, write_curves
        from ..notes import say
        from .torch_backend import evaluate_torch
        from .worker import cached_rig

        def evaluate(W: np.ndarray) -> np.ndarray:
            frames = np.empty((len(W), rig.V, 3))
            for s in range(0, len(W), EVAL_CHUNK):
                frames[s:s + EVAL_CHUNK] = evaluate_torch(rig, W[s:s + EVAL_CHUNK], device=device)
            return frames

        out = args.output
        rig = cached_rig(args.rig, args.neutral)
        curves = curves_for_rig(args.weights, rig, fps=args.fps, clip=args.clip)
        # blendrig eval's own writer: a glb/gltf or USD OUT holds the curves (nothing is evaluated)
        written = write_curves(rig, out, curves, source=args.rig, rebuild=args.rebuild,
                               bind=parse_bind(args.bind), evaluate=evaluate)
        notes = ([curves.report()] if curves.report() else []) + list(written.notes)
        if notes:
            say("note: " + "; ".join(notes))
        size = face_size_warning(rig, out.name, "the rig's units (blendrig convert RIG FIXED --from-units mm|cm|m)")
        if size:
            say(size)
        times = curves.times
        duration = float(times[-1] - times[0]) if len(times) else 0.0
        extra = {} if written.motion is None else {"motion": written.motion}
        if written.source_kept is not None:
            extra["source_kept"] = written.source_kept
        return {"output": str(out), "frames": int(len(times)), "duration": duration, "targets": rig.K,
                "format": written.kind, **extra, "backend": f"torch ({device})"}

    return run


def _train(args, T: int) -> np.ndarray:
    """Frames the LR learns from: the first ``1 - heldout`` of them, less ``--exclude``."""
    from ..personalize.broken import paper_rule

    if not 0 <= float(args.heldout) < 1:
        raise BlendrigError(f"--heldout must be a fraction in [0, 1); got {args.heldout}")
    n = T - int(round(float(args.heldout) * T))
    rows = np.arange(n)
    exclude = args.exclude  # parsed by the command's parser
    if isinstance(exclude, str):
        # "auto" finds broken frames from the whole capture's fit: with --lr-only, no exclusion
        drop = paper_rule(T) if exclude == "paper" else np.zeros(0, np.int64)
    else:
        drop = exclude
    return np.setdiff1d(rows, drop)


def _capture_weights(args, src):
    from ..io import load_weights
    from .frames import read_npz_member

    if args.capture_weights is not None:
        anim = load_weights(args.capture_weights)
        return np.asarray(anim.weights), list(anim.names)
    if src.kind == "npz":
        W, names = read_npz_member(args.capture, "weights"), read_npz_member(args.capture, "names")
        if W is not None and names is not None:
            return np.asarray(W), [str(n) for n in np.asarray(names).ravel()]
    raise UsageError(f"{args.capture} has no weights and names; give the coefficients in the "
                    "capture_weights column")


def lr_only(args) -> dict:
    """The function ``blendrig personalize`` runs with ``--lr-only`` (see the module docstring)."""
    from ..io import save
    from .frames import open_frames
    from .lr import fit_lr_chunked
    from .worker import cached_rig

    for opt, (dest, unset) in LR_ONLY_REFUSED.items():
        if getattr(args, dest, unset) != unset:
            raise UsageError(f"{opt} needs the full pipeline (the capture in memory); --lr-only fits the LR only")
    template = cached_rig(args.template, args.neutral)
    src = open_frames(args.capture)
    weights, names = _capture_weights(args, src)
    fit = fit_lr_chunked(template, src, weights, names=names, ridge=args.ridge, train=_train(args, src.T))
    rig = fit.rig(template)
    onto = args.template.suffix.lower() in (".glb", ".gltf") and not args.rebuild
    save(rig, args.output, source=args.template if onto else None)
    return {"output": str(args.output), "mode": "lr-only", "frames": src.T, "memory_mapped": bool(src.mapped),
            "ridge": float(fit.ridge), "targets": rig.K, "fixed": list(fit.fixed)}


BACKENDS = ("numpy", "torch")


def apply_modes(takes: list, command: str, *, backend: str = "numpy", device: str = "cpu",
                lr_only: bool = False, local: bool = True) -> list:
    """``takes`` with the batch's modes in their ``extra``, checked before anything runs (a
    BlendrigError naming the manifest line for a take a mode cannot run). ``local``: the workers
    run on this machine, so the device is checked here."""
    from dataclasses import replace

    from .take import parse

    if backend not in BACKENDS:
        raise BlendrigError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    if backend == "torch" and command not in ("solve", "eval"):
        raise BlendrigError(f"--backend torch runs batch eval and batch solve; got batch {command}")
    if backend != "torch" and device != "cpu":
        raise BlendrigError(f"--device {device} is for --backend torch")
    if lr_only and command != "personalize":
        raise BlendrigError(f"--lr-only is for batch personalize; got batch {command}")
    out = []
    for t in takes:
        if t.error is None:
            _check_take(t, parse(t.command, t.argv, t.grammar), backend, lr_only)
        extra = {"backend": backend, "device": device} if backend == "torch" else {}
        if lr_only:
            extra["lr_only"] = True
        out.append(replace(t, extra=extra))
    if backend == "torch":
        from .torch_backend import _torch, device_of

        _torch()  # MissingDependencyError (the [learn] extra) before any take runs
        if local:
            device_of(device)  # also: no CUDA GPU here
        elif not re.fullmatch(r"cpu|auto|cuda(:\d+)?", str(device)):
            raise BlendrigError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto'; got {device!r}")
    return out


def _check_take(t, args, backend: str, lr_only: bool) -> None:
    if backend == "torch" and t.command == "solve":
        used = [opt for opt, on in (("--l1", args.l1 > 0), ("--markers", args.markers is not None),
                                    ("--rigid", args.rigid)) if on]
        if used:
            raise BlendrigError(f"{t.where}: --backend torch solves all vertices with the limits and --l2; "
                                f"this take uses {', '.join(used)} (run it with --backend numpy)")
    if t.command != "personalize":
        return
    suffix = args.capture.suffix.lower()
    if lr_only:
        for opt, (dest, unset) in LR_ONLY_REFUSED.items():
            if getattr(args, dest, unset) != unset:
                raise BlendrigError(f"{t.where}: {opt} needs the full pipeline (the capture in memory); "
                                    "--lr-only fits the LR only")
    elif suffix == ".npy":
        raise BlendrigError(f"{t.where}: a .npy capture is read chunk by chunk by --lr-only only "
                            "(the full pipeline reads a sequence .npz or an OBJ/PLY folder)")
