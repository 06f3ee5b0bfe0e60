"""``blendrig batch solve|personalize|eval|transfer MANIFEST``: many takes on Dask."""

from __future__ import annotations

import argparse

from ._common import UserError, add_command, count, emit, existing_path, note, output_dir, progress_bar

KINDS = ("solve", "personalize", "eval", "transfer")


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0 < v <= 600:
        raise argparse.ArgumentTypeError(f"must be a number of seconds in (0, 600]; got {text!r}")
    return v


def _default_workers() -> int:
    from ..threads import cores

    return max(1, min(cores(), 8))


def register(subparsers) -> None:
    p = add_command(
        subparsers, "batch", run,
        summary="run solve, personalize, eval or transfer over many takes on Dask (a manifest)",
        description="""
            Run `blendrig COMMAND` once per take of MANIFEST, a CSV (header row, one take per
            row) or JSON list whose columns are the command's inputs, `output`, and optionally
            `take` (a name) and `options` (more options of the command, e.g. "--l2 0.1
            --rigid"). Columns: solve: rig, frames, output [markers, rigid_vertices]; eval: rig,
            weights, output; personalize: template, capture, output [capture_weights];
            transfer: source, target_neutral, output [markers]. Relative paths are relative to
            the manifest's folder. The outputs' folders must exist (the missing ones are named
            together), and no take writes over an input.

            The takes run on a Dask LocalCluster of --workers processes (--threads each), or
            on an existing scheduler (--scheduler tcp://HOST:PORT, whose workers see the same
            paths). One task per take; a solve take longer than --chunk-frames frames (an .npz
            or .npy) is split by frames and solved on several workers. Outputs are written
            atomically. A finished take leaves a resume record in the state folder (--state,
            default MANIFEST.batch): a rerun skips it unless its options, inputs or output
            changed. A take that fails does not stop the others; every take's outcome is in
            report.json and report.html in the state folder. The exit status is 0 when the
            batch ran (failed takes are listed in --json and the report; --strict makes any
            failure an error). --max-memory holds every take that does not set its own (each
            worker's default: $BLENDRIG_MAX_MEMORY, else half the machine's memory). Each worker process keeps the last rigs it loaded (a take of
            the same rig file does not read it again) and computes every take on one thread:
            the workers are the parallelism (--threads runs that many takes at once per
            worker).

            --backend torch runs eval's and solve's arithmetic in PyTorch (the [learn] extra)
            on --device cpu, cuda, cuda:N or auto, for linear rigs: eval's frames (.npz or
            folder OUT; a glb OUT holds curves and is written as by `blendrig eval`), and the
            bounded solve on all vertices with --l2 (no --l1, --markers or --rigid). The
            results equal NumPy's to rounding. With --scheduler the workers check the device.

            --lr-only (batch personalize) fits personalization's linear regression only (paper
            000 §3.1.1, the ridge cross-validated as `blendrig personalize` does) from a
            capture read chunk by chunk, so a session larger than memory works: `capture` is
            a memory-mapped .npy (T,V,3), a sequence .npz (with weights and names, or a
            capture_weights column; an uncompressed one is memory-mapped, a compressed one read
            whole) or a folder of .npy/OBJ/PLY frames. It writes the LR rig; takes may set --ridge, --exclude (frame indices,
            'paper' or 'none'; 'auto' needs the whole capture and means none here), --heldout,
            --rebuild. Without --lr-only each take is the full `blendrig personalize`
            (in memory).
        """,
        examples=[
            "blendrig batch solve takes.csv --workers 4 --json",
            "blendrig batch eval library.json --scheduler tcp://10.0.0.5:8786",
            "blendrig batch personalize sessions.csv --state runs/sessions --strict",
            "blendrig batch personalize long_sessions.csv --lr-only --workers 2",
            "blendrig batch solve takes.csv --backend torch --device cuda",
        ],
    )
    p.add_argument("kind", metavar="COMMAND", choices=KINDS, help="solve, personalize, eval or transfer")
    p.add_argument("manifest", metavar="MANIFEST", type=existing_path, help="the takes (.csv or .json)")
    p.add_argument("--workers", type=count, default=_default_workers(),
                   help="worker processes of the local cluster (default: the cores, at most 8)")
    p.add_argument("--threads", type=count, default=1, help="threads per worker process (default 1)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on this existing Dask scheduler instead of a local cluster")
    p.add_argument("--connect-timeout", type=_seconds, default=5.0, metavar="SECONDS",
                   help="how long to wait for --scheduler (default 5)")
    p.add_argument("--state", metavar="DIR", type=output_dir,
                   help="folder of the resume records and the report (default MANIFEST.batch)")
    p.add_argument("--chunk-frames", type=count, default=None, metavar="N",
                   help="split solve takes longer than N frames across workers (default 2000)")
    p.add_argument("--backend", choices=("numpy", "torch"), default="numpy",
                   help="eval and solve arithmetic: NumPy (default) or PyTorch (the [learn] extra)")
    p.add_argument("--device", default="cpu", metavar="cpu|cuda|cuda:N|auto",
                   help="the device of --backend torch (default cpu; auto: CUDA when present)")
    p.add_argument("--lr-only", action="store_true",
                   help="batch personalize: the LR rig only, from captures read chunk by chunk "
                        "(.npy, .npz, a folder of frames; larger than memory)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 2 (one line naming the report) when any take failed")


