"""Plain data for the renderer (no bpy here): render objects, render jobs, and the jobs of a session.

``session_render_jobs`` is where a Session, its Calibration and the mocap trajectories become plain render
jobs: for every image, the camera of the output image and every object's ``T_cam_obj`` interpolated exactly
at the image's own instant (``Trajectory.sample``: linear + SLERP, no extrapolation), never the F-curves of
the Blender scene. The renderer itself never reads a Session.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..mesh import Mesh, read_ply

log = logging.getLogger(__name__)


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


@dataclass(frozen=True)
class Dropped:
    """An (image, object) pair left out of a job, and why (e.g. 'lost tracking', 'gap of 0.120 s')."""

    camera: str
    image: str
    obj_name: str
    reason: str


def output_camera(camera: Camera, *, raw: bool = False, alpha: float = 0.0) -> Camera:
    """The camera of the output images: the raw camera itself, or its pinhole for undistorted images
    (``Camera.pinhole(alpha)``, the K that ``Camera.undistort_image`` resamples to)."""
    return camera if raw else camera.pinhole(alpha)


def session_render_objects(session) -> list[RenderObject]:
    """One RenderObject per session object (meshes read once per file)."""
    meshes: dict = {}
    out = []
    for o in session.objects:
        if o.mesh not in meshes:
            meshes[o.mesh] = read_ply(o.mesh)
        out.append(RenderObject(name=o.name, obj_id=int(o.obj_id), mesh=meshes[o.mesh]))
    return out


def session_render_jobs(session, calibration, trajectories: dict, *, kind: str = "frames", raw: bool = False,
                        alpha: float = 0.0, cameras=None, max_gap_s: float | None = None,
                        ) -> tuple[list[RenderObject], list[RenderJob], list[Dropped]]:
    """Render jobs for the images of a session.

    Args:
        session: a loaded Session.
        calibration: its Calibration (cameras' intrinsics, ``T_mocap_cam``, ``clock_offset_s``).
        trajectories: body -> Trajectory (``multilog_bpy.mocap.load_session_trajectories``).
        kind: which images ('frames', 'board', ...; None = all).
        raw: output images are the raw (distorted) photos; else undistorted to ``pinhole(alpha)``.
        alpha: see ``Camera.pinhole``.
        cameras: names to render (default: every session camera).
        max_gap_s: longest mocap gap to interpolate across (default: the session's).
    Returns:
        (objects, jobs in camera then time order, dropped (image, object) pairs with reasons).
        A job's key is ``(camera name, image path relative to the session)``.
    """
    from ..transforms import invert_T

    objects = session_render_objects(session)
    gap = session.mocap.max_gap_s if max_gap_s is None else float(max_gap_s)
    names = [c.name for c in session.cameras] if cameras is None else list(cameras)
    jobs: list[RenderJob] = []
    dropped: list[Dropped] = []
    missing = sorted({o.body for o in session.objects if o.body not in trajectories})
    if missing:
        raise InputError(f"no mocap trajectory for body/bodies {', '.join(missing)} (have: "
                         f"{', '.join(sorted(trajectories)) or 'none'})", session.root / "session.toml")
    for cam_name in names:
        session.camera(cam_name)  # raises for unknown names
        cc = calibration[cam_name]
        cam = output_camera(cc.camera, raw=raw, alpha=alpha)
        T_cam_mocap = invert_T(cc.T_mocap_cam)
        records = session.images(cam_name, kind)
        if not records:
            continue
        t = np.array([r.t_cam_s for r in records]) + cc.clock_offset_s
        per_obj = {}
        for o in session.objects:
            s = trajectories[o.body].sample(t, max_gap_s=gap)
            per_obj[o.name] = (s, o.T_marker_model)
        for i, rec in enumerate(records):
            poses = {}
            for o in session.objects:
                s, T_marker_model = per_obj[o.name]
                if s.valid[i]:
                    poses[o.name] = T_cam_mocap @ s.T_mocap_body[i] @ T_marker_model
                else:
                    dropped.append(Dropped(cam_name, rec.path, o.name, s.reasons[i]))
            jobs.append(RenderJob(key=(cam_name, rec.path), camera=cam, T_cam_obj=poses, t_mocap_s=float(t[i])))
    if dropped:
        from collections import Counter

        counts = Counter("gap too long" if d.reason.startswith("gap") else d.reason for d in dropped)
        log.info("left %d (image, object) pairs out of the renders (no pose at the image's instant): %s",
                 len(dropped), ", ".join(f"{n} {r}" for r, n in sorted(counts.items())))
    return objects, jobs, dropped
