"""Edges as point sets with normals, and a per-pixel lookup of the nearest one.

An :class:`EdgeMap` is what silhouettes are compared with: sub-pixel edge points ``points_px (N, 2)``
(OpenCV pixels, integer coordinates at pixel centres), their unit normals ``normals (N, 2)``, and for every
pixel of the image the index of the nearest edge point (``nearest (H, W) int32``) and the distance of the
pixel centre to the nearest edge pixel centre (``dist_px (H, W) float32``: the classic distance transform,
for chamfer scores). Two sources:

* :func:`image_edges`: a photo's edges: Canny on the blurred image's gradients (the strongest colour
  channel's at each pixel), each edge pixel moved along its
  gradient to the peak of the gradient magnitude (a parabola through three samples), so that a step edge
  between two pixel centres lies on the half-pixel line between them, not on either pixel.
* :func:`mask_edges`: the boundary of a bool mask (a hand mask, a foreground mask, a rasterised
  silhouette): one point midway between every pair of 4-neighbour pixels of which one is in the mask and
  the other not, normal pointing out of the mask; pairs with a pixel outside ``valid`` are left out.

:meth:`EdgeMap.residuals` gives the signed point-to-line distance of query points to their nearest edge
point (``n . (x - e)``, px): continuous in the query position along a straight edge, which is what lets a
Gauss-Newton step converge (see :mod:`multilog_bpy.evidence.scores`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError


def pixel_of(uv_px: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixel ``(x, y)`` (each ``(M,) int64``) whose centre is nearest each point ``uv_px (M, 2)`` px
    (halves round up), and ``ok (M,) bool``: finite and inside an image of ``shape (H, W, ...)``
    (x, y are 0 where not ok)."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    H, W = int(shape[0]), int(shape[1])
    # (floor and comparisons raise no floating-point error on nan or inf, and none reaches the cast)
    xf = np.floor(uv[:, 0] + 0.5)
    yf = np.floor(uv[:, 1] + 0.5)
    ok = np.isfinite(xf) & np.isfinite(yf) & (xf >= 0) & (xf < W) & (yf >= 0) & (yf < H)
    return np.where(ok, xf, 0).astype(np.int64), np.where(ok, yf, 0).astype(np.int64), ok


@dataclass(frozen=True, eq=False)
class EdgeMap:
    """Edge points of one image and the nearest-point lookup (see module).

    Attributes:
        points_px: (N, 2) float64, sub-pixel edge positions (px).
        normals: (N, 2) float64, unit normals (for mask edges pointing out of the mask; for photo edges
            along the gradient, i.e. towards the brighter side of the strongest channel).
        strength: (N,) float64, gradient magnitude (grey levels per px) or 1 for mask edges.
        nearest: (H, W) int32, index of the edge point whose pixel is nearest to each pixel centre (OpenCV's
            5x5 distance transform: the nearest to within about 2 % of the distance; -1 when there are
            no edges).
        dist_px: (H, W) float32, distance from each pixel centre to the nearest edge pixel centre (px, the
            same 5x5 transform; ``inf`` when there is no edge).
    """

    points_px: np.ndarray
    normals: np.ndarray
    strength: np.ndarray
    nearest: np.ndarray
    dist_px: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the image."""
        return (int(self.nearest.shape[0]), int(self.nearest.shape[1]))

    def __len__(self) -> int:
        return int(len(self.points_px))

    def lookup(self, uv_px: np.ndarray) -> np.ndarray:
        """Index ``(M,) int64`` of the nearest edge point of each query ``uv_px (M, 2)`` px (the nearest to
        its pixel centre); -1 for queries outside the image, not finite, or when there are no edges."""
        x, y, ok = pixel_of(uv_px, self.shape)
        out = np.full(len(x), -1, dtype=np.int64)
        out[ok] = self.nearest[y[ok], x[ok]]
        return out

    def residuals(self, uv_px: np.ndarray, max_px: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Signed point-to-line distance of each query ``uv_px (M, 2)`` to its nearest edge point:
        ``normal . (uv - point)`` px, ``(M,) float64``, and ``ok (M,) bool`` (a nearest point exists and the
        query lies within ``max_px`` of it, Euclidean). Residuals where not ok are 0."""
        r, ok, _ = self.residuals_nearest(uv_px, max_px)
        return r, ok

    def residuals_nearest(self, uv_px: np.ndarray, max_px: float = np.inf
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`residuals` and the index ``(M,) int64`` of each query's nearest edge point
        (:meth:`lookup`; valid where ok)."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        idx = self.lookup(uv)
        ok = idx >= 0
        r = np.zeros(len(uv))
        if ok.any():
            d = uv[ok] - self.points_px[idx[ok]]
            r[ok] = np.einsum("ij,ij->i", d, self.normals[idx[ok]])
            far = np.hypot(d[:, 0], d[:, 1]) > max_px
            sub = ok.copy()
            sub[ok] = far
            ok &= ~sub
            r[~ok] = 0.0
        return r, ok, idx

    def distance(self, uv_px: np.ndarray) -> np.ndarray:
        """Euclidean distance ``(M,) float64`` px of each query to the edge point of :meth:`lookup` (whose
        pixel is nearest the query's pixel: within about half a pixel of the exact nearest sub-pixel
        point; ``inf`` where there is none): the sub-pixel chamfer distance."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        idx = self.lookup(uv)
        out = np.full(len(uv), np.inf)
        ok = idx >= 0
        out[ok] = np.linalg.norm(uv[ok] - self.points_px[idx[ok]], axis=1)
        return out


def edge_map(points_px: np.ndarray, normals: np.ndarray, shape: tuple[int, ...],
             strength: np.ndarray | None = None) -> EdgeMap:
    """An :class:`EdgeMap` of given edge points ``(N, 2)`` px with unit normals ``(N, 2)`` in an image of
    ``shape (H, W)``. Points outside the image are dropped; where several points round to the same pixel,
    the first one is that pixel's edge point."""
    H, W = int(shape[0]), int(shape[1])
    if H <= 0 or W <= 0:
        raise InputError(f"edge map of an empty image ({W}x{H})")
    p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 2)
    s = np.ones(len(p)) if strength is None else np.asarray(strength, dtype=np.float64).reshape(-1)
    x, y, ok = pixel_of(p, (H, W))
    ok &= np.isfinite(n).all(1)
    p, n, s, x, y = p[ok], n[ok], s[ok], x[ok], y[ok]
    flat = y * W + x
    _, first = np.unique(flat, return_index=True)
    first = np.sort(first)
    p, n, s, flat = p[first], n[first], s[first], flat[first]
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.where(norm > 0, norm, 1.0)
    if not len(p):
        return EdgeMap(p, n, s, np.full((H, W), -1, np.int32), np.full((H, W), np.inf, np.float32))
    src = np.ones(H * W, np.uint8)
    src[flat] = 0
    dist, labels = cv2.distanceTransformWithLabels(src.reshape(H, W), cv2.DIST_L2, cv2.DIST_MASK_5,
                                                   labelType=cv2.DIST_LABEL_PIXEL)
    # labels number the zero pixels 1.. in row-major scan order, the order of sorted ``flat``
    order = np.argsort(flat, kind="stable")
    nearest = order.astype(np.int32)[labels - 1]
    return EdgeMap(p, n, s, nearest, dist.astype(np.float32))


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``img (H, W)`` sampled at float pixel coordinates (clamped to the image), bilinear."""
    return _bilinear_of(lambda yy, xx: img[yy, xx], img.shape, x, y)


def _bilinear_of(value, shape: tuple[int, ...], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`_bilinear` of the image whose pixels ``value(rows, cols)`` gives (computed at the four
    pixels of each sample only), of ``shape (H, W)``."""
    H, W = shape[:2]
    x = np.clip(x, 0, W - 1)
    y = np.clip(y, 0, H - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2) if W > 1 else np.zeros(len(x), np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2) if H > 1 else np.zeros(len(y), np.int64)
    fx = x - x0
    fy = y - y0
    x1 = np.minimum(x0 + 1, W - 1)
    y1 = np.minimum(y0 + 1, H - 1)
    return ((value(y0, x0) * (1 - fx) + value(y0, x1) * fx) * (1 - fy)
            + (value(y1, x0) * (1 - fx) + value(y1, x1) * fx) * fy)


