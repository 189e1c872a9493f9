"""The Blender renderer as the ``render_fn`` of :func:`multilog_bpy.dataset.annotate.annotate`.

``multilog annotate``, ``scripts/render_annotations.py`` (plain Python or ``blender -b -P``) and the add-on's
Render button all go through :func:`blender_render_fn`: one code path.
"""

from __future__ import annotations

from typing import Sequence

from .jobs import RenderJob
from .render import Renderer, RenderObject


def blender_render_fn(objects: Sequence[tuple], *, depth: bool = True, render_workers: int = 1):
    """A render_fn over ``objects`` (``(name, obj_id, Mesh)`` each; see ``dataset.annotate.annotation_objects``).

    ``render_workers`` > 1 renders in that many processes (``blender.workers.render_jobs``, pip bpy only),
    through the ``render_many`` batch hook. Returns ``(render_fn, close)``; ``close()`` releases the renderer.
    """
    robjs = [RenderObject(n, i, m) for n, i, m in objects]
    if render_workers > 1:
        from .workers import render_jobs

        def render_fn(camera_name, T_cam_obj_by_instance, image_model):
            raise RuntimeError("with several render workers, annotate() calls render_fn.render_many")

        def render_many(items):
            jobs = [RenderJob(key=k, camera=m.with_(name=c), T_cam_obj=p) for k, c, p, m in items]
            return render_jobs(robjs, jobs, workers=render_workers, depth=depth, progress=False)

        render_fn.render_many = render_many

        def close():
            return None
    else:
        renderer = Renderer(robjs, depth=depth)

        def render_fn(camera_name, T_cam_obj_by_instance, image_model):
            return renderer.render(image_model.with_(name=camera_name), T_cam_obj_by_instance)

        close = renderer.close
    render_fn.accepts_distorted = True  # the Renderer renders raw (distorted) cameras itself
    render_fn.renderer_name = "blender-cycles"
    return render_fn, close
