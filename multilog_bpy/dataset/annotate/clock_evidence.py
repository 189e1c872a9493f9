"""The recording frames' evidence on the camera clocks (issue 13), measured by the annotation QA.

Per camera whose clock was estimated: the session's recording frames are planned much as ``annotate`` plans
them (the calibration's clock gives each frame its mocap instant, the mocap the bodies' poses there; no
glitch pass: a glitch's pose is an outlier of the fit), each planned instance's outline velocity in the image
is taken from the mocap (the body's mesh vertices projected at the instant +-:data:`VELOCITY_HALF_S`), and the
instances of the bodies that move in the camera's frames at some instant (``MIN_SPEED_PX_S``; a body that
never moves there tells nothing of the clock) are scored by the QA's camera pass
(:func:`.qa_pass._camera_pass`: the contour's best 2D shift onto the photo's edges, ``shift_px``; the other
bodies still hide what they cover). Those pairs are the
:class:`~multilog_bpy.calib.clock_recording.ShiftSample` of
:func:`~multilog_bpy.calib.clock_recording.fit_recording_clock`. An instance the QA could not score, flagged
``no_evidence`` or ``pose_jump``, whose shift sits at the edge of the QA's search (:data:`SATURATED_MARGIN_PX`:
the true shift may be larger), or whose velocity cannot be taken (no valid mocap pose either side) is not
used, with its reason counted.

No bpy: the QA reads poses and photos only.
"""

from __future__ import annotations

import logging
from collections import Counter

import numpy as np

from ...calib.clock_recording import MIN_SPEED_PX_S, ShiftSample
from ...imageio import image_exists
from ...mocap.sync import export_frame_times_s, records_t_mocap_s
from ...transforms import transform_points
from .options import AnnotateOptions, SessionInput
from .planning import ImageJob, collect_models, outside_reason
from .qa_pass import _camera_pass, qa_options

log = logging.getLogger(__name__)

VELOCITY_HALF_S = 0.02
"""The outline's image velocity is the central difference of the body's projected vertices over +-this (s):
a few mocap frames, short against the bodies' changes of speed."""
SATURATED_MARGIN_PX = 1.0
"""A shift within this of the QA's search range (``search_px``) on either axis is not used (it may be cut)."""
VELOCITY_VERTICES = 200
"""The velocity is the mean over at most this many of the mesh's vertices (evenly taken from its list)."""
SKIP_FLAGS = ("no_evidence", "pose_jump")


def _camera_jobs(session, cc, camera: str, trajs: dict, meshes: dict, frame_times) -> list[ImageJob]:
    """The camera's recording frames as QA jobs at the calibration's clock: each object's pose where the
    mocap has one and its mesh may be in the image (annotate's planning without its layout, glitch and drop
    bookkeeping: a glitch's pose is an outlier of the fit)."""
    recs = session.images(camera, "frames")
    if not recs:
        return []
    t = records_t_mocap_s(recs, cc, frame_times, session.camera_dir(camera) / "timestamps.csv")
    T_cam_mocap = cc.T_cam_mocap
    cull = cc.camera.pinhole(1.0)
    jobs = [ImageJob(scene_id=1, im_id=k, session_idx=0, record=r, t_mocap_s=float(t[k])) for k, r in enumerate(recs)]
    for job in jobs:
        if not image_exists(session.root / job.record.path):
            job.image_drop = "image file missing"
    for o in session.objects:
        if o.body not in trajs:
            continue
        ps = trajs[o.body].sample(t, session.mocap.max_gap_s)
        for k, job in enumerate(jobs):
            if ps.valid[k]:
                T = T_cam_mocap @ ps.T_mocap_marker[k] @ o.T_marker_model
                if outside_reason(cull, T, meshes[o.obj_id]) is None:
                    job.poses[o.name] = T
    return jobs


