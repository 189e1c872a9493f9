"""The only part of multilog_bpy that imports bpy and mathutils.

Blender works in metres: every conversion from the core's millimetres happens in ``units.py`` and nowhere
else. Camera frames: the core's OpenCV camera maps to Blender's by ``diag(1, -1, -1, 1)``.
"""
