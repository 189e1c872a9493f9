"""The core's one z-buffer triangle rasteriser (numpy only, no bpy).

Steps, each usable alone: :func:`to_camera` (model -> OpenCV camera frame), :func:`select_faces` (near
plane, distortion fold-back, back faces), :func:`project_faces` (vertices through the full camera model,
``Camera.project``: OpenCV distortion included) and :func:`fill` (z-buffer the projected triangles into a
depth image or a window of a larger canvas). :func:`depth_image` chains them for one mesh over the image.

Triangles are filled at the pixel centres (integer coordinates, OpenCV convention) inside their projected
straight-edged outline: exact for a pinhole, accurate to a small fraction of a pixel under distortion when
triangle edges are short on screen. Depth is the camera z, interpolated as 1/z over the projected triangle
(exact for a pinhole, where 1/z is affine in the image of a plane).

Users: :mod:`multilog_bpy.synth.raster` (truth and hand masks, distorted cameras) and
:mod:`multilog_bpy.dataset.raster` (``ImageRender`` on an enlarged amodal canvas, ``--renderer numpy``).
"""

from __future__ import annotations

import functools

import numpy as np

from .camera import Camera
from .geometry.distortion import fold_back_radius
from .mesh import Mesh
from .transforms import transform_points

NEAR_MM = 50.0
"""Default near plane (mm): triangles with a vertex at or behind it are skipped."""


def to_camera(mesh: Mesh, T_cam_obj: np.ndarray) -> np.ndarray:
    """``(N, 3) float64`` vertices of ``mesh`` in the camera frame (mm); ``T_cam_obj (4, 4)``: model -> camera."""
    return transform_points(T_cam_obj, mesh.vertices_mm)


def monotonic_radius(camera: Camera, r_max: float = 5.0) -> float:
    """Largest undistorted radius (normalised, x/z) up to which the radial distortion keeps increasing
    (:func:`multilog_bpy.geometry.distortion.fold_back_radius`); beyond it, points fold back into the image.
    Remembered per distortion (a camera's triangles are filled object after object)."""
    return _fold_back(tuple(float(c) for c in camera.dist), float(r_max))


@functools.lru_cache(maxsize=64)
def _fold_back(dist: tuple, r_max: float) -> float:
    return fold_back_radius(np.array(dist), r_max)


def select_faces(camera: Camera, v_cam_mm: np.ndarray, faces: np.ndarray, *, near_mm: float = NEAR_MM,
                 cull: bool = True) -> np.ndarray:
    """The rows of ``faces (F, 3) int`` worth filling: all three vertices beyond ``near_mm`` (camera z), for a
    distorted camera inside :func:`monotonic_radius`, and with ``cull`` facing the camera (counter-clockwise
    seen from outside, i.e. the outward normal points at the camera)."""
    return faces[selected_rows(camera, v_cam_mm, faces, near_mm=near_mm, cull=cull)]


def selected_rows(camera: Camera, v_cam_mm: np.ndarray, faces: np.ndarray, *, near_mm: float = NEAR_MM,
                  cull: bool = True) -> np.ndarray:
    """The indices (int64) of the rows :func:`select_faces` keeps, in order."""
    v = v_cam_mm
    rows = np.nonzero(np.all(v[faces][:, :, 2] > near_mm, axis=1))[0]
    if not camera.is_pinhole and len(rows):
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.hypot(v[:, 0], v[:, 1]) / v[:, 2]
        rows = rows[np.all(r[faces[rows]] < monotonic_radius(camera), axis=1)]
    if cull and len(rows):
        t = v[faces[rows]]
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        rows = rows[np.einsum("ij,ij->i", n, t[:, 0]) < 0]
    return rows