def to_grey(image: np.ndarray) -> np.ndarray:
    """``(H, W) float32`` grey levels (0..255 scale) of a BGR ``(H, W, 3)``, BGRA or grey image."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] >= 3:
        img = cv2.cvtColor(np.ascontiguousarray(img[:, :, :3]), cv2.COLOR_BGR2GRAY)
    elif img.ndim == 3:
        img = img[:, :, 0]
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 257.0
    return img.astype(np.float32)


def srgb_to_linear(image: np.ndarray) -> np.ndarray:
    """``float32`` linear light on a 0..255 scale of an sRGB-encoded image (uint8 0..255, uint16 0..65535
    or float 0..255): the IEC 61966-2-1 curve."""
    img = np.asarray(image)
    c = img.astype(np.float32) / (65535.0 if img.dtype == np.uint16 else 255.0)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return (lin * 255.0).astype(np.float32)


def _gradients(image: np.ndarray, sigma_px: float, linear: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(gx, gy)``, each ``(H, W) float32`` grey levels per px: per pixel the gradient of the colour
    channel where it is strongest (a blue box on a grey floor has little grey-level contrast); with
    ``linear``, of the image in linear light (:func:`srgb_to_linear`)."""
    gx, gy = _sobel_gradients(image, sigma_px, linear)
    return gx / 8.0, gy / 8.0


