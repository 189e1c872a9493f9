"""multilog_bpy: mocap + fixed RGB cameras -> annotated 6D object-pose datasets (BOP, COCO).

The package root and every module outside ``multilog_bpy.blender`` are pure Python (numpy, scipy,
OpenCV): they never import bpy. See ``docs/architecture.md``.
"""

__version__ = "0.1.0"