def _note_lost(args, res) -> None:
    """One line naming the takes whose outputs could not hold everything (their notes are in the
    report: a channel a format cannot keep, a head pose a rebuilt glb has no node for)."""
    import json

    from ..batch.jobs import LOST

    try:
        takes = json.loads(res.report_json.read_text(encoding="utf-8")).get("takes", [])
    except (OSError, ValueError, AttributeError):
        return
    from ..io.face_size import PHRASE

    odd = [(t.get("where"), w) for t in takes for w in (t.get("warnings") or []) if PHRASE in w]
    if odd:  # a face in other units than assumed: one line for the batch, each take's in its record
        where, first = odd[0]
        note(args, f"warning: {len({w for w, _ in odd})} take(s) wrote a face under 1 cm or over 10 m across "
                   f"(first, {where}: {first.removeprefix('warning: ')}); see {res.report}")
    lost = [(t.get("where"), w) for t in takes for w in (t.get("warnings") or []) if any(k in w for k in LOST)]
    if lost:
        where, first = lost[0]
        first = first.removeprefix("note: ")
        note(args, f"note: {len({w for w, _ in lost})} take(s) wrote outputs that do not hold everything "
                   f"(first, {where}: {first}); see {res.report}")


def run(args: argparse.Namespace) -> dict:
    from ..batch.chunked import DEFAULT_CHUNK_FRAMES
    from ..batch.manifest import read_manifest
    from ..batch.runner import run_batch, state_folder

    manifest = read_manifest(args.manifest, args.kind)
    if args.scheduler is not None and args.workers != _default_workers():
        note(args, "note: --workers is for the local cluster; --scheduler uses the scheduler's workers")
    state = state_folder(manifest, args.state)
    with progress_bar(args, len(manifest.rows), f"batch {args.kind}", unit="take", min_total=1) as bar:
        res = run_batch(manifest, state=state, workers=args.workers, threads=args.threads,
                        scheduler=args.scheduler, chunk_frames=args.chunk_frames or DEFAULT_CHUNK_FRAMES,
                        progress=bar, connect_timeout=args.connect_timeout, backend=args.backend,
                        device=args.device, lr_only=args.lr_only, max_memory=getattr(args, "max_memory", None))
    for f in res.failed[:20]:
        note(args, f"note: {f['where']} ({f['take']}) failed: {f['reason']}")
    if len(res.failed) > 20:
        note(args, f"note: ... and {len(res.failed) - 20} more failed take(s); see {res.report}")
    _note_lost(args, res)
    if args.strict and res.failed:
        raise UserError(f"{len(res.failed)} of {len(manifest.rows)} take(s) failed (first: "
                        f"{res.failed[0]['where']}: {res.failed[0]['reason']}); see {res.report}")
    emit(args, f"batch {args.kind}: {len(res.done)} done, {len(res.skipped)} skipped (finished before), "
               f"{len(res.failed)} failed, {res.seconds:.1f} s on {res.workers} worker(s); report: {res.report}")
    return {"done": res.done, "skipped": res.skipped, "failed": res.failed, "report": str(res.report),
            "report_json": str(res.report_json), "takes": len(manifest.rows), "seconds": res.seconds,
            "workers": res.workers, "state": str(state)}


def main(argv=None) -> int:
    """``blendrig batch ...`` on its own (``argv`` without the word ``batch``), with the command
    line's exit statuses."""
    from ._common import Parser, run_command

    parser = Parser(prog="blendrig")
    sub = parser.add_subparsers(dest="command", parser_class=Parser)
    register(sub)
    try:
        args = parser.parse_args(["batch", *(argv or [])])
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    return run_command(args)


__all__ = ["register", "run", "main", "KINDS"]
