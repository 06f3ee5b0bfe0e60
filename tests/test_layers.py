"""The house has floors (issue 29): no circle of imports between the library's modules or between
its packages (lazy imports inside functions count), and nothing outside ``blendrig.cli`` imports
the command line. A planted circle proves the scan sees one."""

from __future__ import annotations

import ast
from pathlib import Path

import blendrig

SRC = Path(blendrig.__file__).parent


def _module_of(path: Path, root: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(root).with_suffix("").parts)
    is_pkg = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_pkg else parts), is_pkg


def import_graph(root: Path) -> dict[str, set[str]]:
    """module -> the modules of ``root`` it imports (dotted, relative to ``root``); a name
    imported from a package counts as its submodule when there is one."""
    files = {_module_of(p, root)[0]: p for p in root.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        here = mod.split(".") if is_pkg else mod.split(".")[:-1]
        if mod == "":
            here = []
        out = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[: len(here) - (node.level - 1)]
                    name = ".".join(base + ([node.module] if node.module else []))
                elif node.module and (node.module == "blendrig" or node.module.startswith("blendrig.")):
                    name = node.module[len("blendrig."):] if node.module != "blendrig" else ""
                else:
                    continue
                for alias in node.names:
                    sub = f"{name}.{alias.name}" if name else alias.name
                    targets.append(sub if sub in files else name)
            elif isinstance(node, ast.Import):
                targets = [a.name[len("blendrig."):] for a in node.names if a.name.startswith("blendrig.")]
            for t in targets:
                while t and t not in files:
                    t = t.rpartition(".")[0]
                if t != mod and t in files:
                    out.add(t)
        graph[mod] = out
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one node (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _package(mod: str) -> str:
    head = mod.split(".")[0]
    return head if (SRC / head).is_dir() else f"core:{head}"


def _without_inits(graph):
    """Module edges without those into a package's own __init__ from inside it (a package's
    submodules reading its front door lazily is not a floor running back up)."""
    return {m: {t for t in ts if not (m.startswith(t + ".") and (SRC / Path(*t.split("."))).is_dir())}
            for m, ts in graph.items()}


def test_no_circle_of_modules():
    found = circles(_without_inits(import_graph(SRC)))
    assert found == [], f"import circles between modules: {found}"


def test_no_circle_of_packages():
    graph = import_graph(SRC)
    packages: dict[str, set[str]] = {}
    for m, ts in graph.items():
        packages.setdefault(_package(m), set()).update(_package(t) for t in ts if _package(t) != _package(m))
    found = circles(packages)
    assert found == [], f"import circles between packages: {found}"


def test_nothing_outside_the_cli_imports_it():
    graph = import_graph(SRC)
    users = sorted(m for m, ts in graph.items()
                   if not (m == "cli" or m.startswith("cli.")) and any(t == "cli" or t.startswith("cli.") for t in ts))
    assert users == [], f"modules outside blendrig.cli that import it: {users}"


def test_the_scan_sees_a_planted_circle(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "a").mkdir(parents=True)
    (pkg / "b").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("")
    (pkg / "b" / "__init__.py").write_text("")
    (pkg / "a" / "one.py").write_text("def f():\n    from ..b.two import g\n")
    (pkg / "b" / "two.py").write_text("from ..a import one\n")
    graph = import_graph(pkg)
    assert graph["a.one"] == {"b.two"} and graph["b.two"] == {"a.one"}
    assert circles(graph) == [["a.one", "b.two"]]
