"""The QA pass of ``annotate`` (issue 14): after planning, before rendering, every planned instance is
scored against its photo (:mod:`multilog_bpy.dataset.qa`) and, with ``qa_drop``, a flagged one is dropped
with its reasons. It reads poses and photos only, never a render: every engine (local, Ray) writes the same
scores, whichever renderer draws the masks."""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import re
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from ...errors import MultilogError
from ...evidence.background import build_background
from ...evidence.contours import ContourMesh
from ...imageio import read_camera_image
from ...mesh import read_ply
from ...transforms import transform_points
from ...tuning.silhouette import Projector, prepare_mesh
from ..qa import (
    TRUNCATE_PX,
    QAObject,
    QAOptions,
    box_corners,
    contour_points,
    cross_camera_clear,
    cross_camera_confirm,
    hull_mask,
    image_roi,
    pose_jumps,
    score_image,
)
from .options import AnnotateOptions, SessionInput
from .planning import ImageJob, drop_entry

log = logging.getLogger(__name__)

BACKGROUND_FRAMES = 60
"""At most this many frames (evenly spaced in time) build a camera's background model."""
MIN_DEPTH_MM = 300.0
"""The nearest a silhouette mesh is prepared for (``prepare_mesh``), whatever the planned poses say."""
COVER_MARGIN_PX = 12
"""Dilation of the planned silhouettes in the background's cover masks (room for calibration error)."""


def qa_options(options: AnnotateOptions) -> QAOptions:
    return QAOptions(misaligned_px=options.qa_misaligned_px, pose_jump_px=options.qa_pose_jump_px)


def _read(inp: SessionInput, job: ImageJob, camera) -> np.ndarray | None:
    """The job's photo (BGR uint8), None when it does not read or has another size (finish_image then
    drops the image with its reason)."""
    try:
        img = read_camera_image(inp.session.root / job.record.path, inp.session.camera(job.record.camera).bayer)
    except MultilogError:
        return None
    return img if img.shape[:2] == (camera.height, camera.width) else None


def _cover(contours: list, shape: tuple[int, int], origin: tuple[int, int]) -> np.ndarray:
    """Where the planned instances may be, in the box of ``shape`` whose top-left pixel is ``origin``: the
    convex hulls of their projected contours (``contours``: (M, 2) px each), dilated by COVER_MARGIN_PX."""
    out = np.zeros(shape, np.uint8)
    for uv in contours:
        hull_mask(uv - np.asarray(origin, np.float64), shape, out=out)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * COVER_MARGIN_PX + 1, 2 * COVER_MARGIN_PX + 1))
    return cv2.dilate(out, k).astype(bool)


