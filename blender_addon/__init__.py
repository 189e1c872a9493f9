"""Multi-log: a Blender extension over multilog_bpy.

Sidebar panel "Multi-log" in the 3D viewport: pick a session and a calibration, build the scene, look
through a camera with its photo, hand masks and projected silhouettes, tune the camera (nudges with a live
IoU readout, or Auto-tune), save the tuned calibration, render annotations. The panel only gathers UI state;
everything it does is a call into ``multilog_bpy`` (``multilog_bpy.blender.interactive`` and the CLI's
``annotate``), which the extension bundles as a wheel.
"""

from . import operators, panels, properties

_modules = (properties, operators, panels)


def register():
    for m in _modules:
        m.register()


def unregister():
    for m in reversed(_modules):
        m.unregister()
