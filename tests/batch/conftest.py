"""Fixtures of the batch tests: Dask through the suite's require_module (skips locally without
the [batch] extra, fails under CI=true), the planted grid rigs for module-scoped fixtures."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

import blendrig.cli  # noqa: F401  (registers the command line's grammar the batch reads its takes with)


def _root():
    """The suite's tests/conftest.py module (pytest has imported it already)."""
    mod = sys.modules.get("tests.conftest")
    if mod is None:  # another import mode: load it by path (its fixtures are pytest's already)
        spec = importlib.util.spec_from_file_location("_blendrig_tests_conftest", Path(__file__).parents[1] / "conftest.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def distributed():
    """``distributed`` from the [batch] extra (pip install -e '.[batch]', which `make test` runs)."""
    return _root().require_module("distributed", "the batch tests need Dask's distributed (the [batch] extra)")


@pytest.fixture(scope="session")
def grid_rig_maker():
    """``make_grid_rig`` of tests/conftest.py, for module-scoped fixtures."""
    return _root().make_grid_rig
