"""Shared fixtures. bpy tests reset Blender to an empty factory scene around each test.

Markers mean what they say: a test that is not marked ``bpy`` fails when it (or a fixture it sets up)
imports or touches ``bpy`` (:func:`pytest_runtest_setup`, :func:`pytest_runtest_call`), so ``make
test-fast`` (``-m "not bpy"``) is exactly the suite without Blender.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def blender_scene():
    """An empty Blender scene (factory settings); reset again after the test."""
    bpy = pytest.importorskip("bpy", reason="bpy is a hard dependency; its absence is an install error")
    from multilog_bpy.blender.scene_reset import reset_scene

    scene = reset_scene()
    yield scene
    bpy.ops.wm.read_factory_settings(use_empty=True)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real data that nobody here made (../shared/data)."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"{SHARED_DATA} is missing: the real-data tests need ../shared/data beside the repository")
    return SHARED_DATA


STUDIO = REPO / "scenes" / "demo_warehouse.toml"


@pytest.fixture(scope="session")
def tiny_session(tmp_path_factory) -> Path:
    """``multilog synth scenes/demo_warehouse.toml --size tiny --seed 3`` (Cycles), once per test run.

    Read-only for tests: copy it (``shutil.copytree``) before changing anything in it."""
    from multilog_bpy.cli import main

    out = tmp_path_factory.mktemp("synth") / "tiny"
    assert main(["-q", "synth", str(STUDIO), "--out", str(out), "--size", "tiny", "--seed", "3"]) == 0
    return out


# -- the `bpy` marker stays true ----------------------------------------------------------------------------
class BpyTripwire(types.ModuleType):
    """Stands in for ``bpy`` during a test without the ``bpy`` marker: any attribute read fails the test."""

    def __init__(self, nodeid: str):
        super().__init__("bpy")
        self.nodeid = nodeid
        self.touched: list[str] = []

    def __getattr__(self, name: str):
        if name.startswith("__"):  # import machinery and introspection (``__path__``, ``__spec__``)
            raise AttributeError(name)
        self.touched.append(name)
        raise RuntimeError(f"{self.nodeid} uses bpy.{name} but is not marked `bpy` (pytest.mark.bpy)")


def _swap_module_globals(old: object, new: object) -> None:
    """Point every loaded module's global ``bpy`` from ``old`` to ``new``."""
    for mod in list(sys.modules.values()):
        if getattr(mod, "__dict__", {}).get("bpy") is old:
            mod.bpy = new


def _without_bpy(item: pytest.Item) -> Iterator[None]:
    """Run one phase of an unmarked test with ``bpy`` replaced by a :class:`BpyTripwire`."""
    if item.get_closest_marker("bpy") is not None:
        return (yield)
    real = sys.modules.get("bpy")
    wire = BpyTripwire(item.nodeid)
    sys.modules["bpy"] = wire
    if real is not None:
        _swap_module_globals(real, wire)
    try:
        result = yield
    finally:
        if real is not None:
            sys.modules["bpy"] = real
            _swap_module_globals(wire, real)
        else:  # bpy was imported for the first time by this test: forget the modules that bound the wire
            del sys.modules["bpy"]
            for name, mod in list(sys.modules.items()):
                if getattr(mod, "__dict__", {}).get("bpy") is wire:
                    del sys.modules[name]
    if wire.touched:
        pytest.fail(f"{item.nodeid} uses bpy ({', '.join(sorted(set(wire.touched)))}) without the `bpy` marker",
                    pytrace=False)
    return result


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Iterator[None]:
    return (yield from _without_bpy(item))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    return (yield from _without_bpy(item))
