"""A mesh's occluding contour as 3D points: the part of a silhouette's outline that the mesh itself draws.

For a camera centre ``c`` (model frame), a mesh edge lies on the occluding contour when its two faces lie on
the same side of the plane through ``c`` and the edge (one faces the camera, the other turns away; a test
that needs no consistent winding), or when it has only one face (an open border). Points sampled along those
edges, moved into a camera with the pose and projected with the camera's distortion, land exactly on the
silhouette's outline: unlike the pixels of a rasterised silhouette, they move smoothly with the pose,
which is what a Gauss-Newton fit of the camera needs.

Contour edges hidden behind the mesh itself or another object are not on the outline of the frame's union
silhouette; :func:`visible_on_outline` keeps the points that are (within a pixel), given that silhouette.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import GeometryError
from ..mesh import Mesh
from ..transforms import invert_T, transform_points
from ..tuning.objective import fill_enclosed_holes
from ..tuning.silhouette import rasterize_triangles
from .edges import pixel_of


@dataclass(frozen=True, eq=False)
class ContourMesh:
    """A mesh's unique edges with the vertices opposite them (model frame, mm).

    Attributes:
        vertices_mm: (V, 3) float64, welded vertices.
        edges: (E, 2) int64, vertex indices of each edge.
        opposite: (E, 2) int64, the third vertex of the edge's first and second face (-1: no second face,
            an open border). Edges of more than two faces keep their first two.
    """

    vertices_mm: np.ndarray
    edges: np.ndarray
    opposite: np.ndarray

    @classmethod
    def from_mesh(cls, mesh: Mesh, weld_mm: float = 1e-3) -> "ContourMesh":
        """Weld vertices closer than ``weld_mm`` (meshes that repeat vertices per face), then pair faces
        across their shared edges. Degenerate faces are ignored."""
        v = np.asarray(mesh.vertices_mm, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        if not len(f):
            raise GeometryError("mesh has no triangles; a contour needs faces")
        uniq, inverse = np.unique(np.round(v / weld_mm), axis=0, return_inverse=True)
        vw = np.zeros((len(uniq), 3))
        np.add.at(vw, inverse.reshape(-1), v)
        vw /= np.bincount(inverse.reshape(-1), minlength=len(uniq))[:, None]
        f = inverse.reshape(-1)[f]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        opp = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
        e = np.sort(e, axis=1)
        key = e[:, 0] * len(vw) + e[:, 1]
        order = np.argsort(key, kind="stable")
        key, e, opp = key[order], e[order], opp[order]
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        counts = np.diff(np.r_[starts, len(key)])
        second = np.where(counts >= 2, opp[np.minimum(starts + 1, len(opp) - 1)], -1)
        return cls(vw, e[starts], np.stack([opp[starts], second], 1))

    @property
    def n_edges(self) -> int:
        return int(len(self.edges))

    def contour_edges(self, T_cam_obj: np.ndarray, z_near_mm: float = 1.0) -> np.ndarray:
        """Indices ``(K,) int64`` of the occluding-contour edges seen from the camera at ``T_cam_obj``
        (model -> OpenCV camera, mm), both ends at least ``z_near_mm`` in front of it."""
        c = invert_T(np.asarray(T_cam_obj, dtype=np.float64))[:3, 3]
        v = self.vertices_mm
        a, b = v[self.edges[:, 0]] - c, v[self.edges[:, 1]] - c
        n = np.cross(a, b)
        o1 = v[self.opposite[:, 0]] - c
        s1 = np.einsum("ij,ij->i", n, o1)
        border = self.opposite[:, 1] < 0
        o2 = v[np.where(border, self.opposite[:, 0], self.opposite[:, 1])] - c
        s2 = np.einsum("ij,ij->i", n, o2)
        on = border | (s1 * s2 > 0)
        z = transform_points(T_cam_obj, v)[:, 2]
        on &= (z[self.edges[:, 0]] >= z_near_mm) & (z[self.edges[:, 1]] >= z_near_mm)
        return np.flatnonzero(on)

    def sample(self, edge_idx: np.ndarray, edge_len_px: np.ndarray, step_px: float = 1.5
               ) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(M, 3)`` mm (model frame) spaced about ``step_px`` along each edge of ``edge_idx``
        whose image length is ``edge_len_px (K,)`` (at least one point per edge, at segment centres), and
        the edge each came from ``(M,) int64``."""
        idx = np.asarray(edge_idx, dtype=np.int64)
        k = np.maximum(np.ceil(np.nan_to_num(np.asarray(edge_len_px, float), nan=0.0,
                                              posinf=1e4) / step_px), 1).astype(np.int64)
        k = np.minimum(k, 10000)
        rep = np.repeat(np.arange(len(idx)), k)
        start = np.cumsum(k) - k
        t = (np.arange(len(rep)) - start[rep] + 0.5) / k[rep]
        a = self.vertices_mm[self.edges[idx[rep], 0]]
        b = self.vertices_mm[self.edges[idx[rep], 1]]
        return a + t[:, None] * (b - a), idx[rep]