def _velocities(jobs: list[ImageJob], cc, objects: dict, trajs: dict, verts: dict, max_gap: float) -> dict:
    """(object, id(job)) -> the outline's image velocity (2,) px/s of each planned instance, or None where the
    mocap has no pose at the instant -+VELOCITY_HALF_S (one sampling per body)."""
    out: dict = {}
    T_cam_mocap = cc.T_cam_mocap
    for name in sorted({n for j in jobs for n in j.poses}):
        o = objects[name]
        js = [j for j in jobs if name in j.poses]
        t = np.array([j.t_mocap_s for j in js])
        ps = trajs[o.body].sample(np.concatenate([t - VELOCITY_HALF_S, t + VELOCITY_HALF_S]), max_gap)
        n = len(js)
        for k, job in enumerate(js):
            v = None
            if ps.valid[k] and ps.valid[n + k]:
                uv = [cc.camera.project(transform_points(T_cam_mocap @ T @ o.T_marker_model, verts[name]))[0]
                      for T in (ps.T_mocap_marker[k], ps.T_mocap_marker[n + k])]
                v = (uv[1] - uv[0]).mean(0) / (2 * VELOCITY_HALF_S)
                v = v if np.all(np.isfinite(v)) else None
            out[(name, id(job))] = v
    return out


def recording_samples(session, calibration, cameras, trajectories=None) -> tuple[dict[str, list[ShiftSample]],
                                                                                    dict[str, Counter]]:
    """Per camera of ``cameras`` (those in the calibration with recording frames): its recording frames'
    :class:`ShiftSample` list, and per camera the count of instances left out, by reason."""
    if trajectories is None:
        from ...mocap import load_session_trajectories

        trajectories = load_session_trajectories(session)
    inp = SessionInput(session=session, calibration=calibration, trajectories=trajectories)
    meshes, _ = collect_models([inp])
    qa = qa_options(AnnotateOptions())
    trajs = trajectories
    frame_times = export_frame_times_s(trajs)
    objects = {o.name: o for o in session.objects}
    verts = {}
    for o in session.objects:
        V = meshes[o.obj_id].vertices_mm
        verts[o.name] = V[np.linspace(0, len(V) - 1, min(len(V), VELOCITY_VERTICES)).round().astype(np.int64)]
    max_gap = session.mocap.max_gap_s
    out: dict[str, list[ShiftSample]] = {}
    skipped: dict[str, Counter] = {}
    cache: dict = {}
    for cam in cameras:
        if cam not in calibration.cameras:
            continue
        cc = calibration[cam]
        jobs = sorted(_camera_jobs(session, cc, cam, trajs, meshes, frame_times), key=lambda j: j.t_mocap_s)
        if not jobs:
            continue
        vel = _velocities(jobs, cc, objects, trajs, verts, max_gap)
        # a body that never moves in this camera's frames tells nothing of the clock: only the others are
        # scored (all still hide what they cover)
        moving = {n for (n, _), v in vel.items() if v is not None and np.hypot(*v) >= MIN_SPEED_PX_S}
        samples, why = [], Counter()
        if moving:
            _camera_pass(inp, cam, jobs, qa, cache, only=moving)
        for job in jobs:
            for name, e in job.qa.items():
                s = e.get("shift_px")
                v = vel.get((name, id(job)))
                if s is None:
                    why["not scored"] += 1
                elif any(f in e.get("flags", ()) for f in SKIP_FLAGS):
                    why["flagged " + "/".join(f for f in e["flags"] if f in SKIP_FLAGS)] += 1
                elif max(abs(s[0]), abs(s[1])) >= qa.search_px - SATURATED_MARGIN_PX:
                    why["shift at the search's edge"] += 1
                elif v is None:
                    why["no mocap pose for its velocity"] += 1
                else:
                    samples.append(ShiftSample(name, float(job.record.t_cam_s), (float(s[0]), float(s[1])),
                                               (float(v[0]), float(v[1]))))
        why["bodies never moving here, not scored"] = sum(1 for j in jobs for n in j.poses if n not in moving)
        out[cam] = samples
        skipped[cam] = why
    return out, skipped
