"""A fast CPU silhouette rasteriser: a mesh's projected triangles filled into a bool mask, with distortion.

Frames and units: vertices in mm in the model frame, ``T_cam_obj`` maps them into the OpenCV camera frame;
pixels follow OpenCV (integer coordinates at pixel centres). A pixel belongs to the silhouette when its
centre lies inside (or on the edge of) at least one projected triangle: the union of all triangles, so the
mesh needs neither a consistent winding nor to be closed.

How it works (all numpy, no per-triangle Python loop):

1. Vertices go into the camera frame; triangles crossing the near plane ``z = z_near_mm`` are clipped in 3D
   (a point behind the camera has no image), triangles wholly behind it are dropped.
2. Vertices are projected with the camera's distortion (:func:`project_clamped`: OpenCV's model, the same
   numbers as :meth:`Camera.project` inside the image, continued linearly beyond a radius where the
   polynomial is still monotonic, so that points far outside the field of view cannot fold back in).
   Long edges would be bent by the distortion: :func:`subdivide` splits triangles beforehand so that their
   straight image edges follow the curve (:func:`prepare_mesh` chooses the split from the pixel scale).
3. Each triangle is cut into one span per pixel row of the region it covers; spans are written into a
   difference array with ``np.bincount`` and integrated along the rows (OpenCV's ``integral`` of the flat
   array: each row sums to 0): a pixel is set when
   its count is positive. Triangles straddling the region border are clipped to it span by span, so
   only the requested region (e.g. a mask's bounding box) is ever touched.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from ..errors import GeometryError
from ..geometry.distortion import distort_normalised, fold_back_radius
from ..mesh import Mesh
from ..transforms import transform_points

log = logging.getLogger(__name__)

Z_NEAR_MM = 1.0
"""Near clipping plane (mm in front of the camera centre) for silhouettes."""

Rect = tuple[int, int, int, int]
"""A pixel region ``(x0, y0, x1, y1)``: columns x0 .. x1-1, rows y0 .. y1-1 (end exclusive)."""


# --- projection ------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Projector:
    """Vectorised OpenCV projection of camera-frame points for one camera, safe far outside the image.

    Attributes:
        camera: the camera.
        r_limit: normalised (undistorted) radius up to which the distortion polynomial is used as is;
            beyond it the distorted offset from the principal point grows linearly with the radius
            (continuous at the limit, monotonic). It is >= 1.25 x the radius of the image corners unless
            the polynomial turns back earlier (then 0.98 x where it turns).
    """

    camera: Camera
    r_limit: float

    @classmethod
    def for_camera(cls, camera: Camera) -> "Projector":
        return cls(camera=camera, r_limit=_radius_limit(camera))

    def project(self, points_cam_mm: np.ndarray) -> np.ndarray:
        """Pixels ``(N, 2) float64`` of camera-frame points ``(N, 3)`` mm, all with ``z > 0``."""
        return project_clamped(self.camera, points_cam_mm, self.r_limit)


def _radius_limit(camera: Camera) -> float:
    """See :class:`Projector`: the normalised radius where the clamped projection turns linear."""
    W, H = camera.width, camera.height
    border = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, H - 0.5],
                       [(W - 1) / 2, -0.5], [(W - 1) / 2, H - 0.5], [-0.5, (H - 1) / 2], [W - 0.5, (H - 1) / 2]])
    if camera.is_pinhole:
        n = (border - camera.K[:2, 2]) / np.array([camera.fx, camera.fy])
        return float(1.25 * np.linalg.norm(n, axis=1).max())
    if camera.dist.size > 8:
        return float("inf")  # thin prism / tilt: projected by OpenCV, without the clamp
    # Radius where r_d(r) = r * radial(r) stops increasing (radial only)
    r_mono = fold_back_radius(camera.dist, r_max=10.0)
    und = cv2.undistortPointsIter(border.reshape(-1, 1, 2), camera.K, camera.dist, None, None,
                                  (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)).reshape(-1, 2)
    r_img = float(np.linalg.norm(und, axis=1).max()) if np.all(np.isfinite(und)) else r_mono
    return float(min(1.25 * r_img, 0.98 * r_mono)) if np.isfinite(r_mono) else 1.25 * r_img


def project_clamped(camera: Camera, points_cam_mm: np.ndarray, r_limit: float) -> np.ndarray:
    """Project camera-frame points ``(N, 3)`` mm (``z > 0``) to pixels ``(N, 2)`` float64.

    Inside ``r_limit`` (normalised radius) this is exactly OpenCV's model (as :meth:`Camera.project`);
    beyond it the distorted point moves outward linearly with the radius (see :class:`Projector`).
    """
    p = np.asarray(points_cam_mm, dtype=np.float64).reshape(-1, 3)
    if camera.dist.size > 8:
        uv, _ = camera.project(p)
        return uv
    z = p[:, 2]
    x = p[:, 0] / z
    y = p[:, 1] / z
    if camera.is_pinhole:
        xd, yd = x, y
    else:
        r = np.hypot(x, y)
        far = r > r_limit
        if far.any():
            s = np.ones_like(r)
            s[far] = r_limit / r[far]
            xd, yd = distort_normalised(camera.dist, x * s, y * s)
            xd[far] /= s[far]
            yd[far] /= s[far]
        else:
            xd, yd = distort_normalised(camera.dist, x, y)
    K = camera.K
    return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], -1)


# --- mesh preparation ------------------------------------------------------------------------------------
def subdivide(vertices_mm: np.ndarray, faces: np.ndarray, max_edge_mm: float,
              max_rounds: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Bisect triangles at the midpoint of their longest edge until no edge exceeds ``max_edge_mm``.

    Longest-edge bisection keeps long thin triangles cheap (they are cut across, not into n*n pieces).

    Args:
        vertices_mm: (N, 3) float64; faces: (M, 3) int.
        max_edge_mm: longest edge wanted (mm), > 0.
        max_rounds: at most this many bisection rounds (each at most doubles the triangle count).
    Returns:
        (vertices (N', 3) float64, faces (M', 3) int64); the original vertices come first, unchanged.
        Midpoints are not shared between neighbours (T-junctions are harmless for a union of triangles).
    """
    v = np.asarray(vertices_mm, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not max_edge_mm > 0:
        raise GeometryError(f"max_edge_mm must be > 0, got {max_edge_mm}")
    verts = [v]
    n_v = len(v)
    done = []
    for _ in range(max_rounds):
        allv = np.concatenate(verts) if len(verts) > 1 else verts[0]
        verts = [allv]
        tri = allv[f]
        lengths = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)  # edge k: vertex k -> k+1
        longest = lengths.argmax(1)
        split = lengths.max(1) > max_edge_mm
        done.append(f[~split])
        f = f[split]
        if not len(f):
            break
        k = longest[split]
        rows = np.arange(len(f))[:, None]
        g = f[rows, (np.arange(3)[None] + k[:, None]) % 3]  # rotate: the longest edge is g0 -> g1
        mid = (allv[g[:, 0]] + allv[g[:, 1]]) / 2
        m_idx = n_v + np.arange(len(f))
        n_v += len(f)
        verts.append(mid)
        f = np.concatenate([np.stack([g[:, 0], m_idx, g[:, 2]], 1), np.stack([m_idx, g[:, 1], g[:, 2]], 1)])
    done.append(f)
    return np.concatenate(verts), np.concatenate(done)


