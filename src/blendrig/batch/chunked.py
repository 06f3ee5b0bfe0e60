"""Solve takes on a worker: a whole take in one task, or a long one frame-parallel in chunks.

Every frame of ``blendrig solve`` is an independent fit (paper 001 §5.2; the rigid alignment of
``--rigid`` is per frame too), so a take's chunks can be solved on different workers and put
back together; what needs the whole take (``--smooth``, the per-frame CSV, the summary) runs in
one last task, as ``blendrig solve`` runs it. The frames come from a memory-mapped ``.npy`` or
``.npz`` (:mod:`blendrig.batch.frames`): each chunk task reads only its own frames.

:func:`solve_take` runs a whole take as ``blendrig solve`` does, with the worker's kept rig
(:func:`blendrig.batch.worker.cached_rig`); :func:`chunk_bounds` says where a long take's cuts
are; :func:`solve_part` solves one chunk; :func:`finish_solve` assembles and writes the take (the
same output as the take solved in one piece). With ``take.extra["backend"] == "torch"`` the
frames are solved by :func:`blendrig.batch.torch_backend.solve_torch` on
``take.extra["device"]`` (linear rigs, all vertices, the limits and ``--l2``).
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import BlendrigError
from .take import Take, _where, failure, parse

__all__ = ["chunk_bounds", "solve_take", "solve_part", "finish_solve", "DEFAULT_CHUNK_FRAMES"]

#: Frames per chunk of a long solve take (a take longer than this is split). About 2 s of
#: work per chunk on the ICT face: long enough that Dask's per-task cost (milliseconds) is noise.
DEFAULT_CHUNK_FRAMES = 2000


def chunk_bounds(T: int, chunk: int) -> list[tuple[int, int]]:
    """(start, stop) of the chunks of a take of ``T`` frames, at most ``chunk`` frames each
    (the frames shared out evenly)."""
    if int(chunk) < 1:
        raise BlendrigError(f"chunk must be >= 1 frame; got {chunk}")
    n = max(1, -(-int(T) // int(chunk)))
    edges = np.linspace(0, T, n + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _rig(args):
    """The take's rig, loaded once per worker process (takes and chunks of one rig share it)."""
    from .worker import cached_rig

    return cached_rig(args.rig, args.neutral)


def _rig_and_markers(args):
    """`blendrig solve`'s checks of --rigid's companions, the rig and the marker ids."""
    from ..io.take import MARKER_KEYS, read_vertex_ids

    if args.rigid_vertices is not None and not args.rigid:
        raise BlendrigError("--rigid-vertices needs --rigid")
    if args.scale and not args.rigid:
        raise BlendrigError("--scale needs --rigid")
    return _rig(args), (read_vertex_ids(args.markers, "marker", MARKER_KEYS) if args.markers else None)


def _rigid(args, rig, markers):
    """``solve_weights``'s rigid= and what the JSON says of the set (False, None without --rigid)."""
    from ..solve.take import rigid_set_of

    if not args.rigid:
        return False, None
    ids, source = rigid_set_of(rig, args.rig, rigid_vertices=args.rigid_vertices, markers=markers)
    return {"vertex_ids": ids, "scale": bool(args.scale)}, {"count": int(len(ids)), "source": source}


def _setup(args):
    from .frames import open_frames

    rig, markers = _rig_and_markers(args)
    src = open_frames(args.frames)
    if markers is None and src.V != rig.V:
        from ..errors import ShapeError

        raise ShapeError(f"frames in {args.frames} have {src.V} vertices; the rig has {rig.V}")
    rigid, info = _rigid(args, rig, markers)
    return rig, markers, src, rigid, info


def _solve(take: Take, args, rig, frames, markers, rigid, start: int = 0) -> dict:
    """The per-frame arrays of frames solved by the take's backend (``start``: the first frame's
    index in the take)."""
    from ..solve import solve_weights

    if take.extra.get("backend", "numpy") == "torch":
        return _solve_torch(take, args, rig, frames, start)
    res = solve_weights(rig, frames, bounds=not args.no_bounds, l2=args.l2, l1=args.l1,
                        vertex_ids=markers, rigid=rigid, nan=args.nan)
    hp = res.head_pose
    return {"start": start, "stop": start + len(frames), "weights": np.asarray(res.weights, np.float64),
            "rmse": np.asarray(res.rmse, float), "max_error": np.asarray(res.max_error, float),
            "skipped": np.asarray(res.skipped, np.int64) + start, "method": res.method,
            "head": None if hp is None else (np.asarray(hp.rotation), np.asarray(hp.translation),
                                             np.asarray(hp.scale))}


def _solve_torch(take: Take, args, rig, frames, start: int) -> dict:
    from ..solve import frame_errors
    from ..solve.linear import check_nan
    from .torch_backend import solve_torch

    F = np.asarray(frames)
    bad = ~np.isfinite(F.reshape(len(F), -1)).all(axis=1)
    skipped = check_nan(bad, args.nan)
    W = np.full((len(F), rig.K), np.nan)
    ok = np.flatnonzero(~bad)
    if ok.size:
        W[ok], _ = solve_torch(rig, F[ok], bounds=not args.no_bounds, l2=args.l2,
                               device=take.extra.get("device", "cpu"))
    rmse, worst = frame_errors(rig, F, W)
    return {"start": start, "stop": start + len(F), "weights": W, "rmse": np.asarray(rmse, float),
            "max_error": np.asarray(worst, float), "skipped": np.asarray(skipped, np.int64) + start,
            "method": f"torch ({take.extra.get('device', 'cpu')})", "head": None}


