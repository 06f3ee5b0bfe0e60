"""The viewer's web server (aiohttp): the page, its assets, the rigs' data and one WebSocket.

aiohttp serves HTTP and WebSockets from one asyncio loop with limits on request bodies and
message sizes built in, and is widely used and maintained; the library's solves are short
(well under a millisecond per drag update) and run on the loop itself, the longer writes
(exports, a rig's data after a new target) in a worker thread.

What it promises (issue 15): it binds 127.0.0.1 unless told otherwise; it serves only the files
of its own ``static/`` folder (a table made at start, looked up by the request's path: no path
from the client is ever opened) and data made from the files named on the command line; request
bodies and messages have size limits; the ``Host`` header must name this server (a page of
another site cannot reach it through DNS rebinding) and a WebSocket's ``Origin`` must be the
page's own; every message is checked (:mod:`.protocol`) and a bad one gets an error answer; a
closed tab or a reload ends that page's connection and nothing else.

Beyond loopback (issue 27: ``--host 0.0.0.0``) the ``Host`` check stays, against the machine's
own names and addresses (:mod:`blendrig._hosts`) plus ``allow_hosts`` (``--allow-host``), and
every request and WebSocket needs the session's token: the address printed carries it
(``/?token=...``), and the first request with it sets a cookie (HttpOnly, SameSite=Strict)
that the page's own requests carry. A page of another site, or a rebinding one, has neither.
``/api/export`` takes only a JSON body (``Content-Type: application/json``), from the page's
own origin, at most :data:`MAX_EXPORT` bytes, parsed off the event loop. No answer holds a
non-finite number (JSON has none): such an answer becomes an error answer.
"""

from __future__ import annotations

import asyncio
import errno
import hashlib
import hmac
import json
import logging
import re
import secrets
import sys
import threading
import weakref
from pathlib import Path

from aiohttp import WSMsgType, web

from .._hosts import allowed_names, host_allowed, is_loopback
from ..errors import BlendrigError
from .protocol import Client, handle
from .session import Session

__all__ = ["make_app", "ViewerServer", "serve_in_thread", "start_first_free", "PortInUse", "STATIC",
           "MAX_REQUEST", "MAX_MESSAGE", "MAX_EXPORT", "TOKEN_COOKIE", "vendor_missing"]

STATIC = Path(__file__).resolve().parent / "static"
#: Largest request body (an export of a long session as JSON weights).
MAX_REQUEST = 32 << 20
#: Largest WebSocket message (a pose of a few thousand weights is ~100 kB).
MAX_MESSAGE = 1 << 20
#: Largest export body (10 minutes at 30 fps of 57 weights is ~12 MB of JSON).
MAX_EXPORT = MAX_REQUEST
#: Bodies larger than this are parsed in a worker thread (the event loop keeps serving).
PARSE_INLINE = 64 << 10
#: The cookie that carries the session token after the first request with ``?token=``, named
#: with the port (``blendrig_token_8765``: cookies are per host, not per port, and two viewers
#: on one machine keep their own).
TOKEN_COOKIE = "blendrig_token"
# aiohttp's own log of malformed requests (a traceback per bad request line): not ours to print
_QUIET = logging.getLogger("blendrig.viewer.http")
_QUIET.addHandler(logging.NullHandler())
_QUIET.propagate = False
_INDEX = re.compile(r"[0-9]{1,6}")
_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".svg": "image/svg+xml",
          ".png": "image/png", ".txt": "text/plain"}
_VENDOR = ("vendor/three.bundle.js",)
_CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
        "connect-src 'self'; object-src 'none'; frame-ancestors 'none'; base-uri 'none'")


def _asset_table(root: Path) -> dict[str, Path]:
    """Every servable file under ``root`` by its URL path (made once: requests only look up)."""
    return {p.relative_to(root).as_posix(): p for p in sorted(root.rglob("*"))
            if p.is_file() and p.suffix in _TYPES and not p.name.startswith(".")}


def vendor_missing(root: Path = STATIC) -> list[str]:
    """The three.js files the page needs that are not installed (``make viewer`` builds them)."""
    return [v for v in _VENDOR if not (root / v).is_file()]


