"""The README's recipes as written: every ```python block runs, in a fresh interpreter, in a
folder holding the files it names; every command its shell blocks name answers ``--help``.

The README is read when the tests are collected, so rewritten recipes are what gets tested. A
file a recipe reads is made from the embedded sample by the builder of the same name in
:data:`FILES`; a file name the table does not know must be one the recipe writes itself, or
the test fails and says which name to add.
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: the command list the README links to (its shell blocks are checked as the README's are)
CLI_DOC = ROOT / "docs" / "cli.md"


# ---------------------------------------------------------------------- what a recipe may read
def _rig(path: Path) -> None:
    from blendrig import save
    from blendrig.data import sample_rig

    save(sample_rig(), path)


def _take(path: Path) -> None:
    from blendrig import save_weights
    from blendrig.data import sample_performance

    save_weights(sample_performance(), path)


def _curves():
    from blendrig import map_to_rig
    from blendrig.data import sample_performance, sample_rig

    return sample_rig(), map_to_rig(sample_performance(), sample_rig())


def _animated_rig(path: Path) -> None:
    from blendrig import Animation, save

    rig, curves = _curves()
    save(rig, path, animation=Animation(curves.times, curves.weights, rig.names))


def _capture(path: Path) -> None:
    """30 frames of the sample performance evaluated on the sample rig, as a frame sequence."""
    from blendrig import evaluate
    from blendrig.io.sequence import Sequence, save_sequence

    rig, curves = _curves()
    w = curves.weights[:30]
    save_sequence(Sequence(evaluate(rig, w), times=curves.times[:30], weights=w, names=rig.names), path)


def _session(path: Path) -> None:
    """A capture session on the sample rig: 240 frames of the sample session's coefficients on
    a slightly different person (deltas scaled by 1.1, a shifted neutral), with capture noise,
    stored with the device's channel names (ARKit spellings)."""
    import numpy as np

    from blendrig import evaluate
    from blendrig.data import sample_rig, sample_session
    from blendrig.io.sequence import Sequence, save_sequence
    from blendrig.personalize import capture_weights

    rig, anim = sample_rig(), sample_session()
    W = capture_weights(rig, anim.weights[:240], anim.names)
    person = rig.replace(neutral=rig.neutral + 0.05, deltas=1.1 * rig.deltas)
    frames = evaluate(person, W, dtype=np.float32)
    frames += np.random.default_rng(0).normal(scale=0.01, size=frames.shape).astype(np.float32)
    save_sequence(Sequence(frames, times=anim.times[:240], weights=anim.weights[:240], names=anim.names), path)


def _avatar(path: Path) -> None:
    """The synthetic web avatar (skinned, textured, several meshes): what `avatar.glb` stands for."""
    from blendrig.testing.avatar import build_avatar

    build_avatar(path)


#: file name a recipe reads -> builder writing it from the embedded sample
FILES = {
    "avatar.glb": _avatar,         # a skinned, textured web avatar
    "face.glb": _rig,              # the sample rig
    "face.npz": _rig,
    "ict.glb": _rig,               # a template rig
    "take.csv": _take,             # the sample performance (ARKit curve names)
    "other_take.csv": _take,
    "anim.glb": _animated_rig,     # the sample rig with the performance as its animation
    "capture.npz": _capture,       # captured frames (a Sequence)
    "session.npz": _session,       # a capture session: frames, the device's weights and names
}

#: suffixes that make a string literal in a recipe a file name (a trailing "/" makes a folder)
SUFFIXES = {".glb", ".gltf", ".npz", ".npy", ".csv", ".obj", ".ply", ".png", ".json", ".html", ".txt"}


# ---------------------------------------------------------------------- reading the README
def _blocks(languages: tuple[str, ...], doc: Path = README) -> list[tuple[int, str]]:
    """(line number of the opening fence, code) of each fenced block in one of ``languages``."""
    blocks, lines, start, lang = [], doc.read_text(encoding="utf-8").splitlines(), None, None
    for i, line in enumerate(lines, 1):
        fence = re.match(r"^\s*```\s*([\w+-]*)", line)
        if fence is None:
            continue
        if start is None:
            start, lang = i, fence.group(1).lower()
        else:
            if lang in languages:
                blocks.append((start, "\n".join(lines[start:i - 1]) + "\n"))
            start = None
    assert start is None, f"{doc.name}: the code block opened at line {start} is never closed"
    return blocks


PYTHON_BLOCKS = _blocks(("python", "py"))
SHELL_BLOCKS = _blocks(("sh", "bash", "shell", "console")) + _blocks(("sh", "bash", "shell", "console"), CLI_DOC)


def file_names(code: str) -> list[str]:
    """The string literals of ``code`` that name a file or folder (f-string pieces left out)."""
    tree = ast.parse(code)
    pieces = {id(v) for node in ast.walk(tree) if isinstance(node, ast.JoinedStr) for v in node.values}
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in pieces:
            s = node.value
            if re.fullmatch(r"[\w.\-/]+", s) and (s.endswith("/") or Path(s).suffix.lower() in SUFFIXES):
                names.append(s)
    return list(dict.fromkeys(names))


