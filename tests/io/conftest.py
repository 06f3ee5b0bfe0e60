"""Blender as a real glTF client (test_blender.py, test_blender_jaw.py): one harness that runs a
script in Blender's own Python on a file and reads back the JSON it prints."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

#: What every Blender script starts with: numpy in Blender's Python (its glTF importer needs it)
#: or a marker saying it is missing, and bpy.
BLENDER_PROLOGUE = r'''
import json, sys
try:
    import numpy
except ImportError as exc:
    print("BLENDRIG_NO_NUMPY " + str(exc)); sys.exit(3)
if not hasattr(numpy, "bool"):
    numpy.bool = numpy.bool_   # Blender 3.4's importer uses the alias numpy 1.24 removed
import bpy
'''


@pytest.fixture(scope="session")
def blender(require):
    exe = shutil.which("blender")
    require(exe is not None, "Blender is not installed: `make blender` apt-installs Debian's blender and python3-numpy")
    return exe


@pytest.fixture(scope="session")
def run_blender(blender, require):
    """``run(script, args, tmp, tag) -> (report, completed process)``: ``script`` (after
    :data:`BLENDER_PROLOGUE`) run headless on ``args`` (after ``--``); ``report`` is the JSON of
    the line it printed starting with ``tag``."""
    def run(script: str, args, tmp, tag: str):
        (tmp / "script.py").write_text(BLENDER_PROLOGUE + script)
        res = subprocess.run([blender, "-b", "--factory-startup", "--python", str(tmp / "script.py"), "--",
                              *map(str, args)], capture_output=True, text=True, timeout=600)
        require("BLENDRIG_NO_NUMPY" not in res.stdout,
                "Blender's Python has no numpy (its glTF importer needs it): `make blender` installs python3-numpy")
        line = next((ln for ln in res.stdout.splitlines() if ln.startswith(tag + " ")), None)
        assert line is not None, (res.returncode, res.stdout[-2000:], res.stderr[-2000:])
        return json.loads(line.split(" ", 1)[1]), res

    return run
