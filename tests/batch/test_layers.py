"""The batch stands on the library: no module of it imports the CLI (the command line's grammar is
handed to it), and its modules import one another in layers, without a circle."""

from __future__ import annotations

import ast
import pickle
from pathlib import Path

import pytest

import blendrig
from blendrig.errors import BlendrigError

SRC = Path(blendrig.__file__).parent


def _imports(path: Path) -> set[str]:
    """Modules ``path`` imports (lazy imports inside functions too), relative ones resolved."""
    pkg = "blendrig." + ".".join(path.relative_to(SRC).parent.parts)
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_no_module_outside_the_cli_imports_it():
    offenders = {str(p.relative_to(SRC)): sorted(m for m in _imports(p) if m.startswith("blendrig.cli"))
                 for p in SRC.rglob("*.py") if p.relative_to(SRC).parts[0] != "cli"}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_no_cli_command_imports_another_command():
    cli = SRC / "cli"
    commands = {p.stem for p in cli.glob("*.py") if not p.stem.startswith("_")}
    found = {}
    for p in cli.glob("*.py"):
        if p.stem.startswith("_capture") or p.stem == "capture":
            continue  # the capture command and its trainer (issue 29, another part)
        got = sorted(m for m in _imports(p) if m.rsplit(".", 1)[-1] in commands - {p.stem}
                     and m.startswith("blendrig.cli."))
        if got:
            found[p.name] = got
    assert found == {}


def test_batch_modules_import_each_other_without_a_circle():
    batch = SRC / "batch"
    graph = {p.stem: {m.split(".")[2] for m in _imports(p) if m.startswith("blendrig.batch.")
                      and len(m.split(".")) > 2} - {p.stem}
             for p in batch.glob("*.py")}

    def reach(a, seen):
        for b in graph.get(a, ()):
            if b not in seen:
                seen.add(b)
                reach(b, seen)
        return seen

    circles = sorted(a for a in graph if a in reach(a, set()))
    assert circles == []


def test_a_batch_without_a_grammar_says_what_to_do(monkeypatch):
    from blendrig.batch import take

    monkeypatch.setattr(take, "_REGISTERED", [None])
    with pytest.raises(BlendrigError, match="command line's grammar.*command_line="):
        take.parse("solve", ["a", "b", "-o", "c"])


def test_a_take_carries_its_grammar_to_a_worker_by_reference():
    from blendrig.batch.take import Take, command_line, parse

    grammar = command_line()
    t = Take(0, "m.csv:2", "t", "eval", ("r.npz", "w.csv", "-o", "o.npz"), (), ("o.npz",), grammar=grammar)
    back = pickle.loads(pickle.dumps(t))
    assert back.grammar is grammar  # the same object in this process: pickled by reference
    with pytest.raises(BlendrigError, match="no such file or folder"):
        parse(back.command, back.argv, back.grammar)  # the command's own parser read it
