"""Plain data for the renderer (no bpy here): render objects and render jobs.

Where a Session, its Calibration and the mocap trajectories become per-image poses (``T_cam_obj`` at each
image's own instant, ``Trajectory.sample``: linear + SLERP, never the Blender scene's F-curves) is
``multilog_bpy.dataset.annotate``; the renderer itself never reads a Session.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..camera import Camera
from ..mesh import Mesh


@dataclass(frozen=True, eq=False)
class RenderObject:
    """One object instance the renderer knows.

    Attributes:
        name: instance name (unique within a renderer).
        obj_id: BOP object id (>= 1).
        mesh: the model (mm, model frame).
    """

    name: str
    obj_id: int
    mesh: Mesh


@dataclass(frozen=True, eq=False)
class RenderJob:
    """One image to render.

    Attributes:
        key: the caller's tag for the image (picklable), returned with its result.
        camera: the output image's camera (pinhole = undistorted image, with distortion = raw image).
        T_cam_obj: object name -> (4, 4) float64 mm, model frame to the OpenCV camera frame.
        t_mocap_s: the image's instant on the mocap clock (information only).
    """

    key: object
    camera: Camera
    T_cam_obj: dict = field(default_factory=dict)
    t_mocap_s: float = float("nan")
