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
from .rig import scaled_camera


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


@dataclass(frozen=True, eq=False)
class OutlineOffsets:
    """Where image points lie against an object's exact silhouette (:func:`outline_offsets`).

    Attributes:
        offset_px: (N,) float64, signed distance of each point to the silhouette's outline, px of the
            image: + outside the silhouette, - inside.
        outward: (N, 2) float64, the outline's outward unit normal there (image x right, y down).
    """

    offset_px: np.ndarray
    outward: np.ndarray


def outline_offsets(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, points_px: np.ndarray, *,
                    supersample: int = 8, box: tuple | None = None) -> OutlineOffsets:
    """Signed distances of ``points_px (N, 2)`` (OpenCV px) to the outline of the mesh's silhouette,
    rasterised ``supersample`` times finer (through the full camera model; the outline is then exact to
    about ``1 / (2 supersample)`` px), over ``box (x0, y0, x1, y1)`` px of the image (default: the
    silhouette's box grown by 8 px). The truth an edge detector or a renderer is checked against: a photo's
    edges of the object, or a renderer's, should lie at offset 0 (benchmarks/photo_floor.py)."""
    from scipy.ndimage import distance_transform_edt, map_coordinates

    S = int(supersample)
    pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    if box is None:
        ys, xs = np.nonzero(np.isfinite(rasterize_depth(camera, mesh, T_cam_obj)))
        if not len(xs):
            return OutlineOffsets(np.full(len(pts), np.nan), np.full((len(pts), 2), np.nan))
        box = (max(xs.min() - 8, 0), max(ys.min() - 8, 0), min(xs.max() + 9, camera.width),
               min(ys.max() + 9, camera.height))
    x0, y0, x1, y1 = (int(v) for v in box)
    K = scaled_camera(camera, S).K.copy()
    K[0, 2] -= S * x0
    K[1, 2] -= S * y0
    sub = camera.with_(K=K, width=S * (x1 - x0), height=S * (y1 - y0))
    inside = np.isfinite(rasterize_depth(sub, mesh, T_cam_obj))
    # centre-to-centre distances, less half a fine pixel: 0 on the outline between two fine pixels
    sdf = (np.where(inside, 0.5 - distance_transform_edt(inside), distance_transform_edt(~inside) - 0.5)) / S
    gy, gx = np.gradient(sdf)
    q = S * (pts - [x0, y0] + 0.5) - 0.5
    at = [q[:, 1], q[:, 0]]
    off = map_coordinates(sdf, at, order=1, mode="nearest")
    n = np.stack([map_coordinates(gx, at, order=1), map_coordinates(gy, at, order=1)], 1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    out = (q[:, 0] < 0) | (q[:, 1] < 0) | (q[:, 0] > sub.width - 1) | (q[:, 1] > sub.height - 1)
    off[out] = np.nan
    n[out] = np.nan
    return OutlineOffsets(off, n)
