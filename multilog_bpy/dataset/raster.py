"""Instance masks and depth as :class:`ImageRender`, on the core z-buffer (:mod:`multilog_bpy.raster`; no bpy).

It stands in for the Blender renderer where Blender is not wanted (tests, quick previews, the
``--renderer numpy`` option): every triangle whose vertices are all in front of the near plane is filled
at the pixel centres it covers (integer coordinates, OpenCV convention), depth interpolated exactly
(1/z is affine in the image of a plane under a pinhole). Amodal masks are rendered over each object's own
window of an enlarged canvas (``canvas_factor`` x the image, centred on it, as bop_toolkit's
``calc_gt_info.py``), so ``px_count_all`` and ``bbox_obj`` are truncation-free.

Limits: pinhole cameras only (the amodal canvas reaches far outside the image, where a distortion model
means nothing); triangles crossing the near plane are skipped (logged), which is only an issue for objects
touching the camera.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..camera import Camera
from ..mesh import Mesh
from ..raster import fill, project_faces, select_faces, to_camera
from .gt_info import inclusive_bbox_from_mask
from .types import ImageRender, InstanceRender

log = logging.getLogger(__name__)

EDGE_TOL = 1e-9
"""Pixel centres this far (in barycentric weight) outside a triangle still count as inside."""


@dataclass(frozen=True, eq=False)
class RasterObject:
    """A mesh to rasterise: instance name, BOP obj_id, mesh (model frame, mm)."""

    name: str
    obj_id: int
    mesh: Mesh


def rasterize(camera: Camera, objects: dict[str, RasterObject], T_cam_obj_by_instance: dict[str, np.ndarray],
              *, canvas_factor: int = 3, near_mm: float = 1.0, with_depth: bool = True) -> ImageRender:
    """Render instance masks and planar depth with a z-buffer.

    Args:
        camera: the output image's camera; must be pinhole (``camera.is_pinhole``).
        objects: instance name -> RasterObject.
        T_cam_obj_by_instance: instance name -> (4, 4) float64 mm, model -> OpenCV camera frame. Only these
            instances are rendered, in sorted name order.
        canvas_factor: odd size factor of the amodal canvas (3 as bop_toolkit).
        near_mm: near plane; triangles with a vertex closer are skipped.
        with_depth: fill ``depth_mm`` (else None).
    Returns:
        ImageRender with one InstanceRender per instance (also those that project outside the image: their
        masks are then empty).
    """
    if not camera.is_pinhole:
        raise ValueError(f"camera {camera.name!r}: the rasteriser needs a pinhole camera")
    W, H = camera.width, camera.height
    pad = (canvas_factor - 1) // 2
    cx0, cy0, cw, ch = -pad * W, -pad * H, canvas_factor * W, canvas_factor * H
    names = sorted(T_cam_obj_by_instance)
    image_depths, results = [], []
    for name in names:
        obj = objects[name]
        T = np.asarray(T_cam_obj_by_instance[name], dtype=np.float64)
        v = to_camera(obj.mesh, T)
        faces = select_faces(camera, v, obj.mesh.faces, near_mm=near_mm, cull=False)
        if len(faces) < len(obj.mesh.faces):
            log.debug("%s: %d triangle(s) cross the near plane (%.1f mm) and are skipped", name,
                      len(obj.mesh.faces) - len(faces), near_mm)
        mask_canvas = None
        if len(faces):
            uv, inv_z = project_faces(camera, v, faces)
            used = np.unique(faces)
            wx0 = max(int(np.ceil(uv[used, 0].min())), cx0)
            wx1 = min(int(np.floor(uv[used, 0].max())), cx0 + cw - 1)
            wy0 = max(int(np.ceil(uv[used, 1].min())), cy0)
            wy1 = min(int(np.floor(uv[used, 1].max())), cy0 + ch - 1)
            if wx0 <= wx1 and wy0 <= wy1:
                zwin = np.full((wy1 - wy0 + 1, wx1 - wx0 + 1), np.inf)
                fill(uv, inv_z, faces, zwin, origin=(wx0, wy0), edge_tol=EDGE_TOL)
                mask_canvas = (np.isfinite(zwin), wx0, wy0, zwin)
        depth_img = np.full((H, W), np.inf)
        if mask_canvas is None:
            px_all, bbox = 0, (-1, -1, -1, -1)
        else:
            m, wx0, wy0, zwin = mask_canvas
            px_all = int(m.sum())
            bbox = inclusive_bbox_from_mask(m, (wx0, wy0))
            ix0, ix1 = max(wx0, 0), min(wx0 + m.shape[1], W)
            iy0, iy1 = max(wy0, 0), min(wy0 + m.shape[0], H)
            if ix0 < ix1 and iy0 < iy1:
                depth_img[iy0:iy1, ix0:ix1] = zwin[iy0 - wy0:iy1 - wy0, ix0 - wx0:ix1 - wx0]
        image_depths.append(depth_img)
        results.append((name, obj, T, px_all, bbox))
    if image_depths:
        stack = np.stack(image_depths)
        zbuf = stack.min(axis=0)
        front_idx = np.where(np.isfinite(zbuf), stack.argmin(axis=0), -1)
    else:
        zbuf = np.full((H, W), np.inf)
        front_idx = np.full((H, W), -1)
    instances = []
    for i, (name, obj, T, px_all, bbox) in enumerate(results):
        mask = np.isfinite(image_depths[i])
        instances.append(InstanceRender(obj_name=name, obj_id=obj.obj_id, T_cam_obj=T, mask=mask,
                                        mask_visib=mask & (front_idx == i), px_count_all=px_all,
                                        bbox_obj=bbox))
    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32) if with_depth else None
    return ImageRender(camera=camera.name, width=W, height=H, depth_mm=depth, instances=tuple(instances))


class RasterRenderFn:
    """A ``render_fn(camera_name, T_cam_obj_by_instance, image_model) -> ImageRender`` for
    :func:`multilog_bpy.dataset.annotate.annotate`, backed by :func:`rasterize`."""

    renderer_name = "numpy-raster"

    def __init__(self, objects: dict[str, RasterObject], **kwargs: Any):
        self.objects = objects
        self.kwargs = kwargs

    def __call__(self, camera_name: str, T_cam_obj_by_instance: dict, image_model: Camera) -> ImageRender:
        return rasterize(image_model.with_(name=camera_name), self.objects, T_cam_obj_by_instance, **self.kwargs)


def make_render_fn(objects: dict[str, RasterObject], **kwargs: Any) -> RasterRenderFn:
    """The :class:`RasterRenderFn` of ``objects`` (``kwargs`` go to :func:`rasterize`)."""
    return RasterRenderFn(objects, **kwargs)