def _sobel_gradients(image: np.ndarray, sigma_px: float, linear: bool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_gradients` in Sobel's raw units (x8, exactly: the scale is a power of two)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[:, :, :3]
    if linear:
        g = srgb_to_linear(img)
    else:
        g = img.astype(np.float32)
        if img.dtype == np.uint16:
            g /= 257.0
    blurred = cv2.GaussianBlur(g, (0, 0), sigma_px) if sigma_px > 0 else g
    gx = cv2.Sobel(blurred, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(blurred, cv2.CV_32F, 0, 1, ksize=3)
    if gx.ndim == 2:
        return gx, gy
    xs, ys = cv2.split(gx), cv2.split(gy)
    # per pixel the channel of the largest magnitude (the first of equal ones, as argmax): each later
    # channel replaces the pick where it is strictly larger
    ox, oy = xs[0], ys[0]
    best = cv2.add(cv2.multiply(ox, ox), cv2.multiply(oy, oy))
    for c in range(1, len(xs)):
        m2 = cv2.add(cv2.multiply(xs[c], xs[c]), cv2.multiply(ys[c], ys[c]))
        more = cv2.compare(m2, best, cv2.CMP_GT)
        best = cv2.max(best, m2)
        ox = cv2.copyTo(xs[c], more, ox)
        oy = cv2.copyTo(ys[c], more, oy)
    return ox, oy


EDGE_CONTEXT_PX = 6
"""With ``regions``, :func:`image_edges` takes the gradients over each region grown by this much (the blur's
reach at sigma 1 px, 4 px, and Sobel's, 1 px, plus a pixel for the thinning's neighbours), so that inside
the regions they are the whole image's to the last bit."""


EDGE_ALIGN = 32


def _region_gradients(image: np.ndarray, sigma_px: float, linear: bool, regions) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_sobel_gradients` inside ``regions`` (``(x0, y0, x1, y1)`` boxes, clipped to the image) and
    their one-pixel rim, 0 elsewhere."""
    H, W = np.asarray(image).shape[:2]
    gx, gy = np.zeros((H, W), np.float32), np.zeros((H, W), np.float32)
    m = EDGE_CONTEXT_PX + max(int(np.ceil(4 * sigma_px)), 0) - 4      # the blur's kernel reaches 4 sigma
    for x0, y0, x1, y1 in regions:
        x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), W), min(int(y1), H)
        if x0 >= x1 or y0 >= y1:
            continue
        # the box's left side on a multiple of EDGE_ALIGN columns: OpenCV's vectorised filters then handle
        # the image's last columns in the same chunks as over the whole image (else, there, the last bit)
        a0, b0, a1, b1 = max(x0 - m, 0) // EDGE_ALIGN * EDGE_ALIGN, max(y0 - m, 0), min(x1 + m, W), min(y1 + m, H)
        rx, ry = _sobel_gradients(image[b0:b1, a0:a1], sigma_px, linear)
        p0, q0, p1, q1 = max(x0 - 1, 0), max(y0 - 1, 0), min(x1 + 1, W), min(y1 + 1, H)
        gx[q0:q1, p0:p1] = rx[q0 - b0:q1 - b0, p0 - a0:p1 - a0]
        gy[q0:q1, p0:p1] = ry[q0 - b0:q1 - b0, p0 - a0:p1 - a0]
    return gx, gy


def image_edges(image: np.ndarray, *, sigma_px: float = 1.0, low: float = 3.0, high: float = 8.0,
                linear: bool = False, regions=None) -> EdgeMap:
    """The edges of a photo (BGR ``(H, W, 3)`` uint8, or grey) as an :class:`EdgeMap` (see module).

    Gradients are taken per colour channel after a Gaussian blur, and each pixel keeps the strongest
    channel's; Canny (L2) then thins them and keeps the connected strong ones.

    Args:
        sigma_px: Gaussian blur before the gradients (px).
        low, high: Canny's hysteresis thresholds on the gradient magnitude (levels per px, on a 0..255
            scale; a step of contrast C blurred with sigma 1 px peaks at about 0.4 C per px).
        linear: work in linear light (:func:`srgb_to_linear`). A pixel that an edge cuts mixes the two
            sides' *light*; in sRGB-encoded values the mix is not halfway, and an ideally area-sampled edge
            is found up to a few tenths of a pixel towards the dark side without it (the tests show it).
            Off by default: on the synthetic studio's Cycles renders (pixel filter, denoiser, JPEG) tuning
            from the encoded values came out closer to the truth (benchmarks/tuning_photos.py).
        regions: None (the whole image), or boxes ``(x0, y0, x1, y1)`` px: edges only there (the QA needs
            them only near its instances). The gradients inside them are the whole image's exactly
            (EDGE_CONTEXT_PX); the gradient is 0 outside them, so the only difference from the whole
            image's edges is Canny's hysteresis: a weak edge inside a box is kept only when it connects to
            a strong one through the boxes, not through pixels outside them (near a box's border).
    """
    if regions is None:
        gx, gy = _sobel_gradients(image, sigma_px, linear)
    else:
        gx, gy = _region_gradients(image, sigma_px, linear, regions)
    shape = gx.shape
    # Canny on the gradients in Sobel's raw units
    edges = cv2.Canny(np.round(gx).astype(np.int16), np.round(gy).astype(np.int16), low * 8, high * 8,
                      L2gradient=True)
    ys, xs = np.nonzero(edges)
    if not len(xs):
        return edge_map(np.zeros((0, 2)), np.zeros((0, 2)), shape)
    g = (np.stack([gx[ys, xs], gy[ys, xs]], 1) / np.float32(8.0)).astype(np.float64)
    m0 = np.linalg.norm(g, axis=1)
    n = g / np.maximum(m0, 1e-12)[:, None]
    xf, yf = xs.astype(np.float64), ys.astype(np.float64)
    mm = _bilinear_magnitude(gx, gy, xf - n[:, 0], yf - n[:, 1])
    mp = _bilinear_magnitude(gx, gy, xf + n[:, 0], yf + n[:, 1])
    denom = mm - 2 * m0 + mp
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(denom < 0, 0.5 * (mm - mp) / denom, 0.0)
    delta = np.clip(np.nan_to_num(delta), -0.5, 0.5)
    pts = np.stack([xf + delta * n[:, 0], yf + delta * n[:, 1]], 1)
    return edge_map(pts, n, shape, strength=m0)


def _bilinear_magnitude(gx8: np.ndarray, gy8: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`_bilinear` of the gradient magnitude ``hypot(gx8, gy8) / 8`` (float32, Sobel's raw units in),
    the magnitude computed at the four pixels of each sample only."""
    e8 = np.float32(8.0)
    return _bilinear_of(lambda yy, xx: np.hypot(gx8[yy, xx] / e8, gy8[yy, xx] / e8), gx8.shape, x, y)


def boundary_points(mask: np.ndarray, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The boundary of ``mask (H, W) bool``: midpoints ``(N, 2)`` px between 4-neighbours of which one is
    in the mask and the other not, and unit normals ``(N, 2)`` pointing out of the mask. With ``valid
    (H, W) bool``, only pairs whose two pixels are valid. Pixels outside the image count as outside the
    mask but not as valid: the image border is no boundary."""
    m = np.asarray(mask, dtype=bool)
    v = np.ones_like(m) if valid is None else np.asarray(valid, dtype=bool)
    pts, nrm = [], []
    # horizontal pairs (x, x+1)
    a, b = m[:, :-1], m[:, 1:]
    ok = (a != b) & v[:, :-1] & v[:, 1:]
    ys, xs = np.nonzero(ok)
    pts.append(np.stack([xs + 0.5, ys.astype(np.float64)], 1))
    nrm.append(np.stack([np.where(a[ys, xs], 1.0, -1.0), np.zeros(len(xs))], 1))
    # vertical pairs (y, y+1)
    a, b = m[:-1, :], m[1:, :]
    ok = (a != b) & v[:-1, :] & v[1:, :]
    ys, xs = np.nonzero(ok)
    pts.append(np.stack([xs.astype(np.float64), ys + 0.5], 1))
    nrm.append(np.stack([np.zeros(len(xs)), np.where(a[ys, xs], 1.0, -1.0)], 1))
    return np.concatenate(pts), np.concatenate(nrm)


def mask_edges(mask: np.ndarray, valid: np.ndarray | None = None, smooth_px: float = 1.5) -> EdgeMap:
    """The boundary of ``mask (H, W) bool`` as an :class:`EdgeMap` (:func:`smooth_boundary_points`)."""
    pts, nrm = smooth_boundary_points(mask, valid, smooth_px)
    return edge_map(pts, nrm, np.asarray(mask).shape)


def smooth_boundary_points(mask: np.ndarray, valid: np.ndarray | None = None, smooth_px: float = 1.5
                           ) -> tuple[np.ndarray, np.ndarray]:
    """The midpoints of :func:`boundary_points` with normals taken from the gradient of the mask blurred
    by ``smooth_px`` (a staircase along a slanted outline gets the outline's normal, not the steps'
    axis-aligned ones; ``smooth_px = 0``: the axis-aligned normals): ``(N, 2)`` px, ``(N, 2)`` unit."""
    m = np.asarray(mask, dtype=bool)
    pts, nrm = boundary_points(m, valid)
    if smooth_px > 0 and len(pts):
        b = cv2.GaussianBlur(m.astype(np.float32), (0, 0), smooth_px)
        gx = cv2.Sobel(b, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(b, cv2.CV_32F, 0, 1, ksize=3)
        g = -np.stack([_bilinear(gx, pts[:, 0], pts[:, 1]), _bilinear(gy, pts[:, 0], pts[:, 1])], 1)
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        good = (norm[:, 0] > 1e-6) & (np.einsum("ij,ij->i", g, nrm) > 0)
        nrm = np.where(good[:, None], g / np.maximum(norm, 1e-12), nrm)
    return pts, nrm
