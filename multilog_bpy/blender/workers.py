"""Render many images, in this process or split over N worker processes (each with its own bpy).

``render_jobs`` yields ``(key, ImageRender)`` in job order whatever the number of workers; the results are
identical to ``workers = 1`` because every pixel is sampled at its centre (see ``render.py``). Jobs are
dealt round-robin (job i to worker i mod N) and each worker streams its results back through a pipe, so
memory stays bounded (a worker blocks when the consumer lags).

Workers are started with the 'spawn' method and need a Python that can ``import bpy`` (pip bpy). Inside a
Blender binary (``blender -b -P``), ``sys.executable`` is Blender's bundled Python without ``bpy`` as a
module: there ``workers`` must be 1 (InputError otherwise).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import sys
from contextlib import contextmanager
from typing import Iterable, Iterator, Sequence

import numpy as np

from ..dataset.types import ImageRender, InstanceRender
from ..errors import InputError, MultilogError
from .jobs import RenderJob  # noqa: F401  (re-exported)

log = logging.getLogger(__name__)


def default_threads(workers: int) -> int:
    """Cycles threads per worker: the cores shared evenly (at least 1)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _crop(a: np.ndarray) -> tuple:
    """(x, y, sub-array) of the bounding box of the non-zero entries of ``a`` (an empty crop when none)."""
    rows = np.flatnonzero(a.any(1))
    if rows.size == 0:
        return 0, 0, a[:0, :0].copy()
    cols = np.flatnonzero(a.any(0))
    return int(cols[0]), int(rows[0]), np.ascontiguousarray(a[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1])


def _uncrop(c: tuple, H: int, W: int, dtype) -> np.ndarray:
    x, y, sub = c
    out = np.zeros((H, W), dtype)
    out[y:y + sub.shape[0], x:x + sub.shape[1]] = sub
    return out


def _pack(r: ImageRender) -> tuple:
    """A compact picklable form of an ImageRender: masks and depth cropped to their non-zero boxes."""
    insts = [(i.obj_name, i.obj_id, i.T_cam_obj, _crop(i.mask), _crop(i.mask_visib), i.px_count_all,
              tuple(i.bbox_obj)) for i in r.instances]
    depth = None if r.depth_mm is None else _crop(r.depth_mm)
    return (r.camera, r.width, r.height, depth, insts)


def _unpack(p: tuple) -> ImageRender:
    camera, W, H, depth, insts = p
    return ImageRender(camera=camera, width=W, height=H,
                       depth_mm=None if depth is None else _uncrop(depth, H, W, np.float32),
                       instances=tuple(InstanceRender(obj_name=a, obj_id=b, T_cam_obj=T, mask=_uncrop(m, H, W, bool),
                                                      mask_visib=_uncrop(mv, H, W, bool), px_count_all=c,
                                                      bbox_obj=bb) for a, b, T, m, mv, c, bb in insts))


def _worker_main(conn, objects, jobs, renderer_kwargs, method="regions") -> None:  # pragma: no cover - child
    from .render import Renderer

    try:
        with Renderer(objects, **renderer_kwargs) as renderer:
            fn = renderer.render if method == "regions" else renderer.render_naive
            for job in jobs:
                conn.send(("ok", job.key, _pack(fn(job.camera, job.T_cam_obj))))
    except MultilogError as exc:
        conn.send(("error", type(exc).__name__, str(exc)))
    except BaseException as exc:  # report, then die
        import traceback

        conn.send(("crash", type(exc).__name__, traceback.format_exc()))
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
    import bpy

    return not getattr(bpy.app, "module", False)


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
    bar = tqdm(total=len(jobs), desc="render", unit="img", disable=not progress, leave=False)
    try:
        if workers == 1:
            from .render import Renderer

            own = renderer is None
            r = Renderer(objects, **kwargs) if own else renderer
            try:
                fn = r.render if method == "regions" else r.render_naive
                for job in jobs:
                    yield job.key, fn(job.camera, job.T_cam_obj)
                    bar.update(1)
            finally:
                if own:
                    r.close()
            return
        if renderer is not None:
            raise InputError("render_jobs: an existing renderer can only be used with workers = 1")
        if _inside_blender_binary():
            raise InputError("--workers > 1 needs the pip bpy module (python scripts/render_annotations.py ...); "
                             "inside a Blender binary use --workers 1")
        ctx = mp.get_context("spawn")
        conns, procs = [], []
        with _child_sys_path():
            for w in range(workers):
                parent, child = ctx.Pipe(duplex=False)
                p = ctx.Process(target=_worker_main, args=(child, list(objects), jobs[w::workers], kwargs, method),
                                name=f"multilog-render-{w}", daemon=True)
                p.start()
                child.close()
                conns.append(parent)
                procs.append(p)
        try:
            for i, job in enumerate(jobs):
                conn = conns[i % workers]
                try:
                    msg = conn.recv()
                except EOFError:
                    raise MultilogError(f"render worker {i % workers} died (exit code "
                                        f"{procs[i % workers].exitcode})") from None
                if msg[0] == "error":
                    raise MultilogError(msg[2])
                if msg[0] == "crash":
                    raise RuntimeError(f"render worker {i % workers} crashed:\n{msg[2]}")
                yield msg[1], _unpack(msg[2])
                bar.update(1)
        finally:
            for c in conns:
                c.close()
            for p in procs:
                p.join(timeout=5)
                if p.is_alive():
                    p.terminate()
                    p.join()
    finally:
        bar.close()