def readme_commands() -> dict[str, list[str]]:
    """Each ``blendrig COMMAND`` the shell blocks name -> the long options its lines use."""
    commands: dict[str, list[str]] = {}
    for _, code in SHELL_BLOCKS:
        for line in code.splitlines():
            words = shlex.split(line, comments=True)
            if len(words) < 2 or words[0] != "blendrig" or words[1].startswith("-"):
                continue
            # a subcommand (`blendrig capture train ...`) has its own --help and options
            n = 3 if len(words) > 2 and words[2] in _subcommands(words[1]) else 2
            opts = commands.setdefault(" ".join(words[1:n]), [])
            opts += [w.split("=")[0] for w in words[n:] if w.startswith("--") and w.split("=")[0] not in opts]
    return commands


def _subcommands(command: str) -> set[str]:
    """The subcommands of ``blendrig COMMAND`` (empty when it has none or is not a command)."""
    import argparse

    from blendrig.cli import COMMANDS, build_parser

    if command not in COMMANDS:
        return set()
    top = build_parser(command)
    for act in top._actions:
        if isinstance(act, argparse._SubParsersAction) and command in act.choices:
            sub = act.choices[command]
            return {name for a in sub._actions if isinstance(a, argparse._SubParsersAction)
                    for name in a.choices}
    return set()


# ---------------------------------------------------------------------- the tests
def test_the_readme_has_recipes_and_commands():
    assert PYTHON_BLOCKS, "README.md has no ```python block"
    assert readme_commands(), "README.md's shell blocks name no `blendrig COMMAND`"


def test_the_readme_is_a_front_door():
    """What it is, the two commands, the Python tour before the command line, which links to the
    full list; the prerequisites say what `make test` installs and how."""
    text = README.read_text(encoding="utf-8")
    heads = [line for line in text.splitlines() if line.startswith("## ")]
    assert heads[:3] == ["## Two commands on a fresh machine", "## A tour of the Python API",
                         "## The command line"], heads[:4]
    assert "(docs/cli.md)" in text and CLI_DOC.is_file()
    tour = text.split("## A tour of the Python API", 1)[1].split("## ", 1)[0]
    code = tour.split("```python", 1)[1].split("```", 1)[0].strip().splitlines()
    assert 5 <= len(code) <= 12, f"the tour is {len(code)} lines"
    for word in ("apt-get", "root", "npm install"):
        assert word in text.split("## A tour", 1)[0], f"the prerequisites do not say {word!r}"


@pytest.fixture(scope="session")
def made_files(tmp_path_factory):
    """``get(name) -> path``: the FILES entry built once per session."""
    folder = tmp_path_factory.mktemp("readme-files")
    built: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in built:
            path = folder / name
            FILES[name](path)
            built[name] = path
        return built[name]

    return get


@pytest.mark.slow  # a fresh interpreter per recipe, on the full sample rig: seconds each
@pytest.mark.parametrize("line, code", PYTHON_BLOCKS, ids=[f"line{n}" for n, _ in PYTHON_BLOCKS])
def test_python_recipe_runs_as_written(line, code, made_files, tmp_path):
    where = f"README.md's python block at line {line}"
    try:
        names = file_names(code)
    except SyntaxError as exc:
        pytest.fail(f"{where} is not valid Python: {exc}", pytrace=False)
    work = tmp_path / "work"
    work.mkdir()
    for name in names:
        if name in FILES:
            src = made_files(name)
            (shutil.copytree if src.is_dir() else shutil.copy)(src, work / name)
    script = tmp_path / "recipe.py"
    script.write_text(code, encoding="utf-8")
    env = {**os.environ, "MPLBACKEND": "Agg"}  # no display here
    res = subprocess.run([sys.executable, str(script)], cwd=work, env=env, capture_output=True,
                         text=True, timeout=600)
    unknown = [n for n in names if n not in FILES and not (work / n).exists()]
    if unknown:
        pytest.fail(f"{where} names {', '.join(map(repr, unknown))}, which the FILES table of "
                    f"tests/test_readme.py does not know and the recipe did not write: add a builder "
                    f"for each to FILES (exit {res.returncode}; stderr: {res.stderr[-1500:]})", pytrace=False)
    assert res.returncode == 0, f"{where} exited {res.returncode}:\n{res.stderr[-4000:]}"


@pytest.mark.parametrize("command", sorted(readme_commands()))
def test_readme_command_has_help_with_its_options(command, cli):
    from blendrig.cli import COMMANDS

    assert command.split()[0] in COMMANDS, f"README.md runs `blendrig {command}`, which is not a command"
    code, out, err = cli(*command.split(), "--help")
    assert code == 0 and f"usage: blendrig {command}" in out, err
    missing = [o for o in readme_commands()[command] if not re.search(rf"{re.escape(o)}(?![\w-])", out)]
    assert not missing, f"README.md uses `blendrig {command}` with {missing}, which its --help does not list"
