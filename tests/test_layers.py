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


def test_unmarked_test_that_uses_bpy_fails(pytester):
    """The conftest hook: a test without the `bpy` marker that imports or touches bpy fails, in the test
    and in a fixture it sets up; a marked one may. A stand-in ``bpy`` module keeps Blender out."""
    pytester.makeconftest((REPO / "tests" / "conftest.py").read_text())
    pytester.makepyfile(bpy="ops = 'the stand-in bpy'\n")
    pytester.makepyfile(test_inner="""
        import pytest

        @pytest.fixture
        def scene():
            import bpy
            return bpy.ops

        def test_unmarked_import():
            import bpy
            assert bpy.ops

        def test_unmarked_fixture(scene):
            pass

        def test_unmarked_swallowed():
            import bpy
            try:
                bpy.ops
            except Exception:
                pass

        def test_unmarked_without_bpy():
            assert 1 + 1 == 2

        @pytest.mark.bpy
        def test_marked():
            import bpy
            assert bpy.ops == 'the stand-in bpy'
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-o", "markers=bpy: x")
    result.assert_outcomes(passed=2, failed=2, errors=1)
    out = result.stdout.str()
    assert "test_inner.py::test_unmarked_import uses bpy.ops but is not marked `bpy`" in out
    assert "test_inner.py::test_unmarked_fixture uses bpy.ops but is not marked `bpy`" in out
    assert "test_inner.py::test_unmarked_swallowed uses bpy (ops) without the `bpy` marker" in out
