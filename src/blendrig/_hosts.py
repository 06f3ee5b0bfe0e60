"""Which ``Host`` header values a local server answers (the viewer, the capture's live stream).

A page on the web can reach a server on this machine through DNS rebinding: its own name
(``evil.example``) is made to resolve to 127.0.0.1 or to the machine's address, and the browser
then treats the server as the page's own origin, so CORS does not stop it. What such a request
cannot fake is the name in its ``Host`` header, which is the page's name. So a server answers
only requests whose ``Host`` names it: the loopback names when it is bound to loopback, the
machine's own names and addresses when it is bound to all addresses (``0.0.0.0``, ``::``), plus
any the user allows (``--allow-host``).
"""

from __future__ import annotations

import ipaddress
import socket
from pathlib import Path

__all__ = ["LOOPBACK_NAMES", "is_loopback", "machine_names", "allowed_names", "host_allowed"]

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1", "localhost.localdomain", "ip6-localhost"})


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` serves this machine only."""
    host = host.strip("[]").lower()
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _interface_addresses() -> set[str]:
    """The addresses of this machine's network interfaces (Linux: IPv4 from /proc/net/fib_trie
    and by ioctl, IPv6 from /proc/net/if_inet6; elsewhere what the host name resolves to)."""
    out: set[str] = set()
    try:  # every local IPv4 address, also a second one on an interface (which the ioctl misses)
        lines = Path("/proc/net/fib_trie").read_text().splitlines()
        for prev, line in zip(lines, lines[1:]):
            if "/32 host LOCAL" in line:
                out.add(prev.strip().lstrip("|-+ ").strip())
    except OSError:
        pass
    try:
        import fcntl
        import struct

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _, name in socket.if_nameindex():
                try:
                    req = struct.pack("256s", name.encode()[:15])
                    res = fcntl.ioctl(s.fileno(), 0x8915, req)  # SIOCGIFADDR
                    out.add(socket.inet_ntoa(res[20:24]))
                except OSError:
                    continue
    except (ImportError, OSError, AttributeError):
        pass
    try:
        for line in Path("/proc/net/if_inet6").read_text().splitlines():
            hexaddr = line.split()[0]
            out.add(str(ipaddress.IPv6Address(bytes.fromhex(hexaddr))))
    except (OSError, ValueError, IndexError):
        pass
    return out


def machine_names() -> set[str]:
    """This machine's names and addresses (lower case): the host name, its fully qualified
    name, what they resolve to and the interfaces' addresses, and the loopback names."""
    names = set(LOOPBACK_NAMES)
    for name in {socket.gethostname(), socket.getfqdn()}:
        if not name:
            continue
        names.add(name.lower())
        try:
            for info in socket.getaddrinfo(name, None):
                names.add(str(info[4][0]).split("%")[0].lower())
        except (OSError, UnicodeError):
            pass
    names |= {a.lower() for a in _interface_addresses()}
    return names


def allowed_names(host: str, extra=()) -> frozenset[str]:
    """The host names (no port; IPv6 without brackets, lower case) a server bound to ``host``
    answers to: loopback names for loopback, the machine's names and addresses for all
    addresses, else ``host`` itself; plus ``extra`` (the user's ``--allow-host``)."""
    h = host.strip("[]").lower()
    if is_loopback(h):
        names = {h, "localhost", "127.0.0.1" if ":" not in h else "::1"}
    elif h in ("0.0.0.0", "::", ""):
        names = machine_names()
    else:  # one address: it, and this machine's names that resolve to it
        names = {h} | _names_of(h)
    return frozenset(names | {str(e).strip("[]").lower() for e in extra})


def _names_of(address: str) -> set[str]:
    out = set()
    for name in {socket.gethostname(), socket.getfqdn()}:
        try:
            if name and any(str(i[4][0]).lower() == address for i in socket.getaddrinfo(name, None)):
                out.add(name.lower())
        except (OSError, UnicodeError):
            pass
    return out


def host_allowed(header: str | None, names, port: int) -> bool:
    """Whether a request's ``Host`` header (``name:port``, ``[v6]:port``, or ``name`` for port
    80) names one of ``names`` on ``port``."""
    if not header or len(header) > 300:
        return False
    header = header.strip().lower()
    if header.startswith("["):
        end = header.find("]")
        if end < 0:
            return False
        name, rest = header[1:end], header[end + 1:]
        if rest and not rest.startswith(":"):
            return False
        given = rest[1:] if rest else None
    elif header.count(":") == 1:
        name, given = header.split(":")
    elif ":" in header:
        return False  # a bare IPv6 address is no Host header
    else:
        name, given = header, None
    if given is None:
        ok_port = port == 80
    else:
        ok_port = given.isdigit() and len(given) <= 5 and int(given) == port
    return ok_port and name.rstrip(".") in names