class PortInUse(BlendrigError):
    """The port asked for is taken (another blendrig view, a capture's --stream ...)."""


# what requests must show, set once the port is known: {"hosts": set of "name:port" or None,
# "names": frozenset of host names or None (None and None: any), "port", "token": str or None}
_HOSTS = web.AppKey("allowed_hosts", dict)


def make_app(session: Session, *, allowed_hosts: set[str] | None = None):
    """The aiohttp application serving ``session``.

    ``allowed_hosts``: the ``Host`` header values accepted (``127.0.0.1:PORT``, ...); None
    accepts any until :class:`ViewerServer` sets the names (and the token) once the port is known.
    """
    assets = _asset_table(STATIC)
    clients: "weakref.WeakSet[web.WebSocketResponse]" = weakref.WeakSet()
    app = web.Application(client_max_size=MAX_REQUEST)
    app[_HOSTS] = {"hosts": allowed_hosts, "names": None, "port": None, "token": None}

    def _refuse(status: int, text: str):
        return web.Response(status=status, text=text, headers={"Content-Security-Policy": _CSP,
                                                               "X-Content-Type-Options": "nosniff",
                                                               "Cache-Control": "no-store"})

    @web.middleware
    async def guard(request, handler):
        rules = request.app[_HOSTS]
        hosts, names = rules["hosts"], rules["names"]
        if hosts is not None and request.headers.get("Host") not in hosts:
            return _refuse(421, "this server answers only to " + ", ".join(sorted(hosts)))
        if names is not None and not host_allowed(request.headers.get("Host"), names, rules["port"]):
            # DNS rebinding: a page whose own name was made to resolve here names itself
            return _refuse(421, "this server answers only to this machine's names and addresses "
                                "(and those given with --allow-host)")
        token, via_query = rules["token"], False
        if token is not None:
            given = request.query.get("token")
            via_query = given is not None and hmac.compare_digest(given.encode(), token.encode())
            cookie = request.cookies.get(f"{TOKEN_COOKIE}_{rules['port']}")
            if not via_query and not (cookie is not None and hmac.compare_digest(cookie.encode(), token.encode())):
                return _refuse(403, "this viewer needs its session token: open the address "
                                    "`blendrig view` printed (http://HOST:PORT/?token=...)")
        try:
            response = await handler(request)
        except web.HTTPException as exc:  # 404, 413 ...: raised on, with the same headers
            _secure(exc.headers)
            raise
        except BlendrigError as exc:
            response = _json({"error": str(exc)}, status=400)
        except (asyncio.CancelledError, ConnectionResetError):
            raise
        except Exception as exc:  # a bug of ours: one line, a 500, the server keeps serving
            print(f"blendrig view: internal error on {request.method} {request.path[:200]}: "
                  f"{type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            response = _json({"error": f"internal error: {type(exc).__name__}"}, status=500)
        if not isinstance(response, web.WebSocketResponse):
            _secure(response.headers)
            if via_query:  # the page's own later requests carry it
                response.set_cookie(f"{TOKEN_COOKIE}_{rules['port']}", token, httponly=True, samesite="Strict",
                                    path="/")
        return response

    app.middlewares.append(guard)

    tags: dict[str, str] = {}

    def asset(name: str, request=None):
        path = assets.get(name)
        if path is None:
            raise web.HTTPNotFound(text="not found")
        body = path.read_bytes()
        if not name.startswith("vendor/") or request is None:
            return web.Response(body=body, content_type=_TYPES[path.suffix])
        # three.js: kept by the browser and checked (no-cache + ETag), so that a reload or the
        # next session parses it from V8's code cache instead of its 0.6 MB of source again
        tag = tags.get(name) or tags.setdefault(name, '"' + hashlib.sha1(body).hexdigest() + '"')
        headers = {"ETag": tag, "Cache-Control": "no-cache"}
        if request.headers.get("If-None-Match") == tag:
            return web.Response(status=304, headers=headers)
        return web.Response(body=body, content_type=_TYPES[path.suffix], headers=headers)

    async def index(request):
        missing = vendor_missing()
        if missing:
            from ..report.page import page

            return web.Response(status=503, content_type="text/html", text=page("blendrig view", (
                "<p>three.js is not installed beside the "
                f"viewer ({', '.join(missing)} missing): run <code>make viewer</code> in the "
                "blendrig checkout (npm install in tools/viewer, then its build step).</p>")))
        return asset("index.html")

    async def no_icon(request):  # browsers ask for it; there is none
        return web.Response(status=204)

    async def static(request):
        return asset(request.match_info["name"], request)

    async def describe(request):
        return _json(session.describe())

    def _index(request) -> int:
        text = request.match_info["index"]
        if not _INDEX.fullmatch(text) or int(text) >= len(session.rigs):
            raise web.HTTPNotFound(text=f"no rig {text[:20]}")
        return int(text)

    async def mesh(request):
        view = session.rigs[_index(request)]
        body = await asyncio.get_running_loop().run_in_executor(None, view.mesh_bytes)
        return web.Response(body=body, content_type="application/octet-stream")

    async def props(request):  # the file's other meshes (a glb's eyes and teeth), drawn still
        view = session.rigs[_index(request)]
        if view.props is None:
            raise web.HTTPNotFound(text=f"rig {view.label} has no other meshes")
        return web.Response(body=view.props.data(), content_type="application/octet-stream")

    async def _png(holder, label: str, text: str):
        if holder is None or not _INDEX.fullmatch(text) or int(text) >= len(holder.images):
            raise web.HTTPNotFound(text=f"{label} has no texture {text[:20]}")
        body = await asyncio.get_running_loop().run_in_executor(None, holder.png, int(text))
        return web.Response(body=body, content_type="image/png")

    async def texture(request):  # a part's base-colour image, as PNG
        view = session.rigs[_index(request)]
        return await _png(view.textures, f"rig {view.label}", request.match_info["k"])

    async def props_texture(request):  # an other mesh's base-colour image, as PNG
        view = session.rigs[_index(request)]
        return await _png(view.props, f"rig {view.label}'s other meshes", request.match_info["k"])

    async def animation(request):
        return web.Response(body=session.animation_bytes(), content_type="application/octet-stream")

    async def motion(request):  # the take's head and eye motion: per frame a matrix per moving mesh
        return web.Response(body=session.motion_bytes(_index(request)), content_type="application/octet-stream")

    async def export(request):
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            raise web.HTTPForbidden(text="an export from another site's page is refused")
        if request.content_type != "application/json":
            # a form or text/plain POST is what another site's page can send without asking
            raise web.HTTPUnsupportedMediaType(text="an export request is JSON (Content-Type: application/json)")
        raw = await request.read()  # at most client_max_size (MAX_EXPORT): else 413
        try:
            text = raw.decode("utf-8")
            if len(raw) > PARSE_INLINE:  # a long session's frames: parsed off the event loop
                body = await asyncio.get_running_loop().run_in_executor(None, _loads, text)
            else:
                body = _loads(text)
        except (ValueError, RecursionError) as exc:
            raise BlendrigError(f"an export request must be a JSON object: {exc}") from None
        if not isinstance(body, dict):
            raise BlendrigError("an export request must be a JSON object")
        args = (body.get("what"), body.get("format"), body.get("frames"), body.get("fps", 30.0))
        name, data = await asyncio.get_running_loop().run_in_executor(None, session.write, *args)
        return web.Response(body=data, content_type="application/octet-stream",
                            headers={"Content-Disposition": f'attachment; filename="{name}"'})

    async def socket(request):  # the guard has checked its Host and token
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            raise web.HTTPForbidden(text="a WebSocket from another site's page is refused")
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=30.0)
        await ws.prepare(request)
        clients.add(ws)
        if "status" in live_state:
            await _send(ws, dict(live_state["status"]), clients)
        client = Client(session)
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    for answer in _answer(client, msg.data):
                        await _send(ws, answer, clients)
                elif msg.type == WSMsgType.BINARY:
                    await _send(ws, {"type": "error", "seq": 0,
                                     "message": "messages must be JSON text, not binary"}, clients)
        except (ConnectionResetError, asyncio.CancelledError):
            pass  # the tab closed mid-answer: that page's state goes with it
        finally:
            clients.discard(ws)
        return ws

    live_state: dict = {}

    async def live(app):
        # the --live stream's frames go to every open page (.live); stopped with the server
        task = None
        if session.live is not None:
            from .live import relay

            async def everyone(msg):
                if msg["type"] == "live_status":  # a page that opens later is told it first
                    live_state["status"] = msg
                elif msg["type"] == "live":  # ... and asks for the frames so far (live_backlog)
                    session.take.add(msg)
                text = _text(msg)
                if text is None:
                    return  # a value JSON cannot hold: not served (.live refuses them first)
                for ws in list(clients):
                    if not ws.closed:
                        try:
                            await ws.send_str(text)
                        except ConnectionResetError:
                            pass

            task = asyncio.create_task(relay(session.live, lambda: session.main.rig, everyone))
        yield
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass

    app.cleanup_ctx.append(live)
    app.router.add_get("/", index)
    app.router.add_get("/favicon.ico", no_icon)
    app.router.add_get("/static/{name:.+}", static)
    app.router.add_get("/api/session", describe)
    app.router.add_get("/api/rig/{index}.bin", mesh)
    app.router.add_get("/api/rig/{index}/props.bin", props)
    app.router.add_get("/api/rig/{index}/texture/{k}.png", texture)
    app.router.add_get("/api/rig/{index}/props/texture/{k}.png", props_texture)
    app.router.add_get("/api/animation.bin", animation)
    app.router.add_get("/api/rig/{index}/motion.bin", motion)
    app.router.add_post("/api/export", export)
    app.router.add_get("/ws", socket)
    return app


