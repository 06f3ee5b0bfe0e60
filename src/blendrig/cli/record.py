"""``blendrig record``: receive a VMC or Live Link Face stream (from any app) into a take."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import UserError, add_command, add_neutral_option, count, emit, existing_path, note, output_path
from ._live import listen_port as _listen_port, positive as _seconds


def register(subparsers) -> None:
    p = add_command(
        subparsers, "record", run,
        summary="receive a VMC or Live Link Face stream into a take (.csv, .npz, .glb, USD)",
        description="""
            Listen for a live stream and record it as a take until Ctrl-C or --seconds:

              --vmc [PORT]       VMC over OSC (default port 39539): each /VMC/Ext/Blend/Apply
                                 closes a frame of the /VMC/Ext/Blend/Val values since the last;
                                 the Head, LeftEye and RightEye bones become the HeadYaw ...
                                 RightEyeRoll channels (Live Link's angles, from Unity's axes)
              --livelink [PORT]  Live Link Face packets (default port 11111): the 52 ARKit
                                 values and the nine head and eye angles of every packet

            Times are the frames' arrival from the first; a name missing from a frame holds its
            last value. Listens on 127.0.0.1 unless --listen-host names another address (which
            warns: anyone who can reach it can send frames). Malformed packets are counted and
            skipped. OUT: .csv or .npz (every curve and channel), USD (.usda/.usdc), or .glb
            baked on --rig RIG (curves matched to its targets by name).
        """,
        examples=["blendrig record --vmc -o take.csv --seconds 10",
                  "blendrig record --livelink 11111 -o take.npz",
                  "blendrig record --vmc 39540 --rig face.glb -o take.glb --json"])
    p.add_argument("--vmc", type=_listen_port, nargs="?", const=39539, metavar="PORT",
                   help="receive VMC (OSC over UDP) on PORT (default 39539)")
    p.add_argument("--livelink", type=_listen_port, nargs="?", const=11111, metavar="PORT",
                   help="receive Live Link Face packets on PORT (default 11111)")
    p.add_argument("--listen-host", default="127.0.0.1", metavar="HOST",
                   help="the address to listen on (default 127.0.0.1; another one warns)")
    p.add_argument("-o", "--output", type=output_path, action="append", metavar="OUT",
                   help="the take: .csv, .npz, .usda/.usdc, or .glb with --rig (repeat for several)")
    p.add_argument("--seconds", type=_seconds, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--max-frames", type=count, metavar="N", help="stop after N frames")
    p.add_argument("--rig", type=existing_path, metavar="RIG", help="the rig a .glb take is baked on")
    p.add_argument("--sample", action="store_true", help="bake a .glb take on the embedded sample rig")
    add_neutral_option(p)


def run(args: argparse.Namespace) -> dict:
    from ..capture.takes import TAKE_SUFFIXES, record, write_take
    from ..errors import BlendrigError

    given = [f for f, v in (("--vmc", args.vmc), ("--livelink", args.livelink)) if v is not None]
    if len(given) != 1:
        raise UserError("give one stream to receive: --vmc [PORT] or --livelink [PORT]"
                        + (f", not {' and '.join(given)}" if given else ""))
    if not args.output:
        raise UserError("give the take to write: -o OUT.csv | OUT.npz | OUT.usdc | OUT.glb")
    outs = [Path(o) for o in args.output]
    if len({o.resolve() for o in outs}) < len(outs):
        raise UserError("two outputs are the same file; give each output its own path")
    for o in outs:
        if o.suffix.lower() not in TAKE_SUFFIXES:
            raise UserError(f"{o}: cannot write a take as {o.suffix or 'no suffix'!r}; use {', '.join(TAKE_SUFFIXES)}")
    rig = rig_file = None
    if any(o.suffix.lower() in (".glb", ".gltf") for o in outs):
        if args.rig is None and not args.sample:
            raise UserError("a .glb take is baked on its rig: give --rig RIG (or --sample)")
    if args.rig is not None and args.sample:
        raise UserError("give --rig RIG or --sample, not both")
    if args.neutral is not None and args.rig is None:
        raise UserError("--neutral names the neutral mesh of the --rig OBJ/PLY folder; give --rig with it")
    if args.rig is not None:
        from ._common import load_rig

        rig, rig_file = load_rig(args.rig, args.neutral), args.rig
    elif args.sample:
        from ..data import sample_rig

        rig = sample_rig()
    warn = lambda line: note(args, line)  # noqa: E731
    try:
        if args.vmc is not None:
            from ..capture.vmc import VmcReceiver

            receiver = VmcReceiver(args.vmc, args.listen_host, warn=warn)
            kind = "VMC"
        else:
            from ..capture.livelink import LiveLinkReceiver

            receiver = LiveLinkReceiver(args.livelink, args.listen_host, warn=warn)
            kind = "Live Link"
    except BlendrigError as exc:
        raise UserError(str(exc)) from None
    from . import _run

    with receiver:
        if not args.quiet:
            _run.say_now(f"listening for {kind} on {args.listen_host}:{receiver.port}"
                         + (f" for {args.seconds:g} s" if args.seconds else " (Ctrl-C ends the take)"))
        try:
            anim, interrupted = record(receiver, seconds=args.seconds, max_frames=args.max_frames)
        except _run.Terminated:
            anim, interrupted = None, True
        counts = receiver.counts()
        where = f"{args.listen_host}:{receiver.port}"
    if counts["malformed"]:
        note(args, f"note: {counts['malformed']} malformed packet(s) of {counts['packets']} were skipped "
                   f"(last: {receiver.last_malformed})")
    if counts["overflow"]:
        note(args, f"note: {counts['overflow']} frame(s) were dropped: they came faster than they were read")
    if anim is None:
        raise UserError(f"no {kind} frame came on {where}" + (" before the end" if interrupted else
                        f" in {args.seconds:g} s" if args.seconds else "") + "; nothing was written")
    written = []
    for o in outs:
        for line in write_take(anim, o, rig=rig, rig_file=rig_file):
            note(args, "note: " + line)
        written.append(str(o))
    emit(args, f"wrote {', '.join(written)}: {anim.T} frames of {kind} over {anim.duration:.2f} s, {anim.K} curves, "
               f"{len(anim.channels)} channels")
    return {"output": written, "source": "vmc" if args.vmc is not None else "livelink", "address": where,
            "frames": anim.T, "seconds": float(anim.duration), "names": list(anim.names),
            "channels": list(anim.channels), "interrupted": interrupted, **counts}