def outline_band(silhouette: np.ndarray, width_px: int = 1) -> np.ndarray:
    """``(H, W) bool``: pixels within ``width_px`` (chessboard) of the outline of ``silhouette (H, W) bool``
    (inside or outside)."""
    m = np.asarray(silhouette, dtype=np.uint8)
    k = np.ones((2 * width_px + 1, 2 * width_px + 1), np.uint8)
    return cv2.dilate(m, k).astype(bool) & ~cv2.erode(m, k, borderType=cv2.BORDER_REPLICATE).astype(bool)


def visible_on_outline(uv_px: np.ndarray, band: np.ndarray) -> np.ndarray:
    """``(M,) bool``: which projected points ``uv_px (M, 2)`` fall on ``band`` (:func:`outline_band` of the
    frame's union silhouette), i.e. draw a visible part of the outline."""
    x, y, ok = pixel_of(uv_px, band.shape)
    out = np.zeros(len(x), dtype=bool)
    out[ok] = band[y[ok], x[ok]]
    return out


OUTLINE_SUPERSAMPLE = 4
"""The union of the image's silhouettes is rasterised this much finer (per instance, in its box) to tell
which contour points lie on its outline."""
OUTLINE_TOL_PX = 0.5
"""A contour point is on the outline when it lies at most this far (px) inside the union of the image's
silhouettes. Contours of parts another part overhangs by a pixel (a crate's walls under its rim, its ribs)
are not outline: within the 1 px band of a pixel-resolution silhouette they were scored and pulled the fit
(on the demo every frame of one crate in one camera was flagged 2.2 px off)."""


