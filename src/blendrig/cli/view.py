"""``blendrig view RIG [--animation W] [--compare RIG2 ...]``: pose, pin, play and compare rigs in
the browser (issue 15)."""

from __future__ import annotations

import argparse
import sys

from ._common import UserError, add_command, add_neutral_option, emit, existing_path, load_rig, note, output_path, port

#: The port without --port: fixed, so the page can be bookmarked (--port 0 takes a free one);
#: when it is taken (a second viewer, a capture's --stream 8765) the next of DEFAULT_PORTS.
DEFAULT_PORT = 8765
DEFAULT_PORTS = range(DEFAULT_PORT, DEFAULT_PORT + 10)
LOOPBACK = ("127.0.0.1", "::1", "localhost")


def register(subparsers) -> None:
    p = add_command(
        subparsers, "view", run,
        summary="pose, pin, play and compare rigs in the browser (a local web server)",
        description="""
            Starts a web server on this machine, prints `serving on http://127.0.0.1:PORT/`
            and opens the page: the rig drawn with three.js (orbit, wireframe, flat shading,
            every part, and a glb's meshes without targets, its eyes and teeth, placed as
            the file places them), a slider per target grouped by region with the rig's limits
            (in-betweens and combination shapes evaluated as blendrig.evaluate does),
            pin-and-drag posing solved by blendrig's Manipulator (paper 001 §5.5) with a
            least-surprise control and undo, playback of --animation (or of a live --live capture stream) with a timeline and
            curves (with the take's head and eye motion on a glb's nodes: its own node
            channels, or a capture's HeadYaw ... bound as render --bind binds them; a live
            stream's head angles turn the head the same way), --compare rigs and --compare-frames captures side by side or overlaid with
            a per-vertex error heat map, "new target from the current mix", and export of the
            pose or the session as glb or CSV. The server answers only on 127.0.0.1 unless
            --host says otherwise, and reads only the files named here. Ctrl-C stops it.
        """,
        examples=[
            "blendrig view face.glb",
            "blendrig view face.glb --animation take.csv",
            "blendrig view template.glb --compare personalized.glb --port 0 --no-open",
            "blendrig view me.glb --animation session.csv --compare-frames capture.npz",
            "blendrig view face.glb --prior take.csv    # pins: least change or learned from take.csv",
            "blendrig view face.glb --live http://127.0.0.1:9000/stream",
        ],
    )
    p.add_argument("rig", type=existing_path, help="the rig (.glb, .gltf, .npz, OBJ folder or its neutral)")
    p.add_argument("--animation", metavar="WEIGHTS", type=existing_path,
                   help="weight curves to play (.csv, .npz or a glb's animation)")
    p.add_argument("--prior", metavar="TAKE", type=existing_path,
                   help="weight curves (.csv, .npz or a glb's animation) to learn the dragging prior "
                        "from: the page's pins can then pull toward the take's expressions (a Gaussian "
                        "of its weights) instead of the least change")
    p.add_argument("--bind", action="append", default=[], metavar="PART=NODE",
                   help="glb/gltf: the node a head or eye part of --animation turns (as in render "
                        "and eval; e.g. LeftEye=eyeLeft, or Head= to leave the head still)")
    p.add_argument("--compare", metavar="RIG", type=existing_path, action="append", default=[],
                   help="a rig drawn beside it, posed by the same sliders (repeatable)")
    p.add_argument("--compare-frames", metavar="FRAMES", type=existing_path, action="append", default=[],
                   help="captured frames of the rig's vertices (a sequence .npz, an OBJ/PLY folder, "
                        "a glb) drawn beside it, frame by frame with the timeline (repeatable)")
    p.add_argument("--live", metavar="URL",
                   help="play a live capture through the timeline: the address `blendrig capture "
                        "--stream PORT` serves (http://127.0.0.1:PORT/stream); waits for it and "
                        "reconnects when it comes back; keeps the last 10 minutes of it, so a "
                        "page opened or reloaded mid-take shows the whole take")
    p.add_argument("--save", metavar="RIG", type=output_path,
                   help="where 'save rig' writes the rig with the targets added in the page "
                        "(without it the page downloads the file)")
    p.add_argument("--port", type=port, default=None,
                   help=f"the port (default {DEFAULT_PORT}, or the next free one up to "
                        f"{DEFAULT_PORTS[-1]}; 0: any free one; a port given here and taken "
                        "is an error)")
    p.add_argument("--host", default="127.0.0.1",
                   help="the address to listen on (default 127.0.0.1, this machine only; anything "
                        "else lets others on the network see the rig, with a warning; the address "
                        "printed then carries a session token every request needs)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="with --host beyond loopback: another name the page may be opened by (the "
                        "machine's own names and addresses are allowed; repeatable)")
    p.add_argument("--no-open", action="store_true", help="do not open a browser")
    add_neutral_option(p)


def _session(args):
    from ..errors import BlendrigError
    from ..io import load
    from ..viewer.session import Session, warm_solver
    from ._common import curves_from_file
    from ..io.gltf.motion import parse_bind

    warm_solver()  # the drags' solver loads while the rig does
    rig = load_rig(args.rig, args.neutral)
    curves = None
    if args.animation is not None:
        curves = curves_from_file(args.animation, rig)
        if curves.report():
            note(args, "note: " + curves.report())
    compare = []
    for path in args.compare:
        try:
            compare.append((path.name, load(path), path))  # the path: a glb's other meshes
        except BlendrigError as exc:  # shown in the page; the main rig still opens
            compare.append((path.name, exc))
    sequences = []
    for path in args.compare_frames:
        from ..io.sequence import load_sequence

        try:
            sequences.append((path.name, load_sequence(path)))
        except BlendrigError as exc:
            sequences.append((path.name, exc))
    if args.bind and curves is None:
        raise UserError("--bind needs --animation (the take whose head or eyes it binds)")
    if args.bind and args.rig.suffix.lower() not in (".glb", ".gltf"):
        raise UserError("--bind turns glTF nodes; RIG is not a glb/gltf")
    session = Session(rig, args.rig.name, path=args.rig, animation=curves, compare=compare,
                      sequences=sequences, save_path=args.save, live=args.live, bind=parse_bind(args.bind))
    if args.prior is not None:
        from ..solve.prior import WeightPrior

        take = curves_from_file(args.prior, rig)  # the take on the rig's sliders, by name
        if take.report():
            note(args, "note: --prior: " + take.report())
        session.prior = WeightPrior.from_weights(take.weights, rig.names, source=f"learned from {args.prior.name}")
    session.prepare()
    for line in session.errors:
        print(f"blendrig view: warning: {line}", file=sys.stderr, flush=True)
    return session


def run(args: argparse.Namespace) -> dict:
    import asyncio
    import signal

    try:
        import aiohttp  # noqa: F401
    except ImportError:
        raise UserError("blendrig view needs aiohttp: pip install 'blendrig[view]'") from None
    from ..errors import BlendrigError
    from ..viewer.server import ViewerServer, start_first_free, vendor_missing
    from ._run import print_stdout

    if vendor_missing():
        raise UserError("three.js is not installed beside the viewer: run `make viewer` in the "
                        "blendrig checkout (npm install in tools/viewer, then its build step)")
    session = _session(args)
    from .._hosts import is_loopback

    try:  # checked before the warning; stopped in finally if never started
        server = ViewerServer(session, args.host, args.port or 0, allow_hosts=args.allow_host)
    except BlendrigError as exc:
        raise UserError(str(exc)) from None
    if not is_loopback(args.host):
        print(f"blendrig view: warning: listening on {args.host}: anyone who can reach this "
              "machine, and any web page open in their browser, may try to see and edit the rig; "
              "only the printed address (with its session token) is served; use the default "
              "127.0.0.1 unless you mean it", file=sys.stderr, flush=True)
    elif args.allow_host:
        raise UserError("--allow-host is for --host beyond loopback (on 127.0.0.1 the page is "
                        "opened as 127.0.0.1 or localhost)")
    loop = asyncio.new_event_loop()

    async def serve():
        nonlocal server
        if args.port is None:
            server = await start_first_free(session, args.host, DEFAULT_PORTS, allow_hosts=args.allow_host,
                                            token=server.token)
        else:
            await server.start()
        # said at once (not held like notes): the user needs the address while it runs
        print_stdout(f"serving on {server.url}" + ("" if getattr(args, "json", False) else "  (Ctrl-C stops)"))
        if not args.no_open:
            import webbrowser

            webbrowser.open(server.url)
        stop = asyncio.Event()
        try:  # Ctrl-C ends the wait, not whatever the loop was running at that instant
            loop.add_signal_handler(signal.SIGINT, stop.set)
        except (NotImplementedError, RuntimeError, ValueError):
            pass  # not the main thread, or no signals here: Ctrl-C raises KeyboardInterrupt
        await stop.wait()

    try:
        loop.run_until_complete(serve())
    except KeyboardInterrupt:
        pass  # Ctrl-C is how the viewer ends: a success
    finally:
        try:
            loop.remove_signal_handler(signal.SIGINT)
        except (NotImplementedError, RuntimeError, ValueError):
            pass
        loop.run_until_complete(server.stop())
        loop.close()
    emit(args, "stopped")
    return {"url": server.url, "host": args.host, "port": server.port, "targets": list(session.main.rig.names)}


__all__ = ["register", "run"]
