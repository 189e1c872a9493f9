"""The core's geometry, written once (numpy / OpenCV only, no bpy).

- :mod:`.boxes`: integer pixel boxes (merge, union, clip, clusters, strips), a mask's box, mask IoU.
- :mod:`.hull`: convex-hull vertices with the fallback for flat or degenerate point sets.
- :mod:`.distortion`: OpenCV's lens-distortion model on normalised coordinates and its fold-back radius.
- :mod:`.regions`: the renderer's region plan (which boxes to render, with which objects), bpy-free.

Point transforms are :func:`multilog_bpy.transforms.transform_points`; projection is
:meth:`multilog_bpy.camera.Camera.project`.
"""
