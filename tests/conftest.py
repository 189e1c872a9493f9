"""Shared fixtures. bpy tests reset Blender to an empty factory scene around each test.

Markers mean what they say: a test that is not marked ``bpy`` fails when it (or a fixture it sets up)
imports or touches ``bpy`` (in its setup, call or teardown: the ``pytest_runtest_*`` hooks below), so
``make test-fast`` (``-m "not bpy"``) is exactly the suite without Blender.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import types
from collections.abc import Iterator
from pathlib import Path

import pytest

# One BLAS thread, as the `multilog` command runs (multilog_bpy/cli.py, docs/calibration.md), set here before
# anything loads numpy: the tests import the CLI after numpy, too late for its setting, and so ran every joint
# solve with OpenBLAS's spinning threads (test_calib_localize's last-round test: 19.3 -> 8.6 s CPU, 54 -> 22 s
# wall on 2 loaded cores). The environment may say otherwise; subprocesses inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
if "numpy" in sys.modules and os.environ["OPENBLAS_NUM_THREADS"] == "1":  # a plugin imported it
    import warnings

    warnings.warn("numpy was loaded before tests/conftest.py: OPENBLAS_NUM_THREADS=1 comes too late", stacklevel=1)

pytest_plugins = ["pytester"]

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def pytest_configure(config) -> None:
    """The board detection cache (calib/detection_cache.py) of this test run: a folder of its own, removed at
    the end (never the user's ~/.cache); subprocesses inherit it through the environment."""
    config._multilog_cache = tempfile.mkdtemp(prefix="multilog-test-cache-")
    os.environ["MULTILOG_CACHE_DIR"] = config._multilog_cache


def pytest_unconfigure(config) -> None:
    folder = getattr(config, "_multilog_cache", None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def board_detector_calls(monkeypatch) -> dict:
    """``{"calls": n}``: how often the board detector (``calib.board.detect_corners``) ran since the test began
    (the detection cache calls it through its module, so the count sees every detection it makes)."""
    from multilog_bpy.calib import board

    n = {"calls": 0}
    real = board.detect_corners

    def counting(*args, **kw):
        n["calls"] += 1
        return real(*args, **kw)

    monkeypatch.setattr(board, "detect_corners", counting)
    return n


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


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A test that reads the Cycles-made ``tiny_session`` (directly or through another fixture) needs bpy
    and takes a while: it is marked ``bpy`` and ``slow`` here, once, rather than in every module."""
    for item in items:
        if "tiny_session" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.bpy)
            item.add_marker(pytest.mark.slow)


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


def _point_globals(old: object, new: object) -> None:
    """Point every loaded module's global ``bpy`` that is ``old`` to ``new``."""
    for mod in list(sys.modules.values()):
        if getattr(mod, "__dict__", {}).get("bpy") is old:
            mod.bpy = new


def _restore_bpy(real: types.ModuleType | None) -> None:
    """Put the real ``bpy`` back wherever a :class:`BpyTripwire` is (``sys.modules`` and module globals;
    also after a fixture such as ``pytester`` restored a snapshot of ``sys.modules`` taken with the wire
    in it). Without a real one (bpy first imported under the wire), the modules that bound a wire are
    forgotten so that a later import binds the real module."""
    if real is not None:
        sys.modules["bpy"] = real
    elif isinstance(sys.modules.get("bpy"), BpyTripwire):
        del sys.modules["bpy"]
    for name, mod in list(sys.modules.items()):
        if isinstance(getattr(mod, "__dict__", {}).get("bpy"), BpyTripwire):
            if real is not None:
                mod.bpy = real
            else:
                del sys.modules[name]


def _without_bpy(item: pytest.Item) -> Iterator[None]:
    """Run one phase of an unmarked test with ``bpy`` replaced by a :class:`BpyTripwire`."""
    if item.get_closest_marker("bpy") is not None:
        return (yield)
    real = sys.modules.get("bpy")
    wire = BpyTripwire(item.nodeid)
    sys.modules["bpy"] = wire
    if real is not None:
        _point_globals(real, wire)
    try:
        result = yield
    finally:
        _restore_bpy(real)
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


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item: pytest.Item) -> Iterator[None]:
    return (yield from _without_bpy(item))
