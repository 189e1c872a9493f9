"""Render many images, in this process or split over N worker processes (each with its own bpy).

``render_jobs`` (and :class:`WorkerPoolBackend`, its ``RenderBackend`` for ``annotate``) yields ``(key,
ImageRender)`` in job order whatever the number of workers; the results are identical to ``workers = 1``
because every pixel is sampled at its centre (see ``render.py``). Jobs are dealt round-robin (job i to worker
i mod N) and each worker streams its results back through a pipe, so memory stays bounded (a reader thread per
worker takes up to ``READ_AHEAD`` results ahead of the consumer; beyond that a worker blocks).

Each worker is pinned to its own share of this process's CPUs (``worker_cpu_sets``) before it imports bpy:
Blender's TBB pool sizes itself from the affinity mask, and unpinned workers each keep idle pool threads
spinning (``sched_yield``) against the other workers' renders (benchmarks/annotate_throughput.py measures
the effect). Workers send the :class:`~multilog_bpy.dataset.types.ImageRender` itself, pickled: its crops
only (``Renderer.render_packed``; a naive full-frame render is sent ``ImageRender.compact()``).

Workers are started with the 'spawn' method and need a Python that can ``import bpy`` (pip bpy). Inside a
Blender binary (``blender -b -P``), ``sys.executable`` is Blender's bundled Python without ``bpy`` as a
module: there ``workers`` must be 1 (InputError otherwise).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue
import shutil
import sys
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterable, Iterator, Sequence

from ..dataset.types import ImageRender, RenderJob, RenderObject
from ..errors import InputError, MultilogError

log = logging.getLogger(__name__)

BACKEND_NAME = "blender-cycles"
"""The fingerprint name of the Cycles renderer, in this process or in workers (the same pixels)."""


def default_threads(workers: int) -> int:
    """Cycles threads per worker: the cores shared evenly (at least 1)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


MAX_DEFAULT_WORKERS = 8
"""The default number of render processes is capped here (each holds a bpy session, ~0.4 GB)."""


def default_render_workers() -> int:
    """One render process per CPU of this process (at most ``MAX_DEFAULT_WORKERS``); 1 inside a Blender
    binary, whose Python cannot start workers that import bpy."""
    if _inside_blender_binary():
        return 1
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(MAX_DEFAULT_WORKERS, n))


