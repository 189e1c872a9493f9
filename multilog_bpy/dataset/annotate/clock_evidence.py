"""The recording frames' evidence on the camera clocks (issue 13), measured by the annotation QA.

Per camera whose clock was estimated: the session's recording frames are planned as ``annotate`` plans them
(the calibration's clock gives each frame its mocap instant, the mocap the bodies' poses there), every
instance is scored by the QA's camera pass (:func:`.qa_pass._camera_pass`: the contour's best 2D shift onto
the photo's edges, ``shift_px``), and each scored instance's outline velocity in the image is taken from the
mocap (the body's mesh vertices projected at the instant +-:data:`VELOCITY_HALF_S`). Those pairs are the
:class:`~multilog_bpy.calib.clock_recording.ShiftSample` of :func:`~multilog_bpy.calib.clock_recording.
fit_recording_clock`. An instance the QA could not score, flagged ``no_evidence`` or ``pose_jump``, whose shift
sits at the edge of the QA's search (:data:`SATURATED_MARGIN_PX`: the true shift may be larger), or whose
velocity cannot be taken (no valid mocap pose either side) is not used, with its reason counted.

No bpy: the QA reads poses and photos only.
"""

from __future__ import annotations

import logging
from collections import Counter

import numpy as np

from ...calib.clock_recording import ShiftSample
from ...transforms import transform_points
from .options import AnnotateOptions, SessionInput
from .planning import collect_models, plan_session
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


def recording_samples(session, calibration, cameras, trajectories=None, options: AnnotateOptions | None = None
                      ) -> tuple[dict[str, list[ShiftSample]], dict[str, Counter]]:
    """Per camera of ``cameras`` (those in the calibration with recording frames): its recording frames'
    :class:`ShiftSample` list, and per camera the count of instances left out, by reason."""
    options = options or AnnotateOptions()
    inp = SessionInput(session=session, calibration=calibration, trajectories=trajectories)
    if inp.trajectories is None:
        from ...mocap import load_session_trajectories

        inp = SessionInput(session=session, calibration=calibration,
                           trajectories=load_session_trajectories(session))
    meshes, _ = collect_models([inp])
    plan = plan_session(0, inp, 1, options, meshes, True)
    qa = qa_options(options)
    trajs = inp.trajectories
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
        jobs = sorted((j for j in plan.jobs if j.record.camera == cam), key=lambda j: j.t_mocap_s)
        if not jobs:
            continue
        _camera_pass(inp, cam, jobs, qa, cache)
        cc = calibration[cam]
        T_cam_mocap = np.linalg.inv(cc.T_mocap_cam)
        samples, why = [], Counter()
        for job in jobs:
            for name, e in job.qa.items():
                s = e.get("shift_px")
                if s is None:
                    why["not scored"] += 1
                    continue
                if any(f in e.get("flags", ()) for f in SKIP_FLAGS):
                    why["flagged " + "/".join(f for f in e["flags"] if f in SKIP_FLAGS)] += 1
                    continue
                if max(abs(s[0]), abs(s[1])) >= qa.search_px - SATURATED_MARGIN_PX:
                    why["shift at the search's edge"] += 1
                    continue
                o = objects[name]
                tr = trajs.get(o.body)
                ps = tr.sample(np.array([job.t_mocap_s - VELOCITY_HALF_S, job.t_mocap_s + VELOCITY_HALF_S]),
                               max_gap) if tr is not None else None
                if ps is None or not ps.valid.all():
                    why["no mocap pose for its velocity"] += 1
                    continue
                uv = [cc.camera.project(transform_points(T_cam_mocap @ T @ o.T_marker_model, verts[name]))[0]
                      for T in ps.T_mocap_marker]
                v = (uv[1] - uv[0]).mean(0) / (2 * VELOCITY_HALF_S)
                if not np.all(np.isfinite(v)):
                    why["velocity not finite"] += 1
                    continue
                samples.append(ShiftSample(name, float(job.record.t_cam_s), (float(s[0]), float(s[1])),
                                           (float(v[0]), float(v[1]))))
        out[cam] = samples
        skipped[cam] = why
    return out, skipped
