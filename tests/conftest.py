"""Shared fixtures. bpy tests reset Blender to an empty factory scene around each test."""

from __future__ import annotations

from pathlib import Path

import pytest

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
