"""Object edges: each object's outline found in a photo by its own colour against what surrounds it, in a
colour direction that a shadow does not change.

A photo's plain edges (:func:`~.edges.image_edges`) place a dark object's outline badly: beside the
shadow it casts, the strongest step is the shadow's edge against the lit floor, 0.6-1.8 px outside the
object (the demo studio's blue crates), and a blurred step's gradient peak leans towards the dark side
(benchmarks/photo_floor.py). A shadow darkens the floor without changing its colour. So, per object and
image, at the pose the tuning starts from (the outline need only be known to a few pixels):

* the object's colour is sampled inside its silhouette (eroded by ``inner_px``; where it is the front-most
  object), the surroundings' in a ring ``ring_px`` outside it (front-most objects left out);
* the colours are projected on the plane orthogonal to the surroundings' mean colour (every shade of the
  floor, lit or in shadow, projects to one point there), and on that plane the Fisher discriminant of the
  two samples gives a grey image ``p``: 0 at the surroundings' mean, 255 at the object's;
* ``p``'s edges (:func:`~.edges.image_edges`: blur, gradient, Canny, sub-pixel peak) within ``band_px`` of
  the silhouette's outline whose gradient points into the object are the object's edges.

An object whose discriminant separates its two samples by less than ``min_separation`` (a grey robot on a
grey floor: its colour is the floor's, only darker) keeps the photo's plain edges, as does everything
away from the separable objects' outlines. Measured on the demo studio's photos at the true camera (median
offset to the PLY's exact outline per side; benchmarks/photo_floor.py, its ``object`` rows): the crates'
shadow sides go from +0.7..+1.8 px to -0.33..+0.20 px (docs/tuning.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .edges import EdgeMap, _bilinear, edge_map, image_edges


@dataclass(frozen=True)
class ObjectEdgeOptions:
    """Settings of :func:`object_edges` (px; levels of the 0..255 photo).

    Attributes:
        inner_px: the object's colour is sampled this far inside its silhouette.
        ring_px: the surroundings' colour between these distances outside it.
        band_px: an object edge counts within this distance of the silhouette's outline.
        regulariser: added to the covariances' diagonal (levels^2: sensor noise and JPEG).
        min_separation: the discriminant's separation of the two samples (Mahalanobis distance of their
            means) below which the object keeps the photo's plain edges.
        sigma_px, low, high: :func:`~.edges.image_edges`' blur and Canny thresholds on ``p`` (0..255).
        min_agreement: cosine between an edge's gradient and the outline's inward normal, at least.
    """

    inner_px: int = 3
    ring_px: tuple = (2, 8)
    band_px: float = 4.0
    regulariser: float = 4.0
    min_separation: float = 1.5
    sigma_px: float = 1.0
    low: float = 15.0
    high: float = 40.0
    min_agreement: float = 0.5


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def shadow_free_discriminant(inside: np.ndarray, outside: np.ndarray, regulariser: float = 4.0
                             ) -> tuple[np.ndarray, np.ndarray, float]:
    """The Fisher discriminant of two colour samples ``(N, 3)``, ``(M, 3)`` on the plane orthogonal to the
    ``outside`` mean colour: ``(w (3,), outside mean (3,), separation)``; ``(c - mean) @ w`` is 0 at the
    outside mean, 1 at the inside mean, and the same for every multiple of the outside mean colour (a
    shadow on it); separation: the Mahalanobis distance between the means on that plane."""
    ci = np.asarray(inside, dtype=np.float64).reshape(-1, 3)
    co = np.asarray(outside, dtype=np.float64).reshape(-1, 3)
    mi, mo = ci.mean(0), co.mean(0)
    u = mo / max(float(np.linalg.norm(mo)), 1e-9)
    basis = np.linalg.svd(np.eye(3) - np.outer(u, u))[0][:, :2]  # (3, 2): the plane orthogonal to u
    cov = np.cov(ci.T) + np.cov(co.T) + regulariser * np.eye(3)
    S = basis.T @ cov @ basis
    d = mi - mo
    w = basis @ np.linalg.solve(S, basis.T @ d)
    den = float(d @ w)
    if not den > 1e-12:
        return np.zeros(3), mo, 0.0
    return w / den, mo, float(np.sqrt(den))


P_RANGE = (-4.0, 5.0)
"""The discriminant image's bounds (units of the object-surroundings contrast: 0 the surroundings, 1 the
object): :func:`~.edges.image_edges` takes its gradients as int16 Sobel values (8x levels per px), which wrap
past a step of ~1e4 levels, as a colour far from both samples in the box (an object that barely separates
from the floor, beside a saturated one) gives; 9 x 255 levels cannot, and the outline's own steps (0 -> 1)
lie far inside."""


def discriminant_image(colours: np.ndarray, mean_outside: np.ndarray, w: np.ndarray, shape) -> np.ndarray:
    """``(H, W) float32`` 0..255 levels: the discriminant ``(c - mean_outside) @ w`` of ``colours (H*W, 3)``
    (:func:`shadow_free_discriminant`), bounded to P_RANGE, times 255."""
    p = (np.asarray(colours, np.float64) - mean_outside) @ w
    return np.clip(p.reshape(shape), *P_RANGE).astype(np.float32) * np.float32(255.0)


def object_edges(image: np.ndarray, silhouettes, depths_mm, *, fallback: EdgeMap | None = None,
                 options: ObjectEdgeOptions | None = None) -> EdgeMap:
    """The object edges of ``image`` (BGR ``(H, W, 3)`` uint8) as one :class:`~.edges.EdgeMap` (see module).

    Args:
        silhouettes: per object an ``(H, W) bool`` silhouette at the pose the edges are looked for near.
        depths_mm: per object its distance from the camera (mm; the nearer occludes the farther).
        fallback: the photo's plain edges, kept away from the separable objects' outlines (None: none).
        options: :class:`ObjectEdgeOptions`.
    """
    o = options or ObjectEdgeOptions()
    img = np.asarray(image)[:, :, :3]
    H, W = img.shape[:2]
    sils = [np.asarray(s, dtype=np.uint8) for s in silhouettes]
    depths = np.asarray(depths_mm, dtype=np.float64)
    owned = np.zeros((H, W), bool)
    pts, nrm = [], []
    reach = int(o.ring_px[1]) + int(np.ceil(o.band_px)) + 2
    for k, s in enumerate(sils):
        ys, xs = np.nonzero(s)
        if len(xs) < 50:
            continue
        x0, y0 = max(int(xs.min()) - reach, 0), max(int(ys.min()) - reach, 0)
        x1, y1 = min(int(xs.max()) + reach + 1, W), min(int(ys.max()) + reach + 1, H)
        box = (slice(y0, y1), slice(x0, x1))
        sk = s[box]
        closer = np.zeros_like(sk)
        for j, other in enumerate(sils):
            if j != k and depths[j] < depths[k]:
                closer |= other[box]
        hidden = cv2.dilate(closer, _disk(2)) > 0
        inner = (cv2.erode(sk, _disk(int(o.inner_px))) > 0) & ~hidden
        ring = ((cv2.dilate(sk, _disk(int(o.ring_px[1]))) > 0) & ~(cv2.dilate(sk, _disk(int(o.ring_px[0]))) > 0)
                & ~hidden)
        if inner.sum() < 30 or ring.sum() < 30:
            continue
        c = img[box].reshape(-1, 3).astype(np.float64)
        w, mo, sep = shadow_free_discriminant(c[inner.ravel()], c[ring.ravel()], o.regulariser)
        if sep < o.min_separation:
            continue
        p = discriminant_image(c, mo, w, sk.shape)
        em = image_edges(p, sigma_px=o.sigma_px, low=o.low, high=o.high)
        # the signed distance to the silhouette's outline (+ outside) and its outward direction
        sdf = (cv2.distanceTransform(1 - sk, cv2.DIST_L2, 5) - cv2.distanceTransform(sk, cv2.DIST_L2, 5))
        owned[box] |= (np.abs(sdf) <= o.band_px + 1) & ~hidden
        q = em.points_px
        if not len(q):
            continue
        gx = cv2.Sobel(sdf, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(sdf, cv2.CV_32F, 0, 1, ksize=3)
        g = np.stack([_bilinear(gx, q[:, 0], q[:, 1]), _bilinear(gy, q[:, 0], q[:, 1])], 1)
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
        xi = np.clip(np.rint(q[:, 0]).astype(np.int64), 0, sk.shape[1] - 1)
        yi = np.clip(np.rint(q[:, 1]).astype(np.int64), 0, sk.shape[0] - 1)
        # p rises into the object: its gradient (the edge normal) points against the outward direction
        keep = ((np.abs(_bilinear(sdf, q[:, 0], q[:, 1])) <= o.band_px) & ~hidden[yi, xi]
                & (np.einsum("ij,ij->i", em.normals, -g) >= o.min_agreement))
        pts.append(q[keep] + [x0, y0])
        nrm.append(em.normals[keep])
    if fallback is not None and len(fallback.points_px):
        q = fallback.points_px
        xi = np.clip(np.rint(q[:, 0]).astype(np.int64), 0, W - 1)
        yi = np.clip(np.rint(q[:, 1]).astype(np.int64), 0, H - 1)
        away = ~owned[yi, xi]
        pts.append(q[away])
        nrm.append(fallback.normals[away])
    if not pts:
        return edge_map(np.zeros((0, 2)), np.zeros((0, 2)), (H, W))
    return edge_map(np.concatenate(pts), np.concatenate(nrm), (H, W))
