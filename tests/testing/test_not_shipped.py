"""blendrig.testing holds fixtures for tests, benchmarks and examples: the library never imports it
(only experiments/ may), and the fixtures are gone from the packages they used to live in."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import blendrig

SRC = Path(blendrig.__file__).parent


def _imports_testing(path: Path) -> bool:
    pkg = ["blendrig", *path.relative_to(SRC).parent.parts]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            mod = (".".join(pkg[:len(pkg) - node.level + 1] + ([node.module] if node.module else []))
                   if node.level else node.module or "")
            names = [f"{mod}.{a.name}" for a in node.names]
            if any(m == "blendrig.testing" or m.startswith("blendrig.testing.") for m in [mod, *names]):
                return True
        elif isinstance(node, ast.Import) and any(a.name.startswith("blendrig.testing") for a in node.names):
            return True
    return False


def test_the_library_never_imports_the_fixtures():
    users = sorted(str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
                   if p.relative_to(SRC).parts[0] not in ("testing", "experiments") and _imports_testing(p))
    assert users == []


@pytest.mark.parametrize("old", ["blendrig.io.gltf_avatar", "blendrig.capture.planted",
                                 "blendrig.capture.planted_emotion", "blendrig.learn"])
def test_the_old_homes_are_gone(old):
    with pytest.raises(ImportError):
        importlib.import_module(old)
