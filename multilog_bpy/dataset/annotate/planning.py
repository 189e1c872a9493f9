"""Planning: which images, at which instant, with which poses, scene and image ids, and the drops decided
before rendering. No pixels here."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ...camera import Camera
from ...errors import InputError
from ...imageio import image_exists
from ...mesh import Mesh, read_ply
from ...mocap.glitches import GlitchLimits, glitch_reasons, session_glitches
from ...mocap.sync import export_frame_times_s, records_t_mocap_s
from ...session import ImageRecord, Session
from ...transforms import transform_points
from ..types import RenderObject
from .options import AnnotateOptions, SessionInput

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class CameraModel:
    """How one camera's images are made.

    Attributes:
        raw: the calibrated camera (with distortion).
        out: the model of the written image (pinhole, or raw).
        render: the model the renderer draws (pinhole unless the backend accepts distorted cameras).
        cull: a pinhole covering the output image, for the pre-render outside test.
        T_cam_mocap: (4, 4) mm, the camera's extrinsics.
        clock_offset_s: the camera clock's offset to the mocap clock.
        undistort_maps: raw image -> out (undistorted mode), else None.
        distort_maps: render (pinhole) -> raw (raw mode with a pinhole-only backend), else None.
    """

    raw: Camera
    out: Camera
    render: Camera
    cull: Camera
    T_cam_mocap: np.ndarray
    clock_offset_s: float
    undistort_maps: tuple | None = None
    distort_maps: tuple | None = None


@dataclass(eq=False)
class ImageJob:
    """One planned image: its ids, source record, instant, the poses to render and the drops so far."""

    scene_id: int
    im_id: int
    session_idx: int
    record: ImageRecord
    t_mocap_s: float
    poses: dict = field(default_factory=dict)         # instance -> T_cam_obj
    drops: list = field(default_factory=list)         # dicts (instance-level drops before rendering)
    image_drop: str | None = None                     # reason the whole image is dropped before render
    sensor: str | None = None                         # the BOP sensor (multisensor layout: the camera)
    qa: dict = field(default_factory=dict)            # instance -> QA entry (``qa_pass``; issue 14)
    occluded: object = None                           # OccludedMap of untracked occluders (issue 15), or None


@dataclass(frozen=True, eq=False)
class SessionPlan:
    """:func:`plan_session`'s answer: the session's image jobs, camera models, image-level drops before
    rendering and the number of scenes it takes."""

    jobs: list[ImageJob]
    models: dict[str, CameraModel]
    drops: list[dict]
    n_scenes: int


def drop_entry(session: str, rec: ImageRecord, reason: str, obj: str | None = None, t_mocap_s=None,
               scene_id=None, im_id=None) -> dict:
    """One drop as ``report.json`` lists it."""
    return {"session": session, "camera": rec.camera, "image": rec.path, "t_cam_s": rec.t_cam_or_none,
            "mocap_frame": rec.mocap_frame,
            "t_mocap_s": t_mocap_s, "object": obj, "reason": reason, "scene_id": scene_id, "im_id": im_id}


def collect_models(inputs: Sequence[SessionInput]) -> tuple[dict[int, Mesh], dict[int, str]]:
    """obj_id -> Mesh and obj_id -> class over all sessions; conflicting ids are an InputError."""
    meshes: dict[int, Mesh] = {}
    classes: dict[int, str] = {}
    sources: dict[int, Path] = {}
    for inp in inputs:
        toml = inp.session.root / "session.toml"
        for o in inp.session.objects:
            if o.obj_id < 1:
                raise InputError(f"object {o.name!r}: obj_id must be >= 1, got {o.obj_id}", toml)
            if o.obj_id not in meshes:
                meshes[o.obj_id] = read_ply(o.mesh)
                classes[o.obj_id] = o.object_class
                sources[o.obj_id] = Path(o.mesh)
                continue
            if classes[o.obj_id] != o.object_class:
                raise InputError(f"obj_id {o.obj_id} is class {classes[o.obj_id]!r} and {o.object_class!r}", toml)
            if Path(o.mesh).resolve() != sources[o.obj_id].resolve():
                m, ref = read_ply(o.mesh), meshes[o.obj_id]
                if m.vertices_mm.shape != ref.vertices_mm.shape or \
                        not np.allclose(m.vertices_mm, ref.vertices_mm, atol=1e-4):
                    raise InputError(f"obj_id {o.obj_id}: mesh differs from {sources[o.obj_id]}", o.mesh)
    return meshes, classes


def camera_model(cal, options: AnnotateOptions, direct_raw: bool) -> CameraModel:
    """The :class:`CameraModel` of one calibrated camera (``direct_raw``: the backend renders distorted
    cameras itself)."""
    raw = cal.camera
    if options.image_model == "undistorted":
        out = raw.pinhole(options.alpha)
        und = None if raw.is_pinhole else raw.undistort_maps(out)
        render = out
        if options.pixel_convention == "toolkit":   # our pixel i then samples x = i + 0.5 of out's K
            K = out.K.copy()
            K[0, 2] -= 0.5
            K[1, 2] -= 0.5
            render = out.with_(K=K)
        return CameraModel(raw, out, render, out, cal.T_cam_mocap, float(cal.clock_offset_s), undistort_maps=und)
    cull = raw.pinhole(1.0)
    if direct_raw or raw.is_pinhole:
        return CameraModel(raw, raw, raw, cull, cal.T_cam_mocap, float(cal.clock_offset_s))
    return CameraModel(raw, raw, cull, cull, cal.T_cam_mocap, float(cal.clock_offset_s),
                       distort_maps=raw.distort_maps(cull))


def outside_reason(camera: Camera, T_cam_obj: np.ndarray, mesh: Mesh) -> str | None:
    """Cheap pre-render test on the mesh vertices: all behind the camera, or (all in front and) the
    projected vertex box misses the image. None when the object may be visible."""
    v = transform_points(T_cam_obj, mesh.vertices_mm)
    front = v[:, 2] > 1e-6
    if not front.any():
        return "projection outside the image (behind the camera)"
    if not front.all():
        return None
    uv, _ = camera.project(v, distort=False)
    lo, hi = uv.min(0), uv.max(0)
    if hi[0] < -0.5 or hi[1] < -0.5 or lo[0] > camera.width - 0.5 or lo[1] > camera.height - 0.5:
        return "projection outside the image"
    return None


def _session_cameras(inp: SessionInput, options: AnnotateOptions, direct_raw: bool, drops: list):
    """Camera models and frame records of the session's calibrated cameras with frames; the frames of
    uncalibrated cameras go to ``drops``."""
    session, calib = inp.session, inp.calibration
    models, frames = {}, {}
    for cam in session.cameras:
        recs = session.images(cam.name, "frames")
        if cam.name not in calib.cameras:
            drops.extend(drop_entry(session.name, r, "camera not in the calibration") for r in recs)
            if recs:
                log.warning("session %s: camera %s is not in the calibration; its %d frames are dropped",
                            session.name, cam.name, len(recs))
            continue
        if recs:
            models[cam.name] = camera_model(calib[cam.name], options, direct_raw)
            frames[cam.name] = recs
    return models, frames


def _layout_ids(session: Session, frames: dict, t_mocap: dict, options: AnnotateOptions, first_scene: int):
    """``(camera, frame index) -> (scene_id, im_id)`` for the layout, and the number of scenes."""
    ids: dict[tuple[str, int], tuple[int, int]] = {}
    n_scenes = 0
    if options.layout in ("snap", "multisensor"):
        from ...mocap.sync import group_snaps

        cam_index = {c.name: i for i, c in enumerate(session.cameras)}
        snaps = group_snaps({c: t_mocap[c] for c in sorted(frames)}, options.snap_tolerance_s) if frames else []
        for snap in snaps:
            n_scenes = max(n_scenes, int(snap.index) + 1)
            for c, k in snap.members.items():
                ids[(c, int(k))] = ((first_scene + int(snap.index), cam_index[c]) if options.layout == "snap"
                                    else (first_scene, int(snap.index)))
        return ids, (n_scenes if options.layout == "snap" else min(n_scenes, 1))
    for c in [c.name for c in session.cameras if c.name in frames]:
        for k in range(len(frames[c])):
            ids[(c, k)] = (first_scene + n_scenes, k)
        n_scenes += 1
    return ids, n_scenes


def _load_trajectories(inp: SessionInput) -> dict:
    if inp.trajectories is not None:
        return inp.trajectories
    from ...mocap import load_session_trajectories

    return load_session_trajectories(inp.session)


def _pose_job(job: ImageJob, inp: SessionInput, cm: CameraModel, samples: dict, k: int,
              meshes: dict[int, Mesh]) -> None:
    """Fill ``job``'s poses (``T_cam_obj = T_cam_mocap @ T_mocap_marker(t) @ T_marker_model``) and its
    instance drops (no mocap pose, a mocap glitch, projection outside the image); ``samples``: object ->
    (samples or None, reason, glitch reason per instant)."""
    session, r = inp.session, job.record
    for o in session.objects:
        obj_samples, why, glitch = samples[o.name]
        if obj_samples is not None and not obj_samples.valid[k]:
            why = f"no valid mocap pose: {obj_samples.reasons[k]}"
        elif obj_samples is not None and glitch[k] is not None:
            why = glitch[k]
        if why is None:
            T_cam_obj = cm.T_cam_mocap @ obj_samples.T_mocap_marker[k] @ o.T_marker_model
            why = outside_reason(cm.cull, T_cam_obj, meshes[o.obj_id])
            if why is None:
                job.poses[o.name] = T_cam_obj
                continue
        job.drops.append(drop_entry(session.name, r, why, o.name, job.t_mocap_s, job.scene_id, job.im_id))


def plan_session(s_idx: int, inp: SessionInput, first_scene: int, options: AnnotateOptions,
                 meshes: dict[int, Mesh], direct_raw: bool) -> SessionPlan:
    """The :class:`SessionPlan` of session number ``s_idx`` whose scenes start at ``first_scene``."""
    session = inp.session
    drops: list[dict] = []
    models, frames = _session_cameras(inp, options, direct_raw, drops)
    trajs = _load_trajectories(inp)
    frame_times = export_frame_times_s(trajs)  # hardware-triggered images (mocap_frame): their frame's time
    t_mocap = {c: records_t_mocap_s(recs, inp.calibration[c], frame_times, session.camera_dir(c) / "timestamps.csv")
               for c, recs in frames.items()}
    ids, n_scenes = _layout_ids(session, frames, t_mocap, options, first_scene)
    max_gap = options.max_gap_s if options.max_gap_s is not None else session.mocap.max_gap_s
    glitches = session_glitches(session, trajs, GlitchLimits.of_session(session, **options.glitch_overrides()))
    jobs = []
    for c, recs in frames.items():
        samples = {o.name: (trajs[o.body].sample(t_mocap[c], max_gap), None,
                            glitch_reasons(glitches[o.body], t_mocap[c])) if o.body in trajs
                   else (None, f"no mocap body {o.body!r} in the export", None) for o in session.objects}
        for k, r in enumerate(recs):
            if (c, k) not in ids:
                drops.append(drop_entry(session.name, r, "in no snap", t_mocap_s=float(t_mocap[c][k])))
                continue
            sid, im_id = ids[(c, k)]
            job = ImageJob(scene_id=sid, im_id=im_id, session_idx=s_idx, record=r, t_mocap_s=float(t_mocap[c][k]),
                           sensor=c if options.layout == "multisensor" else None)
            if not image_exists(session.root / r.path):  # a video frame ref: its video (issue 16)
                job.image_drop = "image file missing"
            _pose_job(job, inp, models[c], samples, k, meshes)
            jobs.append(job)
    return SessionPlan(jobs, models, drops, n_scenes)


def annotation_objects(inputs: Sequence[SessionInput]) -> list[RenderObject]:
    """Every object instance of ``inputs`` once, as a RenderObject (meshes read once per file), for building
    a renderer. An instance name with different obj_ids in two sessions is an InputError."""
    objects, seen, meshes = [], {}, {}
    for inp in inputs:
        for o in inp.session.objects:
            if o.name in seen:
                if seen[o.name] != o.obj_id:
                    raise InputError(f"object {o.name!r} has obj_id {seen[o.name]} and {o.obj_id} in different "
                                     "sessions", inp.session.root / "session.toml")
                continue
            seen[o.name] = o.obj_id
            key = str(Path(o.mesh).resolve())
            if key not in meshes:
                meshes[key] = read_ply(o.mesh)
            objects.append(RenderObject(o.name, o.obj_id, meshes[key]))
    return objects


def session_inputs(session_dirs: Sequence[str | Path], calibrations: Sequence[str | Path] | None = None
                   ) -> list[SessionInput]:
    """Load sessions and their calibrations: one calibration for all, one per session (in order), or, when
    none is given, ``calibration.json`` beside each ``session.toml``."""
    from ...calibration import read_calibration
    from ...session_rules import require_valid_session

    sessions = [require_valid_session(s, "annotate") for s in session_dirs]  # the rules of `session check`
    if calibrations and len(calibrations) not in (1, len(sessions)):
        raise InputError(f"--calibration given {len(calibrations)} times for {len(sessions)} sessions "
                         "(give it once, or once per session)")
    out = []
    for i, s in enumerate(sessions):
        path = Path(calibrations[i if len(calibrations) > 1 else 0]) if calibrations else s.root / "calibration.json"
        out.append(SessionInput(session=s, calibration=read_calibration(path), calibration_path=str(path)))
    return out
