"""What the viewer tests share: a planted rig with every kind of shape, and the browser.

The browser is Debian's Chromium (``make test`` installs it with apt-get) driven by Playwright
for Python with ``executable_path`` set to it: no browser download. Both come through
``require`` (skip locally, fail under CI=true).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = os.environ.get("BLENDRIG_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
STATIC = Path(__file__).resolve().parents[2] / "src" / "blendrig" / "viewer" / "static"


def nonlinear(rig, seed: int = 5):
    """``rig`` with an in-between on its first target, a product and a min combination, and its
    last target muted: every term kind that the page must evaluate as blendrig.evaluate does."""
    rng = np.random.default_rng(seed)
    a, b, c = rig.names[:3]
    scale = float(np.abs(rig.deltas).mean()) or 1.0
    d = lambda: rng.normal(scale=scale, size=(rig.V, 3))  # noqa: E731
    return (rig.with_inbetween(a, 0.4, d()).with_combination([a, b], d())
            .with_combination([b, c], d(), method="min").with_muted(rig.names[-1]))


def drag_lower_lip(page, rig, steps=(5, 10, 15, 20)) -> dict:
    """In pin mode, pull the front-most of the 200 vertices jawOpen moves most (the lower lip)
    down the screen by ``steps`` pixels, wait for the page's drag solve to settle, release, and
    return the page's record of the drag (``blendrig.state.lastDrag``)."""
    moving = np.argsort(-np.linalg.norm(rig.deltas[rig.index("jawOpen")], axis=1))[:200]
    v = int(moving[np.argmax(rig.neutral[moving, 2])])
    page.locator("#pin-mode").check()
    at = page.evaluate(f"blendrig.project({v})")
    page.mouse.move(at["x"], at["y"])
    page.mouse.down()
    for dy in steps:
        page.mouse.move(at["x"], at["y"] + dy)
    page.wait_for_function("() => blendrig.state.lastDrag && !blendrig.state.drag.busy && !blendrig.state.drag.next")
    page.mouse.up()
    return page.evaluate("blendrig.state.lastDrag")


@pytest.fixture
def planted(make_rig):
    return nonlinear(make_rig(nx=6, ny=5, K=5, seed=3, units="cm"))


@pytest.fixture(params=["dense", "sparse"])
def sent(request, make_rig, monkeypatch):
    """(planted rig, layout): its deltas sent to the page dense, or sparse (each term's moved
    vertices: the base targets here move half the vertices, the rest stays 0)."""
    rig = make_rig(nx=6, ny=5, K=5, seed=3, units="cm")
    if request.param == "sparse":
        import blendrig.viewer.session as session

        monkeypatch.setattr(session, "SPARSE_UP_TO", 1.0)
        d = rig.deltas.copy()
        d[:, ::2] = 0
        rig = rig.replace(deltas=d)
    return nonlinear(rig), request.param


@pytest.fixture(scope="session")
def aiohttp_module(require):
    import importlib

    try:
        return importlib.import_module("aiohttp")
    except ImportError:
        require(False, "the viewer's server needs aiohttp (the [view] extra: pip install -e '.[view]')")


@pytest.fixture(scope="module")
def browser(require, aiohttp_module):
    """A headless Chromium (Debian's, through Playwright) for one test module: Playwright's sync
    API holds an asyncio loop on the main thread while it runs, so it must not outlive the
    module (later tests may start loops of their own)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        require(False, "the browser tests need playwright (the [view] extra)")
    require(Path(CHROMIUM).exists(), f"no Chromium at {CHROMIUM} (`make test` installs Debian's with apt-get)")
    require((STATIC / "vendor" / "three.bundle.js").exists(),
            "three.js is not in src/blendrig/viewer/static/vendor (`make viewer` installs it)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--enable-unsafe-swiftshader"])
        yield b
        b.close()
