"""Option types the live commands share (``capture --vmc``, ``play``, ``record``)."""

from __future__ import annotations

import argparse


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


def listen_port(text: str) -> int:
    """An argparse type: a UDP port to listen on, 0..65535 (0: any free port)."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a UDP port 0..65535 (0: any free port); got {text!r}")
    return v


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (0 < v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a number > 0; got {text!r}")
    return v