def solve_take(take: Take) -> dict:
    """Run a whole solve take (on a worker) as ``blendrig solve`` runs it, with the worker's kept
    rig; the outcome dict of :func:`blendrig.batch.jobs.run_take`."""
    from .jobs import run_take

    return run_take(take, func=lambda args: _whole(take, args))


def _whole(take: Take, args) -> dict:
    """cli/solve.py run_solve's reading and solving (the rest is :func:`_write`)."""
    from ..io.sequence import load_sequence

    rig, markers = _rig_and_markers(args)
    evaluated = args.frames.suffix.lower() in (".glb", ".gltf")
    seq = load_sequence(args.frames, rig=rig if markers is None or evaluated else None)
    rigid, info = _rigid(args, rig, markers)
    part = _solve(take, args, rig, seq.frames, markers, rigid)
    return _write(args, [part], rig, markers, info, seq.times, lambda: seq.frames)


def solve_part(take: Take, start: int, stop: int) -> dict:
    """Solve frames ``start:stop`` of a solve take (on a worker): the per-frame arrays, or
    ``{"error": reason}``."""
    from ..validate import MAX_MEMORY, memory_limit
    from .worker import compute_threads

    t0 = time.perf_counter()
    try:
        args = parse("solve", take.argv, take.grammar)
        own = getattr(args, "max_memory", None)
        limit = next((v for v in (own, take.extra.get("max_memory")) if v is not None), MAX_MEMORY)
        with memory_limit(limit):  # as the whole take would run (jobs.execute)
            rig, markers, src, rigid, _ = _setup(args)
            frames = src.read(start, stop)
            with compute_threads():
                part = _solve(take, args, rig, frames, markers, rigid, start)
    except Exception as exc:  # reported by finish_solve as the take's failure
        return {"error": failure(exc), "start": start, "stop": stop}
    return {**part, "seconds": time.perf_counter() - t0, "worker": _where()}


def finish_solve(take: Take, *parts: dict) -> dict:
    """Put a take's solved chunks together and write its outputs as ``blendrig solve`` does;
    the outcome dict of :func:`blendrig.batch.jobs.run_take`."""
    t0 = time.perf_counter()
    errors = [p["error"] for p in parts if "error" in p]
    if errors:
        return {"status": "failed", "reason": errors[0], "seconds": time.perf_counter() - t0,
                "warnings": [], "worker": _where()}
    caught: list = []
    from .take import execute

    try:
        result = execute("solve", take.argv, caught, func=lambda args: _finish(args, parts),
                         max_memory=take.extra.get("max_memory"), grammar=take.grammar)
    except Exception as exc:
        return {"status": "failed", "reason": failure(exc), "seconds": time.perf_counter() - t0,
                "warnings": caught, "worker": _where()}
    seconds = time.perf_counter() - t0 + sum(p["seconds"] for p in parts)
    return {"status": "done", "result": result, "seconds": seconds, "warnings": caught,
            "worker": _where(), "chunks": len(parts)}


def _finish(args, parts) -> dict:
    from .frames import read_npz_member

    rig, markers, src, _, rigid_info = _setup(args)
    times = read_npz_member(args.frames, "times") if src.kind == "npz" else None
    return _write(args, parts, rig, markers, rigid_info, times, src.read)


def _write(args, parts, rig, markers, rigid_info, times_arr, read_frames) -> dict:
    """The rest of ``blendrig solve`` on the solved parts (:func:`blendrig.solve.take.finish_take`,
    as the command does it); ``read_frames()`` gives the take's frames (only ``--smooth`` reads
    them again)."""
    from ..io.take import take_times
    from ..solve.take import finish_take
    from ..transform import Similarity

    start = time.perf_counter()
    parts = sorted(parts, key=lambda p: p["start"])
    W = np.concatenate([p["weights"] for p in parts])
    skipped = [int(i) for p in parts for i in p["skipped"]]
    T = len(W)
    times = take_times(T, times_arr, args.fps)
    head = None
    if parts[0]["head"] is not None:
        head = Similarity(*(np.concatenate([p["head"][i] for p in parts]) for i in range(3)))
    smooth = None if not args.smooth else {"method": args.smoother, "process_noise": args.process_noise,
                                           "measurement_noise": args.measurement_noise}
    done = finish_take(rig, W, np.concatenate([p["rmse"] for p in parts]),
                       np.concatenate([p["max_error"] for p in parts]), times, args.output,
                       skipped=skipped, head=head, markers=markers, smooth=smooth,
                       bounded=not args.no_bounds, frames=read_frames,
                       source=None if args.rebuild else args.rig, per_frame=args.per_frame,
                       frames_name=args.frames)
    from ..notes import say

    for line in done.notes:
        say(line)
    channels, e = done.channels, done.errors
    return {"output": str(args.output), "frames": T, "rmse": e.rmse, "max_error": e.max_error,
            "worst_frame": e.worst_frame, "worst_vertex_frame": e.worst_vertex_frame,
            "seconds": time.perf_counter() - start, "skipped": skipped, "method": parts[0]["method"],
            "rigid": bool(args.rigid), "rigid_vertices": rigid_info, "scale": bool(args.scale),
            "head_pose_channels": sorted(channels) if channels else None,
            "smooth": args.smoother if args.smooth else None, "units": rig.units, "kind": done.kind}
