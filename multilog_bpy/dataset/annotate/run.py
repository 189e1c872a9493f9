"""``annotate()``: plan, resume, render on the calling thread, write on a bounded thread pool, assemble."""

from __future__ import annotations

import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from tqdm import tqdm

from ...errors import InputError, MultilogError
from ...fileio import read_json
from .. import bop, outdir
from ..types import RenderBackend, RenderJob
from .assembly import assemble, write_cameras
from .occluding import find_occluders
from .options import AnnotateOptions, AnnotateResult, Progress, ProgressFn, SessionInput
from .planning import ImageJob, collect_models, plan_session
from .resume import claim_folder, dataset_fingerprint, record_complete, record_path
from .writing import ImageTask, WriteContext, check_render, finish_image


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


class _Progress:
    """The tqdm bar (``options.progress``) and the caller's callback, fed together."""

    def __init__(self, total: int, show_bar: bool, callback: ProgressFn | None):
        self.total, self.done, self.callback = total, 0, callback
        self.bar = tqdm(total=total, desc="annotate", unit="img", disable=not show_bar)
        self._report()

    def advance(self, n: int = 1) -> None:
        if n:
            self.done += n
            self.bar.update(n)
            self._report()

    def _report(self) -> None:
        if self.callback is not None:
            self.callback(Progress(self.done, self.total))

    def close(self) -> None:
        self.bar.close()


def _check_inputs(inputs: Sequence[SessionInput]) -> None:
    if not inputs:
        raise InputError("no session to annotate")
    names = [i.session.name for i in inputs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"session name(s) given twice: {', '.join(dup)}")


def _plan(inputs, options, meshes, direct_raw: bool):
    """All sessions' image jobs (sorted by scene and image id), camera models by (session, camera) and the
    drops before rendering."""
    jobs, cam_models, pre_drops = [], {}, []
    next_scene = 1
    for s_idx, inp in enumerate(inputs):
        plan = plan_session(s_idx, inp, next_scene, options, meshes, direct_raw)
        next_scene += plan.n_scenes
        jobs.extend(plan.jobs)
        cam_models.update({(s_idx, k): v for k, v in plan.models.items()})
        pre_drops.extend(plan.drops)
    jobs.sort(key=lambda j: (j.scene_id, j.sensor or "", j.im_id))
    return jobs, cam_models, pre_drops


def _render_and_write(pending: list, inputs, cam_models: dict, renderer: RenderBackend, ctx: WriteContext,
                      progress: _Progress) -> None:
    """Render the pending images in order (the backend's lazy stream, on this thread) and hand each to
    the writer pool; returns when every image is written."""
    options = ctx.options
    to_render = [(i, job) for i, (job, _) in enumerate(pending) if job.image_drop is None and job.poses]
    stream = iter(renderer.render_many(
        RenderJob(key=i, camera=cam_models[(job.session_idx, job.record.camera)].render.with_(name=job.record.camera),
                  T_cam_obj=dict(job.poses), t_mocap_s=job.t_mocap_s) for i, job in to_render))
    writer = _Writer(options.workers, options.max_pending)
    try:
        t_prev = time.perf_counter()
        for i, (job, rec_path) in enumerate(pending):
            cm = cam_models[(job.session_idx, job.record.camera)]
            render = None
            if job.image_drop is None and job.poses:
                key, render = next(stream)
                if key != i:
                    raise MultilogError(f"the renderer returned image {key} where {i} was due")
                check_render(render, cm.render, job)
            t_now = time.perf_counter()
            task = ImageTask(job, inputs[job.session_idx], cm, render, t_now - t_prev, rec_path)
            t_prev = t_now
            writer.submit(finish_image, task, ctx)
            progress.advance(len(writer.collect(block=False)))
        progress.advance(len(writer.collect(block=True)))
    except BaseException:
        writer.close(cancel=True)
        if hasattr(stream, "close"):
            stream.close()
        raise
    writer.close(cancel=False)


