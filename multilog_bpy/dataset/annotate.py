"""Orchestration of ``multilog annotate``: sessions + calibrations -> a BOP/COCO dataset folder.

The core decides everything except the pixels: which images, at which instant (the image's own
``t_mocap_s = t_cam_s + clock_offset_s``), the relative poses
``T_cam_obj = inv(T_mocap_cam) @ T_mocap_body(t) @ T_marker_model``, the layout (scene and image ids),
the filters and their reasons, provenance and statistics. The pixels come from ``render_fn``::

    render_fn(camera_name: str, T_cam_obj_by_instance: dict[str, (4, 4) float64 mm],
              image_model: Camera) -> ImageRender

where ``image_model`` is the pinhole output model (``image_model = 'undistorted'``). With
``image_model = 'raw'`` it is the raw camera (with distortion) when ``render_fn.accepts_distorted`` is
true (the Blender renderer warps exactly itself), else a pinhole covering the whole raw image whose
masks and depth the core warps onto the raw image (nearest neighbour; the amodal count and box of a
truncated object are then approximate). A ``render_fn.renderer_name`` attribute, when present, enters
the dataset's fingerprint (so that a folder is not resumed with another renderer).
``render_fn`` is called from the calling thread only (Blender is single-threaded); decoding, undistorting,
encoding and writing run on a small thread pool with a bounded number of images in flight. A
``render_fn.render_many(items)`` attribute, when present, is used instead (e.g. several Blender worker
processes): ``items`` is a list of ``(key, camera_name, T_cam_obj_by_instance, image_model)`` and it must
yield ``(key, ImageRender)`` in the same order, lazily.

Resumable and exact: every finished image leaves a record ``DATASET/.multilog/records/<scene>/<im>.json``
written after its files; a rerun skips images whose record and files exist, and the scene JSON files,
statistics and reports are rebuilt from the records, written only when their bytes change. The
annotation time of an image is measured once and kept in its record, so reruns reproduce it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import cv2
import numpy as np
from tqdm import tqdm

from ..calibration import Calibration, write_calibration
from ..camera import Camera
from ..errors import InputError, MultilogError
from ..fileio import dumps_json, read_json, write_json
from ..mesh import Mesh, read_ply
from ..session import ImageRecord, Session
from ..imageio import image_problem
from . import bop, coco, outdir
from .gt_info import gt_info_entry, inclusive_bbox_from_mask
from .types import ImageRender, InstanceRender, MaskCrop

log = logging.getLogger(__name__)

DATASET_FORMAT = "multilog-dataset/1"
RECORD_VERSION = 1
LAYOUTS = ("snap", "camera")
DEPTH_MODES = ("real", "mock", "none")
IMAGE_MODELS = ("undistorted", "raw")
RGB_FORMATS = ("auto", "png", "jpg")

RenderFn = Callable[[str, dict, Camera], ImageRender]


@dataclass(frozen=True)
class AnnotateOptions:
    """What ``annotate`` makes. Everything but ``workers``, ``max_pending`` and ``progress`` is part of
    the dataset's fingerprint: a rerun with other values into the same folder is refused.

    Attributes:
        layout: 'snap' (one scene per snap, im_id = camera index in the rig) or 'camera' (one scene per
            camera, im_id = frame index in time order).
        depth: 'real' (the renderer's Z pass), 'mock' (the paper's: the union of visible masks at
            ``mock_depth_mm``) or 'none' (no depth images; px_count_valid = 0).
        image_model: 'undistorted' (images resampled to the pinhole ``Camera.pinhole(alpha)``) or 'raw'
            (the photos as taken; masks warped onto them; ``cam_K`` is the raw K and ``cam_dist`` its
            distortion).
        alpha: ``Camera.pinhole`` alpha of the undistorted model (0: no black border).
        split: BOP split folder name.
        depth_scale: mm per depth unit (BOP ``depth_scale``); 1.0 stores up to 65.5 m.
        mock_depth_mm: the fixed distance of mock depth.
        min_px_visib: instances with fewer visible pixels are dropped (after the outside-image filter).
        keep_empty: keep images left without any instance (else dropped, with their reason).
        rgb_format: 'auto' (JPEG sources stay JPEG, others PNG), 'png' or 'jpg'.
        jpeg_quality: quality of re-encoded JPEGs.
        snap_tolerance_s: passed to ``group_snaps`` (None: its default).
        max_gap_s: longest mocap gap to interpolate across (None: the session's ``mocap.max_gap_s``).
        dataset_name: COCO supercategory / description.
        workers: writer threads. max_pending: images in flight (bounded queue). progress: tqdm bar.
    """

    layout: str = "snap"
    depth: str = "real"
    image_model: str = "undistorted"
    alpha: float = 0.0
    split: str = "train"
    depth_scale: float = 1.0
    mock_depth_mm: float = 1000.0
    min_px_visib: int = 1
    keep_empty: bool = False
    rgb_format: str = "auto"
    jpeg_quality: int = 95
    snap_tolerance_s: float | None = None
    max_gap_s: float | None = None
    dataset_name: str = "multilog"
    workers: int = 2
    max_pending: int = 6
    progress: bool = True

    def __post_init__(self):
        for name, allowed in (("layout", LAYOUTS), ("depth", DEPTH_MODES), ("image_model", IMAGE_MODELS),
                              ("rgb_format", RGB_FORMATS)):
            if getattr(self, name) not in allowed:
                raise InputError(f"option {name}={getattr(self, name)!r} is not one of {', '.join(allowed)}")
        if not self.depth_scale > 0 or not self.mock_depth_mm > 0:
            raise InputError("depth_scale and mock_depth_mm must be > 0")
        if self.workers < 1 or self.max_pending < 1:
            raise InputError("workers and max_pending must be >= 1")

    def fingerprint_dict(self) -> dict:
        d = asdict(self)
        for k in ("workers", "max_pending", "progress"):
            d.pop(k)
        return d


@dataclass(frozen=True, eq=False)
class SessionInput:
    """One session to annotate: the session, its calibration, and optionally its trajectories (body ->
    ``Trajectory``; None = ``mocap.load_session_trajectories(session)``)."""

    session: Session
    calibration: Calibration
    trajectories: dict | None = None
    calibration_path: str | None = None


@dataclass(frozen=True)
class AnnotateResult:
    """What happened: the dataset folder, counts, and how many images were rendered in this run."""

    out_dir: Path
    images_written: int
    images_dropped: int
    instances: int
    instances_dropped: int
    rendered_now: int
    skipped_done: int
    scenes: int


@dataclass(frozen=True, eq=False)
class _CameraModel:
    raw: Camera                 # calibrated camera (with distortion)
    out: Camera                 # model of the written image (pinhole, or raw)
    render: Camera              # model the renderer draws (pinhole unless render_fn.accepts_distorted)
    cull: Camera                # pinhole covering the output image, for the pre-render outside test
    T_cam_mocap: np.ndarray
    clock_offset_s: float
    undistort_maps: tuple | None = None    # raw image -> out (undistorted mode)
    distort_maps: tuple | None = None      # render (pinhole) -> raw (raw mode)


@dataclass(eq=False)
class _Job:
    scene_id: int
    im_id: int
    session_idx: int
    record: ImageRecord
    t_mocap_s: float
    poses: dict = field(default_factory=dict)         # instance -> T_cam_obj
    drops: list = field(default_factory=list)         # dicts (instance-level drops before rendering)
    image_drop: str | None = None                     # reason the whole image is dropped before render


def _sha(obj) -> str:
    return hashlib.sha256(dumps_json(obj).encode()).hexdigest()[:16]


def _file_sha(path: Path) -> str | None:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    except OSError:
        return None
    return h.hexdigest()[:16]


def _session_fingerprint(inp: SessionInput) -> dict:
    """What a dataset depends on in a session: its calibration, objects, frame list and mocap files
    (in-memory trajectories: their samples)."""
    s = inp.session
    frames = [[c.name, r.path, r.t_cam_s] for c in s.cameras for r in s.images(c.name, "frames")]
    if inp.trajectories is not None:
        mocap = {b: hashlib.sha256(np.nan_to_num(t.T_mocap_body).tobytes() + t.t_mocap_s.tobytes()
                                   + t.valid.tobytes()).hexdigest()[:16] for b, t in sorted(inp.trajectories.items())}
    else:
        mocap = [_file_sha(f) for f in s.mocap.files]
    return {"name": s.name, "calibration": _sha(inp.calibration.to_dict()), "frames": _sha(frames),
            "mocap": mocap, "max_gap_s": s.mocap.max_gap_s,
            "objects": [[o.name, o.obj_id, o.body, o.T_marker_model.tolist()] for o in s.objects]}


def _load_trajectories(inp: SessionInput) -> dict:
    if inp.trajectories is not None:
        return inp.trajectories
    from ..mocap import load_session_trajectories

    return load_session_trajectories(inp.session)


def _group_snaps(times_by_camera: dict, tolerance_s):
    from ..mocap.sync import group_snaps

    return group_snaps(times_by_camera, tolerance_s)


class _Writer:
    """Bounded thread pool: at most ``max_pending`` images in flight."""

    def __init__(self, workers: int, max_pending: int):
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="multilog-write")
        self.slots = threading.Semaphore(max_pending)
        self.futures: set[Future] = set()

    def submit(self, fn, *args) -> None:
        self.slots.acquire()
        try:
            fut = self.pool.submit(fn, *args)
        except BaseException:
            self.slots.release()
            raise
        fut.add_done_callback(lambda f: self.slots.release())
        self.futures.add(fut)
        self.collect(block=False)

    def collect(self, block: bool) -> list:
        out = []
        while self.futures:
            done, _ = wait(self.futures, timeout=None if block else 0, return_when=FIRST_COMPLETED)
            if not done:
                break
            for f in done:
                self.futures.discard(f)
                out.append(f.result())        # re-raises a worker's error here
            if not block:
                break
        return out

    def close(self, cancel: bool) -> None:
        self.pool.shutdown(wait=True, cancel_futures=cancel)


def annotate(inputs: Sequence[SessionInput], out_dir: str | Path, render_fn: RenderFn,
             options: AnnotateOptions = AnnotateOptions(), *, overwrite: bool = False) -> AnnotateResult:
    """Annotate ``inputs`` (one or several sessions: the paper's scenarios) into ``out_dir``.

    Args:
        inputs: SessionInput per session, in the order their scenes are numbered.
        out_dir: the dataset folder (created; an unfinished run there is resumed).
        render_fn: see the module docstring.
        options: AnnotateOptions.
        overwrite: allow a folder made with other options/inputs (its records are discarded first).
    Returns:
        AnnotateResult. Raises InputError for bad input (missing meshes, conflicting obj_ids, a folder made
        differently without ``overwrite``).
    """
    out_dir = Path(out_dir)
    if not inputs:
        raise InputError("no session to annotate")
    names = [i.session.name for i in inputs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"session name(s) given twice: {', '.join(dup)}")

    outdir.prepare_dataset_dir(out_dir, overwrite=overwrite)  # issue 21: refuse a foreign folder, drop orphans
    meshes, obj_classes = _collect_models(inputs)
    direct_raw = bool(getattr(render_fn, "accepts_distorted", False))
    fingerprint = {"format": DATASET_FORMAT, "record_version": RECORD_VERSION,
                   "options": options.fingerprint_dict(), "renderer": getattr(render_fn, "renderer_name", None),
                   "models": {str(k): hashlib.sha256(np.ascontiguousarray(m.vertices_mm).tobytes()
                                                     + np.ascontiguousarray(m.faces).tobytes()).hexdigest()[:16]
                              for k, m in sorted(meshes.items())},
                   "sessions": [_session_fingerprint(i) for i in inputs]}
    state_dir = out_dir / ".multilog"
    run_path = state_dir / "run.json"
    if run_path.exists():
        old = read_json(run_path)
        if old != json.loads(dumps_json(fingerprint)):
            if not overwrite and outdir.is_finished_dataset(out_dir):  # issue 21: an unfinished run restarts
                raise InputError("this dataset folder was made with other options or inputs; choose another "
                                 "output folder or overwrite it", out_dir)
            log.warning("%s: made with other options or inputs; discarding its records and %s/", out_dir,
                        old.get("options", {}).get("split", options.split))
            shutil.rmtree(state_dir / "records", ignore_errors=True)
            for split in {old.get("options", {}).get("split"), options.split} - {None}:
                shutil.rmtree(out_dir / str(split), ignore_errors=True)
    bop.write_text_if_changed(run_path, dumps_json(fingerprint))

    bop.write_models(out_dir, meshes, tmp_dir=state_dir)

    # -- plan: image jobs with scene/image ids, poses and pre-render drops --------------------------------
    jobs, cam_models, pre_drops = [], {}, []
    next_scene = 1
    for s_idx, inp in enumerate(inputs):
        s_jobs, s_models, s_drops, n_scenes = _plan_session(s_idx, inp, next_scene, options, meshes, direct_raw)
        next_scene += n_scenes
        jobs.extend(s_jobs)
        cam_models.update({(s_idx, k): v for k, v in s_models.items()})
        pre_drops.extend(s_drops)
    jobs.sort(key=lambda j: (j.scene_id, j.im_id))

    # -- camera files and calibrations ---------------------------------------------------------------------
    first_cam = {}
    for (s_idx, cam_name), cm in sorted(cam_models.items()):
        first_cam.setdefault(cam_name, cm.out)
    for cam_name, cam in sorted(first_cam.items()):
        bop.write_text_if_changed(out_dir / f"camera_{cam_name}.json",
                                  bop.dumps_bop_json(bop.camera_json(cam, options.depth_scale)))
    if first_cam:
        cam0 = first_cam[sorted(first_cam)[0]]
        bop.write_text_if_changed(out_dir / "camera.json",
                                  bop.dumps_bop_json(bop.camera_json(cam0, options.depth_scale)))
    for inp in inputs:
        tmp = state_dir / f"calibration_{inp.session.name}.json"
        write_calibration(tmp, inp.calibration)
        bop.write_if_changed(out_dir / "calibration" / f"{inp.session.name}.json", tmp.read_bytes())
        tmp.unlink()

    # -- render + write ------------------------------------------------------------------------------------
    records_dir = state_dir / "records"
    writer = _Writer(options.workers, options.max_pending)
    rendered = skipped = 0
    warned = set()
    bar = tqdm(total=len(jobs), desc="annotate", unit="img", disable=not options.progress)
    pending = []
    for job in jobs:
        rec_path = records_dir / f"{job.scene_id:06d}" / f"{job.im_id:06d}.json"
        if _record_complete(rec_path, out_dir, options.split):
            skipped += 1
            bar.update(1)
        else:
            pending.append((job, rec_path))
    render_many = getattr(render_fn, "render_many", None)
    stream = None
    if render_many is not None:
        items = [(i, job.record.camera, dict(job.poses), cam_models[(job.session_idx, job.record.camera)].render)
                 for i, (job, _) in enumerate(pending) if job.image_drop is None and job.poses]
        stream = iter(render_many(items))
    try:
        t_prev = time.perf_counter()
        for i, (job, rec_path) in enumerate(pending):
            inp = inputs[job.session_idx]
            cm = cam_models[(job.session_idx, job.record.camera)]
            t0 = time.perf_counter() if stream is None else t_prev
            render = None
            if job.image_drop is None and job.poses:
                if stream is None:
                    render = render_fn(job.record.camera, dict(job.poses), cm.render)
                else:
                    key, render = next(stream)
                    if key != i:
                        raise MultilogError(f"render_many returned image {key} where {i} was due")
                _check_render(render, cm.render, job)
            t_prev = time.perf_counter()
            render_s = t_prev - t0
            rendered += 1
            writer.submit(_finish_image, job, inp, cm, render, render_s, options, obj_classes, out_dir,
                          rec_path, warned)
            for _ in writer.collect(block=False):
                bar.update(1)
        for _ in writer.collect(block=True):
            bar.update(1)
    except BaseException:
        writer.close(cancel=True)
        bar.close()
        if stream is not None and hasattr(stream, "close"):
            stream.close()
        raise
    writer.close(cancel=False)
    bar.close()

    # -- assemble scene files, COCO, report, stats ----------------------------------------------------------
    from .stats import compute_stats, write_stats
    from . import filtering
    from .filtering import write_report

    records = []
    for job in jobs:
        rec_path = records_dir / f"{job.scene_id:06d}" / f"{job.im_id:06d}.json"
        records.append(read_json(rec_path))
    scene_ids = _write_scenes(out_dir, options, records, obj_classes)
    info = {"format": DATASET_FORMAT, "layout": options.layout, "split": options.split,
            "image_model": options.image_model, "depth": options.depth, "depth_scale": options.depth_scale,
            "options": options.fingerprint_dict(),
            "objects": {str(k): {"class": v} for k, v in sorted(obj_classes.items())},
            "sessions": [{"name": inp.session.name, "root": str(inp.session.root),
                          "calibration": f"calibration/{inp.session.name}.json",
                          "calibration_source": inp.calibration_path,
                          "cameras": [c.name for c in inp.session.cameras],
                          "scene_ids": sorted({r["scene_id"] for r in records
                                               if r["session"] == inp.session.name and r["kept"]})}
                         for inp in inputs]}
    bop.write_text_if_changed(out_dir / "dataset_info.json", dumps_json(info))
    all_drops = pre_drops + [d for r in records for d in r["drops"]]
    write_report(out_dir, records, all_drops, options)
    stats = compute_stats(records, [i.session.name for i in inputs], obj_classes)
    write_stats(out_dir, stats)
    kept = [r for r in records if r["kept"]]
    summary = filtering.summarize(records, all_drops)
    log.info("%s: %d images, %d instances written; dropped %d images %s and %d instances %s", out_dir,
             summary["images_written"], summary["instances_written"], summary["images_dropped"],
             summary["image_drops_by_reason"] or "", summary["instances_dropped"],
             summary["instance_drops_by_reason"] or "")
    return AnnotateResult(out_dir=out_dir, images_written=len(kept), images_dropped=summary["images_dropped"],
                          instances=sum(len(r["gt"]) for r in kept),
                          instances_dropped=sum(1 for d in all_drops if d.get("object")),
                          rendered_now=rendered, skipped_done=skipped, scenes=len(scene_ids))


# ---------------------------------------------------------------------------------------------------------
def _collect_models(inputs: Sequence[SessionInput]) -> tuple[dict[int, Mesh], dict[int, str]]:
    meshes: dict[int, Mesh] = {}
    classes: dict[int, str] = {}
    sources: dict[int, Path] = {}
    for inp in inputs:
        for o in inp.session.objects:
            if o.obj_id < 1:
                raise InputError(f"object {o.name!r}: obj_id must be >= 1, got {o.obj_id}",
                                 inp.session.root / "session.toml")
            if o.obj_id in meshes:
                if classes[o.obj_id] != o.object_class:
                    raise InputError(f"obj_id {o.obj_id} is class {classes[o.obj_id]!r} and {o.object_class!r}",
                                     inp.session.root / "session.toml")
                if Path(o.mesh).resolve() != sources[o.obj_id].resolve():
                    m = read_ply(o.mesh)
                    ref = meshes[o.obj_id]
                    if m.vertices_mm.shape != ref.vertices_mm.shape or \
                            not np.allclose(m.vertices_mm, ref.vertices_mm, atol=1e-4):
                        raise InputError(f"obj_id {o.obj_id}: mesh differs from {sources[o.obj_id]}", o.mesh)
                continue
            meshes[o.obj_id] = read_ply(o.mesh)
            classes[o.obj_id] = o.object_class
            sources[o.obj_id] = Path(o.mesh)
    return meshes, classes


def _camera_model(cal, options: AnnotateOptions, direct_raw: bool) -> _CameraModel:
    raw = cal.camera
    if options.image_model == "undistorted":
        out = raw.pinhole(options.alpha)
        und = None if raw.is_pinhole else raw.undistort_maps(out)
        return _CameraModel(raw, out, out, out, cal.T_cam_mocap, float(cal.clock_offset_s), undistort_maps=und)
    cull = raw.pinhole(1.0)
    if direct_raw or raw.is_pinhole:
        return _CameraModel(raw, raw, raw, cull, cal.T_cam_mocap, float(cal.clock_offset_s))
    return _CameraModel(raw, raw, cull, cull, cal.T_cam_mocap, float(cal.clock_offset_s),
                        distort_maps=raw.distort_maps(cull))


def _drop(session: str, rec: ImageRecord, reason: str, obj: str | None = None, t_mocap_s=None,
          scene_id=None, im_id=None) -> dict:
    return {"session": session, "camera": rec.camera, "image": rec.path, "t_cam_s": rec.t_cam_s,
            "t_mocap_s": t_mocap_s, "object": obj, "reason": reason, "scene_id": scene_id, "im_id": im_id}


def _plan_session(s_idx: int, inp: SessionInput, first_scene: int, options: AnnotateOptions,
                  meshes: dict[int, Mesh], direct_raw: bool):
    session, calib = inp.session, inp.calibration
    drops = []
    models = {}
    frames = {}
    for cam in session.cameras:
        recs = session.images(cam.name, "frames")
        if cam.name not in calib.cameras:
            for r in recs:
                drops.append(_drop(session.name, r, "camera not in the calibration"))
            if recs:
                log.warning("session %s: camera %s is not in the calibration; its %d frames are dropped",
                            session.name, cam.name, len(recs))
            continue
        if recs:
            models[cam.name] = _camera_model(calib[cam.name], options, direct_raw)
            frames[cam.name] = recs
    cam_index = {c.name: i for i, c in enumerate(session.cameras)}
    t_mocap = {c: np.array([r.t_cam_s for r in recs]) + models[c].clock_offset_s for c, recs in frames.items()}

    # Layout: (scene_id, im_id) of every frame.
    ids: dict[tuple[str, int], tuple[int, int]] = {}
    if options.layout == "snap":
        snaps = _group_snaps({c: t_mocap[c] for c in sorted(frames)}, options.snap_tolerance_s) if frames else []
        n_scenes = 0
        for snap in snaps:
            sid = first_scene + int(snap.index)
            n_scenes = max(n_scenes, int(snap.index) + 1)
            for c, k in snap.members.items():
                ids[(c, int(k))] = (sid, cam_index[c])
    else:
        n_scenes = 0
        for c in [c.name for c in session.cameras if c.name in frames]:
            for k in range(len(frames[c])):
                ids[(c, k)] = (first_scene + n_scenes, k)
            n_scenes += 1

    # Poses: sample each object's body at every frame instant of each camera.
    trajs = _load_trajectories(inp)
    max_gap = options.max_gap_s if options.max_gap_s is not None else session.mocap.max_gap_s
    jobs = []
    for c, recs in frames.items():
        cm = models[c]
        per_obj = {}
        for o in session.objects:
            traj = trajs.get(o.body)
            if traj is None:
                per_obj[o.name] = (None, f"no mocap body {o.body!r} in the export")
                continue
            per_obj[o.name] = (traj.sample(t_mocap[c], max_gap), None)
        for k, r in enumerate(recs):
            if (c, k) not in ids:
                drops.append(_drop(session.name, r, "in no snap", t_mocap_s=float(t_mocap[c][k])))
                continue
            sid, im_id = ids[(c, k)]
            job = _Job(scene_id=sid, im_id=im_id, session_idx=s_idx, record=r, t_mocap_s=float(t_mocap[c][k]))
            src = session.root / r.path
            if not src.is_file():
                job.image_drop = "image file missing"
            for o in session.objects:
                samples, why = per_obj[o.name]
                if samples is not None and not samples.valid[k]:
                    why = f"no valid mocap pose: {samples.reasons[k]}"
                if why is not None:
                    job.drops.append(_drop(session.name, r, why, o.name, job.t_mocap_s, sid, im_id))
                    continue
                T_cam_obj = cm.T_cam_mocap @ samples.T_mocap_body[k] @ o.T_marker_model
                outside = _outside_reason(cm.cull, T_cam_obj, meshes[o.obj_id])
                if outside:
                    job.drops.append(_drop(session.name, r, outside, o.name, job.t_mocap_s, sid, im_id))
                    continue
                job.poses[o.name] = T_cam_obj
            jobs.append(job)
    return jobs, models, drops, n_scenes


def _outside_reason(camera: Camera, T_cam_obj: np.ndarray, mesh: Mesh) -> str | None:
    """Cheap pre-render test on the mesh vertices: all behind the camera, or (all in front and) the
    projected vertex box misses the image. None when the object may be visible."""
    v = mesh.vertices_mm @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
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


def _check_render(render: ImageRender, camera: Camera, job: _Job) -> None:
    if (render.width, render.height) != (camera.width, camera.height):
        raise MultilogError(f"renderer returned {render.width}x{render.height} for camera {job.record.camera}, "
                            f"expected {camera.width}x{camera.height}")
    names = {i.obj_name for i in render.instances}
    missing = set(job.poses) - names
    if missing:
        raise MultilogError(f"renderer returned no instance for {', '.join(sorted(missing))} "
                            f"({job.record.path})")
    for inst in render.instances:
        if inst.mask_crop.shape != (camera.height, camera.width):
            raise MultilogError(f"renderer returned a mask of shape {inst.mask_crop.shape} for {inst.obj_name}")


def _record_complete(rec_path: Path, out_dir: Path, split: str) -> bool:
    if not rec_path.is_file():
        return False
    try:
        rec = json.loads(rec_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if rec.get("version") != RECORD_VERSION:
        return False
    sdir = bop.scene_dir(out_dir, split, rec["scene_id"])
    return all((sdir / f).is_file() for f in rec.get("files", []))


def _warp_instance(inst: InstanceRender, cm: _CameraModel) -> InstanceRender:
    """Carry a pinhole-rendered instance onto the raw (distorted) image: masks by nearest-neighbour
    remapping; the amodal count and box exactly when the object is untruncated, else approximately (the
    out-of-image part is taken as in the pinhole image, the box from distorting the pinhole box edges)."""
    mx, my = cm.distort_maps
    mask = cv2.remap(inst.mask.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderValue=0) > 0
    visib = cv2.remap(inst.mask_visib.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderValue=0) > 0
    visib &= mask
    n_in = inst.mask_crop.count()
    if inst.px_count_all <= n_in:          # untruncated in the pinhole render
        px_all = int(mask.sum())
        bbox = inclusive_bbox_from_mask(mask)
    else:
        px_all = int(mask.sum()) + int(inst.px_count_all - n_in)
        x, y, w, h = inst.bbox_obj
        w, h = w - 1, h - 1                       # inclusive extents -> last pixel offsets
        t = np.linspace(0.0, 1.0, 33)
        edge = np.concatenate([np.stack([x + w * t, np.full_like(t, y)], -1),
                               np.stack([x + w * t, np.full_like(t, y + h)], -1),
                               np.stack([np.full_like(t, x), y + h * t], -1),
                               np.stack([np.full_like(t, x + w), y + h * t], -1)])
        Kp = cm.render.K
        xn = np.stack([(edge[:, 0] - Kp[0, 2]) / Kp[0, 0], (edge[:, 1] - Kp[1, 2]) / Kp[1, 1],
                       np.ones(len(edge))], -1)
        uv, _ = cm.raw.project(xn)
        pts = np.round(uv).astype(int)
        ys, xs = np.nonzero(mask)
        allx = np.concatenate([pts[:, 0], xs])
        ally = np.concatenate([pts[:, 1], ys])
        x0, y0 = int(allx.min()), int(ally.min())
        bbox = (x0, y0, int(allx.max()) - x0 + 1, int(ally.max()) - y0 + 1)
    return InstanceRender(obj_name=inst.obj_name, obj_id=inst.obj_id, T_cam_obj=inst.T_cam_obj, mask=mask,
                          mask_visib=visib, px_count_all=px_all, bbox_obj=bbox)


def _finish_image(job: _Job, inp: SessionInput, cm: _CameraModel, render: ImageRender | None, render_s: float,
                  options: AnnotateOptions, obj_classes: dict, out_dir: Path, rec_path: Path, warned: set) -> dict:
    """Worker: filters after rendering, then writes the image's files and its record. Returns the record."""
    t0 = time.perf_counter()
    session = inp.session
    r = job.record
    drops = list(job.drops)
    obj_by_name = {o.name: o for o in session.objects}
    image_drop = job.image_drop
    src = None
    if image_drop is None:
        src, why = image_problem(session.root / r.path)  # issue 21: verified reader (truncated JPEG/PNG)
        if src is None:
            image_drop = f"image file unreadable: {why}"
        elif (src.shape[1], src.shape[0]) != cm.raw.size:
            image_drop = (f"image is {src.shape[1]}x{src.shape[0]}, the calibration says "
                          f"{cm.raw.width}x{cm.raw.height}")
    kept_inst: list[InstanceRender] = []
    depth_band = None  # (r0, float32 (n, W) mm): the rows [r0, r0 + n) of the depth image, zero elsewhere
    if image_drop is None and render is not None:
        by_name = {i.obj_name: i for i in render.instances}
        insts = [by_name[o.name] for o in session.objects if o.name in job.poses]
        if cm.distort_maps is not None:
            insts = [_warp_instance(i, cm) for i in insts]
            if render.depth_crops is not None:
                mx, my = cm.distort_maps
                depth_band = (0, cv2.remap(render.depth_mm, mx, my, cv2.INTER_NEAREST, borderValue=0))
        else:
            depth_band = render.depth_band()  # from the renderer's crops: no full-size array
        for inst in insts:
            n_vis = inst.visib_crop.count()
            if not inst.mask_crop.any():
                why = "projection outside the image"
            elif n_vis < options.min_px_visib:
                why = f"{n_vis} visible px < {options.min_px_visib}"
            else:
                kept_inst.append(inst)
                continue
            drops.append(_drop(session.name, r, why, inst.obj_name, job.t_mocap_s, job.scene_id, job.im_id))
    if image_drop is None and not kept_inst and not options.keep_empty:
        image_drop = "no instance left"
    if image_drop is not None:
        drops.append(_drop(session.name, r, image_drop, None, job.t_mocap_s, job.scene_id, job.im_id))
        rec = _record(job, session, cm, options, [], [], [], [], drops, kept=False,
                      time_s=render_s + time.perf_counter() - t0)
        _write_record(rec_path, rec)
        return rec

    sdir = bop.scene_dir(out_dir, options.split, job.scene_id)
    files = []
    # RGB
    ext = options.rgb_format
    if ext == "auto":
        ext = "jpg" if Path(r.path).suffix.lower() in (".jpg", ".jpeg") else "png"
    rgb_rel = bop.rgb_name(job.im_id, ext)
    if cm.undistort_maps is not None:
        mx, my = cm.undistort_maps
        img = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        data = bop.encode_image(img, ext, options.jpeg_quality)
    elif Path(r.path).suffix.lower().lstrip(".").replace("jpeg", "jpg") == ext:
        data = (session.root / r.path).read_bytes()
    else:
        data = bop.encode_image(src, ext, options.jpeg_quality)
    bop.write_if_changed(sdir / rgb_rel, data)
    files.append(rgb_rel)
    # Depth
    depth_valid = None
    mode = options.depth
    if mode == "real" and depth_band is None and kept_inst:
        if "no-depth" not in warned:
            warned.add("no-depth")
            log.warning("the renderer gave no depth; writing mock depth instead")
        mode = "mock"
    if mode != "none":
        H, W = cm.out.height, cm.out.width
        if mode == "mock" or depth_band is None:
            union = np.zeros((H, W), bool)
            for inst in kept_inst:
                v = inst.visib_crop
                union[v.y:v.y + v.data.shape[0], v.x:v.x + v.data.shape[1]] |= v.data
            r0, dmm = 0, np.where(union, options.mock_depth_mm, 0.0)
        else:
            r0, dmm = depth_band
        d16, n_over = bop.depth_to_uint16(dmm, options.depth_scale)
        if n_over:
            log.warning("%s: %d depth px beyond %.0f mm cannot be stored with depth_scale %g; set to 0",
                        r.path, n_over, 65535 * options.depth_scale, options.depth_scale)
        depth_valid = MaskCrop(0, r0, d16 > 0, H, W)
        drel = bop.depth_name(job.im_id)
        bop.write_if_changed(sdir / drel, bop.encode_depth(d16, r0, H))
        files.append(drel)
    # Masks, gt, gt_info, COCO
    gts, infos, anns = [], [], []
    for gt_id, inst in enumerate(kept_inst):
        for visib in (False, True):
            rel = bop.mask_name(job.im_id, gt_id, visib)
            bop.write_if_changed(sdir / rel, bop.encode_mask(inst.visib_crop if visib else inst.mask_crop))
            files.append(rel)
        gts.append(bop.scene_gt_entry(inst.T_cam_obj, inst.obj_id))
        info = gt_info_entry(inst, depth_valid)
        infos.append(info)
        ann = coco.annotation_info(0, job.im_id, inst.obj_id, inst.visib_crop, inst.mask_crop, info["visib_fract"])
        if ann is not None:
            ann["bop_gt_id"] = gt_id
        anns.append(ann)
    rec = _record(job, session, cm, options, gts, infos, anns, files, drops, kept=True,
                  time_s=render_s + time.perf_counter() - t0, instances=[i.obj_name for i in kept_inst])
    _write_record(rec_path, rec)
    return rec


def _record(job: _Job, session: Session, cm: _CameraModel, options: AnnotateOptions, gts, infos, anns, files,
            drops, *, kept: bool, time_s: float, instances=()) -> dict:
    r = job.record
    dist = cm.raw.dist if options.image_model == "raw" else None
    return {"version": RECORD_VERSION, "scene_id": job.scene_id, "im_id": job.im_id, "session": session.name,
            "camera": r.camera, "image": r.path, "t_cam_s": r.t_cam_s, "t_mocap_s": job.t_mocap_s,
            "kept": kept, "width": cm.out.width, "height": cm.out.height,
            "scene_camera": bop.scene_camera_entry(cm.out.K, cm.T_cam_mocap, options.depth_scale, dist),
            "gt": gts, "gt_info": infos, "coco": anns, "instances": list(instances), "files": files,
            "drops": drops, "annotation_time_s": round(float(time_s), 6)}


def _write_record(path: Path, rec: dict) -> None:
    write_json(path, rec, indent=None)


def _write_scenes(out_dir: Path, options: AnnotateOptions, records: list[dict], obj_classes: dict) -> list[int]:
    by_scene: dict[int, list[dict]] = {}
    for rec in records:
        if rec["kept"]:
            by_scene.setdefault(rec["scene_id"], []).append(rec)
    cats = coco.categories(obj_classes, options.dataset_name)
    scene_docs = []
    for sid in sorted(by_scene):
        recs = sorted(by_scene[sid], key=lambda x: x["im_id"])
        sdir = bop.scene_dir(out_dir, options.split, sid)
        cam = {rec["im_id"]: rec["scene_camera"] for rec in recs}
        gt = {rec["im_id"]: rec["gt"] for rec in recs}
        info = {rec["im_id"]: rec["gt_info"] for rec in recs}
        src = {rec["im_id"]: {"camera": rec["camera"], "image": rec["image"], "session": rec["session"],
                              "t_cam_s": rec["t_cam_s"], "t_mocap_s": rec["t_mocap_s"]} for rec in recs}
        images, anns = [], []
        for rec in recs:
            rgb = next(f for f in rec["files"] if f.startswith("rgb/"))
            images.append(coco.image_info(rec["im_id"], rgb, rec["width"], rec["height"]))
            for a in rec["coco"]:
                if a is None:
                    continue
                b = dict(a)
                b["id"] = len(anns) + 1
                anns.append(b)
        doc = coco.coco_document(f"{options.dataset_name}_{options.split}_{sid:06d}", cats, images, anns)
        for name, content in (("scene_camera.json", cam), ("scene_gt.json", gt), ("scene_gt_info.json", info),
                              ("scene_source.json", src)):
            bop.write_text_if_changed(sdir / name, bop.dumps_bop_json(content))
        bop.write_text_if_changed(sdir / "scene_gt_coco.json", dumps_json(doc, indent=None))
        scene_docs.append((sid, f"{options.split}/{sid:06d}", doc))
    merged = coco.merge_scenes(scene_docs, f"{options.dataset_name}_{options.split}", cats)
    bop.write_text_if_changed(out_dir / f"coco_{options.split}.json", dumps_json(merged, indent=None))
    return sorted(by_scene)


def session_inputs(session_dirs: Sequence[str | Path], calibrations: Sequence[str | Path] | None = None
                   ) -> list[SessionInput]:
    """Load sessions and their calibrations: one calibration for all, one per session (in order), or, when
    none is given, ``calibration.json`` beside each ``session.toml``."""
    from ..calibration import read_calibration
    from ..session_rules import require_valid_session

    sessions = [require_valid_session(s, "annotate") for s in session_dirs]  # issue 21: check rules
    if calibrations and len(calibrations) not in (1, len(sessions)):
        raise InputError(f"--calibration given {len(calibrations)} times for {len(sessions)} sessions "
                         "(give it once, or once per session)")
    out = []
    for i, s in enumerate(sessions):
        path = Path(calibrations[i if len(calibrations) > 1 else 0]) if calibrations else s.root / "calibration.json"
        out.append(SessionInput(session=s, calibration=read_calibration(path), calibration_path=str(path)))
    return out


def annotation_objects(inputs: Sequence[SessionInput]) -> list[tuple[str, int, Mesh]]:
    """Every object instance of ``inputs`` once, as ``(name, obj_id, Mesh)`` (meshes read once per file), for
    building a renderer. An instance name with different obj_ids in two sessions is an InputError."""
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
            objects.append((o.name, o.obj_id, meshes[key]))
    return objects
