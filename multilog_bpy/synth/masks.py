"""Hand-drawn masks: what a careful human annotator paints for an object, from its true visible silhouette.

An annotator traces the edge they see: the traced edge is off the true one by a smooth, unbiased offset
along the contour, a random function of arc length (Gaussian-filtered white noise of ``wobble_px`` standard
deviation, correlated over ``correlation_px`` of contour, clipped to ``max_px``). So the edge is off by
1-3 px at places and right elsewhere, never a per-pixel wobble; both sides of a thin part and the two ends
of an object get independent errors. Outer edges are traced, enclosed holes filled (an annotator outlines
a pallet, they do not trace the gaps between its deck boards; the tuner fills holes of silhouettes and
masks alike); specks smaller than ``min_area_px`` are left out.

How: the offset is drawn per boundary pixel of the true mask (``findContours`` order), carried to every
pixel from its nearest boundary pixel, and added to the signed distance of the true edge (pixel centres:
boundary pixels +0.5 px, their outside neighbours -0.5 px); the mask is where that sum is positive. An
offset of +d px moves the edge out by d px, -d px in by d px, so the mask is unbiased in area.

With ``wobble_px = 1`` the mean absolute edge error is ~0.8 px, so the mask of a compact object ``s`` px
across has an IoU of about 1 - 3.2 / s with its true silhouette (0.95 at 60 px, 0.97 at 110 px): the
ceiling of what tuning against such masks can reach (``benchmarks/tuning_accuracy.py`` prints it).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import binary_fill_holes, gaussian_filter1d


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32: + distance to the background inside ``mask``, - distance to the mask outside (px)."""
    m = mask.astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
    return (inside - outside).astype(np.float32)


def _contour_offsets(contour: np.ndarray, rng: np.random.Generator, wobble_px: float, max_px: float,
                     correlation_px: float) -> np.ndarray:
    """(N,) float64 px: a smooth random offset along a closed contour ((N, 1, 2) int), periodic in arc
    length, standard deviation ``wobble_px``, correlation length ``correlation_px``, clipped to +-max_px."""
    p = contour.reshape(-1, 2).astype(np.float64)
    n = len(p)
    step = float(np.linalg.norm(np.diff(p, axis=0, append=p[:1]), axis=1).mean()) if n > 1 else 1.0
    sigma = correlation_px / max(step, 1e-9)                    # in contour samples
    z = gaussian_filter1d(rng.standard_normal(n), sigma, mode="wrap") * np.sqrt(2.0 * np.sqrt(np.pi) * sigma)
    return np.clip(z * wobble_px, -max_px, max_px)


def hand_drawn_mask(true_mask: np.ndarray, rng: np.random.Generator, *, wobble_px: float = 1.0,
                    max_px: float = 3.0, correlation_px: float = 15.0, min_area_px: int = 12) -> np.ndarray:
    """A careful annotator's mask of ``true_mask`` ((H, W) bool).

    Args:
        wobble_px: standard deviation of the traced edge's offset from the true edge (px).
        max_px: the offset is clipped to +-max_px.
        correlation_px: length scale of the offset along the contour (px of arc length).
        min_area_px: blobs smaller than this are not drawn.
    Returns:
        (H, W) bool.
    """
    true_mask = np.asarray(true_mask, dtype=bool)
    out = np.zeros(true_mask.shape, dtype=bool)
    if not true_mask.any():
        return out
    H, W = true_mask.shape
    ys, xs = np.nonzero(true_mask)
    pad = int(np.ceil(max_px)) + 3
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, H)
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, W)
    m = binary_fill_holes(true_mask[y0:y1, x0:x1])          # an annotator outlines, they do not trace gaps
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    delta = np.zeros(m.shape, np.float64)
    boundary = np.zeros(m.shape, bool)
    for c in contours:
        q = c.reshape(-1, 2)
        delta[q[:, 1], q[:, 0]] = _contour_offsets(c, rng, wobble_px, max_px, correlation_px)
        boundary[q[:, 1], q[:, 0]] = True
    # carry each boundary pixel's offset to the pixels nearest to it
    src = np.where(boundary, 0, 255).astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    by, bx = np.nonzero(boundary)                              # labels number the zero pixels in raster order
    field = delta[by, bx][np.clip(labels - 1, 0, len(by) - 1)]
    sd = signed_distance(m)
    sd_edge = np.where(sd > 0, sd - 0.5, sd + 0.5)             # distance of each pixel centre to the true edge
    ragged = (sd_edge + field) > 0
    n, lab, stats, _ = cv2.connectedComponentsWithStats(ragged.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area_px
    out[y0:y1, x0:x1] = keep[lab]
    return out
