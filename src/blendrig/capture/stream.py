"""A live stream of a capture's weights: Server-Sent Events on a loopback HTTP port.

``blendrig capture --stream PORT`` publishes every recorded frame as it is recorded, so a viewer
(a browser page with ``new EventSource("http://127.0.0.1:PORT/stream")``, or any HTTP client)
can follow the take live. Server-Sent Events are plain HTTP: one long response of
``data: {json}`` lines, which browsers reconnect by themselves, and which needs no library on
either side. Endpoints:

* ``GET /`` — the stream's header as JSON: ``names`` (the rig's targets), ``channels`` (the
  head angles), ``fps`` when known;
* ``GET /stream`` — the header as a first ``event: header``, then one event per frame:
  ``{"frame": i, "time": t, "weights": [...], "head": [yaw, pitch, roll], "face": 0|1}``.

A slow subscriber never slows the capture: each has a bounded queue, and when it is full the
oldest frames are dropped (a live view wants the newest pose). The server binds 127.0.0.1 unless
told otherwise, answers only these two paths, and allows cross-origin reads only from pages
served on loopback (so a page on the web cannot read someone's face through their browser). A
page could still reach it through DNS rebinding (its own name made to resolve to this machine,
so that it is same-origin to the stream): every request's ``Host`` header must name the stream
as it is bound (the loopback names on loopback, the machine's names and addresses when bound to
all addresses, plus ``allow_hosts``), else 421. And it is bounded: at most
:data:`MAX_CONNECTIONS` connections at once (more are closed at once), and a connection that
sends no complete request within :data:`TIMEOUT_S` (idle, half-open) or stops reading its
stream for as long is closed, so no client holds the server's threads.
"""

from __future__ import annotations

import json
import queue
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import urlsplit

from .._hosts import allowed_names, host_allowed
from ..errors import BlendrigError

__all__ = ["LiveStream", "QUEUE_FRAMES", "MAX_CONNECTIONS", "TIMEOUT_S"]

#: frames a subscriber may fall behind before the oldest are dropped
QUEUE_FRAMES = 64
#: connections served at once (a viewer or two, a few tabs); more are closed on arrival
MAX_CONNECTIONS = 32
#: seconds a connection may take to send its request, or block a write, before it is closed
TIMEOUT_S = 10.0
_LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")