def is_closed_oriented(vertices_mm: np.ndarray, faces: np.ndarray, weld_mm: float = 1e-6) -> bool:
    """True when the mesh is made of closed, consistently wound surfaces: every directed edge occurs
    exactly once and so does its reverse, either by vertex index or after welding vertices closer than
    ``weld_mm`` (meshes that repeat vertices per face). Touching or overlapping closed parts are fine."""
    f = np.asarray(faces, dtype=np.int64)
    if not len(f):
        return False
    if _edges_pair_up(f):
        return True
    _, weld = np.unique(np.round(np.asarray(vertices_mm) / weld_mm), axis=0, return_inverse=True)
    return _edges_pair_up(weld.reshape(-1)[f])


def _edges_pair_up(f: np.ndarray) -> bool:
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])):
        return False
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = int(f.max()) + 1
    key = e[:, 0] * n + e[:, 1]
    rev = e[:, 1] * n + e[:, 0]
    uniq, counts = np.unique(key, return_counts=True)
    if np.any(counts != 1):
        return False
    return bool(np.all(np.isin(rev, uniq, assume_unique=False)))


@dataclass(frozen=True, eq=False)
class SilhouetteMesh:
    """A mesh ready for silhouettes: vertices (N, 3) float64 mm (model frame), faces (M, 3) int64.

    ``cull``: the mesh is closed and consistently wound, so the triangles of one image orientation
    already cover the whole silhouette (every ray through it enters and leaves the surface) and the
    others are skipped: about half the work.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    cull: bool = False

    @property
    def n_triangles(self) -> int:
        return int(len(self.faces))


def prepare_mesh(mesh: Mesh, camera: Camera | None = None, *, min_depth_mm: float | None = None,
                 max_edge_px: float = 100.0) -> SilhouetteMesh:
    """A :class:`SilhouetteMesh` from ``mesh``; for a distorted ``camera``, triangles are subdivided so that
    no edge spans more than about ``max_edge_px`` pixels at ``min_depth_mm`` (the closest the object comes).

    A pinhole camera maps straight lines to straight lines: no subdivision is needed and none is done.
    """
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if faces.size == 0:
        raise GeometryError("mesh has no triangles; a silhouette needs faces")
    v = np.asarray(mesh.vertices_mm, dtype=np.float64)
    cull = is_closed_oriented(v, faces)
    if camera is None or camera.is_pinhole or min_depth_mm is None:
        return SilhouetteMesh(v, faces, cull)
    px_per_mm = max(camera.fx, camera.fy) / max(float(min_depth_mm), 1.0)
    v2, f2 = subdivide(v, faces, max_edge_px / px_per_mm)
    if len(f2) != len(faces):
        log.debug("subdivided mesh for distortion: %d -> %d triangles (edges <= %.1f px)", len(faces), len(f2),
                  max_edge_px)
    return SilhouetteMesh(v2, f2, cull)


# --- clipping --------------------------------------------------------------------------------------------
def clip_near(tri_cam: np.ndarray, z_near_mm: float = Z_NEAR_MM) -> np.ndarray:
    """Clip camera-frame triangles ``(M, 3, 3)`` mm against the plane ``z = z_near_mm``.

    Returns ``(M', 3, 3)``: triangles wholly in front kept, wholly behind dropped, one vertex in front
    -> one triangle, two in front -> two triangles (the clipped quad).
    """
    inside = tri_cam[:, :, 2] >= z_near_mm
    n_in = inside.sum(1)
    keep = [tri_cam[n_in == 3]]

    def cut(a, b):  # point on segment a-b at z = z_near (a and b on opposite sides)
        t = (z_near_mm - a[:, 2]) / (b[:, 2] - a[:, 2])
        return a + t[:, None] * (b - a)

    one = tri_cam[n_in == 1]
    if len(one):
        first = np.argmax(inside[n_in == 1], axis=1)  # the vertex in front goes first (cyclic: same winding)
        rolled = one[np.arange(len(one))[:, None], (np.arange(3)[None] + first[:, None]) % 3]
        A, B, C = rolled[:, 0], rolled[:, 1], rolled[:, 2]
        keep.append(np.stack([A, cut(A, B), cut(A, C)], 1))
    two = tri_cam[n_in == 2]
    if len(two):
        out_idx = np.argmin(inside[n_in == 2], axis=1)  # the vertex behind goes last
        rolled = two[np.arange(len(two))[:, None], (np.arange(3)[None] + out_idx[:, None] + 1) % 3]
        A, B, C = rolled[:, 0], rolled[:, 1], rolled[:, 2]
        BC, AC = cut(B, C), cut(A, C)
        keep.append(np.stack([A, B, BC], 1))
        keep.append(np.stack([A, BC, AC], 1))
    return np.concatenate(keep) if len(keep) > 1 else keep[0]


# --- rasterisation ---------------------------------------------------------------------------------------
def rasterize_triangles(tri_px: np.ndarray, region: Rect) -> np.ndarray:
    """Fill triangles ``tri_px: (M, 3, 2) float64`` (pixel coordinates) into a bool mask of ``region``.

    A pixel (x, y) is set when its centre lies inside or on the boundary of any triangle (union, any
    winding). Returns ``(y1 - y0, x1 - x0) bool``; non-finite triangles are ignored.
    """
    x0, y0, x1, y1 = (int(c) for c in region)
    w, h = x1 - x0, y1 - y0
    if w <= 0 or h <= 0:
        return np.zeros((max(h, 0), max(w, 0)), dtype=bool)
    tri = np.asarray(tri_px, dtype=np.float64).reshape(-1, 3, 2)
    xs, ys = tri[:, :, 0], tri[:, :, 1]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(tri).all(axis=(1, 2))
        ok &= (xs.max(1) >= x0) & (xs.min(1) <= x1 - 1) & (ys.max(1) >= y0) & (ys.min(1) <= y1 - 1)
    tri, xs, ys = tri[ok], xs[ok], ys[ok]
    if not len(tri):
        return np.zeros((h, w), dtype=bool)
    # sort each triangle's vertices by y: the long edge a-c spans every row, the short edges a-b then b-c
    order = np.argsort(ys, axis=1)
    xs = np.take_along_axis(xs, order, 1)
    ys = np.take_along_axis(ys, order, 1)
    r0 = np.maximum(np.ceil(ys[:, 0]), y0).astype(np.int64)
    r1 = np.minimum(np.floor(ys[:, 2]), y1 - 1).astype(np.int64)
    n = np.maximum(r1 - r0 + 1, 0)
    total = int(n.sum())
    if total == 0:
        return np.zeros((h, w), dtype=bool)
    keep = n > 0
    xs, ys, r0, n = xs[keep], ys[keep], r0[keep], n[keep]
    start = np.cumsum(n) - n
    y = (np.repeat(r0 - start, n) + np.arange(total)).astype(np.float64)
    xa, xb, xc = xs[:, 0], xs[:, 1], xs[:, 2]
    ya, yb, yc = ys[:, 0], ys[:, 1], ys[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        # slopes dx/dy (0 for horizontal edges: then the row is the edge itself, handled by the ends below)
        s_ac = np.where(yc > ya, (xc - xa) / (yc - ya), 0.0)
        s_ab = np.where(yb > ya, (xb - xa) / (yb - ya), 0.0)
        s_bc = np.where(yc > yb, (xc - xb) / (yc - yb), 0.0)
    # the triangles' numbers repeated once per row, in one pass (the same values as gathering each)
    xa_t, ya_t, yb_t, xb_t, s_ac_t, s_ab_t, s_bc_t = np.repeat(
        np.stack([xa, ya, yb, xb, s_ac, s_ab, s_bc]), n, axis=1)
    x_long = xa_t + (y - ya_t) * s_ac_t
    below = y < yb_t
    x_short = np.where(below, xa_t + (y - ya_t) * s_ab_t, xb_t + (y - yb_t) * s_bc_t)
    xl = np.minimum(x_long, x_short)
    xr = np.maximum(x_long, x_short)
    # a horizontal top (a-b) or bottom (b-c) edge lying on a row contributes both of its ends
    has_flat = (ya == yb) | (yb == yc)
    if has_flat.any():
        xc_t, yc_t = np.repeat(np.stack([xc, yc]), n, axis=1)
        flat_top = (ya_t == yb_t) & (y == ya_t)
        flat_bottom = (yb_t == yc_t) & (y == yb_t)
        flat = flat_top | flat_bottom
        e_lo = np.where(flat_top, np.minimum(xa_t, xb_t), np.minimum(xb_t, xc_t))
        e_hi = np.where(flat_top, np.maximum(xa_t, xb_t), np.maximum(xb_t, xc_t))
        xl = np.where(flat, np.minimum(xl, e_lo), xl)
        xr = np.where(flat, np.maximum(xr, e_hi), xr)
    c0 = np.maximum(np.ceil(xl), x0)
    c1 = np.minimum(np.floor(xr), x1 - 1)
    good = c0 <= c1
    stride = w + 1
    at = (y[good] - y0) * stride - x0        # exact: integers far below 2**53
    size = h * stride
    diff = np.bincount((at + c0[good]).astype(np.int64), minlength=size) \
        - np.bincount((at + c1[good] + 1).astype(np.int64), minlength=size)
    return _row_prefix_positive(diff, h, stride, int(good.sum()))[:, :w]


def _row_prefix_positive(diff: np.ndarray, h: int, stride: int, spans: int) -> np.ndarray:
    """``(h, stride) bool``: where the running sum of each row of ``diff (h * stride,) int`` is positive
    (``spans`` spans, each +1 at its start and -1 after its end, in its own row: every row sums to 0). So it
    is the running sum over the whole flat array: OpenCV's integral of it as one row, in float32 (several
    times faster than numpy's cumsum, which loops), exact while the sums stay below 2**24 (they count spans;
    with more, numpy's cumsum)."""
    if spans >= 1 << 24:
        return np.cumsum(diff.reshape(h, stride), axis=1) > 0
    run = cv2.integral(diff.astype(np.float32).reshape(1, -1), sdepth=cv2.CV_32F)[1, 1:]
    return (run > 0.5).reshape(h, stride)


def project_triangles(projector: Projector, mesh: SilhouetteMesh, T_cam_obj: np.ndarray,
                      z_near_mm: float = Z_NEAR_MM) -> np.ndarray:
    """Image triangles ``(M', 3, 2) float64`` px of ``mesh`` at pose ``T_cam_obj (4, 4)`` mm (near-clipped)."""
    pts = transform_points(T_cam_obj, mesh.vertices_mm)
    if np.all(pts[:, 2] >= z_near_mm):
        tri = projector.project(pts)[mesh.faces]
    else:
        tri3 = clip_near(pts[mesh.faces], z_near_mm)
        if not len(tri3):
            return np.zeros((0, 3, 2))
        tri = projector.project(tri3.reshape(-1, 3)).reshape(-1, 3, 2)
    if mesh.cull:
        d1 = tri[:, 1] - tri[:, 0]
        d2 = tri[:, 2] - tri[:, 0]
        tri = tri[d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] >= 0]
    return tri


