"""UDP plumbing shared by the VMC and Live Link outputs and inputs: addresses, a sender that
never blocks, a listener thread with a bounded queue, and the take a stream of frames makes.

Loopback is the default everywhere: another address is an explicit option, and a sender or a
listener on one warns once (through ``warn``, default a line on stderr).
"""

from __future__ import annotations

import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..errors import BlendrigError

__all__ = ["LOOPBACK", "parse_address", "UdpSender", "UdpListener", "Received", "take_from_frames"]

LOOPBACK = ("127.0.0.1", "localhost", "::1")
#: The largest UDP payload (IPv4); a datagram is never longer.
MAX_DATAGRAM = 65507
#: At most this many bytes of datagrams wait to be read (the oldest go first past it).
MAX_QUEUED_BYTES = 32 * 2**20


def _warn_stderr(line: str) -> None:
    sys.stderr.write(line + "\n")


def parse_address(text, default_port: int, *, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``(host, port)`` of ``"[HOST:]PORT"`` (or a bare port number, or ``"HOST:"`` for the
    default port); the host defaults to loopback."""
    if isinstance(text, (tuple, list)) and len(text) == 2:
        host, port = text
    elif isinstance(text, (int, np.integer)) and not isinstance(text, bool):
        host, port = default_host, int(text)
    elif isinstance(text, str) and text.strip():
        s = text.strip()
        if s.startswith("[") and "]" in s:  # [::1]:port
            host, _, rest = s[1:].partition("]")
            port = rest.lstrip(":") or default_port
        elif s.count(":") == 1:
            host, port = s.split(":")
            port = port or default_port
        elif s.isdigit():
            host, port = default_host, s
        else:
            host, port = s, default_port
        host = host or default_host
    else:
        raise BlendrigError(f"address must be [HOST:]PORT; got {text!r}")
    try:
        port = int(port)
    except (TypeError, ValueError):
        raise BlendrigError(f"address {text!r}: the port must be an integer 0..65535; got {port!r}") from None
    if not 0 <= port <= 65535:
        raise BlendrigError(f"address {text!r}: the port must be 0..65535; got {port}")
    return str(host), port


def _resolve(host: str, port: int, what: str):
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise BlendrigError(f"{what}: cannot resolve host {host!r} ({exc.strerror})") from None
    return infos[0][0], infos[0][4]


class UdpSender:
    """Datagrams to one address, never blocking the caller: the socket is non-blocking, a full
    send buffer drops the datagram (``dropped``), and an error from the network (nobody
    listening: ICMP port unreachable, a network down) is counted (``errors``), never raised.

    Parameters
    ----------
    host, port : where to send (default loopback)
    what : the sender's name in messages ("VMC", "Live Link")
    warn : callable taking one line; called once when ``host`` is not loopback
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, what: str = "UDP", warn=None):
        if not isinstance(port, (int, np.integer)) or not 1 <= int(port) <= 65535:
            raise BlendrigError(f"{what}: port must be 1..65535; got {port!r}")
        self.what = what
        family, self.address = _resolve(host, int(port), what)
        self.host, self.port = host, int(port)
        if host not in LOOPBACK:
            (warn or _warn_stderr)(f"warning: {what} sends to {host}:{port}, off this machine: anyone on "
                                   "that network can read the capture")
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.sent = 0
        self.dropped = 0
        self.errors = 0
        self.last_error: str | None = None

    def send(self, data: bytes) -> bool:
        """Send one datagram; True when the socket took it."""
        try:
            self._sock.sendto(data, self.address)
        except BlockingIOError:
            self.dropped += 1
            return False
        except OSError as exc:  # refused (nobody listens), unreachable, too long: counted
            self.errors += 1
            self.last_error = exc.strerror or type(exc).__name__
            return False
        self.sent += 1
        return True

    def counts(self) -> dict:
        return {"sent": self.sent, "dropped": self.dropped, "errors": self.errors}

    def close(self) -> None:
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Output:
    """What a live output (VMC, Live Link) shares: its socket (``_udp``, a :class:`UdpSender`), the
    frames it sent and when its last datagram left (perf_counter seconds)."""

    _udp: UdpSender
    frames: int = 0
    last_sent_at: float | None = None

    @property
    def address(self) -> str:
        return f"{self._udp.host}:{self._udp.port}"

    def counts(self) -> dict:
        return {"frames": self.frames, **self._udp.counts()}

    def send_frame(self, weights, channels: dict | None = None, time: float = 0.0, found: bool = True) -> None:
        """One frame out (each output writes its own packets)."""
        raise NotImplementedError(f"{type(self).__name__} must define send_frame")

    def publish(self, index: int, time: float, weights, head=(), found: bool = True) -> None:
        """A capture's frame: its weights and head angles (radians, HeadYaw/Pitch/Roll) sent."""
        from ..animation.rotations import ROTATION_CHANNELS

        ch = {n: float(v) for n, v in zip(ROTATION_CHANNELS["Head"], head)}
        self.send_frame(weights, ch, time, found)

    def close(self) -> None:
        self._udp.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Received:
    """One frame that came in: its arrival time (``time.perf_counter`` seconds), its
    expression values by name and its head/eye channels (Live Link's angles, radians)."""

    arrival: float
    values: dict
    channels: dict = field(default_factory=dict)
    time: float | None = None  # the sender's own time of the frame, when it sends one


