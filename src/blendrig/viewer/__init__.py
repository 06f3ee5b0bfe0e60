"""The browser viewer (``blendrig view``, issue 15): pose, pin, play and compare rigs.

* :mod:`.session` — the rigs and animation of one viewer and what the server computes with the
  library (the page's data, heat maps, new targets, exports);
* :mod:`.protocol` — the page's WebSocket messages, each checked, the drags solved by
  :class:`blendrig.solve.Manipulator`;
* :mod:`.pins` — pin-and-drag on rigs with in-betweens, combinations or drivers (the nonlinear
  fits);
* :mod:`.props` — a glb's meshes that are not the rig's (eyes, teeth), drawn still in place;
* :mod:`.compare` — compare rigs: their sliders mapped by name, where they are drawn;
* :mod:`.export` — the page's downloads (a glb edited from the rig's kept one);
* :mod:`.live` — a live capture stream (``blendrig capture --stream``) relayed to the pages;
* :mod:`.server` — the aiohttp server (the ``[view]`` extra) and its limits;
* ``static/`` — the page (three.js from the npm registry, copied into ``static/vendor/`` by
  ``make viewer``; nothing is fetched from a CDN).

>>> from blendrig.viewer import Session, serve_in_thread            # doctest: +SKIP
>>> server = serve_in_thread(Session(rig)); print(server.url)       # doctest: +SKIP
"""

from __future__ import annotations

from .session import Session

__all__ = ["Session", "serve_in_thread"]


def serve_in_thread(session, host: str = "127.0.0.1", port: int = 0, **kw):
    """Serve ``session`` from a background thread; returns a handle with ``.url`` and
    ``.close()`` (see :class:`blendrig.viewer.server.ServerThread`; ``allow_hosts``, ``token``
    as :class:`~blendrig.viewer.server.ViewerServer`)."""
    from .server import serve_in_thread as start

    return start(session, host, port, **kw)