def triangles_bbox(tri_px: np.ndarray) -> Rect | None:
    """Pixel rect covering every pixel centre any of ``tri_px (M, 3, 2)`` can set, or None if empty."""
    if not len(tri_px):
        return None
    lo = np.ceil(tri_px.reshape(-1, 2).min(0))
    hi = np.floor(tri_px.reshape(-1, 2).max(0)) + 1
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return None
    big = 1 << 30
    lo = np.clip(lo, -big, big).astype(np.int64)
    hi = np.clip(hi, -big, big).astype(np.int64)
    return int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])


def render_silhouette(camera: Camera, mesh: SilhouetteMesh | Mesh, T_cam_obj: np.ndarray,
                      region: Rect | None = None, *, projector: Projector | None = None) -> np.ndarray:
    """The silhouette of ``mesh`` at ``T_cam_obj (4, 4)`` mm in ``camera``'s image, as ``(h, w) bool``.

    Args:
        region: ``(x0, y0, x1, y1)`` pixel rect to render (default: the whole image). It may extend past
            the image; only the rect is computed.
        projector: a cached :class:`Projector` for ``camera`` (built here when omitted).
    """
    if isinstance(mesh, Mesh):
        mesh = prepare_mesh(mesh)
    projector = projector or Projector.for_camera(camera)
    region = region or (0, 0, camera.width, camera.height)
    return rasterize_triangles(project_triangles(projector, mesh, T_cam_obj), region)
