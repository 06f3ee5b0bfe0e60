"""Shared fixtures: real data from ../shared/data (skipped with a reason when absent) and small
planted rigs."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# CI replays the same fuzz examples every run (a failure there must be reproducible, and a rare
# new mutation must not decide whether a submission lands); developers get fresh random ones.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

from blendrig import Rig

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not found at {path} (the repository expects ../shared/data beside it)")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return _need(SHARED)


@pytest.fixture(scope="session")
def ict_dir() -> Path:
    return _need(SHARED / "ict-facekit")


@pytest.fixture(scope="session")
def livelink_csv() -> Path:
    return _need(SHARED / "livelinkface" / "alex_rom_3.csv")


@pytest.fixture(scope="session")
def facecap_glb() -> Path:
    return _need(SHARED / "facecap" / "facecap.glb")


@pytest.fixture(scope="session")
def facecap_decoded_glb() -> Path:
    return _need(SHARED / "facecap" / "facecap_decoded_notex.glb")


@pytest.fixture(scope="session")
def ict_rig(ict_dir):
    """The ICT-FaceKit rig: generic neutral + the 57 expression OBJs (cached per session)."""
    from blendrig import load

    return load(ict_dir / "generic_neutral_mesh.obj", units="cm")


def make_grid_rig(nx: int = 6, ny: int = 5, K: int = 4, seed: int = 0, **kw) -> Rig:
    """A small planted rig: a bumpy grid in the x/y plane, symmetric about x=0, random deltas."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-1, 1, nx)
    ys = np.linspace(-1, 1, ny)
    X, Y = np.meshgrid(xs, ys)
    neutral = np.stack([X.ravel(), Y.ravel(), 0.1 * np.cos(X.ravel() * 2) * np.cos(Y.ravel())], axis=1)
    quads = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            quads.append((a, a + 1, a + nx + 1, a + nx))
    from blendrig.geometry import triangulate

    faces, poly = triangulate(quads)
    deltas = rng.normal(scale=0.1, size=(K, neutral.shape[0], 3))
    names = tuple(f"t{k}" for k in range(K))
    return Rig(neutral, deltas, names, faces, polygon_ids=poly, **kw)


@pytest.fixture
def cli(capsys):
    """Run ``blendrig ARGS`` in-process: ``cli(*args) -> (exit status, stdout, stderr)``."""
    from blendrig.cli import main

    def run(*argv):
        code = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture
def grid_rig() -> Rig:
    return make_grid_rig()


@pytest.fixture
def make_rig():
    """Factory of planted grid rigs: ``make_rig(nx=6, ny=5, K=4, seed=0, **Rig kwargs)``."""
    return make_grid_rig
