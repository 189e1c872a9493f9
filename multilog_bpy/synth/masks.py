"""Hand-drawn masks: what a human annotator would paint for an object, from its true visible silhouette.

An annotator clicks a polygon around what they see: the edge wanders by 1-3 px (a smooth random offset
of the outline, from a blurred noise field added to the signed distance of the true mask), corners are cut
(the outline is simplified to a polygon of clicks, ``approxPolyDP`` with ``epsilon_px``), and specks of the
object smaller than a few pixels are left out.
"""

from __future__ import annotations

import cv2
import numpy as np


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32: + distance to the background inside ``mask``, - distance to the mask outside (px)."""
    m = mask.astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
    return (inside - outside).astype(np.float32)


def hand_drawn_mask(true_mask: np.ndarray, rng: np.random.Generator, *, wobble_px: float = 1.5,
                    max_px: float = 3.0, correlation_px: float = 6.0, epsilon_px: float = 1.0,
                    min_area_px: int = 12) -> np.ndarray:
    """A ragged annotator's mask of ``true_mask`` ((H, W) bool).

    Args:
        wobble_px: standard deviation of the outline offset (px).
        max_px: the offset is clipped to +-max_px.
        correlation_px: length scale of the offset along the outline (Gaussian blur of white noise).
        epsilon_px: polygon simplification tolerance (the annotator's clicks).
        min_area_px: blobs smaller than this are not drawn.
    Returns:
        (H, W) bool.
    """
    if not true_mask.any():
        return np.zeros_like(true_mask, dtype=bool)
    H, W = true_mask.shape
    noise = rng.standard_normal((H, W), dtype=np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), correlation_px)
    std = float(noise.std()) or 1.0
    offset = np.clip(noise / std * wobble_px, -max_px, max_px)
    ragged = (signed_distance(true_mask) + offset) > 0
    contours, _ = cv2.findContours(ragged.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.zeros((H, W), np.uint8)
    polys = [cv2.approxPolyDP(c, epsilon_px, True) for c in contours if cv2.contourArea(c) >= min_area_px]
    if polys:
        cv2.fillPoly(out, polys, 1)
    return out.astype(bool)
