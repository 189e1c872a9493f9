"""The Blender renderer as the :class:`~multilog_bpy.dataset.types.RenderBackend` of
:func:`multilog_bpy.dataset.annotate.annotate`.

``multilog annotate``, ``scripts/render_annotations.py`` (plain Python or ``blender -b -P``) and the add-on's
Render button all go through :func:`blender_backend`: one code path.
"""

from __future__ import annotations

from typing import Iterable, Iterator, Sequence

from ..dataset.types import ImageRender, RenderBackend, RenderJob, RenderObject
from .workers import BACKEND_NAME


class CyclesBackend:
    """One :class:`~multilog_bpy.blender.render.Renderer` in this process."""

    name = BACKEND_NAME
    accepts_distorted = True  # the Renderer renders raw (distorted) cameras itself

    def __init__(self, objects: Sequence[RenderObject], *, depth: bool = True, **renderer_kwargs):
        from .render import Renderer  # here, not at import: with render workers this process needs no bpy

        self.renderer = Renderer(objects, depth=depth, **renderer_kwargs)

    def render_many(self, jobs: Iterable[RenderJob]) -> Iterator[tuple[object, ImageRender]]:
        for job in jobs:
            yield job.key, self.renderer.render(job.camera, job.T_cam_obj)

    def close(self) -> None:
        self.renderer.close()


def blender_backend(objects: Sequence[RenderObject], *, depth: bool = True, render_workers: int = 1
                    ) -> RenderBackend:
    """The Cycles backend over ``objects`` (``dataset.annotate.annotation_objects``): in this process, or with
    ``render_workers`` > 1 in that many processes (``blender.workers.WorkerPoolBackend``, pip bpy only)."""
    if render_workers > 1:
        from .workers import WorkerPoolBackend

        return WorkerPoolBackend(objects, workers=render_workers, depth=depth)
    return CyclesBackend(objects, depth=depth)
