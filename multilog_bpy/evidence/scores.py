"""Scores of a silhouette against a photo's evidence: foreground agreement and contour-to-edge distance.

A silhouette is either a rasterised bool mask (``(H, W) bool``, e.g. :func:`multilog_bpy.tuning.silhouette.
render_silhouette`) or its contour as sub-pixel points (:func:`contour_of`, or the projected occluding
contour of a mesh, :mod:`multilog_bpy.evidence.contours`).

* :func:`foreground_agreement`: where the background model is valid, the IoU, precision and recall of the
  silhouette against the foreground mask.
* :func:`chamfer`: the contour's distances to the nearest edge point (sub-pixel, :meth:`EdgeMap.distance`),
  summarised robustly: the mean of the distances truncated at ``max_px``, the median, and the fraction
  within ``inlier_px``. A silhouette displaced by ``d`` px from where the photo's edges are scores about
  ``d`` times the share of its contour that runs across the displacement (hand-checked in the tests).
* :func:`signed_residuals`: signed point-to-line distances (px), the least-squares form of the chamfer
  term, and :func:`robust_weights` (Cauchy) for down-weighting residuals that disagree with everything.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .edges import EdgeMap, boundary_points


def contour_of(silhouette: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel contour ``(N, 2)`` px and outward unit normals ``(N, 2)`` of a bool silhouette ``(H, W)``:
    midpoints between inside and outside 4-neighbour pixels (:func:`~.edges.boundary_points`)."""
    return boundary_points(silhouette)


@dataclass(frozen=True)
class ForegroundAgreement:
    """Silhouette S against foreground F, counted over valid pixels only.

    Attributes:
        iou: |S & F| / |S | F| (1: they agree exactly; 0 when both are empty too).
        precision: |S & F| / |S| (the share of the silhouette the photo calls foreground).
        recall: |S & F| / |F| (the share of the foreground the silhouette covers; meaningful inside a
            region that holds this object only).
        n_valid: silhouette pixels where the background was known (|S| above); the rest is unknown.
    """

    iou: float
    precision: float
    recall: float
    n_valid: int


def foreground_agreement(silhouette: np.ndarray, fg: np.ndarray, valid: np.ndarray | None = None
                         ) -> ForegroundAgreement:
    """:class:`ForegroundAgreement` of ``silhouette (H, W) bool`` with ``fg (H, W) bool`` over ``valid``."""
    s = np.asarray(silhouette, dtype=bool)
    f = np.asarray(fg, dtype=bool)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        s, f = s & v, f & v
    inter = int(np.count_nonzero(s & f))
    n_s, n_f = int(np.count_nonzero(s)), int(np.count_nonzero(f))
    union = n_s + n_f - inter
    return ForegroundAgreement(iou=inter / union if union else 0.0, precision=inter / n_s if n_s else 0.0,
                               recall=inter / n_f if n_f else 0.0, n_valid=n_s)


@dataclass(frozen=True)
class ChamferScore:
    """Contour-to-edge distances of one contour (px).

    Attributes:
        mean_px: mean of ``min(distance, max_px)`` over the contour points (lower is better; ``max_px``
            when there are no points).
        median_px: median distance (``inf`` when there are no points).
        inlier_fraction: share of points within ``inlier_px``.
        n_points: contour points scored.
    """

    mean_px: float
    median_px: float
    inlier_fraction: float
    n_points: int


def chamfer(contour_px: np.ndarray, edges: EdgeMap, *, max_px: float = 10.0, inlier_px: float = 1.5
            ) -> ChamferScore:
    """:class:`ChamferScore` of contour points ``(N, 2)`` px against ``edges`` (sub-pixel distances to the
    nearest edge point, :meth:`EdgeMap.distance`)."""
    pts = np.asarray(contour_px, dtype=np.float64).reshape(-1, 2)
    if not len(pts):
        return ChamferScore(float(max_px), float("inf"), 0.0, 0)
    d = edges.distance(pts)
    return ChamferScore(mean_px=float(np.minimum(d, max_px).mean()), median_px=float(np.median(d)),
                        inlier_fraction=float(np.mean(d <= inlier_px)), n_points=int(len(pts)))


def signed_residuals(contour_px: np.ndarray, edges: EdgeMap, max_px: float = 10.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Signed point-to-line distances ``(N,)`` px of contour points to their nearest edge points and
    ``ok (N,) bool`` (an edge point within ``max_px``): :meth:`EdgeMap.residuals`."""
    return edges.residuals(contour_px, max_px)


def robust_weights(residuals_px: np.ndarray, scale_px: float) -> np.ndarray:
    """Cauchy weights ``1 / (1 + (r / scale)^2)`` ``(N,) float64`` in (0, 1]: IRLS weights of the loss
    ``scale^2 / 2 * log(1 + (r / scale)^2)``; a residual of ``scale`` px counts half."""
    r = np.asarray(residuals_px, dtype=np.float64) / float(scale_px)
    return 1.0 / (1.0 + r * r)


def cauchy_cost(residuals_px: np.ndarray, scale_px: float) -> float:
    """Mean Cauchy loss ``scale^2 / 2 * log(1 + (r / scale)^2)`` (px^2) of ``residuals_px (N,)``; 0 for none."""
    r = np.asarray(residuals_px, dtype=np.float64)
    if not r.size:
        return 0.0
    return float(np.mean(0.5 * scale_px ** 2 * np.log1p((r / scale_px) ** 2)))
