"""Blender cameras from the core's Camera model (pinhole K; distortion is handled outside Blender).

The numbers come from ``multilog_bpy.camera.blender_settings_from_camera``; this module only applies
them. Poses: ``T_world_blendercam = T_world_cam @ diag(1, -1, -1, 1)`` (``transforms.opencv_to_blender_cam``).
"""

from __future__ import annotations

import bpy
import numpy as np

from ..camera import Camera, blender_settings_from_camera
from ..transforms import opencv_to_blender_cam
from .units import matrix_from_T_mm

CLIP_START_M = 0.01
CLIP_END_M = 200.0


def set_camera_intrinsics(cam_obj: bpy.types.Object, camera: Camera) -> None:
    """Give the Blender camera data of ``cam_obj`` the pinhole intrinsics of ``camera`` (K only).

    Resolution and pixel aspect are scene settings: :func:`use_camera` applies them when rendering.
    The settings are also stored as custom properties ``multilog_*`` so that :func:`use_camera` can restore
    them for whichever camera is active.
    """
    s = blender_settings_from_camera(camera)
    data = cam_obj.data
    data.type = "PERSP"
    data.lens_unit = "MILLIMETERS"
    data.sensor_fit = s.sensor_fit
    data.sensor_width = s.sensor_mm
    data.sensor_height = s.sensor_mm
    data.lens = s.lens_mm
    data.shift_x = s.shift_x
    data.shift_y = s.shift_y
    data.clip_start = CLIP_START_M
    data.clip_end = CLIP_END_M
    cam_obj["multilog_resolution"] = [s.resolution_x, s.resolution_y]
    cam_obj["multilog_pixel_aspect"] = [s.pixel_aspect_x, s.pixel_aspect_y]
    cam_obj["multilog_K"] = [float(v) for v in np.asarray(camera.K).ravel()]


def set_camera_pose(cam_obj: bpy.types.Object, T_world_cam_mm) -> None:
    """Place ``cam_obj`` at the OpenCV camera pose ``T_world_cam_mm`` (4x4, mm)."""
    cam_obj.matrix_world = matrix_from_T_mm(opencv_to_blender_cam(T_world_cam_mm))


def create_camera(name: str, camera: Camera, T_world_cam_mm, collection=None) -> bpy.types.Object:
    """Create a camera object named ``name`` with ``camera``'s pinhole intrinsics at ``T_world_cam_mm``."""
    data = bpy.data.cameras.new(name)
    obj = bpy.data.objects.new(name, data)
    (collection or bpy.context.scene.collection).objects.link(obj)
    set_camera_intrinsics(obj, camera)
    set_camera_pose(obj, T_world_cam_mm)
    return obj


def use_camera(scene: bpy.types.Scene, cam_obj: bpy.types.Object, camera: Camera | None = None) -> None:
    """Make ``cam_obj`` the scene camera with the resolution and pixel aspect of ``camera`` (or the values
    stored on the object by :func:`set_camera_intrinsics`), at 100 %."""
    if camera is not None:
        s = blender_settings_from_camera(camera)
        res, aspect = (s.resolution_x, s.resolution_y), (s.pixel_aspect_x, s.pixel_aspect_y)
    else:
        res, aspect = tuple(cam_obj["multilog_resolution"]), tuple(cam_obj["multilog_pixel_aspect"])
    scene.camera = cam_obj
    r = scene.render
    r.resolution_x, r.resolution_y = int(res[0]), int(res[1])
    r.resolution_percentage = 100
    r.pixel_aspect_x, r.pixel_aspect_y = float(aspect[0]), float(aspect[1])