def _secure(headers) -> None:
    headers["Content-Security-Policy"] = _CSP
    headers["X-Content-Type-Options"] = "nosniff"
    headers.setdefault("Cache-Control", "no-store")


def _text(answer) -> str | None:
    """``answer`` as JSON text, or None where it holds NaN or infinity (which JSON has not)."""
    try:
        return json.dumps(answer, allow_nan=False)
    except ValueError:
        return None


def _json(body, status: int = 200):
    text = _text(body)
    if text is None:
        body = {"error": "the answer held a number that is not finite (refused, not served)"}
        status, text = 500, json.dumps(body)
    return web.Response(text=text, status=status, content_type="application/json")


def _loads(text: str):
    def refuse(name):
        raise ValueError(f"{name} is not a number JSON allows")

    return json.loads(text, parse_constant=refuse)


def _answer(client: Client, text: str) -> list:
    seq = 0
    try:
        msg = _loads(text)
        if isinstance(msg, dict) and type(msg.get("seq")) is int:
            seq = msg["seq"]
        return handle(client, msg)
    except BlendrigError as exc:  # first: a BlendrigError is a ValueError, but not about JSON
        return [{"type": "error", "seq": seq, "message": str(exc)}]
    except (ValueError, RecursionError) as exc:
        return [{"type": "error", "seq": seq, "message": f"not a JSON message: {exc}"}]
    except OverflowError as exc:  # a number beyond float64 that a check let through
        return [{"type": "error", "seq": seq, "message": f"a number in the message is out of range ({exc})"}]
    except Exception as exc:  # a bug of ours: say so to the page, keep serving
        print(f"blendrig view: internal error on a message: {type(exc).__name__}: {exc}",
              file=sys.stderr, flush=True)
        return [{"type": "error", "seq": seq, "message": f"internal error: {type(exc).__name__}: {exc}"}]