class FineSilhouettes:
    """The image's silhouettes rasterised ``supersample`` (default OUTLINE_SUPERSAMPLE) times finer, each
    object once over its own box (clipped to the box of ``shape (h, w)``), on first use; :meth:`union`
    pastes them into a region.

    ``tris``: name -> projected triangles ``(M, 3, 2)`` px; ``boxes``: name -> their
    :func:`~multilog_bpy.tuning.silhouette.triangles_bbox` (None: not in view); ``fill_holes``: each
    silhouette with its enclosed holes filled (hand masks: an annotator outlines, the holes are no outline)."""

    def __init__(self, tris: dict, boxes: dict, shape: tuple[int, int], fill_holes: bool = False,
                 supersample: int = OUTLINE_SUPERSAMPLE):
        self.tris, self.boxes, self.shape = tris, boxes, shape
        self.fill_holes = bool(fill_holes)
        self.supersample = int(supersample)
        if self.supersample not in _NEAR_OUTLINE:
            raise ValueError(f"FineSilhouettes: supersample {supersample} (one of {sorted(_NEAR_OUTLINE)})")
        self._fine: dict = {}

    def _of(self, name: str):
        if name not in self._fine:
            S, bb = self.supersample, self.boxes[name]
            r = None
            if bb is not None:
                x0, y0 = max(bb[0] - 1, 0), max(bb[1] - 1, 0)
                x1, y1 = min(bb[2] + 1, self.shape[1]), min(bb[3] + 1, self.shape[0])
                if x0 < x1 and y0 < y1:
                    reg = (S * x0, S * y0, S * x1, S * y1)
                    fine = rasterize_triangles((self.tris[name] + 0.5) * S - 0.5, reg)
                    if self.fill_holes and fine.any():
                        fine = fill_enclosed_holes(fine)
                    r = (reg, fine)
            self._fine[name] = r
        return self._fine[name]

    def coarse(self, name: str) -> np.ndarray:
        """``(h, w) bool``: the object's silhouette at image resolution, one fine sample per pixel (the
        fine pixel whose centre lies 1/(2 supersample) px before the pixel's centre)."""
        out = np.zeros(self.shape, bool)
        got = self.coarse_box(name)
        if got is not None:
            (x0, y0, x1, y1), r = got
            out[y0:y1, x0:x1] = r
        return out

    def coarse_box(self, name: str) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """:meth:`coarse` inside the box it can be set in: ``((x0, y0, x1, y1), (y1 - y0, x1 - x0) bool)``
        (image pixels; None: the object is not in view); :meth:`coarse` is 0 outside that box."""
        S = self.supersample
        got = self._of(name)
        if got is None:
            return None
        (a0, b0, a1, b1), r = got
        return (a0 // S, b0 // S, a1 // S, b1 // S), r[S // 2 - 1::S, S // 2 - 1::S]

    def union(self, region: tuple[int, int, int, int]) -> np.ndarray:
        """``(y1 - y0, x1 - x0) bool`` of the fine ``region (x0, y0, x1, y1)`` (fine pixels)."""
        X0, Y0, X1, Y1 = region
        out = np.zeros((Y1 - Y0, X1 - X0), bool)
        S = self.supersample
        for name, bb in self.boxes.items():
            if bb is None or S * bb[0] >= X1 or S * bb[2] <= X0 or S * bb[1] >= Y1 or S * bb[3] <= Y0:
                continue
            got = self._of(name)
            if got is None:
                continue
            (a0, b0, a1, b1), r = got
            ix0, iy0, ix1, iy1 = max(a0, X0), max(b0, Y0), min(a1, X1), min(b1, Y1)
            if ix0 < ix1 and iy0 < iy1:
                out[iy0 - Y0:iy1 - Y0, ix0 - X0:ix1 - X0] |= r[iy0 - b0:iy1 - b0, ix0 - a0:ix1 - a0]
        return out

    def inside(self, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``(K,) bool``: whether each fine pixel ``(cols[k], rows[k])`` lies in the union of the image's
        silhouettes (what :meth:`union` pastes), read from each object's fine silhouette at those pixels
        only."""
        X, Y = np.asarray(cols, np.int64), np.asarray(rows, np.int64)
        out = np.zeros(len(X), bool)
        if not len(X):
            return out
        S = self.supersample
        lo_x, hi_x, lo_y, hi_y = int(X.min()), int(X.max()), int(Y.min()), int(Y.max())
        for name, bb in self.boxes.items():
            if bb is None or S * bb[0] > hi_x or S * bb[2] <= lo_x or S * bb[1] > hi_y or S * bb[3] <= lo_y:
                continue
            got = self._of(name)
            if got is None:
                continue
            (a0, b0, a1, b1), r = got
            m = (X >= a0) & (X < a1) & (Y >= b0) & (Y < b1)
            out[m] |= r[Y[m] - b0, X[m] - a0]
        return out


def _near_outline(supersample: int) -> np.ndarray:
    """The fine pixels ``(dx, dy)`` within OUTLINE_TOL_PX * ``supersample`` of a pixel by OpenCV's 5x5
    chamfer distance (``DIST_MASK_5``: steps of 1, 1.4 and 2.1969): a pixel's distance transform inside the
    union is at most that exactly when one of them lies outside it (``on_outline``; pixels beyond the image
    count as inside, as OpenCV's border does). At 4 times finer 13 pixels (the 3x3 block and 2 steps along
    the axes), at 2 times 5 (itself and its 4 neighbours)."""
    r = int(np.ceil(OUTLINE_TOL_PX * supersample)) + 1
    img = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    img[r, r] = 0
    d = cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_5)
    dy, dx = np.nonzero(d <= OUTLINE_TOL_PX * supersample)
    order = np.lexsort((dx, dy, d[dy, dx]))
    return np.stack([dx[order] - r, dy[order] - r], 1).astype(np.int64)


_NEAR_OUTLINE = {s: _near_outline(s) for s in (1, 2, 4)}
NEAR_OUTLINE = _NEAR_OUTLINE[OUTLINE_SUPERSAMPLE]
"""The fine pixels ``on_outline`` reads per point at OUTLINE_SUPERSAMPLE (:func:`_near_outline`)."""


def on_outline(uv_px: np.ndarray, fine: FineSilhouettes) -> np.ndarray:
    """``(M,) bool``: which contour points ``uv_px (M, 2)`` (px, in the box of ``fine``) lie within
    OUTLINE_TOL_PX of the outline of the union of the image's silhouettes: that union, ``fine.supersample``
    times finer, over the points' box, and each point's 5x5 chamfer distance inside it (points outside it
    lie on the outline within the rasterisation), read as whether one of its NEAR_OUTLINE fine pixels in
    that box lies outside the union: the distance transform's answer without computing it over the box."""
    if not len(uv_px):
        return np.zeros(0, bool)
    S = fine.supersample
    g = 2
    h, w = fine.shape
    x0 = max(int(np.floor(uv_px[:, 0].min())) - g, 0)
    y0 = max(int(np.floor(uv_px[:, 1].min())) - g, 0)
    x1 = min(int(np.ceil(uv_px[:, 0].max())) + g + 1, w)
    y1 = min(int(np.ceil(uv_px[:, 1].max())) + g + 1, h)
    q = np.floor((uv_px + 0.5) * S - 0.5 + 0.5).astype(np.int64)
    q[:, 0] = np.clip(q[:, 0], S * x0, S * x1 - 1)
    q[:, 1] = np.clip(q[:, 1], S * y0, S * y1 - 1)
    p = q[:, None, :] + _NEAR_OUTLINE[S][None, :, :]          # (M, 13, 2) fine pixels at 4x
    valid = (p[..., 0] >= S * x0) & (p[..., 0] < S * x1) & (p[..., 1] >= S * y0) & (p[..., 1] < S * y1)
    outside = np.zeros(valid.shape, bool)
    outside[valid] = ~fine.inside(p[..., 0][valid], p[..., 1][valid])
    return outside.any(1)