def project_faces(camera: Camera, v_cam_mm: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project the vertices used by ``faces`` (all in front of the camera).

    Returns ``uv_px (N, 2) float64`` (NaN for unused vertices) and ``inv_z (N,) float64`` (1 / camera z in
    1/mm, 0 for unused vertices), both indexed like ``v_cam_mm``.
    """
    v = v_cam_mm
    used = np.unique(faces)
    uv = np.full((len(v), 2), np.nan)
    inv_z = np.zeros(len(v))
    if used.size:
        uv[used], _ = camera.project(v[used])
        inv_z[used] = 1.0 / v[used, 2]
    return uv, inv_z


def _weights(a, b, c, area, px, py, tol: float):
    """Barycentric weights of vertices a, b, c (``(..., 2)`` px, signed doubled ``area``) at pixel centres
    ``(px, py)`` (broadcast), and whether each centre is inside (all weights >= ``tol``)."""
    ax, ay, bx, by, cx, cy = a[..., 0], a[..., 1], b[..., 0], b[..., 1], c[..., 0], c[..., 1]
    w0 = ((bx - px) * (cy - py) - (by - py) * (cx - px)) / area
    w1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / area
    w2 = 1.0 - w0 - w1
    return w0, w1, w2, (w0 >= tol) & (w1 >= tol) & (w2 >= tol)


def fill(uv: np.ndarray, inv_z: np.ndarray, faces: np.ndarray, zbuf: np.ndarray, *, origin: tuple = (0, 0),
         edge_tol: float = 0.0, chunk: int = 1 << 21, big_px: int = 256, face_ids: np.ndarray | None = None,
         face_index: np.ndarray | None = None) -> None:
    """Z-buffer triangles into ``zbuf`` in place (keeps the minimum camera z, mm).

    Args:
        uv: (N, 2) float64 pixel coordinates of the vertices; inv_z: (N,) float64 their 1 / z (1/mm).
        faces: (F, 3) int, indices into uv / inv_z.
        zbuf: (h, w) float64 covering pixels ``[x0, x0 + w) x [y0, y0 + h)`` with ``origin = (x0, y0)`` (the
            image itself by default; a window of an enlarged canvas may start at negative pixels).
        edge_tol: a pixel centre is inside when all barycentric weights are >= ``-edge_tol``.
        chunk: about how many (triangle, pixel of its box) pairs to evaluate at once (bounds memory).
        big_px: triangles whose pixel box is larger are filled one by one (one broadcast each, no sort);
            the smaller ones all together. Both paths compute the same numbers; this only sets the speed.
        face_ids: optional (h, w) int array like ``zbuf``: where a triangle wins the z-test, it receives
            ``face_index[f]`` (the row of ``faces``, or ``face_index (F,)`` when given: e.g. the rows of the
            mesh's faces that ``select_faces`` kept).
    """
    h, w = zbuf.shape
    ox, oy = int(origin[0]), int(origin[1])
    tri = uv[faces]                                             # (F, 3, 2)
    lo = np.ceil(tri.min(axis=1))
    lo[:, 0] = np.maximum(lo[:, 0], ox)
    lo[:, 1] = np.maximum(lo[:, 1], oy)
    lo = lo.astype(np.int64)
    hi = np.floor(tri.max(axis=1)).astype(np.int64)
    hi[:, 0] = np.minimum(hi[:, 0], ox + w - 1)
    hi[:, 1] = np.minimum(hi[:, 1], oy + h - 1)
    bw, bh = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep = (bw > 0) & (bh > 0)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep &= np.abs(area) > 1e-12
    tol = -float(edge_tol)
    big = keep & (bw * bh > big_px)
    for f in np.nonzero(big)[0]:                                # large on screen: one broadcast each
        px = np.arange(lo[f, 0], hi[f, 0] + 1, dtype=np.float64)
        py = np.arange(lo[f, 1], hi[f, 1] + 1, dtype=np.float64)[:, None]
        w0, w1, w2, inside = _weights(a[f], b[f], c[f], area[f], px, py, tol)
        if not inside.any():
            continue
        i0, i1, i2 = faces[f]
        with np.errstate(divide="ignore", invalid="ignore"):
            d = 1.0 / (w0 * inv_z[i0] + w1 * inv_z[i1] + w2 * inv_z[i2])
        sub = zbuf[lo[f, 1] - oy:hi[f, 1] - oy + 1, lo[f, 0] - ox:hi[f, 0] - ox + 1]
        if face_ids is not None:
            win = face_ids[lo[f, 1] - oy:hi[f, 1] - oy + 1, lo[f, 0] - ox:hi[f, 0] - ox + 1]
            win[inside & (d < sub)] = f if face_index is None else face_index[f]
        np.minimum(sub, np.where(inside, d, np.inf), out=sub)
    ids = np.nonzero(keep & ~big)[0]                            # small: vectorised over (triangle, pixel)
    if not ids.size:
        return
    n_px = (bw * bh)[ids]
    bounds = np.concatenate([[0], np.cumsum(n_px)])
    starts = np.searchsorted(bounds, np.arange(0, bounds[-1], chunk), side="right") - 1
    cuts = list(starts) + [len(ids)]
    for s0, s1 in zip(cuts[:-1], cuts[1:], strict=True):
        if s1 <= s0:
            continue
        sel = ids[s0:s1]
        cnt = n_px[s0:s1]
        t = np.repeat(np.arange(len(sel)), cnt)
        local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        f = sel[t]
        xs = lo[f, 0] + local % bw[f]
        ys = lo[f, 1] + local // bw[f]
        w0, w1, w2, inside = _weights(a[f], b[f], c[f], area[f], xs.astype(np.float64), ys.astype(np.float64), tol)
        if not inside.any():
            continue
        fi = faces[f[inside]]
        d = 1.0 / (w0[inside] * inv_z[fi[:, 0]] + w1[inside] * inv_z[fi[:, 1]] + w2[inside] * inv_z[fi[:, 2]])
        xs, ys = xs[inside] - ox, ys[inside] - oy
        order = np.argsort(-d, kind="stable")                   # the nearest is written last and wins
        xs, ys, d = xs[order], ys[order], d[order]
        cur = zbuf[ys, xs]
        better = d < cur
        zbuf[ys[better], xs[better]] = d[better]
        if face_ids is not None:
            fw = f[inside][order][better]
            face_ids[ys[better], xs[better]] = fw if face_index is None else face_index[fw]


def face_image(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, *, near_mm: float = NEAR_MM,
               cull: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(depth (H, W) float64 mm, inf where empty; face (H, W) int32, the front-most triangle's row in
    ``mesh.faces``, -1 where empty)`` of one mesh at ``T_cam_obj`` (model -> camera)."""
    zbuf = np.full((camera.height, camera.width), np.inf)
    face = np.full((camera.height, camera.width), -1, np.int32)
    win = face_window(camera, mesh, T_cam_obj, near_mm=near_mm, cull=cull)
    if win is not None:
        x0, y0, d, f = win
        zbuf[y0:y0 + d.shape[0], x0:x0 + d.shape[1]] = d
        face[y0:y0 + d.shape[0], x0:x0 + d.shape[1]] = f
    return zbuf, face


def face_window(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, *, near_mm: float = NEAR_MM,
                cull: bool = True) -> tuple[int, int, np.ndarray, np.ndarray] | None:
    """:func:`face_image` on the window of the image that the projected triangles' box covers:
    ``(x0, y0, depth (h, w), face (h, w))``, or None when no triangle falls in the image."""
    v = to_camera(mesh, T_cam_obj)
    rows = selected_rows(camera, v, mesh.faces, near_mm=near_mm, cull=cull)
    if not len(rows):
        return None
    faces = mesh.faces[rows]
    uv, inv_z = project_faces(camera, v, faces)
    used = uv[np.unique(faces)]
    x0, y0 = (max(int(np.ceil(c)), 0) for c in used.min(axis=0))
    x1 = min(int(np.floor(used[:, 0].max())) + 1, camera.width)
    y1 = min(int(np.floor(used[:, 1].max())) + 1, camera.height)
    if x1 <= x0 or y1 <= y0:
        return None
    zbuf = np.full((y1 - y0, x1 - x0), np.inf)
    face = np.full((y1 - y0, x1 - x0), -1, np.int32)
    fill(uv, inv_z, faces, zbuf, origin=(x0, y0), face_ids=face, face_index=rows)
    return x0, y0, zbuf, face


def depth_image(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, *, near_mm: float = NEAR_MM,
                cull: bool = True, edge_tol: float = 0.0) -> np.ndarray:
    """``(H, W) float64`` camera z (mm, inf where empty) of one mesh at ``T_cam_obj`` (model -> camera)."""
    v = to_camera(mesh, T_cam_obj)
    zbuf = np.full((camera.height, camera.width), np.inf)
    faces = select_faces(camera, v, mesh.faces, near_mm=near_mm, cull=cull)
    if len(faces):
        uv, inv_z = project_faces(camera, v, faces)
        fill(uv, inv_z, faces, zbuf, edge_tol=edge_tol)
    return zbuf