def _camera_pass(inp: SessionInput, camera: str, jobs: list[ImageJob], qa: QAOptions, meshes: dict,
                 only: set | None = None) -> None:
    """Score every instance of ``jobs`` (one camera of one session, sorted by time) into ``job.qa``
    (``meshes``: a cache, mesh file -> (Mesh, ContourMesh), shared by the cameras; ``only``: the instances
    of these objects only, ``score_image``'s)."""
    session = inp.session
    cam = inp.calibration[camera].camera
    objects = {}
    for o in session.objects:
        key = str(Path(o.mesh).resolve())
        if key not in meshes:
            mesh = read_ply(o.mesh)
            meshes[key] = (mesh, ContourMesh.from_mesh(mesh))
        mesh = meshes[key][0]
        # subdivided for the distortion only as finely as the nearest this object comes to this camera needs
        radius = float(np.linalg.norm(mesh.vertices_mm, axis=1).max())
        z = [float(j.poses[o.name][2, 3]) for j in jobs if o.name in j.poses]
        near = max(min(z, default=np.inf) - radius, MIN_DEPTH_MM)
        objects[o.name] = QAObject(prepare_mesh(mesh, cam, min_depth_mm=min(near, 1e6)), meshes[key][1])
    readable = [j for j in jobs if j.image_drop is None]
    if not readable:
        return
    projector = Projector.for_camera(cam)
    shape = (cam.height, cam.width)
    # the background is only ever read inside the boxes the instances are scored in: build it there
    pad = int(qa.search_px) + int(TRUNCATE_PX) + 6 + COVER_MARGIN_PX
    edges_of = {id(j): {n: objects[n].contour.contour_edges(T) for n, T in j.poses.items()} for j in readable}
    contours_of = {id(j): [contour_points(objects[n].contour, projector, T, 4.0, edges_of[id(j)][n])[0]
                           for n, T in j.poses.items()] for j in readable}
    roi = image_roi([u for c in contours_of.values() for u in c], shape, pad)
    if roi is None:
        return
    x0, y0, x1, y1 = roi
    pick = np.unique(np.linspace(0, len(readable) - 1, min(BACKGROUND_FRAMES, len(readable))).round().astype(int))
    images: dict[int, np.ndarray] = {}
    bg_imgs, covers = [], []
    for i in pick:
        job = readable[int(i)]
        img = _read(inp, job, cam)
        if img is not None:
            images[id(job)] = img
            bg_imgs.append(img[y0:y1, x0:x1])
            covers.append(_cover(contours_of[id(job)], (y1 - y0, x1 - x0), (x0, y0)))
    if not bg_imgs:
        return
    # the background is read only under the instances' silhouettes and within the foreground's opening
    # (2 px) of them: inside the covers of every image of the camera, scored or in the model
    where = _cover([u for j in readable for u in contours_of[id(j)]], (y1 - y0, x1 - x0), (x0, y0))
    bg = build_background(bg_imgs, covers, where=where)
    del bg_imgs, covers
    for job in readable:
        if not job.poses:
            continue
        img = images.pop(id(job), None)
        if img is None:
            img = _read(inp, job, cam)
        if img is not None:
            job.qa = score_image(projector, objects, job.poses, img, bg, qa, background_origin=(x0, y0),
                                 contour_edges=edges_of[id(job)], only=only)
    corners = {o.name: box_corners(objects[o.name].contour.vertices_mm) for o in session.objects}
    for job, jumps in zip(readable, pose_jumps(cam, [j.poses for j in readable], corners, qa.pose_jump_px),
                          strict=True):
        for name, why in jumps.items():
            if name in job.qa:
                job.qa[name]["flags"].append("pose_jump")
                job.qa[name]["why"].append(why)


def _cross_camera(inputs, jobs: list[ImageJob], meshes: dict, misaligned_px: float) -> None:
    """:func:`~multilog_bpy.dataset.qa.cross_camera_clear` per body of each session: a cleared
    ``misaligned`` flag is removed and its reason kept in ``why``; then
    :func:`~multilog_bpy.dataset.qa.cross_camera_confirm`: an instance the other cameras confirm is flagged
    ``misaligned`` with its reason."""
    by_body: dict[tuple[int, str], list[dict]] = {}
    corners: dict = {}
    for job in jobs:
        if not job.qa:
            continue
        inp = inputs[job.session_idx]
        cal = inp.calibration[job.record.camera]
        T_mocap_cam = cal.T_mocap_cam
        n_flagged = sum(1 for e in job.qa.values() if "misaligned" in e["flags"])
        n_scored = sum(1 for e in job.qa.values() if e.get("pose_px") is not None)
        for name, e in job.qa.items():
            if e.get("pose_px") is None or name not in job.poses:
                continue
            obj = inp.session.object(name)
            key = str(Path(obj.mesh).resolve())
            if key not in corners:   # the meshes the camera passes read (``_camera_pass``)
                corners[key] = box_corners(meshes[key][1].vertices_mm)
            T = job.poses[name]
            by_body.setdefault((job.session_idx, name), []).append({
                "t": job.t_mocap_s, "camera": job.record.camera, "entry": e,
                "corners_mm": transform_points(T_mocap_cam @ T, corners[key]),
                "others_flagged": n_flagged - (1 if "misaligned" in e["flags"] else 0), "others_scored": n_scored - 1,
                "c_cam": transform_points(T, corners[key].mean(0, keepdims=True))[0],
                "R_cam_mocap": T_mocap_cam[:3, :3].T, "fx": float(cal.camera.fx), "fy": float(cal.camera.fy)})
    for group in by_body.values():
        cleared: dict[int, str] = {}
        for i, (x, why) in enumerate(zip(group, cross_camera_clear(group), strict=True)):
            if why is not None:
                e = x["entry"]
                k = e["flags"].index("misaligned")
                del e["flags"][k]
                del e["why"][k]
                e["why"].append(why)
                cleared[i] = why
        # the confirm rule wins over the clear: its one translation fitted to >= 4 other views within 1 px is
        # stronger evidence than two views that read < 0.5 px (cameras looking along the error see little);
        # a re-flagged instance keeps only the confirm's reason
        for i, (x, why) in enumerate(zip(group, cross_camera_confirm(group, misaligned_px), strict=True)):
            if why is not None:
                e = x["entry"]
                if i in cleared:
                    e["why"].remove(cleared[i])
                e["flags"].append("misaligned")
                e["why"].append(why)