async def _send(ws, answer, clients) -> None:
    if isinstance(answer, bytes):
        await ws.send_bytes(answer)
        return
    broadcast = answer.pop("broadcast", False)
    text = _text(answer)
    if text is None:  # never served: JSON has no NaN or infinity (the page could not parse it)
        answer = {"type": "error", "seq": answer.get("seq", 0),
                  "message": "the answer held a number that is not finite; the request's values are out of range"}
        broadcast, text = False, json.dumps(answer)
    if broadcast:
        for other in list(clients):
            if not other.closed:
                try:  # the other pages get it with seq 0, which answers none of their requests
                    await other.send_str(text if other is ws else json.dumps({**answer, "seq": 0}))
                except ConnectionResetError:
                    pass
        return
    await ws.send_str(text)


class ViewerServer:
    """The server on ``host:port`` (port 0: a free one), started and stopped on a running
    asyncio loop. Off loopback it has a session token (:attr:`token`, in :attr:`url`) that
    every request must carry; ``allow_hosts``: more names its ``Host`` header may give."""

    def __init__(self, session: Session, host: str = "127.0.0.1", port: int = 0, *, allow_hosts=(),
                 token: str | None = None):
        if not isinstance(host, str) or not host:
            raise BlendrigError(f"host must be an address; got {host!r}")
        bad = [h for h in allow_hosts if not isinstance(h, str) or not re.fullmatch(r"[A-Za-z0-9.:\[\]_-]{1,253}", h)]
        if bad:
            raise BlendrigError(f"--allow-host must be a host name or address; got {bad[0]!r}")
        self.session, self.host, self.port = session, host, port
        self.allow_hosts = tuple(allow_hosts)
        self.token = token if token is not None else (None if is_loopback(host) else secrets.token_urlsafe(24))
        self._runner = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    async def start(self) -> "ViewerServer":
        app = make_app(self.session)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False, logger=_QUIET)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(f"port {self.port} on {self.host} is in use (another blendrig "
                                "view?); give another --port, or --port 0 for a free one") from None
            raise BlendrigError(f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from None
        self.port = self._runner.addresses[0][1]
        # the names it answers to (always: on 0.0.0.0 the machine's own names and addresses)
        rules = app[_HOSTS]
        rules["names"] = allowed_names(self.host, self.allow_hosts) | {self.host.strip("[]").lower()}
        rules["port"], rules["token"] = self.port, self.token
        return self

    async def stop(self) -> None:
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None


async def start_first_free(session: Session, host: str, ports, **kw) -> ViewerServer:
    """A started :class:`ViewerServer` on the first of ``ports`` that is free (``blendrig
    view`` without --port: 8765 or the next ones, so that a second viewer, or a capture
    streaming on 8765, does not stop it); PortInUse naming the range if none is."""
    ports = list(ports)
    for i, p in enumerate(ports):
        try:
            return await ViewerServer(session, host, p, **kw).start()
        except PortInUse:
            if i == len(ports) - 1:
                raise PortInUse(f"ports {ports[0]}-{ports[-1]} on {host} are all in use; give "
                                "--port 0 for a free one") from None
    raise BlendrigError("no port to listen on")


class ServerThread:
    """A :class:`ViewerServer` on its own loop in a daemon thread (tests, benchmarks)."""

    def __init__(self, session: Session, host: str = "127.0.0.1", port: int = 0, **kw):
        self.loop = asyncio.new_event_loop()
        self.server = ViewerServer(session, host, port, **kw)
        started = threading.Event()
        failure: list[BaseException] = []

        def main():
            asyncio.set_event_loop(self.loop)
            try:
                self.loop.run_until_complete(self.server.start())
            except BaseException as exc:  # handed to the caller below
                failure.append(exc)
                started.set()
                return
            started.set()
            self.loop.run_forever()

        self.thread = threading.Thread(target=main, daemon=True, name="blendrig-view")
        self.thread.start()
        started.wait()
        if failure:
            raise failure[0]

    @property
    def url(self) -> str:
        return self.server.url

    def close(self) -> None:
        asyncio.run_coroutine_threadsafe(self.server.stop(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def serve_in_thread(session: Session, host: str = "127.0.0.1", port: int = 0, **kw) -> ServerThread:
    """Start serving ``session`` in a background thread; ``.url``, ``.close()`` (``allow_hosts``,
    ``token``: as :class:`ViewerServer`)."""
    return ServerThread(session, host, port, **kw)