def annotate(inputs: Sequence[SessionInput], out_dir: str | Path, renderer: RenderBackend,
             options: AnnotateOptions | None = None, *, overwrite: bool = False,
             progress: ProgressFn | None = None) -> AnnotateResult:
    """Annotate ``inputs`` (one or several sessions: the paper's scenarios) into ``out_dir``.

    Args:
        inputs: SessionInput per session, in the order their scenes are numbered.
        out_dir: the dataset folder (created; an unfinished run there is resumed).
        renderer: a :class:`~multilog_bpy.dataset.types.RenderBackend` (see the package docstring).
        options: AnnotateOptions (None: the defaults).
        overwrite: allow a folder made with other options/inputs (its records are discarded first).
        progress: called with a :class:`Progress` at the start and after each finished image.
    Returns:
        AnnotateResult. Raises InputError for bad input (missing meshes, conflicting obj_ids, a folder made
        differently without ``overwrite``).
    """
    options = options if options is not None else AnnotateOptions()
    plan = prepare_run(inputs, out_dir, renderer.name, bool(renderer.accepts_distorted), options, overwrite)
    out_dir, jobs, paths = plan.out_dir, plan.jobs, plan.paths
    pending: list[tuple[ImageJob, Path]] = [(job, paths[id(job)]) for job in jobs
                                            if not record_complete(paths[id(job)], out_dir, options.split)]
    bar = _Progress(len(jobs), options.progress, progress)
    bar.advance(len(jobs) - len(pending))
    try:
        _render_and_write(pending, inputs, plan.cam_models, renderer, plan.write_context(options), bar)
    finally:
        bar.close()
    records = [read_json(paths[id(job)]) for job in jobs]
    return assemble(out_dir, inputs, options, records, plan.pre_drops, plan.obj_classes,
                    rendered=len(pending), skipped=len(jobs) - len(pending))


@dataclass(frozen=True, eq=False)
class RunPlan:
    """What every engine starts from (:func:`prepare_run`): the claimed folder, the image jobs in dataset
    order, camera models by (session index, camera), the drops before rendering, obj_id -> class and
    ``id(job)`` -> its record path."""

    out_dir: Path
    jobs: list
    cam_models: dict
    pre_drops: list
    obj_classes: dict
    paths: dict

    def write_context(self, options: AnnotateOptions) -> WriteContext:
        return WriteContext(options, self.obj_classes, self.out_dir)


def prepare_run(inputs: Sequence[SessionInput], out_dir: str | Path, renderer_name: str, accepts_distorted: bool,
                options: AnnotateOptions, overwrite: bool) -> RunPlan:
    """Check the inputs, claim the folder (fingerprint), write the models and camera files, plan the images."""
    out_dir = Path(out_dir)
    _check_inputs(inputs)
    outdir.prepare_dataset_dir(out_dir, overwrite=overwrite)  # refuse a foreign folder, drop orphan temporaries
    meshes, obj_classes = collect_models(inputs)
    claim_folder(out_dir, dataset_fingerprint(inputs, options, renderer_name, meshes), options, overwrite)
    bop.write_models(out_dir, meshes, tmp_dir=out_dir / ".multilog")
    jobs, cam_models, pre_drops = _plan(inputs, options, meshes, accepts_distorted)
    qa = None
    if options.qa:                      # photos against poses, before rendering: the same for every engine
        from .qa_pass import start_qa

        qa = start_qa(inputs, jobs, options)
        if options.qa_drop:             # its drops change the poses the occluders are found with
            qa.finish()
            qa = None
    try:                                # else its forked camera passes run while the occluders are found
        write_cameras(out_dir, cam_models, inputs, options)
        paths = {id(job): record_path(out_dir, job.scene_id, job.im_id, job.sensor) for job in jobs}
        if options.occluders == "detect" and not all(record_complete(paths[id(j)], out_dir, options.split)
                                                     for j in jobs):
            find_occluders(jobs, inputs, cam_models, meshes)  # issue 15: from every image, also when resuming
    except BaseException:
        if qa is not None:
            qa.cancel()
        raise
    if qa is not None:
        qa.finish()
    return RunPlan(out_dir, jobs, cam_models, pre_drops, obj_classes, paths)
