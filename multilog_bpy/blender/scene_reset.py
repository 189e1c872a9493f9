"""Start from an empty scene (no default cube, camera or light)."""

from __future__ import annotations

import bpy


def reset_scene() -> bpy.types.Scene:
    """Load factory settings with an empty file and return the (only) scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene
