"""``blendrig play``: send a take (from eval, solve, retarget, capture, record) out live as VMC
or Live Link Face, in real time, once or looped."""

from __future__ import annotations

import argparse

from ._common import UserError, add_command, emit, existing_path, note
from ._live import address, positive as _positive


def register(subparsers) -> None:
    from ..capture.vmc import NAME_STYLES

    p = add_command(
        subparsers, "play", run,
        summary="send a take out live as VMC or Live Link Face, in real time (once or looped)",
        description="""
            Play TAKE (a .csv, .npz or glb take: `eval`, `solve`, `retarget`, `capture` and
            `record` outputs) in real time to an app:

              --vmc [HOST:]PORT       VMC over OSC (default 127.0.0.1:39539): per frame the
                                      /VMC/Ext/Blend/Val of each expression, /VMC/Ext/Blend/Apply,
                                      and the Head and eye bones in Unity's axes
              --livelink [HOST:]PORT  Live Link Face packets (default 127.0.0.1:11111)

            The curves and channels are sampled at --fps (default the take's own rate) and sent
            at their times (--speed 2: twice as fast); once, or with --loop until Ctrl-C or
            --seconds. Sends to loopback unless a host is named (which warns). Eyes without
            eye channels turn by the take's eyeLook curves.
        """,
        examples=["blendrig play take.csv --vmc",
                  "blendrig play take.csv --vmc 39540 --vmc-names vrm --loop",
                  "blendrig play take.npz --livelink 127.0.0.1:11111 --seconds 30 --loop --json"])
    p.add_argument("take", type=existing_path, metavar="TAKE", help="the take (.csv, .npz, glb)")
    p.add_argument("--vmc", type=address(39539), nargs="?", const="127.0.0.1:39539", metavar="[HOST:]PORT",
                   help="send VMC to HOST:PORT (default 127.0.0.1:39539)")
    p.add_argument("--vmc-names", choices=NAME_STYLES, default="arkit",
                   help="the names VMC sends (default arkit; vrm, vrm0: VRM presets)")
    p.add_argument("--livelink", type=address(11111), nargs="?", const="127.0.0.1:11111", metavar="[HOST:]PORT",
                   help="send Live Link Face packets to HOST:PORT (default 127.0.0.1:11111)")
    p.add_argument("--subject", default="blendrig", help="the Live Link subject name (default blendrig)")
    p.add_argument("--loop", action="store_true", help="play again and again (until Ctrl-C or --seconds)")
    p.add_argument("--seconds", type=_positive, metavar="S", help="stop after S seconds")
    p.add_argument("--fps", type=_positive, help="frames per second sent (default: the take's own rate, else 30)")
    p.add_argument("--speed", type=_positive, default=1.0, help="play faster (2) or slower (0.5); default 1")


def run(args: argparse.Namespace) -> dict:
    from ..capture._udp import parse_address
    from ..capture.takes import play
    from ..errors import BlendrigError
    from ..io import load_weights
    from . import _run

    if args.vmc is None and args.livelink is None:
        raise UserError("give where to send: --vmc [HOST:]PORT and/or --livelink [HOST:]PORT")
    anim = load_weights(args.take)
    if anim.T < 1:
        raise UserError(f"{args.take}: the take has no frames")
    warn = lambda line: note(args, line)  # noqa: E731
    senders = []
    try:
        if args.vmc is not None:
            from ..capture.vmc import VmcSender

            host, port = parse_address(args.vmc, 39539)
            senders.append(VmcSender(anim.names, host=host, port=port, style=args.vmc_names, warn=warn))
        if args.livelink is not None:
            from ..capture.livelink import LiveLinkSender

            host, port = parse_address(args.livelink, 11111)
            senders.append(LiveLinkSender(anim.names, host=host, port=port, subject=args.subject,
                                          fps=args.fps or anim.fps or 30.0, warn=warn))
    except BlendrigError as exc:
        for s in senders:
            s.close()
        raise UserError(str(exc)) from None
    try:
        for s in senders:
            left = s.map.left_out
            if left:
                note(args, f"note: {s.label} sends no {', '.join(left[:4])}"
                           f"{' ...' if len(left) > 4 else ''}: outside its names ({len(left)} curve(s))")
            if not args.quiet:
                _run.say_now(f"playing {args.take.name} to {s.label} at {s.address}")
        stats = play(anim, senders, loop=args.loop, seconds=args.seconds, fps=args.fps, speed=args.speed)
        counts = {type(s).__name__.replace("Sender", "").lower(): s.counts() for s in senders}
    finally:
        for s in senders:
            s.close()
    for name, c in counts.items():
        if c["errors"] or c["dropped"]:
            note(args, f"note: {name}: {c['errors']} datagram(s) not delivered (nobody listening?), {c['dropped']} dropped")
    emit(args, f"played {args.take.name}: {stats['frames']} frames at {stats['fps']:g} fps, {stats['loops']} loop(s), "
               f"{stats['seconds']:.2f} s" + (f", {stats['late']} late" if stats["late"] else ""))
    return {"take": str(args.take), **stats, "sent": counts}
