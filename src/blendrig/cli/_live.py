"""Option types the live commands share (``capture --vmc``, ``play``, ``record``)."""

from __future__ import annotations

import argparse

from ._common import number


def address(default_port: int):
    """An argparse type: ``[HOST:]PORT`` (host default 127.0.0.1) -> "host:port"."""
    def parse(text: str) -> str:
        from ..capture._udp import parse_address
        from ..errors import BlendrigError

        try:
            host, port = parse_address(text, default_port)
        except BlendrigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if port == 0:
            raise argparse.ArgumentTypeError(f"must name a port 1..65535; got {text!r}")
        return f"{host}:{port}"

    return parse


#: An argparse type: a UDP port to listen on, 0..65535 (0: any free port).
listen_port = number(int, lo=0, hi=65535, what="a UDP port 0..65535 (0: any free port)")


#: An argparse type: a finite number > 0.
positive = number(float, lo=0, above=True, what="a number > 0")