class UdpListener:
    """A thread that reads datagrams on ``host:port`` (default loopback), time-stamps them and
    keeps them in a bounded queue (``max_frames`` datagrams; the oldest go first when nobody
    reads: ``overflow``); :meth:`poll` turns them into :class:`Received` frames with
    ``decode(data, arrival) -> list[Received]`` (a decoder that raises :class:`ValueError` marks
    the datagram malformed: counted and skipped).

    ``port=0`` binds any free port (``.port`` says which).
    """

    def __init__(self, decode, port: int = 0, host: str = "127.0.0.1", *, what: str = "UDP",
                 max_frames: int = 100_000, warn=None):
        if not isinstance(port, (int, np.integer)) or not 0 <= int(port) <= 65535:
            raise BlendrigError(f"{what}: port must be 0..65535; got {port!r}")
        if not (isinstance(max_frames, (int, np.integer)) and max_frames >= 1):
            raise BlendrigError(f"max_frames must be an integer >= 1; got {max_frames!r}")
        self.what = what
        family, address = _resolve(host, int(port), what)
        if host not in LOOPBACK:
            (warn or _warn_stderr)(f"warning: {what} listens on {host}:{port}: anyone who can reach this "
                                   "machine there can send it frames")
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.bind(address)
        except OSError as exc:
            self._sock.close()
            raise BlendrigError(f"{what}: cannot listen on {host}:{port} ({exc.strerror})") from None
        self._sock.settimeout(0.05)
        self.port = self._sock.getsockname()[1]
        self.host = host
        self._decode = decode
        self._raw: deque = deque(maxlen=int(max_frames))
        self._ready: list = []
        self._bytes = 0
        self._lock = threading.Lock()
        self._more = threading.Event()
        self.packets = 0
        self.malformed = 0
        self.frames = 0
        self.overflow = 0
        self.last_malformed: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"blendrig-{what}-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        # this thread only reads and time-stamps: a datagram's arrival is its own, however long
        # the decoding of the ones before takes (that happens in poll(), on the reader's thread)
        while not self._stop.is_set():
            try:
                data = self._sock.recv(MAX_DATAGRAM + 1)
            except (socket.timeout, BlockingIOError):
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            arrival = time.perf_counter()
            with self._lock:
                self.packets += 1
                if len(self._raw) == self._raw.maxlen:
                    self.overflow += 1
                    self._bytes -= len(self._raw[0][1])
                self._raw.append((arrival, data))
                self._bytes += len(data)
                while self._bytes > MAX_QUEUED_BYTES and len(self._raw) > 1:
                    self.overflow += 1
                    self._bytes -= len(self._raw.popleft()[1])
            self._more.set()

    def poll(self) -> list[Received]:
        """The frames that came in since the last call (in order); malformed datagrams among
        them are counted (``malformed``, ``last_malformed``) and skipped. Interrupted (Ctrl-C),
        it loses nothing: the frames decoded so far come with the next call."""
        while True:
            with self._lock:
                if not self._raw:
                    self._more.clear()
                    break
                arrival, data = self._raw[0]
            try:
                got = self._decode(data, arrival)
            except ValueError as exc:  # a malformed datagram: counted, skipped
                self.malformed += 1
                self.last_malformed = str(exc)[:200]
                got = ()
            except Exception as exc:  # noqa: BLE001 - whatever a datagram holds, the listener goes on
                self.malformed += 1
                self.last_malformed = f"{type(exc).__name__}: {exc}"[:200]
                got = ()
            with self._lock:
                if self._raw and self._raw[0][1] is data:
                    self._raw.popleft()
                    self._bytes -= len(data)
                self._ready.extend(got)
        out, self._ready = self._ready, []
        self.frames += len(out)
        return out

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for a frame; True when one is there."""
        return self._more.wait(timeout)

    def collect(self, n: int, timeout: float = 10.0) -> list[Received]:
        """The next ``n`` frames, or those that came within ``timeout`` seconds (fewer then)."""
        if int(n) != n or n < 1:
            raise BlendrigError(f"n must be a whole number >= 1; got {n!r}")
        if not (timeout >= 0):
            raise BlendrigError(f"timeout must be seconds >= 0; got {timeout!r}")
        got: list[Received] = []
        end = time.monotonic() + timeout
        while len(got) < n and time.monotonic() < end:
            self.wait(min(0.1, max(0.0, end - time.monotonic())))
            got += self.poll()
        return got

    def counts(self) -> dict:
        return {"packets": self.packets, "frames": self.frames, "malformed": self.malformed,
                "overflow": self.overflow}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def take_from_frames(frames, *, names=None):
    """The :class:`~blendrig.animation.Animation` of received frames: times from the first
    frame's arrival (seconds), one curve per expression name in the order names first came (or
    ``names``), a value held from its last frame where a frame did not send it (0 before its
    first), and the head/eye channels that came (held alike). None for no frames."""
    from ..animation import Animation

    frames = list(frames)
    if not frames:
        return None
    order: dict[str, None] = dict.fromkeys(names or ())
    chans: dict[str, None] = {}
    for fr in frames:
        for n in fr.values:
            order.setdefault(n, None)
        for n in fr.channels:
            chans.setdefault(n, None)
    names = tuple(order)
    col = {n: i for i, n in enumerate(names)}
    ccol = {n: i for i, n in enumerate(chans)}
    T = len(frames)
    W = np.zeros((T, len(names)))
    C = np.zeros((T, len(chans)))
    w = np.zeros(len(names))
    c = np.zeros(len(chans))
    for t, fr in enumerate(frames):
        for n, v in fr.values.items():
            w[col[n]] = v
        for n, v in fr.channels.items():
            c[ccol[n]] = v
        W[t], C[t] = w, c
    times = np.array([fr.arrival for fr in frames], np.float64)
    times = times - times[0]
    # two frames in one datagram (or one clock tick) share an arrival: keep the times increasing
    for i in range(1, T):
        if times[i] <= times[i - 1]:
            times[i] = np.nextafter(times[i - 1], np.inf)
    return Animation(times, W, names, channels={n: C[:, j] for j, n in enumerate(chans)})
