"""The layer rule: importing any core module leaves bpy (and mathutils) out of sys.modules."""

import pkgutil
import subprocess
import sys
from pathlib import Path

import multilog_bpy

REPO = Path(__file__).resolve().parents[1]


def _core_modules() -> list[str]:
    mods = []
    for info in pkgutil.walk_packages(multilog_bpy.__path__, "multilog_bpy."):
        if info.name.startswith("multilog_bpy.blender"):
            continue
        mods.append(info.name)
    return sorted(mods)


def test_core_never_imports_bpy():
    mods = _core_modules()
    assert "multilog_bpy.transforms" in mods and "multilog_bpy.cli" in mods
    code = ("import importlib, sys\n"
            f"mods = {mods!r}\n"
            "for m in mods:\n"
            "    importlib.import_module(m)\n"
            "    bad = [b for b in ('bpy', 'mathutils', 'bpy_extras') if b in sys.modules]\n"
            "    assert not bad, f'{m} imported {bad}'\n"
            "print(len(mods))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.strip()) == len(mods)


def test_no_bpy_import_statement_outside_blender_dirs():
    for path in (REPO / "multilog_bpy").rglob("*.py"):
        rel = path.relative_to(REPO).as_posix()
        if rel.startswith("multilog_bpy/blender/"):
            continue
        for line in path.read_text().splitlines():
            s = line.strip()
            assert not s.startswith(("import bpy", "from bpy", "import mathutils", "from mathutils")), (rel, s)