class LiveStream:
    """Publish frames to every subscriber of ``http://HOST:PORT/stream``.

    Parameters
    ----------
    names : sequence of str
        The rig's target names (the order of each frame's ``weights``).
    channels : sequence of str
        The names of each frame's ``head`` values.
    port : int
        0 picks a free port (see :attr:`port`).
    host : str
        The address to bind; loopback by default.
    fps : float, optional
        The source's frame rate, when known (in the header).
    allow_hosts : sequence of str
        More names the ``Host`` header may give (beyond the bound address's own).
    max_connections : int
        Connections served at once.
    timeout : float
        Seconds a connection may stay silent before its request, or not read its stream.
    """

    def __init__(self, names, channels=(), *, port: int = 0, host: str = "127.0.0.1", fps=None,
                 allow_hosts=(), max_connections: int = MAX_CONNECTIONS, timeout: float = TIMEOUT_S):
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise BlendrigError(f"port must be an integer in [0, 65535]; got {port!r}")
        if not (isinstance(max_connections, int) and max_connections >= 1):
            raise BlendrigError(f"max_connections must be an integer >= 1; got {max_connections!r}")
        if not (isinstance(timeout, (int, float)) and 0 < timeout < 1e6):
            raise BlendrigError(f"timeout must be a number of seconds > 0; got {timeout!r}")
        if not isinstance(host, str):
            raise BlendrigError(f"host must be an address (a string); got {host!r}")
        self._names = allowed_names(host, allow_hosts)
        self._active = 0
        self.header = {"names": [str(n) for n in names], "channels": [str(c) for c in channels],
                       "fps": None if fps is None else float(fps)}
        self._clients: list[queue.Queue] = []
        self._lock = threading.Lock()
        self._closed = threading.Event()
        stream = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args) -> None:  # no request log on the capture's stderr
                pass

            def _cors(self) -> None:
                origin = self.headers.get("Origin")
                if origin and urlsplit(origin).hostname in _LOOPBACK:
                    self.send_header("Access-Control-Allow-Origin", origin)
                    self.send_header("Vary", "Origin")

            def do_GET(self) -> None:  # noqa: N802 - the http.server protocol
                if not host_allowed(self.headers.get("Host"), stream._names, stream.port):
                    # DNS rebinding: a page whose own name resolves here; it names itself
                    self.send_error(421, "this stream answers only to the names it is bound to")
                    return
                path = urlsplit(self.path).path
                if path == "/":
                    body = json.dumps(stream.header).encode()
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(body)))
                    self._cors()
                    self.end_headers()
                    self.wfile.write(body)
                    return
                if path != "/stream":
                    self.send_error(404, "only / and /stream are served")
                    return
                self.send_response(200)
                self.send_header("Content-Type", "text/event-stream")
                self.send_header("Cache-Control", "no-cache")
                self.send_header("Connection", "close")
                self._cors()
                self.end_headers()
                q = stream._subscribe()
                try:
                    self.wfile.write(b"event: header\ndata: " + json.dumps(stream.header).encode() + b"\n\n")
                    self.wfile.flush()
                    while True:
                        try:
                            item = q.get(timeout=1.0)
                        except queue.Empty:
                            if stream._closed.is_set():
                                return
                            self.wfile.write(b": keep-alive\n\n")  # notices a closed tab
                            self.wfile.flush()
                            continue
                        if item is None:  # the take ended
                            self.wfile.write(b"event: end\ndata: {}\n\n")
                            self.wfile.flush()
                            return
                        self.wfile.write(item)
                        self.wfile.flush()
                except (BrokenPipeError, ConnectionResetError, OSError):
                    return  # the subscriber went away; the capture goes on
                finally:
                    stream._unsubscribe(q)

        Handler.timeout = float(timeout)  # StreamRequestHandler: the socket's timeout

        class Server(ThreadingHTTPServer):
            def process_request(self, request, client_address):
                with stream._lock:
                    full = stream._active >= max_connections
                    if not full:
                        stream._active += 1
                if full:  # refused at once: no thread for it
                    self.shutdown_request(request)
                    return
                try:
                    super().process_request(request, client_address)
                except BaseException:
                    with stream._lock:
                        stream._active -= 1
                    raise

            def process_request_thread(self, request, client_address):
                try:
                    super().process_request_thread(request, client_address)
                finally:
                    with stream._lock:
                        stream._active -= 1

        if ":" in host.strip("[]"):
            Server.address_family = socket.AF_INET6
        try:
            self._server = Server((host.strip("[]"), port), Handler)
        except OSError as exc:
            raise BlendrigError(f"cannot serve the live stream on {host}:{port}: {exc.strerror or exc}") from None
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="blendrig-stream", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    @property
    def url(self) -> str:
        host = self._server.server_address[0]
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/stream"

    @property
    def connections(self) -> int:
        """Connections being served now."""
        with self._lock:
            return self._active

    @property
    def subscribers(self) -> int:
        with self._lock:
            return len(self._clients)

    def _subscribe(self) -> queue.Queue:
        q: queue.Queue = queue.Queue(QUEUE_FRAMES)
        with self._lock:
            self._clients.append(q)
        return q

    def _unsubscribe(self, q) -> None:
        with self._lock:
            if q in self._clients:
                self._clients.remove(q)

    def publish(self, index: int, time: float, weights, head=(), found: bool = True) -> None:
        """Send one frame to every subscriber (never blocks: a full queue drops its oldest)."""
        if self._closed.is_set():
            return
        msg = {"frame": int(index), "time": float(time), "weights": [float(v) for v in weights],
               "head": [float(v) for v in head], "face": int(bool(found))}
        data = b"data: " + json.dumps(msg).encode() + b"\n\n"
        with self._lock:
            clients = list(self._clients)
        for q in clients:
            _put_newest(q, data)

    def close(self) -> None:
        """End every subscriber's stream (an ``end`` event) and stop serving."""
        if self._closed.is_set():
            return
        with self._lock:
            clients = list(self._clients)
        for q in clients:
            _put_newest(q, None)
        self._closed.set()
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _put_newest(q: queue.Queue, item) -> None:
    while True:
        try:
            q.put_nowait(item)
            return
        except queue.Full:
            try:
                q.get_nowait()
            except queue.Empty:
                pass
