"""A small z-buffer rasteriser for *distorted* cameras (truth masks, hand masks, occlusion tests).

Vertices are projected through the full camera model (``Camera.project``, OpenCV distortion); each
triangle is filled at the pixel centres (integer coordinates, OpenCV convention) inside its projected
straight-edged outline. That is exact for the pinhole part and accurate to a small fraction of a pixel
under distortion when triangle edges are short on screen (the procedural models keep edges <= 100 mm).
Depth is the camera z interpolated as 1/z over the projected triangle (used only to order surfaces).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..mesh import Mesh

NEAR_MM = 50.0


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


def _fill(uv: np.ndarray, inv_z: np.ndarray, faces: np.ndarray, zbuf: np.ndarray, chunk: int = 1 << 21) -> None:
    """Z-buffer triangles ``faces`` (index into uv/inv_z) into ``zbuf`` (H, W) (minimum depth), vectorised
    over (triangle, pixel-of-its-box) pairs in chunks of about ``chunk`` pairs."""
    H, W = zbuf.shape
    tri = uv[faces]                                             # (F, 3, 2)
    lo = np.maximum(np.ceil(tri.min(axis=1)), 0).astype(np.int64)
    hi = np.floor(tri.max(axis=1)).astype(np.int64)
    hi[:, 0] = np.minimum(hi[:, 0], W - 1)
    hi[:, 1] = np.minimum(hi[:, 1], H - 1)
    bw, bh = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep = (bw > 0) & (bh > 0)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep &= np.abs(area) > 1e-12
    ids = np.nonzero(keep)[0]
    if not ids.size:
        return
    n_px = (bw * bh)[ids]
    bounds = np.concatenate([[0], np.cumsum(n_px)])
    starts = np.searchsorted(bounds, np.arange(0, bounds[-1], chunk), side="right") - 1
    cuts = list(starts) + [len(ids)]
    for s0, s1 in zip(cuts[:-1], cuts[1:]):
        if s1 <= s0:
            continue
        sel = ids[s0:s1]
        cnt = n_px[s0:s1]
        t = np.repeat(np.arange(len(sel)), cnt)
        local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        f = sel[t]
        xs = lo[f, 0] + local % bw[f]
        ys = lo[f, 1] + local // bw[f]
        px, py = xs.astype(np.float64), ys.astype(np.float64)
        ax, ay, bx, by, cx, cy = a[f, 0], a[f, 1], b[f, 0], b[f, 1], c[f, 0], c[f, 1]
        w0 = ((bx - px) * (cy - py) - (by - py) * (cx - px)) / area[f]
        w1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / area[f]
        w2 = 1.0 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        if not inside.any():
            continue
        fi = faces[f[inside]]
        d = 1.0 / (w0[inside] * inv_z[fi[:, 0]] + w1[inside] * inv_z[fi[:, 1]] + w2[inside] * inv_z[fi[:, 2]])
        xs, ys = xs[inside], ys[inside]
        order = np.argsort(-d, kind="stable")                   # the nearest is written last and wins
        xs, ys, d = xs[order], ys[order], d[order]
        cur = zbuf[ys, xs]
        better = d < cur
        zbuf[ys[better], xs[better]] = d[better]


def monotonic_radius(camera: Camera, r_max: float = 5.0) -> float:
    """Largest undistorted radius (normalised, x/z) up to which the radial distortion ``r (1 + k1 r^2 +
    k2 r^4 + k3 r^6) / (1 + k4 r^2 + ...)`` keeps increasing; beyond it, points fold back into the image."""
    d = np.zeros(8)
    d[:min(8, camera.dist.size)] = camera.dist[:8]
    k1, k2, _, _, k3, k4, k5, k6 = d
    r = np.linspace(0.0, r_max, 20001)
    r2 = r * r
    rd = r * (1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3) / (1 + k4 * r2 + k5 * r2 ** 2 + k6 * r2 ** 3)
    bad = np.nonzero(np.diff(rd) <= 0)[0]
    return float(r[bad[0]]) if bad.size else float("inf")


def rasterize_depth(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, *, cull: bool = True) -> np.ndarray:
    """(H, W) float64 depth (mm, inf where empty) of one mesh at ``T_cam_obj`` (model -> OpenCV camera)."""
    T = np.asarray(T_cam_obj, dtype=np.float64)
    v = mesh.vertices_mm @ T[:3, :3].T + T[:3, 3]
    zbuf = np.full((camera.height, camera.width), np.inf)
    faces = mesh.faces
    faces = faces[np.all(v[faces][:, :, 2] > NEAR_MM, axis=1)]
    if not camera.is_pinhole and len(faces):
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.hypot(v[:, 0], v[:, 1]) / v[:, 2]
        r_lim = monotonic_radius(camera)
        faces = faces[np.all(r[faces] < r_lim, axis=1)]
    if cull and len(faces):
        t = v[faces]
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        faces = faces[np.einsum("ij,ij->i", n, t[:, 0]) < 0]
    if not len(faces):
        return zbuf
    used = np.unique(faces)
    uv = np.full((len(v), 2), np.nan)
    uv[used], _ = camera.project(v[used])
    inv_z = np.zeros(len(v))
    inv_z[used] = 1.0 / v[used, 2]
    _fill(uv, inv_z, faces, zbuf)
    return zbuf


def rasterize(camera: Camera, meshes: list[Mesh], T_cam_objs: list[np.ndarray], *, cull: bool = True) -> RasterResult:
    """Rasterise several meshes (``T_cam_objs[i]``: model -> OpenCV camera, mm) with a shared z-buffer."""
    H, W = camera.height, camera.width
    zbuf = np.full((H, W), np.inf)
    ids = np.full((H, W), -1, np.int32)
    masks = []
    for i, (m, T) in enumerate(zip(meshes, T_cam_objs)):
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


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)