def qa_processes(options: AnnotateOptions, passes: int) -> int:
    """How many processes the camera passes run in: ``options.qa_workers`` (0: one per CPU of this
    process, at most MAX_QA_WORKERS), never more than there are passes; 1 where bpy is loaded (Blender's
    thread pool does not survive a fork: a forked pass could wait for ever; ``annotate``'s command loads
    it only to render in this process, ``--render-workers 1``), the process is connected to Ray (its gRPC
    threads), runs other Python threads, or cannot fork. OpenCV's thread pool is shut for the fork
    (:func:`run_qa`)."""
    n = options.qa_workers
    if n == 0:
        try:
            n = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            n = os.cpu_count() or 1
        n = min(n, MAX_QA_WORKERS)
    if n > 1 and (_bpy_loaded() or "fork" not in mp.get_all_start_methods() or _ray_connected()
                  or threading.active_count() > 1):
        n = 1
    return max(1, min(n, passes))


def _bpy_loaded() -> bool:
    """This process has loaded Blender: a real ``bpy`` module, or Blender's library mapped (also when the
    module itself is hidden, as the test suite's tripwire hides it between bpy tests)."""
    if getattr(sys.modules.get("bpy"), "__file__", None) is not None:
        return True
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return False
    return any(re.search(r"/bpy/[^/\s]*\.so", line) for line in maps.splitlines())


MAX_QA_WORKERS = 8


def _ray_connected() -> bool:
    """This process is connected to Ray (its gRPC threads do not survive a fork)."""
    ray = sys.modules.get("ray")
    try:
        return bool(ray is not None and ray.is_initialized())
    except Exception:                   # a half-imported or stand-in module: do not fork
        return ray is not None


_FORKED: tuple | None = None
"""What a forked camera-pass worker reads: ``(inputs, by_cam, QAOptions, meshes)`` of the running
:func:`run_qa` (the mesh cache filled before the fork: the workers inherit it)."""


def _forked_pass(key: tuple[int, str]) -> list[dict]:
    """One camera's pass in a forked worker: the ``qa`` of its jobs, in order."""
    assert _FORKED is not None
    inputs, by_cam, qa, meshes = _FORKED
    cam_jobs = by_cam[key]
    _camera_pass(inputs[key[0]], key[1], cam_jobs, qa, meshes)
    return [j.qa for j in cam_jobs]


def _meshes_of(inputs, meshes: dict) -> None:
    """The (Mesh, ContourMesh) cache of ``_camera_pass`` for every object of ``inputs``, filled before the
    passes fork (the workers inherit it; ``_cross_camera`` reads it after)."""
    for inp in inputs:
        for o in inp.session.objects:
            key = str(Path(o.mesh).resolve())
            if key not in meshes:
                mesh = read_ply(o.mesh)
                meshes[key] = (mesh, ContourMesh.from_mesh(mesh))


def run_qa(inputs, jobs: list[ImageJob], options: AnnotateOptions) -> float:
    """Fill ``job.qa`` of every job; with
    ``options.qa_drop`` move each flagged instance from ``job.poses`` to ``job.drops`` (reason ``qa
    <flags>: <why>``). The camera passes run in :func:`qa_processes` forked processes (each pass reads
    only its own camera's photos and poses: the same scores as in one). Returns the CPU seconds it took,
    the workers' included. (:func:`start_qa` and :meth:`PendingQA.finish` in two steps.)"""
    return start_qa(inputs, jobs, options).finish()


