"""Truth masks, hand masks and occlusion tests for *distorted* cameras, on the core z-buffer.

The rasteriser itself is :mod:`multilog_bpy.raster` (vertices through the full camera model, triangles
filled at pixel centres, 1/z-interpolated depth); this module adds the several-object id buffer and IoU.
Under distortion it is accurate to a small fraction of a pixel when triangle edges are short on screen (the
procedural models keep edges <= 100 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..mesh import Mesh
from ..raster import NEAR_MM, depth_image


@dataclass(frozen=True, eq=False)
class RasterResult:
    """Rasterised objects.

    Attributes:
        ids: (H, W) int32, index of the front-most object per pixel, -1 = background.
        depth_mm: (H, W) float32 camera z of the front-most surface (inf = background).
        masks: per object (H, W) bool amodal silhouette (clipped to the image), in input order.
    """

    ids: np.ndarray
    depth_mm: np.ndarray
    masks: tuple


def rasterize_depth(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, *, cull: bool = True) -> np.ndarray:
    """(H, W) float64 depth (mm, inf where empty) of one mesh at ``T_cam_obj`` (model -> OpenCV camera)."""
    return depth_image(camera, mesh, T_cam_obj, near_mm=NEAR_MM, cull=cull)


def rasterize_scene(camera: Camera, meshes: list[Mesh], T_cam_objs: list[np.ndarray], *,
                    cull: bool = True) -> RasterResult:
    """Rasterise several meshes (``T_cam_objs[i]``: model -> OpenCV camera, mm) with a shared z-buffer."""
    H, W = camera.height, camera.width
    zbuf = np.full((H, W), np.inf)
    ids = np.full((H, W), -1, np.int32)
    masks = []
    for i, (m, T) in enumerate(zip(meshes, T_cam_objs, strict=True)):
        d = rasterize_depth(camera, m, T, cull=cull)
        hit = np.isfinite(d)
        masks.append(hit)
        if hit.any():
            ys, xs = np.nonzero(hit)
            closer = d[ys, xs] < zbuf[ys, xs]
            ys, xs = ys[closer], xs[closer]
            zbuf[ys, xs] = d[ys, xs]
            ids[ys, xs] = i
    return RasterResult(ids=ids, depth_mm=zbuf.astype(np.float32), masks=tuple(masks))