def worker_cpu_sets(workers: int) -> list:
    """This process's CPUs dealt into ``workers`` disjoint sets (contiguous runs); with fewer CPUs than
    workers, one CPU each, dealt round robin; ``None`` per worker where the affinity is unknown."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return [None] * workers
    if len(cpus) < workers:  # more workers than CPUs: one CPU each, round robin
        return [{cpus[w % len(cpus)]} for w in range(workers)]
    per, extra = divmod(len(cpus), workers)
    sets, i = [], 0
    for w in range(workers):
        n = per + (1 if w < extra else 0)
        sets.append(set(cpus[i:i + n]))
        i += n
    return sets


@dataclass(frozen=True)
class WorkerMessage:
    """What a render worker sends through its pipe: ``kind`` 'ok' (``key`` and ``render``), 'error' (a
    MultilogError's text in ``detail``), 'crash' (a traceback in ``detail``); 'eof' marks a closed pipe."""

    kind: str
    key: object = None
    render: ImageRender | None = None
    detail: str = ""


def _worker_main(conn, objects, jobs, renderer_kwargs, method="regions", cpus=None) -> None:  # pragma: no cover
    if cpus:
        # before bpy is imported: TBB sizes its thread pool from the affinity mask, so a worker pinned to its
        # share of the cores has no idle pool threads spinning (sched_yield) against the other workers
        try:
            os.sched_setaffinity(0, cpus)
        except (AttributeError, OSError):
            pass
    from .render import Renderer

    try:
        with Renderer(objects, **renderer_kwargs) as renderer:
            for job in jobs:
                if method == "regions":  # crops straight from the rendered regions
                    result = renderer.render_packed(job.camera, job.T_cam_obj)
                else:
                    result = renderer.render_naive(job.camera, job.T_cam_obj).compact()
                conn.send(WorkerMessage("ok", job.key, result))
    except MultilogError as exc:
        conn.send(WorkerMessage("error", detail=str(exc)))
    except BaseException:  # report, then die
        import traceback

        conn.send(WorkerMessage("crash", detail=traceback.format_exc()))
    finally:
        conn.close()


@contextmanager
def _child_sys_path():
    """Spawned children inherit ``sys.path``; importing bpy put Blender's ``scripts/modules`` on it, where a
    pure-Python ``bpy`` package would shadow the real module in the child. Hide those entries while the
    children start."""
    import bpy

    roots = [os.path.abspath(bpy.utils.resource_path(k)) + os.sep for k in ("LOCAL", "USER", "SYSTEM")
             if bpy.utils.resource_path(k)]
    saved = list(sys.path)
    sys.path[:] = [p for p in saved if not any(os.path.abspath(p).startswith(r) for r in roots)]
    try:
        yield
    finally:
        sys.path[:] = saved


def _inside_blender_binary() -> bool:
    """Whether this is the ``blender`` binary's Python, without importing bpy (pip bpy stays unloaded,
    so that the QA before rendering may fork): the binary has bpy loaded before any script runs."""
    bpy = sys.modules.get("bpy")
    return bpy is not None and not getattr(bpy.app, "module", False)


READ_AHEAD = 4
"""Results each worker may have finished ahead of the consumer (bounded memory: one image's crops each)."""


def _drain(conn, q: "queue.Queue", stop: threading.Event) -> None:
    """Receive a worker's messages into ``q`` until it closes its end (then an 'eof' message) or ``stop``."""
    while not stop.is_set():
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            msg = WorkerMessage("eof")
        while not stop.is_set():
            try:
                q.put(msg, timeout=0.1)
                break
            except queue.Full:
                continue
        if msg.kind in ("eof", "error", "crash"):
            return


def render_jobs(objects: Sequence, jobs: Iterable[RenderJob], *, workers: int = 1, threads: int | None = None,
                depth: bool = True, margin_px: int = 2, progress: bool = True,
                renderer=None, method: str = "regions") -> Iterator[tuple[object, ImageRender]]:
    """Render ``jobs`` and yield ``(job.key, ImageRender)`` in job order.

    Args:
        objects: the RenderObjects that can appear.
        jobs: the images.
        workers: processes; 1 renders in this process (with ``renderer`` when given, else a new Renderer).
        threads: Cycles threads per process (default: cores / workers).
        depth, margin_px: passed to Renderer.
        progress: tqdm bar on stderr.
        renderer: an existing Renderer to reuse (workers = 1 only).
        method: 'regions' (``Renderer.render``) or 'naive' (``Renderer.render_naive``, the full-frame
            baseline of the benchmark).
    """
    if method not in ("regions", "naive"):
        raise InputError(f"render_jobs: method must be 'regions' or 'naive', got {method!r}")
    from tqdm import tqdm

    jobs = list(jobs)
    if not jobs:
        return
    workers = max(1, min(int(workers), len(jobs)))
    threads = default_threads(workers) if threads is None else int(threads)
    kwargs = dict(depth=depth, margin_px=margin_px, threads=threads)
    if workers > 1 and renderer is not None:
        raise InputError("render_jobs: an existing renderer can only be used with workers = 1")
    if workers > 1 and _inside_blender_binary():
        raise InputError("--workers > 1 needs the pip bpy module (python scripts/render_annotations.py ...); "
                         "inside a Blender binary use --workers 1")
    bar = tqdm(total=len(jobs), desc="render", unit="img", disable=not progress, leave=False)
    try:
        results = _render_here(objects, jobs, kwargs, renderer, method) if workers == 1 else \
            _render_in_workers(objects, jobs, workers, kwargs, method)
        for item in results:
            yield item
            bar.update(1)
    finally:
        bar.close()


def _render_here(objects, jobs: list, kwargs: dict, renderer, method: str):
    from .render import Renderer

    own = renderer is None
    r = Renderer(objects, **kwargs) if own else renderer
    try:
        fn = r.render if method == "regions" else r.render_naive
        for job in jobs:
            yield job.key, fn(job.camera, job.T_cam_obj)
    finally:
        if own:
            r.close()


def _start_workers(ctx, objects, jobs: list, workers: int, kwargs: dict, method: str, work_dirs: list,
                   conns: list, procs: list) -> None:
    """Start the worker processes (job i to worker i mod N), appending their pipes and processes (so that
    a failed start leaves the started ones to clean up)."""
    cpu_sets = worker_cpu_sets(workers)
    with _child_sys_path():
        for w in range(workers):
            parent, child = ctx.Pipe(duplex=False)
            p = ctx.Process(target=_worker_main,
                            args=(child, list(objects), jobs[w::workers], dict(kwargs, work_dir=work_dirs[w]),
                                  method, cpu_sets[w]),
                            name=f"multilog-render-{w}", daemon=True)
            p.start()
            child.close()
            conns.append(parent)
            procs.append(p)


def _result(msg: WorkerMessage, w: int, proc) -> tuple[object, ImageRender]:
    """``(key, ImageRender)`` of a worker's message; its errors raised here."""
    if msg.kind == "eof":
        proc.join(timeout=5)
        raise MultilogError(f"render worker {w} died (exit code {proc.exitcode})")
    if msg.kind == "error":
        raise MultilogError(msg.detail)
    if msg.kind == "crash":
        raise RuntimeError(f"render worker {w} crashed:\n{msg.detail}")
    return msg.key, msg.render


def _render_in_workers(objects, jobs: list, workers: int, kwargs: dict, method: str):
    ctx = mp.get_context("spawn")
    shm = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
    work_dirs = [tempfile.mkdtemp(prefix="multilog_render_", dir=shm) for _ in range(workers)]
    conns, procs, readers = [], [], []
    finished = False
    stop = threading.Event()
    queues = [queue.Queue(maxsize=READ_AHEAD) for _ in range(workers)]
    try:
        _start_workers(ctx, objects, jobs, workers, kwargs, method, work_dirs, conns, procs)
        # One reader thread per worker drains its pipe into a small queue: a worker never waits for the
        # consumer to reach its turn in job order (a message does not fit a pipe's buffer), so the workers
        # do not run in lock step with the slower of them.
        for w, (c, q) in enumerate(zip(conns, queues, strict=True)):
            t = threading.Thread(target=_drain, args=(c, q, stop), name=f"multilog-render-reader-{w}", daemon=True)
            t.start()
            readers.append(t)
        for i in range(len(jobs)):
            w = i % workers
            yield _result(queues[w].get(), w, procs[w])
        finished = True
    finally:
        stop.set()
        for p in procs:  # all consumed: the workers are exiting; else they are stopped now
            p.join(timeout=5 if finished else 0)
            if p.is_alive():
                p.terminate()
                p.join()
        for t in readers:  # their pipes are closed at the other end: they return
            t.join(timeout=5)
        for c in conns:
            c.close()
        for d in work_dirs:  # the workers' pass folders (a terminated worker cannot remove its own)
            shutil.rmtree(d, ignore_errors=True)


class WorkerPoolBackend:
    """The :class:`~multilog_bpy.dataset.types.RenderBackend` of :func:`render_jobs` over ``workers``
    processes (the same pixels as one in-process Renderer)."""

    name = BACKEND_NAME
    accepts_distorted = True

    def __init__(self, objects: Sequence[RenderObject], *, workers: int, depth: bool = True):
        self.objects = list(objects)
        self.workers = int(workers)
        self.depth = bool(depth)

    def render_many(self, jobs: Iterable[RenderJob]) -> Iterator[tuple[object, ImageRender]]:
        return render_jobs(self.objects, jobs, workers=self.workers, depth=self.depth, progress=False)

    def close(self) -> None:
        return None