class PendingQA:
    """The QA of :func:`start_qa`: its camera passes running in forked workers (or already done in this
    process); :meth:`finish` waits for them and does the rest."""

    def __init__(self, inputs, jobs: list[ImageJob], options: AnnotateOptions, by_cam: dict, meshes: dict,
                 n_proc: int, cpu_s: float, pool=None, results=None, r0=None):
        self.inputs, self.jobs, self.options, self.by_cam, self.meshes = inputs, jobs, options, by_cam, meshes
        self.n_proc, self.cpu_s, self._pool, self._results, self._r0 = n_proc, cpu_s, pool, results, r0

    def cancel(self) -> None:
        """Stop the workers without their results (the run failed elsewhere)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def finish(self) -> float:
        """Wait for the camera passes, then the cross-camera check and ``qa_drop``; logs and returns the QA's
        CPU seconds (this process's share of it and the workers')."""
        import resource  # Unix only, as fork

        c0, w0 = time.process_time(), time.perf_counter()
        waited = ""
        if self._pool is not None:
            try:
                for key, results in zip(sorted(self.by_cam), self._results, strict=True):
                    for job, result in zip(self.by_cam[key], results, strict=True):
                        job.qa = result
            finally:
                self._pool.shutdown(wait=True)
                self._pool = None
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            self.cpu_s += (r1.ru_utime - self._r0.ru_utime) + (r1.ru_stime - self._r0.ru_stime)
            waited = f"; {time.perf_counter() - w0:.1f} s waited for them at the end"
        inputs, jobs = self.inputs, self.jobs
        _cross_camera(inputs, jobs, self.meshes, self.options.qa_misaligned_px)
        if self.options.qa_drop:
            for job in jobs:
                for name in sorted(job.qa):
                    entry = job.qa[name]
                    if entry["flags"]:
                        del job.poses[name]
                        job.drops.append(drop_entry(inputs[job.session_idx].session.name, job.record,
                                                    f"qa {'+'.join(entry['flags'])}: {'; '.join(entry['why'])}",
                                                    name, job.t_mocap_s, job.scene_id, job.im_id))
                job.qa = {n: e for n, e in job.qa.items() if n in job.poses}
        cpu = self.cpu_s + time.process_time() - c0
        n = sum(len(j.qa) for j in jobs)
        log.info("QA: %d instances scored, %d flagged, %.1f s CPU (%d processes)%s", n,
                 sum(1 for j in jobs for e in j.qa.values() if e["flags"]), cpu, self.n_proc, waited)
        return cpu


def start_qa(inputs, jobs: list[ImageJob], options: AnnotateOptions) -> PendingQA:
    """:func:`run_qa` started: where the camera passes fork (:func:`qa_processes` > 1) this returns as soon
    as the workers run, and this process may do other work meanwhile (``annotate`` finds the occluders)
    while they score; :meth:`PendingQA.finish` collects them. Else the passes are done when it returns.
    Nothing but :meth:`~PendingQA.finish` may read ``job.qa`` or change the jobs in between."""
    global _FORKED
    c0 = time.process_time()
    qa = qa_options(options)
    by_cam: dict[tuple[int, str], list[ImageJob]] = {}
    for job in jobs:
        by_cam.setdefault((job.session_idx, job.record.camera), []).append(job)
    for cam_jobs in by_cam.values():
        cam_jobs.sort(key=lambda j: (j.t_mocap_s, j.record.path))  # t_cam_s is NaN for mocap_frame images
    keys = sorted(by_cam)
    meshes: dict = {}
    n_proc = qa_processes(options, len(keys))
    if n_proc <= 1:
        for key in keys:
            _camera_pass(inputs[key[0]], key[1], by_cam[key], qa, meshes)
        return PendingQA(inputs, jobs, options, by_cam, meshes, n_proc, time.process_time() - c0)
    import resource  # Unix only, as fork

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    _meshes_of(inputs, meshes)
    _FORKED = (inputs, by_cam, qa, meshes)
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(0)            # OpenCV's pool stopped: a forked child would wait on its copy
    try:
        pool = ProcessPoolExecutor(n_proc, mp_context=mp.get_context("fork"))
        try:
            # with fork every worker starts at the first submission (map submits them all): no fork after this
            results = pool.map(_forked_pass, keys)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    finally:
        _FORKED = None
        cv2.setNumThreads(cv_threads)
    return PendingQA(inputs, jobs, options, by_cam, meshes, n_proc, time.process_time() - c0, pool, results, r0)
